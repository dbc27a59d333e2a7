"""The sampled-data twin of the rig in detail (expert tier): encoders, one sample of the loop
as a scan body, the plant over one held sample, and the loop stepper shared by every rollout.
"""

from ._methods import ENTRY_POINTS as ENTRY_POINTS
from ._methods import METHOD_KINDS as METHOD_KINDS
from ._methods import METHODS as METHODS
from ._methods import method as method
from ._methods import method_names as method_names
from ._methods import register as register
from ._observer import EulerObserver as EulerObserver
from ._observer import ExactObserver as ExactObserver
from ._observer import ObserverStep as ObserverStep
from ._rollout import LoopStepper as LoopStepper
from ._rollout import SampledRollout as SampledRollout
from ._rollout import check_mode as check_mode
from ._rollout import closed_loop_stepper as closed_loop_stepper
from ._rollout import rollout_sampled as rollout_sampled
from ._rollout import run_stepper as run_stepper
from ._twin import BackwardDifference as BackwardDifference
from ._twin import ControllerReplay as ControllerReplay
from ._twin import ControllerState as ControllerState
from ._twin import Dither as Dither
from ._twin import ExactVelocity as ExactVelocity
from ._twin import FilteredDifference as FilteredDifference
from ._twin import Quantiser as Quantiser
from ._twin import Rounding as Rounding
from ._twin import RoundingGradientWarning as RoundingGradientWarning
from ._twin import SampledCarry as SampledCarry
from ._twin import VelocityEstimator as VelocityEstimator
from ._twin import controller_update as controller_update
from ._twin import encoder_model as encoder_model
from ._twin import plant_sample_step as plant_sample_step
from ._twin import quantize as quantize
from ._twin import replay_controller as replay_controller
from ._twin import sample_periods as sample_periods
from ._twin import sampled_loop_carry as sampled_loop_carry
from ._twin import sampled_loop_step as sampled_loop_step
