"""What a solver returns, and the one loop that runs a solver to its end."""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = ["RESULTS", "Solution", "Solver", "iterate"]


class RESULTS(enum.Enum):
    """How a solver stopped. ``converged`` is True for every member but ``max_steps`` and ``nonfinite``."""

    rtol = "rtol"
    """The loss changed by less than ``rtol`` relatively (for ``patience`` steps in a row)."""
    gtol = "gtol"
    """The gradient's infinity norm fell below ``gtol``."""
    predicted = "predicted"
    """The decrease a full Gauss–Newton step predicts is below a tenth of one residual's variance:
    the minimum lies within about a third of a standard error in every direction."""
    no_decrease = "no_decrease"
    """No damped step (Levenberg–Marquardt) or line-search trial (L-BFGS) lowered the loss: a
    minimum to working precision."""
    steps = "steps"
    """A solver of a fixed number of steps made them all."""
    max_steps = "max_steps"
    """The step cap was reached before a criterion was met."""
    nonfinite = "nonfinite"
    """The loss became NaN or infinite."""

    @property
    def converged(self) -> bool:
        return self not in (RESULTS.max_steps, RESULTS.nonfinite)


@dataclass(frozen=True)
class Solution:
    """A solver's outcome.

    **Fields:** ``value``, θ at the end (P,); ``result``, a :class:`RESULTS`; ``stats``: ``steps``
    taken, ``loss`` at ``value``, ``history`` (the loss after each step), ``seconds``.
    """

    value: Any
    result: RESULTS
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.stats.get("steps", 0))

    @property
    def loss(self) -> float:
        return float(self.stats.get("loss", math.nan))

    @property
    def history(self) -> tuple[float, ...]:
        return tuple(self.stats.get("history", ()))


class Solver(Protocol):
    """A solver of ``fn`` over θ with data ``args``: ``init(y, args) -> state``, ``step(y, args,
    state) -> (y, state)``, ``terminate(y, args, state) -> (done, RESULTS | None)`` and ``loss(state)``
    (the loss at y). ``init`` and ``step`` run on the device; ``terminate`` reads a few scalars."""

    def init(self, y, args) -> Any: ...

    def step(self, y, args, state) -> tuple[Any, Any]: ...

    def terminate(self, y, args, state) -> tuple[bool, RESULTS | None]: ...

    def loss(self, state) -> float: ...


def iterate(
    solver: Solver,
    y0,
    args,
    max_steps: int,
    progress: Callable[[str], None] | None = None,
    label: str = "",
    every: int = 1,
) -> Solution:
    """Run ``solver`` from ``y0`` until it terminates or ``max_steps`` steps were made.

    ``progress`` gets a line every ``every`` steps, with the time left at most (from the steps
    after the first, which compiles).

    **Returns:** a :class:`Solution`; ``result`` :attr:`RESULTS.max_steps` when the cap stopped it.
    """
    t0 = time.perf_counter()
    state = solver.init(y0, args)
    y = y0
    history: list[float] = []
    result = RESULTS.max_steps
    t_steps = None
    for k in range(max_steps):
        done, why = solver.terminate(y, args, state)
        if done:
            result = why if why is not None else RESULTS.rtol
            break
        if k == 1:
            t_steps = time.perf_counter()
        y, state = solver.step(y, args, state)
        value = solver.loss(state)
        history.append(value)
        if not math.isfinite(value):
            result = RESULTS.nonfinite
            break
        if progress is not None and (k % every == 0 or k == max_steps - 1):
            left = ""
            if t_steps is not None and k > 1:
                per = (time.perf_counter() - t_steps) / (k - 1)
                left = f", at most ~{per * (max_steps - k - 1):.0f} s left"
            progress(f"{label} {k + 1}/{max_steps}: loss {value:.6e}{left}")
    else:
        done, why = solver.terminate(y, args, state)
        if done and why is not None:
            result = why
    stats = {
        "steps": len(history),
        "loss": solver.loss(state),
        "history": tuple(history),
        "seconds": time.perf_counter() - t0,
    }
    return Solution(y, result, stats)
