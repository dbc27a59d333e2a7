"""Multiple-shooting fit of the friction (and inertia, offset) through the simulator, and its
uncertainty.

The log is cut into windows of ``window`` seconds. Each window is simulated from its own start
state: the measured position, a velocity and a bristle state z0. Neither of the last two is
measured, so both are free parameters of the window (started from a local quadratic fit of the
positions and from 0.9 of the sliding value sign(v)·fc/σ0; z0 = (fc/σ0)·ζ with ζ free).
The global parameters are log-parametrised (σ0, fc, fv, J stay positive); the offset is free.

The loss is the mean squared simulated-minus-measured position, each joint's residual in units of
its reading resolution (the smallest step in the log: a weighted least squares), minimised with optax's L-BFGS (zoom line search). Stopping criterion: the relative loss
change stays below ``rtol`` (1e-10) for 5 iterations, the gradient's infinity norm falls below
``gtol`` (1e-12), or ``max_iter`` iterations are reached (the result says which). L-BFGS is then
polished by at most ``gn_iter`` Levenberg–Marquardt steps on the residuals (the slow directions,
such as σ0 against the per-window bristle states, converge there in a few steps), which stop when
the sum of squares changes by less than ``rtol`` relatively.

Uncertainty: Gauss–Newton at the optimum, with J the Jacobian of the residuals with respect to
every free parameter (the per-window ones too, so the global standard errors account for them):
Cov(θ) = s² (JᵀJ)⁻¹, s² = SSR/(N − p), and the cluster-robust sandwich
(JᵀJ)⁻¹ (Σ_b g_b g_bᵀ) (JᵀJ)⁻¹ with g_b = J_bᵀ r_b the score of window b; the larger of the two is
reported (within a window the residuals are correlated — model error, quantisation — and the
plain formula then claims far too much precision). Standard errors of positive parameters are value × std of
their logarithm. A parameter is flagged as practically unidentifiable when its relative standard
error exceeds ``max_rel_std`` (30 %), and σ0 also when the presliding displacement fc/σ0 is below
twice the position resolution seen in the log (the encoder cannot see presliding).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from idapbc_jax import sample_count

from ._logs import Log
from ._models import PARAMETERS, POSITIVE, JointModel, Model
from ._start import local_velocity, position_resolution

__all__ = ["FitSettings", "FitResult", "fit", "evaluate_free_run", "fit_quality"]


@dataclass(frozen=True)
class FitSettings:
    window: float = 0.5
    substeps: int = 4
    max_iter: int = 60
    rtol: float = 1e-10
    gtol: float = 1e-12
    max_rel_std: float = 0.3
    gn_iter: int = 10


@dataclass
class FitResult:
    """A fit's outcome: ``model`` carries every parameter at its fitted or fixed value."""

    model: Model
    names: tuple[str, ...]
    values: dict[str, float]
    std: dict[str, float]
    correlation: np.ndarray
    fixed: dict[str, float]
    loss: float
    rms: float
    r2: float
    history: list[float] = field(default_factory=list)
    stopped: str = ""
    warnings: list[str] = field(default_factory=list)
    identifiable: dict[str, bool] = field(default_factory=dict)
    t: np.ndarray | None = None
    q_meas: np.ndarray | None = None
    q_sim: np.ndarray | None = None
    v_sim: np.ndarray | None = None
    friction: np.ndarray | None = None
    seconds: float = 0.0


class _Problem:
    """Everything the residual function needs, prepared once."""

    def __init__(self, log: Log, model: Model, names, start: dict[str, float], settings: FitSettings):
        self.log, self.model, self.names, self.settings = log, model, tuple(names), settings
        self.nj = model.n_joints
        if log.joints != self.nj:
            raise ValueError(
                f"{log.source}: the {model.name} model needs {self.nj} position column(s), the log has {log.joints}"
            )
        W = max(2, sample_count(settings.window, log.dt))
        nwin = (log.t.size - 1) // W
        if nwin < 1:
            raise ValueError(
                f"{log.source}: the log ({log.t[-1] - log.t[0]:.3g} s) is shorter than one window ({settings.window:g} s)"
            )
        self.W, self.nwin = W, nwin
        starts = np.arange(nwin) * W
        self.starts = starts
        self.q0 = jnp.asarray(log.q[starts])
        self.u = jnp.asarray(np.stack([log.u[s : s + W] for s in starts]))
        self.q_meas = jnp.asarray(np.stack([log.q[s + 1 : s + W + 1] for s in starts]))
        # each joint's residual in units of its own reading resolution (weighted least squares)
        res = np.array([position_resolution(log.q[:, j]) for j in range(self.nj)])
        span = np.ptp(log.q, axis=0)
        self.q_scale = jnp.asarray(np.where(res > 0, res, np.maximum(span, 1e-12) * 1e-6))
        self.v0_est = local_velocity(log.q, log.dt, starts)
        self.v_scale = float(max(np.abs(self.v0_est).max(), 1e-6))
        self.start = dict(start)
        self.fixed = {k: v for k, v in start.items() if k not in self.names}
        self.scale = {k: (abs(start["fc"]) if k == "offset" else 1.0) for k in PARAMETERS}

    # θ = [global (n_g)] + [per window: v0/v_scale (nj), ζ (1)]
    def theta0(self) -> jnp.ndarray:
        g = [math.log(self.start[k]) if k in POSITIVE else self.start[k] / self.scale[k] for k in self.names]
        zeta = 0.9 * np.sign(self.v0_est[:, 0])
        w = np.column_stack([self.v0_est / self.v_scale, zeta]).ravel()
        return jnp.asarray(np.concatenate([np.asarray(g, dtype=float), w]))

    def params(self, theta) -> dict:
        p = {k: jnp.asarray(v) for k, v in self.fixed.items()}
        for i, k in enumerate(self.names):
            p[k] = jnp.exp(theta[i]) if k in POSITIVE else theta[i] * self.scale[k]
        return p

    def split(self, theta):
        ng, nj = len(self.names), self.nj
        w = theta[ng:].reshape(self.nwin, nj + 1)
        return self.params(theta), w[:, :nj] * self.v_scale, w[:, nj]

    def model_at(self, theta) -> Model:
        return self.model.with_parameters(**self.params(theta))

    def simulate(self, theta):
        p, v0, zeta = self.split(theta)
        z0 = p["fc"] / p["sigma0"] * zeta
        m = self.model.with_parameters(**p)

        def one(q0, v, z, u):
            return m.simulate_window(m.initial_state(q0, v, z), u, self.log.dt, self.settings.substeps)

        return jax.vmap(one)(self.q0, v0, z0, self.u)

    def residuals(self, theta):
        q_sim, _ = self.simulate(theta)
        return ((q_sim - self.q_meas) / self.q_scale[None, None, :]).ravel()

    def loss(self, theta):
        r = self.residuals(theta)
        return jnp.mean(r**2)


def fit(
    log: Log,
    model: Model | None = None,
    fit_names=("sigma0", "fc", "fv"),
    values: dict[str, float] | None = None,
    settings: FitSettings = FitSettings(),
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit ``fit_names`` of ``model`` (default :class:`JointModel`) to the log (see the module docstring).

    ``values`` holds the starting values of the fitted parameters and the fixed values of the
    others; missing entries come from :meth:`Model.start_values` (for the joint, an IDIM-style
    guess from the log; for the Furuta plant, the model's own values, the paper's by default).
    """
    t_start = time.perf_counter()
    if progress is None:

        def progress(msg):
            print(msg, file=sys.stderr, flush=True)

    for k in fit_names:
        if k not in PARAMETERS:
            raise ValueError(f"unknown parameter {k!r} to fit; choose from {', '.join(PARAMETERS)}")
    if len(set(fit_names)) != len(fit_names) or not fit_names:
        raise ValueError("name each parameter to fit once, and at least one")
    model = JointModel() if model is None else model
    start = {**model.start_values(log), **(values or {})}
    for k in POSITIVE:
        if not start[k] > 0:
            raise ValueError(f"{k} must be > 0, got {start[k]}")
    prob = _Problem(log, model, fit_names, start, settings)
    theta = prob.theta0()
    loss_fn = jax.jit(prob.loss)
    opt = optax.lbfgs()
    vag = optax.value_and_grad_from_state(prob.loss)

    @jax.jit
    def step(theta, state):
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counters and floats
            value, grad = vag(theta, state=state)
            updates, state = opt.update(grad, state, theta, value=value, grad=grad, value_fn=prob.loss)
            return optax.apply_updates(theta, updates), state, value, grad

    with jax.numpy_dtype_promotion("standard"):
        state = opt.init(theta)
    history: list[float] = []
    stopped = "max_iter"
    calm = 0
    t_loop = time.perf_counter()
    for it in range(settings.max_iter):
        if it == 1:  # the first step compiled; time the rest
            t_loop = time.perf_counter()
        theta, state, value, grad = step(theta, state)
        value = float(value)
        if not math.isfinite(value):
            raise FloatingPointError("the fit diverged (non-finite loss); try other starting values (--set)")
        history.append(value)
        gmax = float(jnp.max(jnp.abs(grad)))
        if it % 10 == 0:
            per = (time.perf_counter() - t_loop) / it if it else 0.0
            left = f", at most ~{per * (settings.max_iter - it - 1):.0f} s left" if it else ""
            progress(f"iter {it:4d}/{settings.max_iter}  loss {value:.6e}  |grad| {gmax:.2e}{left}")
        if len(history) > 1 and abs(history[-2] - value) <= settings.rtol * max(abs(value), 1e-300):
            calm += 1
        else:
            calm = 0
        if calm >= 5:
            stopped = "rtol"
            break
        if gmax < settings.gtol:
            stopped = "gtol"
            break
    progress(f"L-BFGS stopped ({stopped}) after {len(history)} iterations, loss {history[-1]:.6e}")
    theta, gn_steps = _levenberg_marquardt(prob, theta, history, settings, progress)
    if gn_steps:
        stopped = f"{stopped}+gauss-newton({gn_steps})"
    final = float(loss_fn(theta))
    history.append(final)
    progress(f"final loss {final:.6e}")
    return _summarise(prob, theta, history, stopped, t_start)


def _levenberg_marquardt(prob: _Problem, theta, history, settings: FitSettings, progress):
    """Polish with Levenberg–Marquardt steps on the residuals (the same Jacobian as the
    uncertainty); stops when the sum of squares changes by less than rtol relatively."""
    if settings.gn_iter <= 0:
        return theta, 0
    res_fn = jax.jit(prob.residuals)
    jac_fn = jax.jit(jax.jacfwd(prob.residuals))
    r = np.asarray(res_fn(theta))
    ssr = float(r @ r)
    mu = 1e-3
    steps = 0
    for _ in range(settings.gn_iter):
        J = np.asarray(jac_fn(theta))
        A = J.T @ J
        g = J.T @ r
        improved = False
        for _ in range(12):
            try:
                delta = np.linalg.solve(A + mu * np.diag(np.diag(A) + 1e-30), -g)
            except np.linalg.LinAlgError:
                mu *= 10
                continue
            cand = theta + jnp.asarray(delta)
            rc = np.asarray(res_fn(cand))
            sc = float(rc @ rc)
            if np.isfinite(sc) and sc < ssr:
                improved = True
                break
            mu *= 4
        if not improved:
            break
        steps += 1
        change = (ssr - sc) / ssr
        theta, r, ssr, mu = cand, rc, sc, max(mu / 3, 1e-12)
        history.append(ssr / r.size)
        progress(f"gauss-newton {steps}: loss {ssr / r.size:.6e}")
        if change < settings.rtol:
            break
    return theta, steps


def _summarise(prob: _Problem, theta, history, stopped, t_start) -> FitResult:
    names = prob.names
    ng = len(names)
    r = np.asarray(prob.residuals(theta))
    J = np.asarray(jax.jacfwd(prob.residuals)(theta))
    N, p = J.shape
    ssr = float(r @ r)
    s2 = ssr / max(N - p, 1)
    JtJ = J.T @ J
    try:
        cov = s2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        cov = s2 * np.linalg.pinv(JtJ)
    # cluster-robust (sandwich) covariance, windows as clusters: the residuals of a window are
    # correlated (model error, quantisation), which the plain Gauss-Newton s²(JᵀJ)⁻¹ ignores
    nb = prob.nwin
    scores = np.einsum("bkp,bk->bp", J.reshape(nb, -1, p), r.reshape(nb, -1))
    try:
        a_inv = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        a_inv = np.linalg.pinv(JtJ)
    cov_s = a_inv @ (scores.T @ scores) @ a_inv * (nb / max(nb - 1, 1))
    var = np.maximum(np.clip(np.diag(cov[:ng, :ng]), 0, None), np.clip(np.diag(cov_s[:ng, :ng]), 0, None))
    sd_s = np.sqrt(np.clip(np.diag(cov_s[:ng, :ng]), 0, None))
    cov_g = (
        cov_s[:ng, :ng]
        / np.where(np.outer(sd_s, sd_s) > 0, np.outer(sd_s, sd_s), 1.0)
        * np.outer(np.sqrt(var), np.sqrt(var))
    )
    sd = np.sqrt(np.clip(np.diag(cov_g), 0, None))
    params = prob.params(theta)
    values = {k: float(params[k]) for k in names}
    std = {}
    for i, k in enumerate(names):
        std[k] = float(values[k] * sd[i]) if k in POSITIVE else float(sd[i] * prob.scale[k])
    denom = np.outer(sd, sd)
    corr = np.where(denom > 0, cov_g / np.where(denom > 0, denom, 1.0), 0.0)
    warnings, ident = [], {}
    for k in names:
        rel = abs(std[k] / values[k]) if values[k] != 0 else math.inf
        ok = k == "offset" or rel <= prob.settings.max_rel_std
        if not ok:
            warnings.append(
                f"{k} is practically unidentifiable from this log: relative standard error {100 * rel:.0f} %"
            )
        ident[k] = ok
    if "sigma0" in names:
        res = position_resolution(prob.log.q[:, 0])
        disp = params["fc"] / params["sigma0"]
        if res > 0 and float(disp) < 2 * res:
            if ident.get("sigma0", True):
                warnings.append(
                    f"sigma0 is not identifiable: the presliding displacement fc/sigma0 = {float(disp):.3g} is below "
                    f"twice the position resolution {res:.3g} of the log (the encoder cannot see presliding)"
                )
            ident["sigma0"] = False
    q_sim, xs = prob.simulate(theta)
    q_sim = np.asarray(q_sim)
    qm = np.asarray(prob.q_meas)
    rms, r2 = fit_quality(q_sim, qm)
    fitted = prob.model_at(theta)
    v_sim, _ = fitted.velocity_and_bristle(xs)
    t = np.stack([prob.log.t[s + 1 : s + prob.W + 1] for s in prob.starts])
    return FitResult(
        model=fitted,
        names=names,
        values=values,
        std=std,
        correlation=corr,
        fixed={k: float(v) for k, v in prob.fixed.items()},
        loss=float(history[-1]),
        rms=rms,
        r2=r2,
        history=history,
        stopped=stopped,
        warnings=warnings,
        identifiable=ident,
        t=t,
        q_meas=qm,
        q_sim=q_sim,
        v_sim=np.asarray(v_sim),
        friction=np.asarray(fitted.friction_force(xs)),
        seconds=time.perf_counter() - t_start,
    )


def fit_quality(q_sim: np.ndarray, q_meas: np.ndarray) -> tuple[float, float]:
    """(RMS error, R²) of simulated against measured positions (..., n_joints), R² about the mean."""
    err = float(np.sum((q_sim - q_meas) ** 2))
    sst = float(np.sum((q_meas - q_meas.reshape(-1, q_meas.shape[-1]).mean(axis=0)) ** 2))
    return float(np.sqrt(err / q_sim.size)), 1.0 - err / sst if sst > 0 else float("nan")


def evaluate_free_run(result: FitResult, log: Log, settings: FitSettings = FitSettings()) -> dict:
    """RMS error and R² on another log: windows started from measured states (position, local
    quadratic velocity, sliding bristle state), nothing fitted to it."""
    prob = _Problem(log, result.model, (), result.model.parameters(), settings)
    theta = prob.theta0()
    q_sim, _ = jax.jit(prob.simulate)(theta)
    q_sim = np.asarray(q_sim)
    qm = np.asarray(prob.q_meas)
    rms, r2 = fit_quality(q_sim, qm)
    return {
        "loss": float(np.mean(((q_sim - qm) / np.asarray(prob.q_scale)) ** 2)),
        "rms": rms,
        "r2": r2,
        "windows": prob.nwin,
        "source": log.source,
    }
