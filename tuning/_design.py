"""Gains for any Furuta rig: the paper's design carried to the rig's own scales, checked in its
sampled twin.

The IDA-PBC gains have units: k1, k2 are pure numbers, k3 an inertia [kg m²] (it is the first
entry of Md), kp an energy per rad² [N m] (Vd's (kp/2)φ²), kv a torque per rate [N m s/rad]
(u_di = −kv Gᵀ Md⁻¹ p). The rig's natural units are its pendulum's inertia a2 [kg m²], its gravity
torque a4 = m2 g lc2 [N m] and the time τ = √(a2/a4) [s] (eq. 28). In them the paper's gains are

    k1·a2/a3-ratio kept,  k3' = k3/a2,  kp' = kp/a4,  kv' = kv/√(a2 a4),

and a rig a hundred times lighter gets gains a hundred times smaller, not the paper's. The design
keeps (A1)'s margin of the paper (k1 k2 = 0.476 a3/a2), raises k3 above (A3)'s bound where the rig
needs it, softens kp' by (a1/a2)/2.03 where the arm is lighter, relative to the pendulum, than
Table I's (a1/a2 = 2.03; measured on the random rigs of BENCHMARKS.md, "Gains for any rig"), and
then checks the sampled loop (the rig's Ts, encoders, torque limit and friction) from
a start box scaled to the rig. Where the scaled gains do not stabilise 90 % of the box (``required``), it
searches kp' and kv' over factors of 2 around them (closest first) and keeps the first that does,
or the best; a design that stabilises nothing, or only part of the box, says so.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc_jax import (
    GAIN_NAMES,
    Experiment,
    Gains,
    ParameterError,
    Rig,
    System,
    admissibility,
    admissible_q2_halfwidth,
)
from idapbc_jax.doa import RandomStarts, SweepFidelity, Tolerance, sweep
from idapbc_jax.io import ResultError, experiment_with, kind_text, result_kind

from ._plants import stream_seed

__all__ = [
    "NaturalUnits",
    "DesignSettings",
    "GainDesign",
    "natural_units",
    "design_gains",
    "INITIAL_GAINS",
    "designs_initial_gains",
    "initial_gains",
    "check_fidelity",
    "check_starts",
    "rig_tolerance",
    "wide_search",
    "PAPER_SCALED",
    "WIDE_CANDIDATES",
    "WIDE_SPREAD",
]

WIDE_CANDIDATES = 192
"""The admissible gain sets the design's wide search tries, at most, where its other searches do
not stabilise the box (measured on the random rigs: BENCHMARKS.md, "Gains for any rig")."""

WIDE_SPREAD = 10.0
"""The factor either side of the best gains so far within which the wide search draws each gain."""

WIDE_ROUNDS = 4
"""The wide search's rounds: each draws an equal share of the candidates around the best so far,
within the square root of the last round's factor (10, 3.2, 1.8, 1.3 with :data:`WIDE_SPREAD`)."""

WIDE_SCREEN = 16
"""The starts each set of the wide search is screened from: the box's 4 corners and 12 random ones."""

WIDE_FINALISTS = 4
"""The best screened sets of the wide search that are checked from all the box's starts."""

WIDE_NEAR_MISS = 0.1
"""A wide search that ends this close below ``required`` may hold the box with other draws: on a
limit-cycle rig its end turns on the arithmetic's last bits (rig 16 of the random draw: 0.88 to 0.98
of the box over seeds and instruction sets; BENCHMARKS.md, "Gains for any rig"), and its warning
says to try another seed or more sets."""

WIDE_BOX_HALVINGS = 2
"""Where the configured loop mostly falls and the wide search does not hold the box, the boxes
half as wide, then a quarter, that it searches again (rig 6 of the random draw holds a quarter:
BENCHMARKS.md, "Gains for any rig")."""

WIDE_STREAM = "design_wide_search"
"""The name of the random stream of the wide search's gains (:func:`tuning.stream_seed` of the
design's seed)."""


@dataclass(frozen=True)
class NaturalUnits:
    """The rig's own scales: inertia a2 [kg m²], torque a4 [N m], time τ = √(a2/a4) [s], and
    the gains' units built from them (k3: a2; kp: a4; kv: √(a2 a4) = a4 τ)."""

    inertia: float
    torque: float
    time: float

    @property
    def rate(self) -> float:
        """[rad/s] 1/τ."""
        return 1.0 / self.time

    def gain_units(self) -> dict[str, float]:
        """{gain: its unit on this rig} (k1, k2 are pure numbers)."""
        return {"k1": 1.0, "k2": 1.0, "k3": self.inertia, "kp": self.torque, "kv": self.torque * self.time}

    def scaled(self, gains: Gains) -> dict[str, float]:
        """The gains in the rig's units (pure numbers)."""
        u = self.gain_units()
        return {k: float(v) / u[k] for k, v in gains.as_dict().items()}

    def unscaled(self, scaled: dict[str, float]) -> Gains:
        """Gains in SI from their values in the rig's units."""
        u = self.gain_units()
        return Gains(**{k: float(f"{v * u[k]:.12g}") for k, v in scaled.items()})  # Table I's back exactly


def natural_units(rig: Rig) -> NaturalUnits:
    """:class:`NaturalUnits` of ``rig`` (a2, a4 of eq. 28)."""
    a2, a4 = float(rig.a2), float(rig.a4)
    return NaturalUnits(inertia=a2, torque=a4, time=math.sqrt(a2 / a4))


PAPER_SCALED = natural_units(Rig()).scaled(Gains())
"""Table I's gains in Table I's rig's natural units (k3' ≈ 13.8, kp' ≈ 0.343, kv' ≈ 163)."""
_PAPER_ARM_RATIO = float(Rig().a1 / Rig().a2)  # a1/a2 of Table I's rig, 2.03
_PAPER_A1_RATIO = float(Gains().k1 * Gains().k2 * Rig().a2 / Rig().a3)  # k1 k2 / (a3/a2) of Table I


@dataclass(frozen=True)
class DesignSettings:
    """How the design checks its gains.

    starts: random starts of the check box (plus its corners); seed: of those starts; duration_tau:
    the time a start has to reach the tolerance, in units of the rig's τ (at least 10 s, doa's default);
    box_fraction: the box's q2 half-width w as a fraction of the strip where Md ≻ 0; box_rate: its q̇2
    half-width in units of w/τ (the paper's box is then ±13° and ±1.5 rad/s); tolerance: when a
    start has converged (None: :func:`rig_tolerance` for a reach of ``duration_tau``·τ, and each check
    rollout is then that much longer by its window; a tolerance given is used as it is, over
    ``duration_tau``·τ); required: the converged fraction of the box that
    counts as stabilised (0.9: the share a doa of the box is asked to converge on);
    factors: the multipliers of kp' and kv' searched (closest to 1 first); k3_margin: k3 at least
    this times (A3)'s bound; delta: δ of (A3) (None: 0.15 rad, or a third of ε where ε is small);
    suggest_filter: where the gains leave most of the box up but unsettled, search again with the
    filtered velocity estimator at the corners :data:`SUGGESTED_CUTOFFS_TAU`/τ and report what it
    reaches (:attr:`GainDesign.suggestion`); suggest_box: where most of the box's unconverged starts
    fell, search again on a box half as wide and report what it reaches; adopt: where such a
    search stabilises its box and the configured one does not, the design *is* that search's
    result (status ``"stabilised"``, :attr:`GainDesign.adopted` names what it changed, and the
    warnings say that the configured loop does not hold the box); wide_candidates: where none of
    those stabilises the box, the admissible gain sets of the wide search over all five gains
    (:func:`wide_search`; 0 turns it off), each gain log-uniform within a factor ``wide_spread``
    either side of the best found so far.
    """

    starts: int = 48
    seed: int = 0
    duration_tau: float = 100.0
    box_fraction: float = 0.5
    box_rate: float = 1.0
    required: float = 0.9
    factors: tuple[float, ...] = (1.0, 0.5, 2.0, 0.25, 4.0, 0.125, 8.0)
    k3_margin: float = 1.5
    delta: float | None = None
    tolerance: Tolerance | None = None
    suggest_filter: bool = True
    suggest_box: bool = True
    adopt: bool = True
    wide_candidates: int = WIDE_CANDIDATES
    wide_spread: float = WIDE_SPREAD

    def __post_init__(self) -> None:
        if int(self.starts) != self.starts or self.starts < 1:
            raise ParameterError(f"DesignSettings.starts must be a whole number >= 1, got {self.starts!r}")
        n = self.wide_candidates
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ParameterError(f"DesignSettings.wide_candidates must be a whole number >= 0, got {n!r}")
        if not (math.isfinite(self.wide_spread) and self.wide_spread > 1):
            raise ParameterError(f"DesignSettings.wide_spread must be a factor > 1, got {self.wide_spread!r}")
        for name in ("duration_tau", "box_fraction", "box_rate", "k3_margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"DesignSettings.{name} must be positive, got {v!r}")
        if not 0 < self.box_fraction <= 1:
            raise ParameterError(f"DesignSettings.box_fraction must lie in (0, 1], got {self.box_fraction!r}")
        if not 0 < self.required <= 1:
            raise ParameterError(f"DesignSettings.required must lie in (0, 1], got {self.required!r}")
        if not self.factors or any(not (math.isfinite(f) and f > 0) for f in self.factors):
            raise ParameterError("DesignSettings.factors must be positive numbers")


@dataclass(frozen=True)
class GainDesign:
    """The outcome of :func:`design_gains`.

    gains: the designed gains (SI); scaled: the same in the rig's units; units: the rig's
    :class:`NaturalUnits`; delta: δ of (A3); box: the check box {name: (lo, hi)} [rad, rad/s]
    (q1 at qd1, q̇1 = 0); duration: [s] of each check; converged_fraction: of the box's starts;
    status: ``"stabilised"`` (at least the required fraction), ``"partial"`` or ``"failed"`` (no
    start converged); tried: every candidate checked, in order, with its fraction; warnings;
    fell, unsettled: of the best candidate's starts that did not converge, those that fell or ran
    away (left the sweep's divergence bounds or the finite numbers) and those that stayed inside
    them without settling within the tolerance by ``duration`` (a limit cycle of the friction, the
    encoders and the sampling, or a slow approach, rather than a fall); suggestion: the search
    made again where the box was not stabilised, with its gains, converged fraction and
    candidates (None where none was made): ``what`` ``"filter"`` where the loop stayed up
    without settling (``velocity_estimator``, ``velocity_cutoff`` [rad/s]: the experiment's
    settings that stabilise it instead), ``"box"`` where it fell (``box_fraction``, ``box``: a
    box half as wide); adopted: ``"filter"`` or ``"box"`` where the design is that search's result
    (the configured loop did not hold the box; :attr:`configured_fraction` is what it reached),
    None where the configured loop is the design; experiment_settings: the ``[experiment]`` settings
    the gains need beyond the configured ones ({} unless the filter was adopted; :meth:`apply`
    sets them, and ``--gains result.json`` brings them with the gains); ideal_encoder_fraction:
    where the box was not stabilised and the twin quantises, the converged fraction of the same
    gains, starts and estimator with ideal encoders (None otherwise): at or above the required
    fraction, the encoders' resolution is what keeps the loop from settling; wide_search: where
    the scaled paper's gains and the searches above did not stabilise the box, the record of the
    wide search over all five gains (:func:`wide_search`: its best gains, converged fraction,
    velocity estimate, candidates), None where none ran; ``adopted`` is ``"gains"`` where the
    design is its result. Where the loop mostly fell (and the design may adopt), the wide search
    runs again on boxes half and a quarter as wide (:data:`WIDE_BOX_HALVINGS`): the record of one that holds its box has
    ``box_fraction``, ``box`` (then :attr:`box`) and ``whole_box_converged_fraction``; where none
    holds, the record of the whole box lists theirs in ``smaller_boxes``.
    """

    gains: Gains
    scaled: dict[str, float]
    units: NaturalUnits
    delta: float
    box: dict[str, tuple[float, float]]
    duration: float
    converged_fraction: float
    status: str
    tried: tuple[dict, ...]
    tolerance: Tolerance = field(default_factory=Tolerance)
    warnings: tuple[str, ...] = ()
    fell: int = 0
    unsettled: int = 0
    suggestion: dict | None = None
    adopted: str | None = None
    experiment_settings: dict = field(default_factory=dict)
    configured_fraction: float | None = None
    ideal_encoder_fraction: float | None = None
    wide_search: dict | None = None

    @property
    def ok(self) -> bool:
        return self.status == "stabilised"

    def apply(self, experiment: Experiment) -> Experiment:
        """``experiment`` with the settings the designed gains need (:attr:`experiment_settings`)."""
        return experiment_with(experiment, self.experiment_settings, "the design's settings")

    @property
    def configured_gains(self) -> Gains:
        """The best gains of the configured loop on the configured box (the design's own gains
        unless it adopted a search made with other settings)."""
        same_box = self.wide_search is None or "box" not in self.wide_search
        if (
            self.adopted is None
            or not self.tried
            or (self.adopted == "gains" and not self.experiment_settings and same_box)
        ):
            return self.gains
        best = max(self.tried, key=lambda t: t["converged_fraction"])  # the first of the best, as the search keeps
        return Gains(**{k: float(best["gains"][k]) for k in GAIN_NAMES})

    def to_json(self) -> dict:
        """design's result.json (units: gains SI; scaled gains pure numbers; angles rad, rates
        rad/s); :meth:`from_json` reads it back."""
        return {
            "kind": RESULT_KIND,
            "status": self.status,
            "gains": self.gains.as_dict(),
            "scaled_gains": dict(self.scaled),
            "natural_units": {**dataclasses.asdict(self.units), "gain_units": self.units.gain_units()},
            "delta": self.delta,
            "box": {k: list(v) for k, v in self.box.items()},
            "duration_s": self.duration,
            "tolerance": dataclasses.asdict(self.tolerance),
            "converged_fraction": self.converged_fraction,
            "not_converged": {"fell": self.fell, "did_not_settle": self.unsettled},
            "suggestion": None if self.suggestion is None else dict(self.suggestion),
            "adopted": self.adopted,
            "experiment": dict(self.experiment_settings),
            "configured_converged_fraction": self.configured_fraction,
            "ideal_encoders_converged_fraction": self.ideal_encoder_fraction,
            "wide_search": None if self.wide_search is None else dict(self.wide_search),
            "tried": [dict(t) for t in self.tried],
            "warnings": list(self.warnings),
        }

    @classmethod
    def from_json(cls, doc, source: str = "result") -> GainDesign:
        """A :class:`GainDesign` from its :meth:`to_json` (extra entries, such as the provenance
        the command line adds, are ignored).

        **Raises:** :class:`idapbc_jax.io.ResultError`, one line, for another kind of file or a
        missing entry."""
        kind = result_kind(doc)
        if kind != RESULT_KIND:
            raise ResultError(f"{source}: {kind_text(kind)}, not a result of idapbc design")
        try:
            nu = doc["natural_units"]
            return cls(
                gains=Gains(**{k: float(doc["gains"][k]) for k in GAIN_NAMES}),
                scaled={k: float(v) for k, v in doc["scaled_gains"].items()},
                units=NaturalUnits(float(nu["inertia"]), float(nu["torque"]), float(nu["time"])),
                delta=float(doc["delta"]),
                box={k: (float(v[0]), float(v[1])) for k, v in doc["box"].items()},
                duration=float(doc["duration_s"]),
                converged_fraction=float(doc["converged_fraction"]),
                status=str(doc["status"]),
                tried=tuple(dict(t) for t in doc["tried"]),
                tolerance=Tolerance(**doc["tolerance"]),
                warnings=tuple(doc.get("warnings", ())),
                fell=int(doc.get("not_converged", {}).get("fell", 0)),
                unsettled=int(doc.get("not_converged", {}).get("did_not_settle", 0)),
                suggestion=None if doc.get("suggestion") is None else dict(doc["suggestion"]),
                adopted=None if doc.get("adopted") is None else str(doc["adopted"]),
                experiment_settings=dict(doc.get("experiment") or {}),
                configured_fraction=None
                if doc.get("configured_converged_fraction") is None
                else float(doc["configured_converged_fraction"]),
                ideal_encoder_fraction=None
                if doc.get("ideal_encoders_converged_fraction") is None
                else float(doc["ideal_encoders_converged_fraction"]),
                wide_search=None if doc.get("wide_search") is None else dict(doc["wide_search"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ResultError(f"{source}: a result of idapbc design without a valid {e}") from None


PAPER_TAU = natural_units(Rig()).time
"""[s] τ of Table I's rig."""


def _coarser_counts(experiment: Experiment) -> int | None:
    """The counts per revolution of the coarser of ``experiment``'s encoders (None: both ideal)."""
    counts = [c for c in (experiment.counts_arm, experiment.counts_pendulum) if c is not None]
    return min(counts) if counts else None


def rig_tolerance(
    units: NaturalUnits, experiment: Experiment | None = None, duration: float | None = None
) -> Tolerance:
    """The sweep's default tolerance carried to the rig and its sensors: the rate bound 0.5 rad/s
    on the paper's rig, in proportion to 1/τ on a faster one, and never below the rate of one
    count per sample of the coarser encoder (2π/counts/Ts: a backward difference resolves no
    less, and the loop chatters at that level); the angle bound 3°, and never below 4 counts;
    and, where a start must reach the tolerance within ``duration`` [s], the window it must then stay
    inside a quarter of that (:data:`CHECK_WINDOW_SHARE`; never below the sweep's 1 s): a slow limit
    cycle of the arm passes through the tolerance for longer than 1 s on some rigs."""
    default = Tolerance()
    velocity = default.velocity * max(1.0, PAPER_TAU / units.time)
    angle = default.angle
    counts = None if experiment is None else _coarser_counts(experiment)
    if experiment is not None and counts is not None:
        step = 2 * math.pi / counts
        velocity = max(velocity, step / experiment.sample_period)
        angle = max(angle, 4 * step)
    window = default.window if duration is None else max(default.window, CHECK_WINDOW_SHARE * duration)
    return dataclasses.replace(default, velocity=velocity, angle=angle, window=window)


CHECK_WINDOW_SHARE = 0.25
"""The window a start of the design's check must stay inside the tolerance, as a share of the
time it has to reach it (100 τ: the window is 25 τ). With the sweep's 1 s, some random rigs
the design called stabilised kept part of their box in a slow limit cycle of the arm that passes
through the tolerance for a second at a time, and the independent twin, judging the state at two
late instants, disagreed (BENCHMARKS.md, "Gains for any rig")."""


def check_fidelity(experiment: Experiment, units: NaturalUnits) -> SweepFidelity:
    """The sweep's integrator with its step no longer than the paper's sweep step (Ts/3 at
    2.5 ms, measured: BENCHMARKS.md) nor τ/150 of this rig: a lighter, faster rig or a longer
    Ts gets more sub-steps."""
    default = SweepFidelity()
    h = min(PAPER_SWEEP_STEP, units.time / 150.0)
    return SweepFidelity(default.integrator, max(default.substeps, math.ceil(experiment.sample_period / h - 1e-9)))


PAPER_SWEEP_STEP = Experiment().sample_period / SweepFidelity().substeps
"""[s] The sweep's measured plant step on the paper's rig."""


RESULT_KIND = "design"
"""The ``kind`` entry of design's result.json."""


def _delta(rig: Rig, gains: Gains, delta: float | None) -> float:
    if delta is not None:
        return float(delta)
    eps = float(admissibility(rig, gains, 0.15).epsilon)
    return 0.15 if 0.15 < 0.6 * eps else eps / 3.0


def _admissible(rig: Rig, scaled: dict[str, float], units: NaturalUnits, settings: DesignSettings):
    """The candidate's SI gains with k3 raised above (A3)'s bound, and its δ."""
    gains = units.unscaled(scaled)
    delta = _delta(rig, gains, settings.delta)
    adm = admissibility(rig, gains, delta)
    if not adm.delta_valid:
        raise ParameterError(f"delta {delta:g} must lie in (0, epsilon = {adm.epsilon:.4g}) for this rig")
    k3 = max(float(gains.k3), settings.k3_margin * adm.k3_bound)
    return gains.replace(k3=k3), delta


def check_starts(box: dict, qd1: float, settings: DesignSettings, check_exp: Experiment) -> np.ndarray:
    """The starts (4 + ``settings.starts``, 5) the design checks its gains from: the corners of
    the (q2, q̇2) ``box`` and its random starts (seed ``settings.seed``), the arm at rest at qd1."""
    fixed = {"q1": qd1, "dq1": 0.0, "z": 0.0}
    random = RandomStarts(box, n=settings.starts, seed=settings.seed, fixed=fixed).points(check_exp)
    corners = np.array([[qd1, q2, 0.0, dq2, 0.0] for q2 in box["q2"] for dq2 in box["dq2"]])
    return np.concatenate([corners, random])


def design_gains(
    rig: Rig,
    experiment: Experiment | None = None,
    system: System | None = None,
    settings: DesignSettings | None = None,
) -> GainDesign:
    """Admissible gains for ``rig`` whose sampled loop stabilises a start box scaled to the rig.

    **Arguments:**
    - ``rig``: the plant (and the controller's model, unless ``system`` says otherwise);
    - ``experiment``: the twin that checks them (Ts, encoders, torque limit, compensation), run
      noise-free at the sweep's fidelity (:class:`idapbc_jax.doa.SweepFidelity`); default the paper's;
    - ``system``: the plant's friction and the controller's models (its gains are replaced);
      default ``System(rig=rig)``, the paper's friction;
    - ``settings``: :class:`DesignSettings`.

    **Returns:** a :class:`GainDesign`; ``status`` says whether the loop stabilised the box.
    """
    settings = DesignSettings() if settings is None else settings
    experiment = Experiment() if experiment is None else experiment
    system = System(rig=rig) if system is None else system.replace(rig=rig)
    units = natural_units(rig)
    base = dict(PAPER_SCALED)
    k12 = math.sqrt(_PAPER_A1_RATIO * float(rig.a3 / rig.a2))  # (A1) k1 k2 < a3/a2 with the paper's margin
    base["k1"] = base["k2"] = k12
    # an arm lighter (a1/a2) than the paper's: kp' in proportion (light-arm rigs of the random draw
    # need it, BENCHMARKS.md "Gains for any rig"; kv' scaled too was measured and is worse)
    base["kp"] *= min(1.0, float(rig.a1 / rig.a2) / _PAPER_ARM_RATIO)
    check_exp = check_fidelity(experiment, units).apply(
        experiment.replace(noise_arm=0.0, noise_pendulum=0.0, sample_jitter=0.0)
    )
    # a start must reach the tolerance within duration_tau·τ and then stay inside for the window
    reach = max(10.0, settings.duration_tau * units.time)
    tolerance = rig_tolerance(units, experiment, reach) if settings.tolerance is None else settings.tolerance
    duration = reach + (tolerance.window if settings.tolerance is None else 0.0)
    gains0, delta = _admissible(rig, base, units, settings)
    half = float(admissible_q2_halfwidth(rig, gains0))
    qd1 = float(experiment.qd1)

    def box_of(fraction: float) -> dict:  # the box scales with the strip in angle, and in rate by 1/τ
        w = fraction * half
        return {
            "q2": (math.pi - w, math.pi + w),
            "dq2": (-settings.box_rate * w * units.rate, settings.box_rate * w * units.rate),
        }

    box = box_of(settings.box_fraction)
    starts = check_starts(box, qd1, settings, check_exp)
    search = functools.partial(_search, rig, system, base, units, settings, duration=duration, tolerance=tolerance)
    frac, gains, best_sweep, tried = search(starts, check_exp)
    fell, unsettled = not_converged(best_sweep, tolerance)
    status = "stabilised" if frac >= settings.required else "partial" if frac > 0 else "failed"
    warns: list[str] = []
    suggestion: dict | None = None
    again = None  # the sweep of the search made again, where the design adopts it
    ideal_fraction: float | None = None
    wide: dict | None = None  # the wide search's record, where it ran
    wide_sweep = None
    adopted_wide: dict | None = None  # the wide search's record, where its gains are the design
    if status != "stabilised":
        configured = (
            f"the best converges from {100 * frac:.0f} % of its {starts.shape[0]} starts (asked: "
            f"{100 * settings.required:.0f} %) ({len(tried)} candidates; kp and kv x {min(settings.factors):g} .. "
            f"{max(settings.factors):g} of the scaled paper's)"
        )
        warns.append(_failure_text(best_sweep, fell, unsettled, tolerance, duration))
        if settings.suggest_filter and unsettled > fell:
            suggestion, sweep_again = _filter_search(search, starts, check_exp, units, settings.required)
        elif settings.suggest_box and fell >= unsettled and fell > 0:
            fraction = settings.box_fraction / 2
            smaller = box_of(fraction)
            suggestion, sweep_again = _box_search(
                search, smaller, fraction, check_starts(smaller, qd1, settings, check_exp), check_exp
            )
        if suggestion is not None:
            holds = suggestion["converged_fraction"] >= settings.required
            again = sweep_again if settings.adopt and holds else None
            warns.append(_search_again_text(suggestion, holds, again is not None, units.time))
        if again is None and settings.wide_candidates > 0:
            variants: list[tuple[dict, Experiment]] = [({}, check_exp)]
            if settings.adopt and settings.suggest_filter and not check_exp.velocity_estimator.uses_cutoff:
                filtered = _filtered(SUGGESTED_CUTOFFS_TAU[0], units)
                variants.append((filtered, experiment_with(check_exp, filtered)))

            def wide_on(b: dict, b_starts: np.ndarray) -> tuple[dict | None, Any]:  # on the box b, from b_starts
                half_box = (b["q2"][1] - b["q2"][0]) / 2
                return wide_search(
                    rig, system, gains, delta, half_box, settings, b_starts, variants, duration, tolerance
                )

            wide, wide_sweep = wide_on(box, starts)
            holds = wide is not None and wide["converged_fraction"] >= settings.required
            if not holds and settings.adopt and settings.suggest_box and fell >= unsettled and fell > 0:
                # a loop that mostly falls: the wide search again on boxes half as wide, in turn
                smaller_boxes: list[dict] = []
                fraction = settings.box_fraction
                for _ in range(WIDE_BOX_HALVINGS):
                    fraction /= 2
                    smaller = box_of(fraction)
                    rec, rec_sweep = wide_on(smaller, check_starts(smaller, qd1, settings, check_exp))
                    if rec is None:
                        continue
                    rec = {**rec, "box_fraction": fraction, "box": {k: list(v) for k, v in smaller.items()}}
                    if rec["converged_fraction"] >= settings.required:
                        rec["whole_box_converged_fraction"] = None if wide is None else wide["converged_fraction"]
                        wide, wide_sweep, holds, box = rec, rec_sweep, True, smaller
                        break
                    smaller_boxes.append({"box_fraction": fraction, "converged_fraction": rec["converged_fraction"]})
                if not holds and wide is not None and smaller_boxes:
                    wide = {**wide, "smaller_boxes": smaller_boxes}
            if settings.adopt and holds:
                adopted_wide = wide
        if again is not None:
            warns.insert(0, f"the configured loop does not stabilise the check box: {configured}")
        elif adopted_wide is not None:
            warns.insert(
                0, f"the configured loop does not stabilise the check box with the scaled paper's gains: {configured}"
            )
            warns.append(_wide_text(adopted_wide, adopted=True))
        else:
            warns.insert(
                0,
                f"no gains tried stabilise the check box: {configured}; check the torque limit, friction and sample "
                "period against the rig's scales (idapbc info)",
            )
            if wide is not None:
                warns.append(_wide_text(wide, adopted=False, required=settings.required))
            ideal_fraction = _ideal_encoders(system.replace(gains=gains), check_exp, starts, duration, tolerance)
            if ideal_fraction is not None:
                warns.append(_encoder_text(ideal_fraction, frac, settings.required, check_exp, tolerance))
    design = GainDesign(
        gains=gains,
        scaled=units.scaled(gains),
        units=units,
        delta=delta,
        box=box,
        duration=duration,
        converged_fraction=frac,
        status=status,
        tried=tuple(tried),
        tolerance=tolerance,
        warnings=tuple(warns),
        fell=fell,
        unsettled=unsettled,
        suggestion=suggestion,
        ideal_encoder_fraction=ideal_fraction,
        wide_search=wide,
    )
    if adopted_wide is not None:
        w_gains = Gains(**adopted_wide["gains"])
        w_fell, w_unsettled = not_converged(wide_sweep, tolerance)
        return dataclasses.replace(
            design,
            gains=w_gains,
            scaled=units.scaled(w_gains),
            converged_fraction=float(adopted_wide["converged_fraction"]),
            status="stabilised",
            fell=w_fell,
            unsettled=w_unsettled,
            adopted="gains",
            experiment_settings=dict(adopted_wide["experiment"]),
            configured_fraction=frac,
        )
    if again is None or suggestion is None:
        return design
    a_gains = Gains(**suggestion["gains"])
    a_fell, a_unsettled = not_converged(again, tolerance)
    filtered = suggestion["what"] == "filter"
    return dataclasses.replace(
        design,
        gains=a_gains,
        scaled=units.scaled(a_gains),
        box=box if filtered else {k: (float(lo), float(hi)) for k, (lo, hi) in suggestion["box"].items()},
        converged_fraction=float(suggestion["converged_fraction"]),
        status="stabilised",
        fell=a_fell,
        unsettled=a_unsettled,
        adopted=str(suggestion["what"]),
        experiment_settings={k: suggestion[k] for k in FILTER_SETTINGS} if filtered else {},
        configured_fraction=frac,
    )


def wide_search(
    rig: Rig,
    system: System,
    centre: Gains,
    delta: float,
    half_box: float,
    settings: DesignSettings,
    starts: np.ndarray,
    variants: list[tuple[dict, Experiment]],
    duration: float,
    tolerance: Tolerance,
) -> tuple[dict | None, Any]:
    """The design's last search: random gain sets around ``centre``, in all five gains.

    Each gain is drawn log-uniform within a factor of ``centre``'s (k1 and k2 apart, from the
    stream :data:`WIDE_STREAM` of ``settings.seed``), k3 raised to ``settings.k3_margin`` times
    (A3)'s bound for δ = ``delta``; a set is kept where (A1) holds, δ < ε and Md ≻ 0 on the whole
    box (ε − δ ≥ ``half_box`` [rad], the box's q2 half-width). The search runs in
    :data:`WIDE_ROUNDS` rounds of equal shares of ``settings.wide_candidates`` sets: the first
    within ``settings.wide_spread`` of ``centre``, each next one around the best so far within the
    square root of the last factor. Each set is screened in the sweep from the first
    :data:`WIDE_SCREEN` of ``starts`` (the box's corners first) for ``duration`` [s], judged by
    ``tolerance``, with the twins of ``variants`` (``(the [experiment] settings, the twin)``
    pairs: the configured one and, where the design may adopt it, the filtered velocity estimate)
    in turn. A set that screens at ``settings.required`` is checked from all ``starts`` at once
    (the search ends where it holds); at the end the :data:`WIDE_FINALISTS` best screened are.

    **Returns:** (the record of the best set checked from all starts: ``gains``,
    ``converged_fraction``, ``experiment`` its settings beyond the configured twin's,
    ``velocity_estimator``, ``candidates`` screened, ``drawn``, ``spread``; its sweep), or (None,
    None) where no admissible set was drawn.
    """
    rng = np.random.default_rng(stream_seed(settings.seed, WIDE_STREAM))
    log_centre = np.log([float(getattr(centre, k)) for k in GAIN_NAMES])
    screen = starts[:WIDE_SCREEN]
    screened: list[tuple[float, int, Gains, int]] = []  # (fraction, order, gains, variant)
    checked: dict[int, tuple[float, Any]] = {}  # order -> (fraction of all starts, sweep)

    def check(order: int, g: Gains, v: int) -> float:
        r = sweep(system.replace(gains=g), variants[v][1], starts, duration, tolerance)
        checked[order] = (float(np.mean(r.converged)), r)
        return checked[order][0]

    per_round = -(-settings.wide_candidates // WIDE_ROUNDS)
    drawn = 0
    while len(screened) < settings.wide_candidates and drawn < 100 * settings.wide_candidates:
        drawn += 1
        n = len(screened)
        span = math.log(settings.wide_spread) / 2 ** min(n // per_round, WIDE_ROUNDS - 1)
        if n and n % per_round == 0:
            lead = max(screened, key=lambda t: (t[0], -t[1]))
            if lead[0] > 0:  # the next round draws around the best so far
                log_centre = np.log([float(getattr(lead[2], k)) for k in GAIN_NAMES])
        values = np.exp(log_centre + rng.uniform(-span, span, len(GAIN_NAMES)))
        g = Gains(**dict(zip(GAIN_NAMES, values.tolist())))
        adm = admissibility(rig, g, delta)
        if not adm.delta_valid or not math.isfinite(adm.k3_bound) or adm.epsilon - delta < half_box:
            continue
        g = g.replace(k3=max(float(g.k3), settings.k3_margin * adm.k3_bound))
        v = n % len(variants)
        frac = float(np.mean(sweep(system.replace(gains=g), variants[v][1], screen, duration, tolerance).converged))
        screened.append((frac, n, g, v))
        if frac >= settings.required and check(n, g, v) >= settings.required:
            break
    if not screened:
        return None, None
    for frac, n, g, v in sorted(screened, key=lambda t: (-t[0], t[1]))[:WIDE_FINALISTS]:
        if n not in checked and frac > 0:
            check(n, g, v)
    if not checked:  # nothing screened above zero: the first set, checked, says what the search reached
        _, n, g, v = screened[0]
        check(n, g, v)
    order = max(checked, key=lambda k: (checked[k][0], -k))
    frac, r = checked[order]
    _, _, g, v = screened[order]
    record = {
        "gains": g.as_dict(),
        "converged_fraction": frac,
        "experiment": dict(variants[v][0]),
        "velocity_estimator": variants[v][1].velocity_estimator.name,
        "candidates": len(screened),
        "drawn": drawn,
        "spread": settings.wide_spread,
    }
    return record, r


def _wide_text(wide: dict, adopted: bool, required: float = 1.0) -> str:
    """The warning that says what the wide search (:func:`wide_search`'s record) reached:
    adopted as the design, or only reported (``required``: the fraction that stabilises)."""
    named = ", ".join(f"{k} = {v:.4g}" for k, v in wide["gains"].items())
    percent = f"{100 * wide['converged_fraction']:.0f} %"
    how = f"{wide['candidates']} admissible sets of all five gains, each within x{wide['spread']:g} of the best above"
    est = wide["experiment"]
    with_filter = (
        f' with the velocity estimate filtered (velocity_estimator = "filtered", velocity_cutoff = '
        f"{est['velocity_cutoff']:.3g} rad/s)"
        if est
        else ""
    )
    if adopted:
        tail = (
            "; --gains result.json brings the [experiment] settings with the gains, run the same filter on the rig"
            if est
            else ""
        )
        which = "the box"
        if "box" in wide:  # found on a smaller box, where the loop mostly fell on the configured one
            q2 = wide["box"]["q2"]
            whole = wide.get("whole_box_converged_fraction")
            which = (
                f"a smaller box, q2 {q2[0]:.4g} .. {q2[1]:.4g} rad ({wide['box_fraction']:g} of the strip where "
                f"Md > 0; on the whole box the search reached "
                f"{'nothing admissible' if whole is None else f'{100 * whole:.0f} %'}), which is the design's box"
            )
        return (
            f"so the design is the wide search's ({how}): the gains {named}{with_filter} stabilise {which}, "
            f"{percent} of its starts converge (result.json: wide_search){tail}"
        )
    verdict = "stabilise the box" if wide["converged_fraction"] >= required else f"reach {percent} at best"
    smaller = "".join(
        f"; on a box of {b['box_fraction']:g} of the strip, {100 * b['converged_fraction']:.0f} %"
        for b in wide.get("smaller_boxes", ())
    )
    best = max([wide["converged_fraction"], *(b["converged_fraction"] for b in wide.get("smaller_boxes", ()))])
    retry = (
        f"; its best, {100 * best:.0f} %, is within {100 * WIDE_NEAR_MISS:.0f} points of the {100 * required:.0f} % "
        "that stabilises, and the search is random: another --seed draws other sets (and other starts), a larger --wide-search more of them"
        if required - WIDE_NEAR_MISS <= best < required
        else ""
    )
    return (
        f"a wide search ({how}) found {named}{with_filter}, which {verdict}{smaller}{retry} (result.json: wide_search)"
    )


def _ideal_encoders(
    system: System, check_exp: Experiment, starts: np.ndarray, duration: float, tolerance
) -> float | None:
    """The converged fraction of ``system``'s gains from ``starts`` in ``check_exp`` with ideal
    encoders (the same estimator, tolerance and duration), or None where it has none to remove."""
    if _coarser_counts(check_exp) is None:
        return None
    ideal = check_exp.replace(counts_arm=None, counts_pendulum=None)
    return float(np.mean(sweep(system, ideal, starts, duration, tolerance).converged))


def _encoder_text(fraction: float, configured: float, required: float, check_exp: Experiment, tolerance) -> str:
    """What the check with ideal encoders (:func:`_ideal_encoders`, ``fraction``, against the
    ``configured`` encoders' fraction) says about the configured encoders."""
    counts = _coarser_counts(check_exp)
    assert counts is not None  # the check with ideal encoders is made only where the twin quantises
    step = 2 * math.pi / counts
    text = f"with ideal encoders the same gains converge from {100 * fraction:.0f} % of the box"
    if fraction >= required:
        return (
            f"{text}: the encoders' resolution ({counts} counts/rev, one count per sample "
            f"{step / check_exp.sample_period:.3g} rad/s against the tolerance's {tolerance.velocity:.3g} rad/s) "
            "is what keeps this loop from settling: a finer encoder settles it, or, if a "
            "limit cycle of a few counts is acceptable, a doa with a looser --angle-tol/--velocity-tol counts it"
        )
    if fraction > configured:
        return f"{text}: finer encoders would help, but they alone do not stabilise it"
    return f"{text}: the encoders are not what stops it"


FILTER_SETTINGS = ("velocity_estimator", "velocity_cutoff")
"""The ``[experiment]`` keys of the filtered velocity estimate the design searches with."""


def _filtered(corner: float, units: NaturalUnits) -> dict[str, Any]:
    """The ``[experiment]`` settings (:data:`FILTER_SETTINGS`) of the velocity estimate filtered
    at ``corner``/τ."""
    return {"velocity_estimator": "filtered", "velocity_cutoff": corner / units.time}


def _filter_search(
    search, starts: np.ndarray, check_exp: Experiment, units: NaturalUnits, required: float
) -> tuple[dict[str, Any], Any]:
    """The kp/kv search again with the velocity estimate filtered at each corner of
    :data:`SUGGESTED_CUTOFFS_TAU` in turn (the first that stabilises, or the best): (the
    suggestion's record, its sweep)."""
    best: tuple | None = None
    for corner in SUGGESTED_CUTOFFS_TAU:
        filtered = _filtered(corner, units)
        f_frac, f_gains, f_sweep, f_tried = search(starts, experiment_with(check_exp, filtered))
        if best is None or f_frac > best[1]:
            best = (filtered, f_frac, f_gains, f_sweep, f_tried)
        if f_frac >= required:
            break
    assert best is not None
    filtered, f_frac, f_gains, f_sweep, f_tried = best
    return {
        "what": "filter",
        **filtered,
        "gains": f_gains.as_dict(),
        "converged_fraction": f_frac,
        "candidates": len(f_tried),
    }, f_sweep


def _box_search(
    search, smaller: dict, fraction: float, starts: np.ndarray, check_exp: Experiment
) -> tuple[dict[str, Any], Any]:
    """The kp/kv search again on the box ``smaller`` (``fraction`` of the strip), from its
    ``starts``: (the suggestion's record, its sweep)."""
    b_frac, b_gains, b_sweep, b_tried = search(starts, check_exp)
    return {
        "what": "box",
        "box_fraction": fraction,
        "box": {k: list(v) for k, v in smaller.items()},
        "gains": b_gains.as_dict(),
        "converged_fraction": b_frac,
        "candidates": len(b_tried),
    }, b_sweep


def _search_again_text(suggestion: dict, holds: bool, adopted: bool, tau: float) -> str:
    """The warning that says what the search made again reached: adopted as the design, or only
    reported (``holds``: it stabilised its box; ``tau`` [s]: the rig's time, the filter's unit)."""
    named = ", ".join(f"{k} = {v:.4g}" for k, v in suggestion["gains"].items())
    percent = f"{100 * suggestion['converged_fraction']:.0f} %"
    if suggestion["what"] == "filter":
        cutoff = suggestion["velocity_cutoff"]
        keys = f'velocity_estimator = "filtered", velocity_cutoff = {cutoff:.3g} rad/s, {round(cutoff * tau, 6):g}/tau'
        if adopted:
            return (
                f"so the design filters the velocity estimate ({keys}): with it the gains {named} stabilise "
                f"the box, {percent} of its starts converge; --gains result.json brings the two "
                "[experiment] settings with the gains (result.json: experiment); run the same filter on the rig"
            )
        verdict = "stabilise" if holds else "do not stabilise"
        return (
            f"with the filtered velocity estimator ({keys}, in [experiment]) the best gains ({named}) "
            f"{verdict} the box: {percent} of its starts converge (result.json: suggestion)"
        )
    q2hi, dq2hi = suggestion["box"]["q2"][1], suggestion["box"]["dq2"][1]
    half_box = f"a box half as wide (q2 within {q2hi - math.pi:.3g} rad of upright, dq2 within {dq2hi:.3g} rad/s)"
    if adopted:
        return (
            f"so the design holds {half_box}: the gains {named} converge from {percent} of its "
            "starts (result.json: box); a shorter Ts or a higher torque limit widens what the loop holds"
        )
    if holds:
        how = (
            f"the gains {named} hold it: {percent} of its starts converge "
            f"(idapbc design --box-fraction {suggestion['box_fraction']:g} designs for it)"
        )
    else:
        how = f"the best gains do not hold it either: {percent} of its starts converge"
    return f"on {half_box} {how} (result.json: suggestion)"


SUGGESTED_CUTOFFS_TAU = (10.0, 5.0)
"""The corners of the filtered velocity estimator the design tries, in turn, in units of 1/τ. On
the random rigs whose loop stays up without settling under backward differences (BENCHMARKS.md,
"Gains for any rig"), 10/τ stabilised four (3, 5, 20, 21), and 5/τ one more (22) where 10/τ
did not; of the others that 10/τ left, 20/τ (rigs 0, 22, 34), 3/τ (16, 36) and 2/τ (0) stabilised
none."""


def _search(
    rig: Rig,
    system: System,
    base: dict,
    units: NaturalUnits,
    settings: DesignSettings,
    starts: np.ndarray,
    check_exp: Experiment,
    duration: float,
    tolerance: Tolerance,
) -> tuple[float, Gains, Any, list[dict]]:
    """kp' and kv' over the settings' factors (closest to the scaled paper's first) in the twin
    ``check_exp``: (the best converged fraction, its gains, its sweep, every candidate tried)."""
    order = sorted(
        ((fp, fv) for fp in settings.factors for fv in settings.factors),
        key=lambda f: (abs(math.log(f[0])) + abs(math.log(f[1])), abs(math.log(f[1]))),
    )
    tried: list[dict] = []
    best: tuple[float, Gains, Any] | None = None
    for fp, fv in order:
        scaled = {**base, "kp": base["kp"] * fp, "kv": base["kv"] * fv}
        gains, _ = _admissible(rig, scaled, units, settings)
        r = sweep(system.replace(gains=gains), check_exp, starts, duration, tolerance)
        frac = float(np.mean(r.converged))
        tried.append({"kp_factor": fp, "kv_factor": fv, "gains": gains.as_dict(), "converged_fraction": frac})
        if best is None or frac > best[0]:
            best = (frac, gains, r)
        if frac >= settings.required:
            break
    assert best is not None
    return best[0], best[1], best[2], tried


def not_converged(result, tolerance: Tolerance) -> tuple[int, int]:
    """(fell, did not settle): a sweep's starts that did not converge, split into those that
    left the ``tolerance``'s divergence bounds (fail_angle, fail_arm, fail_velocity) or the finite
    numbers, and those that stayed inside them without settling (no verdict by the end)."""
    failed = ~np.asarray(result.converged)
    e = np.abs(np.asarray(result.final_error))
    out = ~np.asarray(result.finite) | ~np.all(np.isfinite(e), axis=1)
    with np.errstate(invalid="ignore"):
        out |= (e[:, 1] >= tolerance.fail_angle) | (e[:, 0] >= tolerance.fail_arm)
        out |= np.max(e[:, 2:], axis=1) >= tolerance.fail_velocity
    return int(np.sum(failed & out)), int(np.sum(failed & ~out))


def _failure_text(result, fell: int, unsettled: int, tolerance: Tolerance, duration: float) -> str:
    """What a sweep's starts that did not converge did (``fell``, ``unsettled``: its
    :func:`not_converged`), and what to do about it."""
    text = f"of the best's starts that did not converge, {fell} fell or ran away and {unsettled} stayed up"
    text += f" without settling within {math.degrees(tolerance.angle):.2g} deg and {tolerance.velocity:.2g} rad/s by {duration:.3g} s"
    if unsettled > fell:
        e = np.abs(np.asarray(result.final_error))[~np.asarray(result.converged)]
        e = e[np.all(np.isfinite(e), axis=1) & (e[:, 1] < tolerance.fail_angle)]
        return (
            text + f" (at the end up to {math.degrees(e[:, 0].max()):.2g} deg off on the arm, "
            f"{math.degrees(e[:, 1].max()):.2g} deg on the pendulum): mostly a limit cycle of the friction, the "
            "encoders and the sampling near the target, or an approach slower than the check, not a fall (a doa with "
            "a looser --angle-tol/--velocity-tol or a longer --duration shows which)"
        )
    return (
        text + ": mostly falls, so the box is wider than the sampled, saturated loop holds "
        "(a shorter Ts or a higher torque limit widens it)"
    )


INITIAL_GAINS = ("auto", "config", "design")
"""Where tuning's initial gains come from: the system's own (``config``), a design for the rig
(``design``, :func:`design_gains`), or ``auto``: the design where the rig is not the paper's and
the gains are the paper's."""


def designs_initial_gains(system: System, initial: str = "auto") -> bool:
    """Whether tuning starts from a design for the rig (:data:`INITIAL_GAINS`): asked for, or
    (``auto``) a rig that is not the paper's with the paper's gains, which are the paper's rig's
    and may not hold it up."""
    if initial not in INITIAL_GAINS:
        raise ParameterError(f"the initial gains come from one of {', '.join(INITIAL_GAINS)}, got {initial!r}")
    if initial == "auto":
        return system.rig != Rig() and system.gains == Gains()
    return initial == "design"


def initial_gains(
    system: System, experiment: Experiment, initial: str = "auto", progress=None
) -> tuple[System, dict, tuple[str, ...]]:
    """The system tuning starts from, by :data:`INITIAL_GAINS` (``initial``).

    **Returns:** (the system with its initial gains, a record for the result file: ``from``
    ("config" or "design") and, for a design, ``design_status`` and
    ``design_converged_fraction``, the design's warnings).
    """
    if not designs_initial_gains(system, initial):
        return system, {"from": "config"}, ()
    if progress is not None:
        progress("designing the initial gains for the rig (as idapbc design) ...")
    d = design_gains(system.rig, experiment, system)
    gains, warns = d.gains, d.warnings
    record = {"from": "design", "design_status": d.status, "design_converged_fraction": d.converged_fraction}
    # the design's gains need [experiment] settings that this run does not have: start from the configured loop's best
    if d.experiment_settings:
        gains = d.configured_gains
        configured = float(d.configured_fraction or 0.0)
        record = {
            **record,
            "design_status": "partial" if configured > 0 else "failed",
            "design_converged_fraction": configured,
        }
        keys = ", ".join(
            f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v:.4g}" for k, v in d.experiment_settings.items()
        )
        warns = (
            *warns,
            f"tuning runs the configured [experiment], so it starts from that loop's best gains; set {keys} in "
            "[experiment] to tune the design's own loop",
        )
    if progress is not None:
        progress(
            "initial gains, designed for the rig: " + ", ".join(f"{k} = {v:.4g}" for k, v in gains.as_dict().items())
        )
    return system.replace(gains=gains), record, warns
