"""The random parts of tuning: named random streams of one seed, the plant draws of robust tuning
(friction, rig, sensors) and how the cost is aggregated over them.

Every random quantity of a tuning run (its training, held-out and reach starts, the plant draws,
the held-out plants, the dither and the measurement noise) comes from its own stream of the one
``seed``: :func:`stream_seed` hashes the stream's name into NumPy's ``SeedSequence`` as its spawn
key, so the streams are independent of each other and adding a stream moves none of the others.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from idapbc_jax import Dahl, Experiment, Loop, ParameterError, Rig, System
from idapbc_jax.doa import RandomStarts
from idapbc_jax.twin import check_mode

__all__ = [
    "STREAM_NAMES",
    "stream_seed",
    "stream_key",
    "streams",
    "draw_starts",
    "start_sets",
    "friction_draws",
    "RIG_DRAWN",
    "rig_draws",
    "SensorDraws",
    "sensor_draws",
    "PlantSpread",
    "PlantEnsemble",
    "draw_plants",
    "Aggregate",
    "Mean",
    "Worst",
    "CVaR",
]

STREAM_NAMES = (
    "training_starts",
    "held_out_starts",
    "reach_starts",
    "held_out_reach_starts",
    "plant_friction",
    "plant_rig",
    "plant_sensors",
    "held_out_friction",
    "held_out_rig",
    "held_out_sensors",
    "dither",
    "reach_dither",
    "noise",
    "held_out_noise",
    "pareto_weights",
)
"""The streams a tuning run draws from (any other name is a stream too; these are the ones used)."""


def stream_seed(seed: int, name: str) -> int:
    """The 32-bit seed of the stream ``name`` of ``seed``: ``SeedSequence(seed, spawn_key=(crc32(name),))``.

    **Arguments:** ``seed`` a whole number >= 0; ``name`` the stream's name.
    **Returns:** an int in [0, 2³²), the same for the same (seed, name), for
    ``np.random.default_rng``, :class:`idapbc_jax.doa.RandomStarts` or ``jax.random.PRNGKey``.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"the seed must be a whole number >= 0, got {seed!r}")
    ss = np.random.SeedSequence(int(seed), spawn_key=(zlib.crc32(name.encode()),))
    return int(ss.generate_state(1, np.uint32)[0])


def draw_starts(experiment: Experiment, sets: dict[str, tuple[dict, int]], seed: int) -> dict[str, np.ndarray]:
    """Random starts of each named set, each from its own stream of ``seed`` (:func:`stream_seed`
    of the set's name: ``training_starts``, ``held_out_starts``, ... of :data:`STREAM_NAMES`).

    **Arguments:** ``sets``, {name: (box, n)}: the box {q1, q2, dq1, dq2: (lo, hi)} of deviations
    from the target [rad, rad/s] (:class:`idapbc_jax.doa.RandomStarts` with ``relative=True``) and
    the number of starts; ``seed``, the run's one seed.

    **Returns:** {name: (n, 5) absolute starts, the columns of ``START_NAMES`` (q1, q2 [rad],
    q̇1, q̇2 [rad/s], the bristle state z)}.
    """
    return {
        k: RandomStarts(box, n=n, seed=stream_seed(seed, k), relative=True).points(experiment)
        for k, (box, n) in sets.items()
    }


def start_sets(
    box: dict,
    reach_box: dict,
    counts: dict[str, int],
    sampled_reach: bool = False,
    reach: bool = False,
) -> dict[str, tuple[dict, int]]:
    """The start sets a tuning run draws, as :func:`draw_starts` takes them: ``training_starts``
    and ``held_out_starts`` of ``box``; with a sampled-reach term (``sampled_reach``) its
    ``reach_starts`` of ``reach_box``; with either reach term (``reach``) ``held_out_reach_starts``
    of ``reach_box``. ``counts``: {set name: number of starts} for the sets drawn."""
    sets = {"training_starts": box, "held_out_starts": box}
    if sampled_reach:
        sets["reach_starts"] = reach_box
    if reach or sampled_reach:
        sets["held_out_reach_starts"] = reach_box
    return {name: (b, int(counts[name])) for name, b in sets.items()}


def stream_key(seed: int, name: str) -> Array:
    """The JAX PRNG key of the stream ``name`` of ``seed`` (``PRNGKey(stream_seed(seed, name))``)."""
    return jax.random.PRNGKey(stream_seed(seed, name))


def streams(seed: int, names: tuple[str, ...] = STREAM_NAMES) -> dict[str, int]:
    """{name: :func:`stream_seed` (seed, name)} for ``names`` (default :data:`STREAM_NAMES`)."""
    return {name: stream_seed(seed, name) for name in names}


# ---------------------------------------------------------------------------------------------
# the three kinds of plant draws; each takes the seed of its own stream


def friction_draws(nominal: Dahl, spread: tuple[float, float, float], n: int, seed: int = 0) -> Dahl:
    """n plant frictions around ``nominal`` (a Dahl of (n,) leaves).

    The first three are the nominal values and all three parameters scaled by (1 − spread) and by
    (1 + spread) (the corners that matter most); further draws are uniform in nominal·(1 ± spread),
    from ``np.random.default_rng(seed)``.
    """
    if n < 1:
        raise ParameterError(f"the number of friction draws must be >= 1, got {n}")
    s = np.asarray(spread, dtype=float)
    if s.shape != (3,) or np.any(s < 0) or np.any(s >= 1):
        raise ParameterError(f"the friction spread must be three numbers in [0, 1), got {spread}")
    rng = np.random.default_rng(seed)
    scale = np.concatenate([np.ones((1, 3)), 1 - s[None], 1 + s[None], 1 + s * rng.uniform(-1, 1, (max(0, n - 3), 3))])[
        :n
    ]
    nom = np.array([float(nominal.sigma0), float(nominal.fc), float(nominal.fv)])
    f = nom * scale
    return Dahl(sigma0=jnp.asarray(f[:, 0]), fc=jnp.asarray(f[:, 1]), fv=jnp.asarray(f[:, 2]))


RIG_DRAWN = ("m1", "I1", "m2", "I2")
"""The rig parameters :func:`rig_draws` scales: the masses and inertias (lengths are measured with a
ruler; masses and inertias come from scales, CAD or a fit). Every inertia constant a1..a4 of eq. (28)
is a positive sum of terms each proportional to one of them, so each a_i stays within the spread."""


def rig_draws(nominal: Rig, spread: float, n: int, seed: int = 0) -> Rig:
    """n plant rigs around ``nominal`` (a Rig of (n,) leaves): m1, I1, m2, I2 scaled (``RIG_DRAWN``).

    The first three are the nominal rig and all four scaled by (1 − spread) and by (1 + spread)
    (every a_i off by −spread, +spread: the controller's whole model too light, too heavy); further
    draws scale each of the four on its own, uniform in (1 ± spread), from ``default_rng(seed)``.
    """
    if n < 1:
        raise ParameterError(f"the number of rig draws must be >= 1, got {n}")
    if not 0 <= spread < 1:
        raise ParameterError(f"the rig spread must be in [0, 1), got {spread}")
    rng = np.random.default_rng(seed)
    k = len(RIG_DRAWN)
    scale = np.concatenate(
        [
            np.ones((1, k)),
            np.full((1, k), 1 - spread),
            np.full((1, k), 1 + spread),
            1 + spread * rng.uniform(-1, 1, (max(0, n - 3), k)),
        ]
    )[:n]
    leaves = {f.name: np.full(n, float(getattr(nominal, f.name))) for f in dataclasses.fields(nominal)}
    for j, name in enumerate(RIG_DRAWN):
        leaves[name] = leaves[name] * scale[:, j]
    return Rig(**{name: jnp.asarray(v) for name, v in leaves.items()})


class SensorDraws(NamedTuple):
    """K draws of the sensors: the encoders' position-noise std ``noise_arm``, ``noise_pendulum``
    (K,) [rad] and the sample-period jitter ``sample_jitter`` (K,) [fraction of Ts]
    (see :class:`idapbc_jax.Experiment`)."""

    noise_arm: Array
    noise_pendulum: Array
    sample_jitter: Array

    def apply(self, experiment: Experiment) -> Experiment:
        """``experiment`` with this draw's levels (inside a vmap over the draws)."""
        return experiment.replace(
            noise_arm=self.noise_arm, noise_pendulum=self.noise_pendulum, sample_jitter=self.sample_jitter
        )


def _sensor_range(
    experiment: Experiment, noise: tuple[float, float] | float | None, jitter: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) (arm noise, pendulum noise, jitter): the experiment's own up to these."""
    lo = np.array([float(experiment.noise_arm), float(experiment.noise_pendulum), float(experiment.sample_jitter)])
    top = lo[:2] if noise is None else np.broadcast_to(np.asarray(noise, dtype=float), (2,))
    hi = np.array([top[0], top[1], lo[2] if jitter is None else float(jitter)])
    for name, a, b in zip(("arm noise", "pendulum noise", "jitter"), lo, hi):
        if not (math.isfinite(b) and b >= a):
            raise ParameterError(
                f"the drawn {name} {b:g} is below the experiment's own {a:g}: the draws run from it upwards"
            )
    if not hi[2] < 1:
        raise ParameterError(f"the drawn jitter must be < 1 (a fraction of Ts), got {hi[2]:g}")
    return lo, hi


def sensor_draws(
    experiment: Experiment,
    noise: tuple[float, float] | float | None,
    jitter: float | None,
    n: int,
    seed: int = 0,
) -> SensorDraws:
    """n sensor draws from the experiment's own levels up to ``noise`` (std of the arm's and the
    pendulum's position noise [rad]; one number for both) and ``jitter`` (fraction of Ts); None
    keeps that level at the experiment's own.

    Paired with :func:`friction_draws` and :func:`rig_draws`: the first two are the experiment's own
    levels (the nominal plant and the light corner), the third the highest of each (the heavy
    corner); further draws are uniform between the two, each level on its own (``default_rng(seed)``).
    """
    if n < 1:
        raise ParameterError(f"the number of sensor draws must be >= 1, got {n}")
    lo, hi = _sensor_range(experiment, noise, jitter)
    rng = np.random.default_rng(seed)
    u = np.concatenate([np.zeros((2, 3)), np.ones((1, 3)), rng.uniform(0, 1, (max(0, n - 3), 3))])[:n]
    levels = lo + (hi - lo) * u
    return SensorDraws(*(jnp.asarray(levels[:, j]) for j in range(3)))


# ---------------------------------------------------------------------------------------------
# the plant ensemble


def _fraction(name: str, v: float) -> None:
    if not (math.isfinite(v) and 0 <= v < 1):
        raise ParameterError(f"PlantSpread.{name} must be in [0, 1), got {v:g}")


@dataclass(frozen=True)
class PlantSpread:
    """How the plant of robust tuning is drawn (validated on construction, :class:`ParameterError`).

    **Fields:** ``friction`` the relative spread of (σ0, fc, fv), each in [0, 1), or None (nominal
    friction); ``rig`` the relative spread of m1, I1, m2, I2 (each a_i of eq. (28) within it), or
    None; ``noise`` the highest drawn position-noise std of the encoders (arm, pendulum) [rad] (one
    number for both), or None (the experiment's own); ``jitter`` the highest drawn sample-period
    jitter [fraction of Ts], or None; ``draws`` K, how many plants (friction, rig and sensors
    paired: the first three are the nominal, light and heavy corners, see :func:`friction_draws`).
    """

    friction: tuple[float, float, float] | None = None
    rig: float | None = None
    noise: tuple[float, float] | float | None = None
    jitter: float | None = None
    draws: int = 3

    def __post_init__(self) -> None:
        if self.friction is not None:
            fr = tuple(float(v) for v in np.broadcast_to(np.asarray(self.friction, dtype=float), (3,)))
            object.__setattr__(self, "friction", fr)
            for name, v in zip(("friction (sigma0)", "friction (fc)", "friction (fv)"), fr):
                _fraction(name, v)
        if self.rig is not None:
            _fraction("rig", float(self.rig))
        if self.noise is not None:
            nz = np.atleast_1d(np.asarray(self.noise, dtype=float))
            if nz.shape not in ((1,), (2,)) or not np.all(np.isfinite(nz)) or np.any(nz < 0):
                raise ParameterError(
                    f"PlantSpread.noise takes ARM[,PENDULUM], two non-negative numbers at most, got {self.noise}"
                )
            object.__setattr__(self, "noise", (float(nz[0]), float(nz[-1])))
        if self.jitter is not None:
            _fraction("jitter", float(self.jitter))
        if isinstance(self.draws, bool) or int(self.draws) != self.draws or self.draws < 1:
            raise ParameterError(f"PlantSpread.draws must be a whole number >= 1, got {self.draws!r}")

    @property
    def sensors(self) -> bool:
        """Whether the sensors are drawn (a noise or a jitter ceiling is given)."""
        return self.noise is not None or self.jitter is not None

    def replace(self, **changes) -> PlantSpread:
        return dataclasses.replace(self, **changes)

    def check(self, experiment: Experiment, mode: Loop | str = Loop.SAMPLED) -> None:
        """Refuse (:class:`ParameterError`) sensor draws the experiment cannot run: a ceiling below the
        experiment's own level, or sensor draws without the sampled twin."""
        if self.sensors:
            if check_mode(mode) is not Loop.SAMPLED:
                raise ParameterError("sensor draws (noise, jitter) need the sampled twin (mode 'sampled')")
            _sensor_range(experiment, self.noise, self.jitter)

    def describe(self) -> dict:
        """The spread as plain numbers, for result.json."""
        return {
            "friction": None if self.friction is None else list(self.friction),
            "rig": self.rig,
            "noise": None if self.noise is None else list(np.atleast_1d(self.noise).tolist()),
            "jitter": self.jitter,
            "draws": int(self.draws),
        }


@dataclass(frozen=True)
class PlantEnsemble:
    """K drawn plants (a pytree; each leaf has a leading axis of K): ``frictions`` the plant's Dahl
    friction, ``rigs`` its rig, ``sensors`` the encoders' noise and the jitter (or None: the
    experiment's own). The controller keeps its nominal friction model and rig."""

    frictions: Dahl
    rigs: Rig
    sensors: SensorDraws | None = None

    @property
    def size(self) -> int:
        """K, the number of draws."""
        return int(np.shape(self.frictions.sigma0)[0])

    def __post_init__(self) -> None:
        # leaves without a leading axis (placeholders of JAX's transformations) are not checked
        sizes = {int(leaf.shape[0]) for leaf in jax.tree_util.tree_leaves(self) if np.ndim(leaf) >= 1}
        if len(sizes) > 1:
            raise ParameterError(f"the friction, rig and sensor draws must be as many, got {sorted(sizes)}")

    def take(self, index) -> PlantEnsemble:
        """The draws ``index`` (a slice or an index array) of every leaf."""
        return jax.tree_util.tree_map(lambda v: v[index], self)

    def describe(self) -> dict:
        """The drawn values as lists, for result.json."""
        out = {
            "friction": {k: np.asarray(getattr(self.frictions, k)).tolist() for k in ("sigma0", "fc", "fv")},
            "rig": {k: np.asarray(getattr(self.rigs, k)).tolist() for k in RIG_DRAWN},
        }
        if self.sensors is not None:
            out["sensors"] = {name: np.asarray(v).tolist() for name, v in self.sensors._asdict().items()}
        return out


jax.tree_util.register_dataclass(PlantEnsemble, data_fields=["frictions", "rigs", "sensors"], meta_fields=[])


def draw_plants(
    seed: int, system: System, experiment: Experiment, spec: PlantSpread, held_out: bool = False
) -> PlantEnsemble:
    """The K = ``spec.draws`` plants of ``spec`` around ``system``'s friction and rig and
    ``experiment``'s sensors, each factor from its own stream of ``seed`` (``plant_friction``,
    ``plant_rig``, ``plant_sensors``), so the friction, rig and sensor draws are independent.

    **Arguments:** ``held_out``: K plants that training never saw instead: the streams
    ``held_out_friction``, ``held_out_rig``, ``held_out_sensors``, and without the three corners.
    **Returns:** a :class:`PlantEnsemble` of K draws (a factor without a spread stays nominal).
    """
    spec.check(experiment)
    prefix, skip = ("held_out", 3) if held_out else ("plant", 0)
    k = spec.draws + skip
    fr = friction_draws(system.friction, spec.friction or (0.0, 0.0, 0.0), k, stream_seed(seed, f"{prefix}_friction"))
    rg = rig_draws(system.rig, spec.rig or 0.0, k, stream_seed(seed, f"{prefix}_rig"))
    sd = None
    if spec.sensors:
        sd = sensor_draws(experiment, spec.noise, spec.jitter, k, stream_seed(seed, f"{prefix}_sensors"))
    return PlantEnsemble(fr, rg, sd).take(slice(skip, None))


# ---------------------------------------------------------------------------------------------
# aggregates over the draws


class Aggregate:
    """How :func:`tuning.batch_cost` combines the per-draw mean costs (K,) into one number."""

    name: str = ""

    def __call__(self, per_draw: Array) -> Array:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"aggregate": self.name}


@dataclass(frozen=True)
class Mean(Aggregate):
    """The mean over the draws."""

    name = "mean"

    def __call__(self, per_draw: Array) -> Array:
        return jnp.mean(per_draw)


@dataclass(frozen=True)
class Worst(Aggregate):
    """The worst (largest) draw's cost."""

    name = "max"

    def __call__(self, per_draw: Array) -> Array:
        return jnp.max(per_draw)


@dataclass(frozen=True)
class CVaR(Aggregate):
    """The conditional value at risk: the mean of the worst ⌈alpha·K⌉ of the K draws' costs."""

    alpha: float = 0.5
    name = "cvar"

    def __post_init__(self) -> None:
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha <= 1):
            raise ParameterError(f"the CVaR alpha must be in (0, 1], got {self.alpha}")

    def __call__(self, per_draw: Array) -> Array:
        worst = max(1, math.ceil(self.alpha * per_draw.shape[0]))
        return jnp.mean(jnp.sort(per_draw)[-worst:])

    def describe(self) -> dict:
        return {"aggregate": self.name, "cvar_alpha": self.alpha}
