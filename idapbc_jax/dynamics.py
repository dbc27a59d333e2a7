"""The pieces of the closed-loop vector field (expert tier): plant (eq. 5), Dahl friction
(eqs. 2-3), observer (eq. 31), compensation and the closed loop (eq. 30).

The composed functions a user needs are re-exported at the top level of :mod:`idapbc_jax`.
"""

from ._closed_loop import closed_loop_rate as closed_loop_rate
from ._closed_loop import controller_momenta as controller_momenta
from ._closed_loop import controller_passive_output as controller_passive_output
from ._closed_loop import friction_compensation as friction_compensation
from ._closed_loop import plant_rate as plant_rate
from ._dahl import dahl_bristle_step as dahl_bristle_step
from ._dahl import dahl_bristle_update as dahl_bristle_update
from ._dahl import dahl_decay_rate as dahl_decay_rate
from ._observer import observer_rate as observer_rate
from ._observer import observer_step_euler as observer_step_euler
from ._observer import observer_step_exact as observer_step_exact
from ._plant import hamiltonian as hamiltonian
from ._plant import inertia_determinant as inertia_determinant
from ._plant import inertia_matrix as inertia_matrix
from ._plant import inverse_inertia as inverse_inertia
from ._plant import potential_energy as potential_energy
from ._plant import velocity_components as velocity_components
