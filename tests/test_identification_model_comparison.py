"""Friction models compared on a validation log (issue #13 item 6): ``identify --friction-model
lugre,dahl --validate`` on a LuGre joint from the independent simulator (tests/independent_joint.py:
numba RK4 written from the equations, no package code)."""

import json

import numpy as np
import pytest
from independent_joint import LuGreTruth, read, simulate_lugre_open_loop

import identification as idn
from idapbc_jax.cli import main


def _lugre_log(path, truth, duration, seed, shape):
    rng = np.random.default_rng(seed)
    dt = 1e-3
    t = np.arange(int(round(duration / dt))) * dt
    pre = t < 0.2 * duration
    if shape == "sines":
        slide = np.where(t < 0.6 * duration, 1.4, 2.4) * truth.fc * np.sin(2 * np.pi * 0.8 * t)
    else:
        f = np.array([0.4, 0.9, 1.7, 2.6])
        x = np.sum(np.sin(2 * np.pi * f[:, None] * t + rng.uniform(0, 6, (4, 1))), axis=0)
        slide = 2.2 * truth.fc * x / np.abs(x).max()
    u = np.where(pre, 0.4 * truth.fc * np.sin(2 * np.pi * 2.5 * t), slide)
    q, _, _ = simulate_lugre_open_loop(truth, u, dt)
    idn.save_log_csv(path, t, read(q, 2 * np.pi / 2**20, 0.0, rng)[:, None], u)


LUGRE = LuGreTruth(inertia=0.03, sigma0=2500.0, sigma1=1.0, fv=0.15, fc=0.6, fc_neg=0.6, fs=0.9, vs=0.15)
"""A joint with a strong Stribeck dip (fs 1.5 fc), σ1 a tenth of critical damping."""


@pytest.mark.slow
def test_identify_compares_dahl_and_lugre_on_a_validation_log(tmp_path, capsys):
    """``identify --friction-model lugre,dahl --validate``: on a LuGre joint, the LuGre fit finds
    fc, fs and fv within 5 %, its free run of a log it never saw beats Dahl's, and both AIC
    and BIC of that free run choose LuGre. The results are written side by side, the
    comparison in result.json and comparison.json; a LuGre result cannot feed the Dahl plant.
    --fit names the common parameters; LuGre adds its own (σ1, fs, vs)."""
    _lugre_log(tmp_path / "fit.csv", LUGRE, 3.0, 1, "sines")
    _lugre_log(tmp_path / "val.csv", LUGRE, 2.0, 2, "multisine")
    out = tmp_path / "o"
    bad = ["identify", str(tmp_path / "fit.csv"), "--friction-model", "lugre,dahl", "--set", "fc_neg=0.5"]
    assert main([*bad, "--out", str(out)]) == 2  # neither model has fc_neg without --asymmetric
    assert "not a parameter of the lugre or dahl joint model" in capsys.readouterr().err
    argv = ["identify", str(tmp_path / "fit.csv"), "--friction-model", "lugre,dahl"]
    # the suite's time: the windows alone (the output-error stage is tested on its own), capped; the
    # fits still land (measured: fc -1.5 %, fs -0.2 %, fv +1.7 %; 72 s against 132 s with it)
    argv += ["--max-iter", "30", "--gn-iter", "15", "--restarts", "0", "--objective", "windows"]
    argv += ["--validate", str(tmp_path / "val.csv"), "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    r = json.loads((out / "result.json").read_text())
    assert r["friction_model"] == "lugre" and r["asymmetric"] is False
    assert set(r["params"]) == {"sigma0", "fc", "fv", "sigma1", "fs", "vs"}
    assert r["units"]["vs"] == "rad/s or m/s"
    d = json.loads((out / "dahl" / "result.json").read_text())
    assert d["friction_model"] == "dahl" and set(d["params"]) == {"sigma0", "fc", "fv"}
    for k in ("fc", "fs", "fv"):
        assert r["params"][k]["value"] == pytest.approx(getattr(LUGRE, k), rel=0.05), (k, r["params"])
    c = json.loads((out / "comparison.json").read_text())
    assert {k: c[k] for k in r["comparison"]} == r["comparison"] and "provenance" in c
    v = c["validation"]
    assert v["lugre"]["rmse"] < v["dahl"]["rmse"]
    assert v["lugre"]["aic"] < v["dahl"]["aic"] and v["lugre"]["bic"] < v["dahl"]["bic"]
    assert c["best"] == "lugre" and "validation" in c["basis"]
    assert v["lugre"]["k"] == 6 + 2 and v["dahl"]["k"] == 3 + 2
    assert "best by" in printed and "[dahl]" in printed
    assert (out / "comparison.png").stat().st_size > 1000
    sim = ["simulate", "--x0", "0,3.0,0,0", "--duration", "0.1", "--out", str(tmp_path / "s.csv"), "--friction"]
    assert main([*sim, str(out / "result.json")]) == 2  # LuGre cannot feed the Dahl plant
    assert "symmetric Dahl model" in capsys.readouterr().err
    assert main([*sim, str(out / "dahl" / "result.json")]) == 0  # a Dahl result can
