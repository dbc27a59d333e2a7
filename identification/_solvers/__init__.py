"""The fit's solvers, one file each: :class:`LBFGS` (optax's, on the device),
:class:`JacobianLBFGS` (on the problem's residuals and Jacobian), :class:`LevenbergMarquardt` and the
window-state profile :class:`WindowStates`; each an object with ``init``/``step``/``terminate``,
run by :func:`iterate` (or, from several starts, :func:`race`) to a :class:`Solution` whose ``result`` is a :class:`RESULTS`."""

from ._jacobian_lbfgs import JacobianLBFGS as JacobianLBFGS
from ._lbfgs import LBFGS as LBFGS
from ._levenberg_marquardt import LevenbergMarquardt as LevenbergMarquardt
from ._solution import RESULTS as RESULTS
from ._solution import Solution as Solution
from ._solution import Solver as Solver
from ._solution import iterate as iterate
from ._solution import race as race
from ._window_states import WindowStates as WindowStates

__all__ = [
    "LBFGS",
    "JacobianLBFGS",
    "LevenbergMarquardt",
    "WindowStates",
    "RESULTS",
    "Solution",
    "Solver",
    "iterate",
    "race",
]
