"""Identification of the Dahl friction (and inertia, offset) from recorded trajectories.

logs -> models -> multiple-shooting fit (optax L-BFGS through the simulator) -> uncertainty
"""

from ._fit import FitResult as FitResult
from ._fit import FitSettings as FitSettings
from ._fit import evaluate_free_run as evaluate_free_run
from ._fit import fit as fit
from ._fit import initial_guess as initial_guess
from ._fit import position_resolution as position_resolution
from ._logs import Log as Log
from ._logs import LogError as LogError
from ._logs import load_log as load_log
from ._logs import save_log_csv as save_log_csv
from ._models import PARAMETERS as PARAMETERS
from ._models import simulate_window as simulate_window
