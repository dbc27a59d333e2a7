"""Friction models beyond symmetric Dahl (issue #13 item 6): LuGre (σ0, σ1, σ2 = fv, a Stribeck
curve fc, fs, vs), an asymmetric Coulomb level (fc+ = fc, fc− = fc_neg) for both, and their
comparison by free-run RMSE and AIC/BIC on a validation log.

Logs come from the independent simulator (tests/independent_joint.py: numba RK4 written from
the equations, no package code)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from independent_joint import LuGreTruth, read, simulate_lugre_open_loop

import identification as idn
from idapbc_jax.cli import main


def _loguniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _draw_truth(rng) -> LuGreTruth:
    J = _loguniform(rng, 0.005, 0.5)
    s0 = _loguniform(rng, 300.0, 3e4)
    fc = _loguniform(rng, 0.1, 2.0)
    return LuGreTruth(
        inertia=J,
        sigma0=s0,
        sigma1=float(rng.uniform(0.05, 1.0)) * 2 * math.sqrt(s0 * J),
        fv=_loguniform(rng, 0.01, 0.5),
        fc=fc,
        fc_neg=fc * float(rng.uniform(0.7, 1.3)),
        fs=fc * float(rng.uniform(1.05, 1.6)),
        vs=_loguniform(rng, 0.01, 0.5),
        offset=fc * float(rng.uniform(-0.1, 0.1)),
    )


def _model(truth: LuGreTruth, lugre=True, asymmetric=True):
    m = idn.joint_model("lugre" if lugre else "dahl", asymmetric)
    values = {k: v for k, v in truth.as_dict().items() if k in m.parameter_names}
    return m.with_parameters(**values)


@pytest.mark.parametrize("seed", range(4))
def test_lugre_model_matches_the_independent_simulator(seed):
    """Random LuGre joints, asymmetric, parameters over one to two decades: the fitted model's
    simulation of a 2 s multisine agrees with the independent RK4 to 2e-6 of the motion's span."""
    rng = np.random.default_rng(100 + seed)
    truth = _draw_truth(rng)
    dt = 1e-3
    t = np.arange(2000) * dt
    freqs = np.array([0.7, 1.3, 2.9])
    u = 1.2 * truth.fs * np.sum(np.sin(2 * np.pi * freqs[:, None] * t + rng.uniform(0, 6, (3, 1))), axis=0)
    q, v, z = simulate_lugre_open_loop(truth, u, dt)
    m = _model(truth)
    qs, xs = jax.jit(lambda x0, uu: m.simulate_window(x0, uu, dt, 16))(jnp.zeros(3), jnp.asarray(u[:-1]))
    span = float(np.ptp(q))
    assert span > 10 * truth.fs / truth.sigma0  # it slides, not only presliding
    err = float(np.abs(np.asarray(qs)[:, 0] - q[1:]).max())
    assert err < 2e-6 * span, (truth, err, span)
    # the friction it reports is σ0 z + σ1 ż + fv v, from the same state
    fz = np.asarray(m.friction_force(xs))
    g = np.where(v[1:] >= 0, truth.fc, truth.fc_neg)
    g = g + (truth.fs - g) * np.exp(-((v[1:] / truth.vs) ** 2))
    zd = v[1:] - truth.sigma0 * np.abs(v[1:]) / g * z[1:]
    f_ref = truth.sigma0 * z[1:] + truth.sigma1 * zd + truth.fv * v[1:]
    assert np.abs(fz - f_ref).max() < 1e-3 * np.abs(f_ref).max()


def test_lugre_reduces_to_dahl_and_asymmetric_to_symmetric():
    """σ1 = 0 and fs = fc make LuGre the Dahl model; fc_neg = fc makes the asymmetric model the
    symmetric one (to rounding)."""
    dt, u = 1e-3, 1.5 * np.sin(2 * np.pi * np.arange(1500) * 1e-3)
    base = dict(sigma0=2000.0, fc=0.6, fv=0.2, inertia=0.04, offset=0.01)
    ref, _ = idn.JointModel(**base).simulate_window(jnp.zeros(3), jnp.asarray(u), dt, 4)
    lg = idn.LuGreJointModel(**base, sigma1=0.0, fs=0.6, vs=0.1)
    asym = idn.JointModel(**base, fc_neg=0.6, asymmetric=True)
    for m in (lg, asym):
        q, _ = m.simulate_window(jnp.zeros(3), jnp.asarray(u), dt, 4)
        assert float(jnp.abs(q - ref).max()) < 1e-12 * float(jnp.abs(ref).max())
    other, _ = idn.JointModel(**{**base, "fc": 0.5}, fc_neg=0.6, asymmetric=True).simulate_window(
        jnp.zeros(3), jnp.asarray(u), dt, 4
    )
    assert float(jnp.abs(other - ref).max()) > 1e-3  # fc+ moved: the motion moved
    assert lg.parameter_names == idn.PARAMETERS + idn.LUGRE_PARAMETERS
    assert asym.parameter_names == idn.PARAMETERS + idn.ASYMMETRIC_PARAMETERS


def test_asymmetric_dahl_fit_finds_both_coulomb_levels():
    """A Dahl joint with fc+ 0.8 and fc− 0.5 (2^18 counts, 1 kHz, 2.5 s): the asymmetric fit finds
    both within 5 % and J, fv within 5 %, each within 3 standard errors, and explains the log to
    its quantisation (a symmetric model cannot: its steady sliding force is the same both ways)."""
    rng = np.random.default_rng(7)
    # σ1 = 0 and a Stribeck velocity of 1e-9 (its term is exp(−(q̇/vs)²) = 0 at any motion): Dahl
    truth = LuGreTruth(inertia=0.03, sigma0=3000.0, sigma1=0.0, fv=0.15, fc=0.8, fc_neg=0.5, fs=0.8, vs=1e-9)
    dt = 1e-3
    t = np.arange(2500) * dt
    u = np.where(t < 0.5, 0.3 * np.sin(2 * np.pi * 4 * t), 1.6 * np.sin(2 * np.pi * 1.6 * t + 0.3))
    q, _, _ = simulate_lugre_open_loop(truth, u, dt)
    log = idn.Log.from_arrays(t, read(q, 2 * np.pi / 2**18, 0.0, rng), u, source="asymmetric")
    # the windows alone: they find both levels (the output-error stage, tested on its own, doubled the time)
    settings = idn.FitSettings(substeps=4, gn_iter=20, rtol=1e-8, objective="windows")
    names = ("sigma0", "fc", "fc_neg", "fv", "inertia")
    r = idn.fit(log, idn.joint_model("dahl", asymmetric=True), names, settings=settings, progress=print)
    for k in ("fc", "fc_neg", "fv", "inertia"):
        want = getattr(truth, k)
        assert r.values[k] == pytest.approx(want, rel=0.05), (k, r.values, r.warnings)
        assert abs(r.values[k] - want) < 3 * r.std[k] + 1e-3 * want, (k, r.values[k], r.std[k])
    assert r.loss < 3.0 and not any("times the reading error" in w for w in r.warnings), (r.loss, r.warnings)


def test_identify_refuses_friction_models_the_furuta_plant_lacks(tmp_path, capsys):
    idn.save_log_csv(tmp_path / "f.csv", np.arange(10) * 1e-3, np.zeros((10, 2)), np.zeros(10))
    argv = ["identify", str(tmp_path / "f.csv"), "--model", "furuta", "--friction-model", "lugre"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert "for --model joint" in capsys.readouterr().err
    argv = ["identify", str(tmp_path / "f.csv"), "--model", "furuta", "--asymmetric", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert main(["identify", str(tmp_path / "f.csv"), "--set", "fc_neg=1", "--out", str(tmp_path / "o")]) == 2
    assert "not a parameter of the dahl joint model" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "f.csv"), "--fit", "fc,vs", "--out", str(tmp_path / "o")]) == 2
    assert "'vs' is not a parameter" in capsys.readouterr().err


def test_information_criteria_closed_form():
    """AIC and BIC of known residuals against their formulas; a model that halves the SSR with
    one more parameter on 1000 samples is preferred by both."""
    rng = np.random.default_rng(0)
    e = rng.standard_normal(1000)
    ic = idn.information_criteria(e, 3)
    n, ssr = 1000, float(e @ e)
    assert ic["aic"] == pytest.approx(n * math.log(ssr / n) + 6, rel=1e-12)
    assert ic["bic"] == pytest.approx(n * math.log(ssr / n) + 3 * math.log(n), rel=1e-12)
    better = idn.information_criteria(e / math.sqrt(2), 4)
    assert better["aic"] < ic["aic"] and better["bic"] < ic["bic"]
    assert math.isnan(idn.information_criteria(np.zeros(5), 1)["aic"])
