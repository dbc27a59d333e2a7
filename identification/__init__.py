"""Identification of the Dahl friction (and inertia, offset) from recorded trajectories.

logs -> noise -> start -> models (Dahl, LuGre; symmetric or asymmetric Coulomb) -> closed loop (the
controller a log was recorded under) -> problem (the windows as data, pure jitted functions) ->
solvers (L-BFGS, Levenberg–Marquardt, the window-state profile) -> stages (the plan) -> fit ->
uncertainty -> result -> free run -> model comparison (AIC/BIC) -> report
"""

from ._compare import ModelComparison as ModelComparison
from ._compare import compare_models as compare_models
from ._compare import information_criteria as information_criteria
from ._compare import plot_comparison as plot_comparison
from ._excite import excitation_profile as excitation_profile
from ._excite import excitation_warnings as excitation_warnings
from ._fit import MISFIT_LOSS as MISFIT_LOSS
from ._fit import FreeRun as FreeRun
from ._fit import Prediction as Prediction
from ._fit import evaluate_free_run as evaluate_free_run
from ._fit import fit as fit
from ._fit import fit_quality as fit_quality
from ._fit import free_run as free_run
from ._fit import predict as predict
from ._fit import prediction_horizon as prediction_horizon
from ._logs import Log as Log
from ._logs import LogError as LogError
from ._logs import join_logs as join_logs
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
from ._models import NONNEGATIVE as NONNEGATIVE
from ._models import PARAMETERS as PARAMETERS
from ._models import PENDULUM_PARAMETERS as PENDULUM_PARAMETERS
from ._models import POSITIVE as POSITIVE
from ._models import UNITS as UNITS
from ._models import UNITS_PRISMATIC as UNITS_PRISMATIC
from ._models import UNITS_ROTARY as UNITS_ROTARY
from ._models import FurutaModel as FurutaModel
from ._models import JointModel as JointModel
from ._models import LuGreJointModel as LuGreJointModel
from ._models import Model as Model
from ._models import check_start_value as check_start_value
from ._models import joint_model as joint_model
from ._noise import NOISE_KINDS as NOISE_KINDS
from ._noise import MeasurementNoise as MeasurementNoise
from ._noise import measurement_noise as measurement_noise
from ._problem import WindowedLog as WindowedLog
from ._problem import Windows as Windows
from ._problem import noise_of as noise_of
from ._report import plot_fit as plot_fit
from ._report import plot_free_run as plot_free_run
from ._report import plot_prediction as plot_prediction
from ._report import write_report as write_report
from ._result import OBJECTIVES as OBJECTIVES
from ._result import REPROFILE_CLOSED_LOOP as REPROFILE_CLOSED_LOOP
from ._result import RESULT_KIND as RESULT_KIND
from ._result import FitResult as FitResult
from ._result import FitSettings as FitSettings
from ._solvers import LBFGS as LBFGS
from ._solvers import RESULTS as RESULTS
from ._solvers import LevenbergMarquardt as LevenbergMarquardt
from ._solvers import Solution as Solution
from ._solvers import WindowStates as WindowStates
from ._solvers import iterate as iterate
from ._stages import CompareSigma0 as CompareSigma0
from ._stages import MultipleShooting as MultipleShooting
from ._stages import OutputError as OutputError
from ._stages import Plan as Plan
from ._stages import Prefit as Prefit
from ._stages import Stage as Stage
from ._stages import plan as plan
from ._start import SIGMA0_DECADES as SIGMA0_DECADES
from ._start import SIGMA0_DECADES_PRESLIDING as SIGMA0_DECADES_PRESLIDING
from ._start import Start as Start
from ._start import initial_guess as initial_guess
from ._start import position_resolution as position_resolution
from ._uncertainty import Uncertainty as Uncertainty
from ._uncertainty import covariance as covariance
from ._uncertainty import identifiability as identifiability
