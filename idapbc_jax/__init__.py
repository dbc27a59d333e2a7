"""idapbc-jax: a differentiable JAX simulator of IDA-PBC with Dahl friction
compensation (Sandoval, Kelly & Santibáñez, 2011) on a Furuta pendulum.

The equations are those of ``docs`` and ``SPEC.md`` (the paper corrected where it is wrong);
every function takes one sample and is batched with ``jax.vmap``. Enable float64
(``jax.config.update("jax_enable_x64", True)``) for accuracy.

Two tiers. Here, what a user composes: the parameter pytrees, rollouts and ``simulate``, the law
and its design, the certificate and the Lyapunov estimate. The pieces that tests and experts
reach for are in submodules: :mod:`idapbc_jax.dynamics`, :mod:`~idapbc_jax.design`,
:mod:`~idapbc_jax.integrate`, :mod:`~idapbc_jax.twin`, :mod:`~idapbc_jax.certificate`,
:mod:`~idapbc_jax.io` and :mod:`~idapbc_jax.plots`. The domain-of-attraction sweep is the
application :mod:`idapbc_jax.doa`; the ``idapbc`` command is :mod:`idapbc_jax.cli`.
"""

from ._certificate import hd_total as hd_total
from ._certificate import hd_total_rate as hd_total_rate
from ._closed_loop import closed_loop_torque as closed_loop_torque
from ._closed_loop import control_torque as control_torque
from ._closed_loop import initial_state as initial_state
from ._dahl import dahl_force as dahl_force
from ._dahl import dahl_rate as dahl_rate
from ._experiment import PAPER_DURATION as PAPER_DURATION
from ._experiment import PAPER_START as PAPER_START
from ._experiment import reproduce_experiment as reproduce_experiment
from ._experiment import summarize as summarize
from ._furuta_design import Admissibility as Admissibility
from ._furuta_design import admissibility as admissibility
from ._furuta_design import admissible_q2_halfwidth as admissible_q2_halfwidth
from ._furuta_design import desired_hamiltonian as desired_hamiltonian
from ._furuta_design import desired_inertia as desired_inertia
from ._furuta_design import desired_potential as desired_potential
from ._furuta_design import epsilon as epsilon
from ._furuta_design import furuta_design as furuta_design
from ._furuta_design import furuta_ida_pbc as furuta_ida_pbc
from ._furuta_design import k3_lower_bound as k3_lower_bound
from ._furuta_design import passive_output as passive_output
from ._info import design_report as design_report
from ._info import rig_proportions as rig_proportions
from ._integrate import ContinuousRollout as ContinuousRollout
from ._integrate import rollout_continuous as rollout_continuous
from ._lyapunov import LyapunovEstimate as LyapunovEstimate
from ._lyapunov import in_lyapunov_estimate as in_lyapunov_estimate
from ._lyapunov import lyapunov_estimate as lyapunov_estimate
from ._lyapunov import starts_in_lyapunov_estimate as starts_in_lyapunov_estimate
from ._params import GAIN_NAMES as GAIN_NAMES
from ._params import Dahl as Dahl
from ._params import Experiment as Experiment
from ._params import Gains as Gains
from ._params import Motor as Motor
from ._params import ParameterError as ParameterError
from ._params import Rig as Rig
from ._params import System as System
from ._params import is_paper_rig as is_paper_rig
from ._plant import momenta as momenta
from ._plant import velocities as velocities
from ._rollout import MODES as MODES
from ._rollout import Loop as Loop
from ._rollout import SampledRollout as SampledRollout
from ._rollout import Trajectory as Trajectory
from ._rollout import rollout as rollout
from ._rollout import rollout_open_loop as rollout_open_loop
from ._rollout import rollout_sampled as rollout_sampled
from ._rollout import sample_count as sample_count
from ._simulate import TABLE_COLUMNS as TABLE_COLUMNS
from ._simulate import LoopVerdict as LoopVerdict
from ._simulate import LoopWarning as LoopWarning
from ._simulate import loop_verdict as loop_verdict
from ._simulate import simulate as simulate
from ._simulate import trajectory_columns as trajectory_columns

__version__ = "0.1.0"
