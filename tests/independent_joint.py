"""An independent simulator of one joint with Dahl friction, for identification tests.

Written for the tests from the equations alone (SPEC.md, eqs. 2-3), sharing no code with the
package: NumPy and numba, classical fourth-order Runge-Kutta with the input held over each
sample and as many sub-steps per sample as the local stiffness needs (the bristle decay
σ0|q̇|/fc, the presliding spring sqrt(σ0/J) and the damping fv/J), so that h·rate ≤ 0.05::

    J q̈ = u − σ0 z − fv q̇ − offset,    ż = q̇ − (σ0/fc)|q̇| z

Readings are the position at each sample, optionally rounded to an encoder step and with
white noise added. Excitations of several shapes and a PD position loop (the way prismatic
axes such as EMPS are logged) are provided; each draws from a seeded NumPy generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


@numba.njit(cache=True)
def _rate(q, v, z, u, J, s0, fc, fv, off):
    acc = (u - s0 * z - fv * v - off) / J
    zd = v - s0 / fc * abs(v) * z
    return v, acc, zd


@numba.njit(cache=True)
def _advance(q, v, z, u, dt, J, s0, fc, fv, off):
    vmax = abs(v) + dt * (abs(u) + abs(s0 * z) + abs(fv * v) + abs(off)) / J
    stiff = s0 / fc * vmax + math.sqrt(s0 / J) + fv / J
    n = max(4, int(math.ceil(dt * stiff / 0.05)))
    h = dt / n
    for _ in range(n):
        a1, b1, c1 = _rate(q, v, z, u, J, s0, fc, fv, off)
        a2, b2, c2 = _rate(q + 0.5 * h * a1, v + 0.5 * h * b1, z + 0.5 * h * c1, u, J, s0, fc, fv, off)
        a3, b3, c3 = _rate(q + 0.5 * h * a2, v + 0.5 * h * b2, z + 0.5 * h * c2, u, J, s0, fc, fv, off)
        a4, b4, c4 = _rate(q + h * a3, v + h * b3, z + h * c3, u, J, s0, fc, fv, off)
        q += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        v += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        z += h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
    return q, v, z


@numba.njit(cache=True)
def _open_loop(u, dt, J, s0, fc, fv, off):
    n = u.size
    q = np.zeros(n)
    v = np.zeros(n)
    qq, vv, zz = 0.0, 0.0, 0.0
    for k in range(n):
        q[k], v[k] = qq, vv
        qq, vv, zz = _advance(qq, vv, zz, u[k], dt, J, s0, fc, fv, off)
    return q, v


@numba.njit(cache=True)
def _pd_loop(ref, noise, dt, kp, kd, J, s0, fc, fv, off, step, limit):
    """u_k = kp (ref_k − y_k) − kd (y_k − y_{k−1})/dt on the readings y, held for a sample."""
    n = ref.size
    q = np.zeros(n)
    u = np.zeros(n)
    y = np.zeros(n)
    qq, vv, zz = 0.0, 0.0, 0.0
    for k in range(n):
        q[k] = qq
        r = qq
        if step > 0:
            r = np.round(qq / step) * step
        y[k] = r + noise[k]
        dy = (y[k] - y[k - 1]) / dt if k > 0 else 0.0
        uk = kp * (ref[k] - y[k]) - kd * dy
        u[k] = min(max(uk, -limit), limit)
        qq, vv, zz = _advance(qq, vv, zz, u[k], dt, J, s0, fc, fv, off)
    return q, u, y


@dataclass(frozen=True)
class Truth:
    """A joint's true parameters: J [kg m² or kg], σ0 [N m/rad or N/m], fc, fv, offset."""

    inertia: float
    sigma0: float
    fc: float
    fv: float
    offset: float

    def as_dict(self) -> dict[str, float]:
        return dict(inertia=self.inertia, sigma0=self.sigma0, fc=self.fc, fv=self.fv, offset=self.offset)


def read(q: np.ndarray, step: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    """Encoder readings: rounded to ``step`` (if > 0), plus white noise of std ``noise``."""
    y = np.round(q / step) * step if step > 0 else q.copy()
    return y + noise * rng.standard_normal(q.size) if noise > 0 else y


def simulate_open_loop(truth: Truth, u: np.ndarray, dt: float) -> np.ndarray:
    """True positions at the samples under the held inputs u (from rest, z = 0)."""
    q, _ = _open_loop(np.asarray(u, float), dt, truth.inertia, truth.sigma0, truth.fc, truth.fv, truth.offset)
    return q


def simulate_pd(truth: Truth, ref, dt, kp, kd, step, noise, rng, limit=np.inf):
    """(true q, applied u, readings y) of a PD loop on the readings tracking ``ref``."""
    nz = noise * rng.standard_normal(ref.size) if noise > 0 else np.zeros(ref.size)
    return _pd_loop(
        np.asarray(ref, float),
        nz,
        dt,
        kp,
        kd,
        truth.inertia,
        truth.sigma0,
        truth.fc,
        truth.fv,
        truth.offset,
        step,
        float(limit),
    )


# --- LuGre, with an asymmetric Coulomb level (Canudas de Wit et al., IEEE TAC 40(3), 1995) ---
#     g(v) = fc± + (fs − fc±) exp(−(v/vs)²),  ż = v − σ0 |v| z / g(v),  f = σ0 z + σ1 ż + σ2 v
#     J q̈ = u − f − offset;  fc± = fcp for v ≥ 0, fcn for v < 0.


@numba.njit(cache=True)
def _lg_rate(v, z, u, J, s0, s1, s2, fcp, fcn, fs, vs, off):
    fc = fcp if v >= 0 else fcn
    g = fc + (fs - fc) * math.exp(-((v / vs) ** 2))
    zd = v - s0 * abs(v) / g * z
    acc = (u - s0 * z - s1 * zd - s2 * v - off) / J
    return v, acc, zd


@numba.njit(cache=True)
def _lg_advance(q, v, z, u, dt, J, s0, s1, s2, fcp, fcn, fs, vs, off):
    gmin = min(fcp, fcn, fs)
    vmax = abs(v) + dt * (abs(u) + abs(s0 * z) + abs(s2 * v) + abs(off) + s1 * abs(v)) / J
    lam = s0 / gmin * vmax
    stiff = lam + math.sqrt(s0 / J) + (s2 + s1) / J + s1 * lam / J * dt
    n = max(4, int(math.ceil(dt * stiff / 0.05)))
    h = dt / n
    for _ in range(n):
        a1, b1, c1 = _lg_rate(v, z, u, J, s0, s1, s2, fcp, fcn, fs, vs, off)
        a2, b2, c2 = _lg_rate(v + 0.5 * h * b1, z + 0.5 * h * c1, u, J, s0, s1, s2, fcp, fcn, fs, vs, off)
        a3, b3, c3 = _lg_rate(v + 0.5 * h * b2, z + 0.5 * h * c2, u, J, s0, s1, s2, fcp, fcn, fs, vs, off)
        a4, b4, c4 = _lg_rate(v + h * b3, z + h * c3, u, J, s0, s1, s2, fcp, fcn, fs, vs, off)
        q += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        v += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        z += h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
    return q, v, z


@numba.njit(cache=True)
def _lg_open_loop(u, dt, J, s0, s1, s2, fcp, fcn, fs, vs, off):
    n = u.size
    q = np.zeros(n)
    v = np.zeros(n)
    z = np.zeros(n)
    qq, vv, zz = 0.0, 0.0, 0.0
    for k in range(n):
        q[k], v[k], z[k] = qq, vv, zz
        qq, vv, zz = _lg_advance(qq, vv, zz, u[k], dt, J, s0, s1, s2, fcp, fcn, fs, vs, off)
    return q, v, z


@dataclass(frozen=True)
class LuGreTruth:
    """A joint with LuGre friction: J, σ0, σ1, fv (σ2), fc (fc+), fc_neg (fc−), fs, vs, offset."""

    inertia: float
    sigma0: float
    sigma1: float
    fv: float
    fc: float
    fc_neg: float
    fs: float
    vs: float
    offset: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def simulate_lugre_open_loop(truth: LuGreTruth, u: np.ndarray, dt: float):
    """(q, q̇, z) at the samples under the held inputs u, from rest (z = 0)."""
    t = truth
    return _lg_open_loop(
        np.asarray(u, float), dt, t.inertia, t.sigma0, t.sigma1, t.fv, t.fc, t.fc_neg, t.fs, t.vs, t.offset
    )


def excitation(shape: str, truth_guess: Truth, duration: float, dt: float, rng: np.random.Generator):
    """An open-loop input of ``shape`` scaled from a user's rough guess of the parameters.

    Every shape starts with a presliding phase (a slow sinusoid at 0.3 and 0.6 of the guessed
    Coulomb level) and then slides: 'sines' at two amplitudes, 'chirp' over a decade of
    frequency, 'steps' of random level and sign, 'multisine' random-phase over 0.2-3 Hz,
    always around a few times the guessed fc and with a slow drift-cancelling term.
    """
    t = np.arange(int(round(duration / dt))) * dt
    fc = truth_guess.fc
    pre = 0.25 * duration
    u = np.zeros_like(t)
    m = t < pre
    u[m] = fc * np.where(t[m] < pre / 2, 0.3, 0.6) * np.sin(2 * np.pi * 2.0 / pre * t[m]) ** 1
    s = ~m
    tau = t[s] - pre
    T = duration - pre
    if shape == "sines":
        amp = np.where(tau < T / 2, 1.6, 3.0) * fc
        u[s] = amp * np.sin(2 * np.pi * 1.0 * tau)
    elif shape == "chirp":
        f0, f1 = 0.3, 3.0
        phase = 2 * np.pi * f0 * T / np.log(f1 / f0) * (np.exp(tau / T * np.log(f1 / f0)) - 1)
        u[s] = 2.5 * fc * np.sin(phase)
    elif shape == "steps":
        n_steps = max(4, int(T / 0.4))
        levels = rng.uniform(1.3, 3.0, n_steps) * fc * np.tile([1.0, -1.0], n_steps)[:n_steps]
        idx = np.minimum((tau / T * n_steps).astype(int), n_steps - 1)
        u[s] = levels[idx]
    elif shape == "multisine":
        freqs = np.linspace(0.2, 3.0, 12)
        ph = rng.uniform(0, 2 * np.pi, freqs.size)
        x = np.sum(np.sin(2 * np.pi * freqs[:, None] * tau[None, :] + ph[:, None]), axis=0)
        u[s] = 2.8 * fc * x / np.abs(x).max()
    else:
        raise ValueError(shape)
    ramp = np.clip((t - pre) * 2.0, 0, 1)
    u[s] *= ramp[s]
    return t, u


SHAPES = ("sines", "chirp", "trapezoid", "multisine")
"""Shapes of the velocity a drawn log is driven along (by a feedforward from rough guesses)."""


@dataclass(frozen=True)
class Case:
    """One drawn identification case: the truth, the sampling, the readings and the input."""

    kind: str
    truth: Truth
    dt: float
    step: float
    noise: float
    shape: str
    t: np.ndarray
    u: np.ndarray
    q_true: np.ndarray
    y: np.ndarray

    @property
    def shows_presliding(self) -> bool:
        """The presliding displacement fc/σ0 spans at least 5 reading resolutions."""
        return self.truth.fc / self.truth.sigma0 >= 5 * max(self.step, self.noise)

    def describe(self) -> str:
        t = self.truth
        return (
            f"{self.kind} J={t.inertia:.3g} sigma0={t.sigma0:.3g} fc={t.fc:.3g} fv={t.fv:.3g} off={t.offset:.3g} "
            f"{1 / self.dt:.0f} Hz step={self.step:.3g} noise={self.noise:.3g} {self.shape}"
        )


def _loguniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def draw_case(rng: np.random.Generator, duration: float = 4.0) -> Case:
    """A random log over the ranges users have (two decades in J, σ0, fc and fv; 0.5-5 kHz;
    quantised readings with or without 0.1-3 steps of white noise; rotary or prismatic).

    The input is a presliding phase (torque sinusoids at 0.3 and 0.6 of a guessed fc), then a
    feedforward J a + fv v + fc sign(v) along a velocity of the drawn shape, computed from guesses
    off the truth by a factor of up to 1.4 either way (fc only guessed high, so that the axis
    slides: as a user who knows the axis roughly).
    """
    kind = "rotary" if rng.uniform() < 0.5 else "prismatic"
    if kind == "rotary":
        truth = Truth(
            _loguniform(rng, 3e-3, 3e-1),
            _loguniform(rng, 3e2, 3e4),
            _loguniform(rng, 0.05, 5.0),
            _loguniform(rng, 0.01, 1.0),
            0.0,
        )
        step = 2 * np.pi / 2 ** int(rng.integers(14, 21))
        vamp = _loguniform(rng, 0.5, 5.0)
    else:
        truth = Truth(
            _loguniform(rng, 1.0, 100.0),
            _loguniform(rng, 1e5, 1e7),
            _loguniform(rng, 2.0, 200.0),
            _loguniform(rng, 2.0, 200.0),
            0.0,
        )
        step = _loguniform(rng, 1e-7, 1e-5)
        vamp = _loguniform(rng, 0.02, 0.3)
    truth = Truth(truth.inertia, truth.sigma0, truth.fc, truth.fv, float(rng.uniform(-0.1, 0.1)) * truth.fc)
    dt = 1.0 / _loguniform(rng, 500.0, 5000.0)
    noise = 0.0 if rng.uniform() < 0.4 else float(rng.uniform(0.1, 3.0)) * step
    shape = SHAPES[int(rng.integers(len(SHAPES)))]
    g = [float(np.exp(rng.uniform(-np.log(1.4), np.log(1.4)))) for _ in range(3)]
    g_slide = float(rng.uniform(1.0, 1.4))  # a user pushes past breakaway: fc guessed high, not low
    t = np.arange(int(round(duration / dt))) * dt
    pre = 0.25 * duration
    u = np.zeros_like(t)
    m = t < pre
    u[m] = g[0] * truth.fc * np.where(t[m] < pre / 2, 0.3, 0.6) * np.sin(2 * np.pi * 2.0 / pre * t[m])
    tau = t[~m] - pre
    T = duration - pre
    if shape == "sines":
        v = np.sin(2 * np.pi * 1.0 * tau) * np.where(tau < T / 2, 0.5, 1.0)
    elif shape == "chirp":
        f0, f1 = 0.3, 2.0
        v = np.sin(2 * np.pi * f0 * T / np.log(f1 / f0) * (np.exp(tau / T * np.log(f1 / f0)) - 1))
    elif shape == "trapezoid":
        period = 1.0
        ph = (tau % period) / period
        v = np.clip(8 * np.minimum(ph, 0.5 - ph), -1, 1) * np.where(ph < 0.5, 1, 0) + np.clip(
            8 * np.minimum(ph - 0.5, 1 - ph), -1, 1
        ) * np.where(ph >= 0.5, -1, 0)
    else:
        freqs = np.linspace(0.3, 2.5, 8)
        ph0 = rng.uniform(0, 2 * np.pi, freqs.size)
        x = np.sum(np.sin(2 * np.pi * freqs[:, None] * tau[None, :] + ph0[:, None]), axis=0)
        v = x / np.abs(x).max()
    v = vamp * v * np.clip(tau * 2.0, 0, 1)
    a = np.gradient(v, dt)
    u[~m] = g[1] * truth.inertia * a + g[2] * truth.fv * v + g_slide * truth.fc * np.tanh(v / (0.05 * vamp))
    q = simulate_open_loop(truth, u, dt)
    y = read(q, step, noise, rng)
    return Case(kind, truth, dt, step, noise, shape, t, u, q, y)


def judge(case: Case, values: dict, std: dict, identifiable: dict) -> dict:
    """The study's verdicts on one fit: relative errors, 3-std coverage, honest flags.

    **Returns:** {"errors": {name: relative error (absolute, in fc units, for the offset)},
    "within": {name: error within the tolerance (5 %; 30 % for σ0; 2 % of fc for the offset)},
    "checked": names held to a tolerance (σ0 only where the log shows presliding), "covered":
    {name: |value − truth| <= 3 std}, "flag_ok": {name: a flagged parameter is in fact off by
    more than its tolerance or unseeable}}.
    """
    truth = case.truth.as_dict()
    tol = {"inertia": 0.05, "fc": 0.05, "fv": 0.05, "sigma0": 0.30, "offset": 0.02}
    errors, within, covered, flag_ok = {}, {}, {}, {}
    for k in values:
        if k == "offset":
            errors[k] = abs(values[k] - truth[k]) / case.truth.fc
        else:
            errors[k] = abs(values[k] / truth[k] - 1)
        within[k] = errors[k] <= tol[k]
        covered[k] = abs(values[k] - truth[k]) <= 3 * std[k]
        if not identifiable.get(k, True):
            unseeable = k == "sigma0" and not case.shows_presliding
            flag_ok[k] = (
                unseeable or not within[k] or std[k] > tol[k] * abs(truth[k] if k != "offset" else case.truth.fc)
            )
    checked = [k for k in values if k != "sigma0" or case.shows_presliding]
    return {"errors": errors, "within": within, "checked": checked, "covered": covered, "flag_ok": flag_ok}
