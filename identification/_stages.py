"""Which stages a fit runs, decided before any work: :func:`plan`, pure and fast.

A fit is a sequence of stages (:class:`Plan`):

1. :class:`Prefit` (closed loop, σ0 free, no σ0 given): the other parameters first, σ0 held at the
   controller's belief, so that σ0's candidates are compared at the plant's other parameters;
2. :class:`CompareSigma0`: σ0 on a grid of decades about its start, each scored with the window
   start states profiled; the best starts the fit, the next ones its restarts;
3. :class:`MultipleShooting`: the windows' start states profiled, L-BFGS, (closed loop) the states
   profiled again, then Levenberg–Marquardt on the windows;
4. :class:`OutputError` (open-loop-stable models, output error asked for): the benchmark
   protocol's own criterion, the whole log simulated from the state fitted on its first samples,
   in the global parameters alone, from more than one σ0.

The stages 3–4 run again from the next σ0 candidates when the fit ends above the misfit level
(``restarts``); before an output-error stage, not when the windows end a thousand reading errors
above it (``RESTART_CEILING_LOSS``: dynamics the model lacks, and the output error compares σ0
starts itself).
"""

from __future__ import annotations

from dataclasses import dataclass

from ._result import Objective, objective_of
from ._start import SIGMA0_DECADES, SIGMA0_DECADES_PRESLIDING

__all__ = [
    "Stage",
    "Prefit",
    "CompareSigma0",
    "MultipleShooting",
    "OutputError",
    "Plan",
    "plan",
]


@dataclass(frozen=True)
class Stage:
    """A stage of a fit (its subclasses say which)."""

    @property
    def label(self) -> str:
        """The stage's name in the report and the figures."""
        raise NotImplementedError


@dataclass(frozen=True)
class Prefit(Stage):
    """The parameters ``names`` fitted on the windows with σ0 held at its start (closed loop)."""

    names: tuple[str, ...]

    @property
    def label(self) -> str:
        return "prefit"


@dataclass(frozen=True)
class CompareSigma0(Stage):
    """σ0 compared over ``decades`` (low, high) about its start on the windows; four candidates a
    decade, at least five."""

    decades: tuple[float, float]

    @property
    def label(self) -> str:
        return "sigma0 comparison"


@dataclass(frozen=True)
class MultipleShooting(Stage):
    """The windows: their states profiled (``profile`` steps), at most ``max_iter`` L-BFGS
    iterations, ``reprofile`` more profile steps, at most ``gn_iter`` Levenberg–Marquardt steps."""

    max_iter: int
    gn_iter: int
    reprofile: int
    profile: int = 4

    @property
    def label(self) -> str:
        return "windows"


@dataclass(frozen=True)
class OutputError(Stage):
    """The benchmark protocol's criterion fitted: the whole log simulated from the initial state
    fitted on its first ``state_samples`` samples, at most ``max_steps`` Levenberg–Marquardt steps
    in the global parameters alone, from the previous stage's values and from σ0 moved by each of
    ``sigma0_decades`` (decades); the run with the lowest loss is kept."""

    max_steps: int
    state_samples: int = 20
    sigma0_decades: tuple[float, ...] = ()

    @property
    def label(self) -> str:
        return "simulation"


@dataclass(frozen=True)
class Plan:
    """The stages of a fit, in order, with ``objective`` the one that runs (what was asked may be
    replaced: an open-loop-unstable model has no whole-log simulation), ``notes`` (what was left
    out and why, for the progress) and ``warnings`` (for the result)."""

    stages: tuple[Stage, ...]
    objective: Objective
    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    @property
    def labels(self) -> tuple[str, ...]:
        """The labels of the stages that fit (not the comparison), in order."""
        return tuple(s.label for s in self.stages if not isinstance(s, CompareSigma0))

    def first(self, kind: type) -> Stage | None:
        return next((s for s in self.stages if isinstance(s, kind)), None)


def plan(
    model,
    closed_loop: bool,
    settings,
    names: tuple[str, ...],
    given: frozenset[str] = frozenset(),
    sigma0_from: str = "model",
) -> Plan:
    """The stages of a fit of ``names`` of ``model`` with ``settings`` (:class:`~identification.FitSettings`).

    **Arguments:** ``model`` (its ``open_loop_stable``, ``name``); ``closed_loop``, whether the log
    was recorded under the controller (:class:`~identification.ClosedLoop`); ``names``, the fitted
    parameters; ``given``, the parameters whose start the user gave; ``sigma0_from``, how σ0's
    start was found ('model', 'presliding', 'bounded guess').

    **Returns:** a :class:`Plan`. Nothing is computed: milliseconds.
    """
    notes: list[str] = []
    warnings: list[str] = []
    objective = objective_of(settings.objective)
    if objective.simulation and not model.open_loop_stable and not closed_loop:
        why = f"the {model.name} model is unstable in open loop, so a whole-log simulation diverges"
        if objective is Objective.SIMULATION:  # asked for: it cannot be done as asked
            warnings.append(f"{why}: fitted on multiple-shooting windows instead")
        else:
            notes.append(f"{why}: the output-error stage is left out")
        objective = Objective.WINDOWS
    if objective is Objective.BOTH and closed_loop:
        # a whole-log simulation of the closed loop is possible (objective "simulation") but not
        # measured as a second stage: the default stays on the windows
        notes.append("closed loop: the output-error stage is left out by default (ask for objective 'simulation')")
        objective = Objective.WINDOWS
    stages: list[Stage] = []
    sigma0_free = "sigma0" in names and "sigma0" not in given
    # in closed loop the model's own σ0 is the controller's belief, not a measurement: it is
    # compared with others, at the plant's other parameters fitted first with σ0 held
    compare_closed = closed_loop and objective.windows and settings.multistart and sigma0_free
    others = tuple(k for k in names if k != "sigma0")
    if compare_closed and others:
        stages.append(Prefit(others))
    if objective.windows:
        # a start the user gave, or the model's own (the Furuta rig's, the paper's), is kept
        kept = not sigma0_free or (sigma0_from == "model" and not compare_closed)
        if settings.multistart and not kept:
            near = sigma0_from == "presliding"
            stages.append(CompareSigma0(SIGMA0_DECADES_PRESLIDING if near else SIGMA0_DECADES))
        stages.append(MultipleShooting(settings.max_iter, settings.gn_iter, settings.reprofile_steps(closed_loop)))
    if objective.simulation:
        decades: tuple[float, ...] = ()
        if settings.multistart and sigma0_free:
            decades = tuple(settings.oe_sigma0_decades)
        stages.append(OutputError(settings.oe_iter, settings.state_samples, decades))
    return Plan(tuple(stages), objective, tuple(notes), tuple(warnings))
