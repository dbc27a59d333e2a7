"""Identification of the Dahl friction (and inertia, offset) from recorded trajectories.

logs -> noise -> start -> models (Dahl, LuGre; symmetric or asymmetric Coulomb) -> closed loop (the
controller a log was recorded under) -> multiple-shooting
fit (optax L-BFGS through the simulator) -> output error -> uncertainty -> free run -> model
comparison (AIC/BIC) -> report
"""

from ._compare import ModelComparison as ModelComparison
from ._compare import compare_models as compare_models
from ._compare import information_criteria as information_criteria
from ._compare import plot_comparison as plot_comparison
from ._excite import excitation_profile as excitation_profile
from ._excite import excitation_warnings as excitation_warnings
from ._fit import MISFIT_LOSS as MISFIT_LOSS
from ._fit import OBJECTIVES as OBJECTIVES
from ._fit import REPROFILE_CLOSED_LOOP as REPROFILE_CLOSED_LOOP
from ._fit import RESULT_KIND as RESULT_KIND
from ._fit import FitResult as FitResult
from ._fit import FitSettings as FitSettings
from ._fit import FreeRun as FreeRun
from ._fit import evaluate_free_run as evaluate_free_run
from ._fit import fit as fit
from ._fit import fit_quality as fit_quality
from ._fit import free_run as free_run
from ._fit import noise_of as noise_of
from ._logs import Log as Log
from ._logs import LogError as LogError
from ._logs import load_log as load_log
from ._logs import parse_columns as parse_columns
from ._logs import save_log_csv as save_log_csv
from ._loop import FEEDBACK as FEEDBACK
from ._loop import REPLAY_TOLERANCE as REPLAY_TOLERANCE
from ._loop import ClosedLoop as ClosedLoop
from ._loop import LoopData as LoopData
from ._loop import torque_noise as torque_noise
from ._models import ALL_PARAMETERS as ALL_PARAMETERS
from ._models import ASYMMETRIC_PARAMETERS as ASYMMETRIC_PARAMETERS
from ._models import FRICTION_MODELS as FRICTION_MODELS
from ._models import LUGRE_PARAMETERS as LUGRE_PARAMETERS
from ._models import MODELS as MODELS
from ._models import PARAMETERS as PARAMETERS
from ._models import UNITS as UNITS
from ._models import UNITS_PRISMATIC as UNITS_PRISMATIC
from ._models import UNITS_ROTARY as UNITS_ROTARY
from ._models import FurutaModel as FurutaModel
from ._models import JointModel as JointModel
from ._models import LuGreJointModel as LuGreJointModel
from ._models import Model as Model
from ._models import joint_model as joint_model
from ._noise import NOISE_KINDS as NOISE_KINDS
from ._noise import MeasurementNoise as MeasurementNoise
from ._noise import measurement_noise as measurement_noise
from ._report import plot_fit as plot_fit
from ._report import plot_free_run as plot_free_run
from ._report import write_report as write_report
from ._start import SIGMA0_DECADES as SIGMA0_DECADES
from ._start import SIGMA0_DECADES_PRESLIDING as SIGMA0_DECADES_PRESLIDING
from ._start import Start as Start
from ._start import initial_guess as initial_guess
from ._start import position_resolution as position_resolution
