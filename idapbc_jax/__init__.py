"""idapbc-jax: a differentiable JAX simulator of IDA-PBC with Dahl friction
compensation (Sandoval, Kelly & Santibáñez, 2011) on a Furuta pendulum.

The equations are those of ``SPEC.md`` (the paper corrected where it is
wrong); every function takes one sample and is batched with ``jax.vmap``.
Enable float64 (``jax.config.update("jax_enable_x64", True)``) for accuracy.
"""

from ._certificate import hd_total as hd_total
from ._certificate import hd_total_rate as hd_total_rate
from ._certificate import hd_total_rate_closed_form as hd_total_rate_closed_form
from ._closed_loop import closed_loop_rate as closed_loop_rate
from ._closed_loop import closed_loop_torque as closed_loop_torque
from ._closed_loop import control_torque as control_torque
from ._closed_loop import friction_compensation as friction_compensation
from ._closed_loop import initial_state as initial_state
from ._closed_loop import plant_rate as plant_rate
from ._dahl import dahl_bristle_step as dahl_bristle_step
from ._dahl import dahl_decay_rate as dahl_decay_rate
from ._dahl import dahl_force as dahl_force
from ._dahl import dahl_rate as dahl_rate
from ._experiment import PAPER_DURATION as PAPER_DURATION
from ._experiment import PAPER_START as PAPER_START
from ._experiment import reproduce_experiment as reproduce_experiment
from ._experiment import summarize as summarize
from ._furuta_design import Admissibility as Admissibility
from ._furuta_design import admissibility as admissibility
from ._furuta_design import admissible_q2_halfwidth as admissible_q2_halfwidth
from ._furuta_design import design_constants as design_constants
from ._furuta_design import desired_hamiltonian as desired_hamiltonian
from ._furuta_design import desired_inertia as desired_inertia
from ._furuta_design import desired_inertia_determinant as desired_inertia_determinant
from ._furuta_design import desired_potential as desired_potential
from ._furuta_design import energy_error as energy_error
from ._furuta_design import epsilon as epsilon
from ._furuta_design import furuta_design as furuta_design
from ._furuta_design import furuta_ida_pbc as furuta_ida_pbc
from ._furuta_design import interconnection_j2 as interconnection_j2
from ._furuta_design import k3_lower_bound as k3_lower_bound
from ._furuta_design import md_positive_on as md_positive_on
from ._furuta_design import md_rows_of_md_minv as md_rows_of_md_minv
from ._furuta_design import psi as psi
from ._ida_pbc import IdaPbcDesign as IdaPbcDesign
from ._ida_pbc import annihilator as annihilator
from ._ida_pbc import damping_injection as damping_injection
from ._ida_pbc import energy_shaping as energy_shaping
from ._ida_pbc import ida_pbc_law as ida_pbc_law
from ._ida_pbc import matching_residuals as matching_residuals
from ._info import design_report as design_report
from ._integrate import DEFAULT_DT as DEFAULT_DT
from ._integrate import DEFAULT_OUTPUT_DT as DEFAULT_OUTPUT_DT
from ._integrate import ContinuousRollout as ContinuousRollout
from ._integrate import closed_loop_step as closed_loop_step
from ._integrate import etdrk4_step as etdrk4_step
from ._integrate import phi_doubling as phi_doubling
from ._integrate import phi_functions as phi_functions
from ._integrate import rollout_continuous as rollout_continuous
from ._observer import observer_rate as observer_rate
from ._observer import observer_step_euler as observer_step_euler
from ._observer import observer_step_exact as observer_step_exact
from ._params import Dahl as Dahl
from ._params import Experiment as Experiment
from ._params import Gains as Gains
from ._params import ParameterError as ParameterError
from ._params import Rig as Rig
from ._params import System as System
from ._plant import hamiltonian as hamiltonian
from ._plant import inertia_determinant as inertia_determinant
from ._plant import inertia_matrix as inertia_matrix
from ._plant import inverse_inertia as inverse_inertia
from ._plant import momenta as momenta
from ._plant import potential_energy as potential_energy
from ._plant import velocities as velocities
from ._plant import velocity_components as velocity_components
from ._simulate import TABLE_COLUMNS as TABLE_COLUMNS
from ._simulate import simulate as simulate
from ._simulate import trajectory_columns as trajectory_columns
from ._twin import SampledRollout as SampledRollout
from ._twin import plant_sample_step as plant_sample_step
from ._twin import quantize as quantize
from ._twin import rollout_open_loop as rollout_open_loop
from ._twin import rollout_sampled as rollout_sampled

__version__ = "0.1.0"
