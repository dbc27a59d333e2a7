"""What a solver returns, and the one loop that runs a solver to its end."""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Protocol

from .._programs import side_by_side

__all__ = ["RESULTS", "RACE_RUNG", "Solution", "Solver", "iterate", "race"]

RACE_RUNG = 5
"""Steps each start of :func:`race` makes before the worse half stops (BENCHMARKS.md, "The EMPS
benchmark": on DATA_EMPS the start ahead after 5 Levenberg–Marquardt steps of the output error
ends in the lowest minimum of the five)."""


class RESULTS(enum.Enum):
    """How a solver stopped. ``converged`` is True for every member but ``max_steps``, ``nonfinite`` and ``raced``."""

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
    raced = "raced"
    """One of several starts (:func:`race`), stopped because others had lower losses."""

    @property
    def converged(self) -> bool:
        return self not in (RESULTS.max_steps, RESULTS.nonfinite, RESULTS.raced)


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


class _Run:
    """One solver's run from ``y0``, advanced a few steps at a time (:func:`iterate`, :func:`race`)."""

    def __init__(self, solver: Solver, y0, args, max_steps: int, progress, label: str, every: int):
        self.solver, self.args, self.max_steps = solver, args, max_steps
        self.progress, self.label, self.every = progress, label, every
        t0 = time.perf_counter()
        self.state = solver.init(y0, args)
        self.y = y0
        self.history: list[float] = []
        self.result: RESULTS | None = None
        self.t_steps: float | None = None
        self.seconds = time.perf_counter() - t0  # this run's own time, not its rivals' in a race

    def advance(self, steps: int) -> None:
        """At most ``steps`` more steps, fewer where the solver terminates or the cap is reached."""
        t0 = time.perf_counter()
        try:
            self._advance(steps)
        finally:
            self.seconds += time.perf_counter() - t0

    def _advance(self, steps: int) -> None:
        solver, args = self.solver, self.args
        for _ in range(steps):
            if self.result is not None:
                return
            k = len(self.history)
            done, why = solver.terminate(self.y, args, self.state)
            if k >= self.max_steps:  # the cap: a criterion met at the last step still says which
                self.result = why if done and why is not None else RESULTS.max_steps
                return
            if done:
                self.result = why if why is not None else RESULTS.rtol
                return
            if k == 1:
                self.t_steps = time.perf_counter()
            self.y, self.state = solver.step(self.y, args, self.state)
            value = solver.loss(self.state)
            self.history.append(value)
            if not math.isfinite(value):
                self.result = RESULTS.nonfinite
                return
            if self.progress is not None and (k % self.every == 0 or k == self.max_steps - 1):
                left = ""
                if self.t_steps is not None and k > 1:
                    per = (time.perf_counter() - self.t_steps) / (k - 1)
                    left = f", at most ~{per * (self.max_steps - k - 1):.0f} s left"
                self.progress(f"{self.label} {k + 1}/{self.max_steps}: loss {value:.6e}{left}")

    def loss(self) -> float:
        return self.solver.loss(self.state)

    def solution(self, result: RESULTS | None = None) -> Solution:
        stats = {
            "steps": len(self.history),
            "loss": self.loss(),
            "history": tuple(self.history),
            "seconds": self.seconds,
        }
        return Solution(self.y, result or self.result or RESULTS.max_steps, stats)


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
    run = _Run(solver, y0, args, max_steps, progress, label, every)
    run.advance(max_steps + 1)
    return run.solution()


def race(
    solver: Solver,
    starts: Sequence[tuple[Any, Any]],
    max_steps: int,
    rung: int = RACE_RUNG,
    progress: Callable[[str], None] | None = None,
    labels: Sequence[str] | None = None,
) -> list[Solution]:
    """Successive halving over several starts of one solver (Jamieson & Talwalkar 2016): every
    start still running makes ``rung`` steps, then the half with the higher losses (rounded
    down) stops, until one is left, which runs on to its own end as :func:`iterate` would. The
    starts of a rung run side by side (:func:`~identification._programs.side_by_side`); each is
    the computation it would be alone.

    **Arguments:** ``starts``, (y0, args) pairs; ``max_steps``, each start's cap; ``labels``, one
    per start for the progress lines.

    **Returns:** one :class:`Solution` per start, in order; a start stopped by the race has
    ``result`` :attr:`RESULTS.raced`. A start that terminated on its own keeps its ``result``
    and is never stopped.
    """
    labels = labels if labels is not None else [f"start {k + 1}" for k in range(len(starts))]
    runs = [_Run(solver, y0, args, max_steps, progress, labels[k], 1) for k, (y0, args) in enumerate(starts)]
    raced: set[int] = set()
    live = list(range(len(runs)))
    first = True
    while len(live) > 1:
        # the live starts' steps side by side (the progress lines carry their labels); the very
        # first step alone, since it compiles the step program the others share
        steps = {k: rung for k in live}
        if first:
            runs[live[0]].advance(1)
            steps[live[0]] -= 1
            first = False
        side_by_side([partial(runs[k].advance, steps[k]) for k in live])
        live = [k for k in live if runs[k].result is None]
        if len(live) <= 1:
            break
        ranked = sorted(live, key=lambda k: (not math.isfinite(runs[k].loss()), runs[k].loss()))
        keep = ranked[: (len(ranked) + 1) // 2]
        stop = [k for k in live if k not in keep]
        raced.update(stop)
        live = keep
        if progress is not None:
            progress(
                f"race: {labels[keep[0]]} leads; {', '.join(labels[k] for k in stop)} stopped after "
                f"{len(runs[stop[0]].history)} steps"
            )
    for k in live:
        runs[k].advance(max_steps + 1)
    return [r.solution(RESULTS.raced if k in raced else None) for k, r in enumerate(runs)]
