"""Several experiments in one fit: ``identify LOG1 LOG2 ...``, no window spanning two of them, and
``--validate`` on several logs. The logs come from the independent simulator
(tests/independent_joint.py), each experiment from rest, with its encoder zeroed somewhere else."""

import json

import numpy as np
import pytest
from independent_joint import Truth, read, simulate_open_loop

import identification as idn
from idapbc_jax import ParameterError
from idapbc_jax.cli import main
from identification._fit import FitSettings
from identification._problem import WindowedLog
from identification._start import local_velocity

TRUTH = Truth(inertia=0.03, sigma0=3000.0, fc=0.5, fv=0.10, offset=0.0)
START = Truth(inertia=0.03, sigma0=3000.0, fc=0.8, fv=0.25, offset=0.0)  # where the fit starts
DT = 1e-3


def experiments(tmp_path, lengths, seed, prefix):
    """Logs of TRUTH, one per length [samples]: each its own sine pair, and its own zero of the
    encoder (a window spanning two of them would see a jump of radians)."""
    rng = np.random.default_rng(seed)
    paths = []
    for i, n in enumerate(lengths):
        t = np.arange(n) * DT
        f = rng.uniform(1.2, 1.6)  # presliding at 3 Hz, then sliding both ways
        u = np.where(t < 0.3, 0.3 * np.sin(2 * np.pi * 3 * t), rng.uniform(1.1, 1.3) * np.sin(2 * np.pi * f * t))
        q = simulate_open_loop(TRUTH, u, DT) + rng.uniform(-3.0, 3.0)
        path = tmp_path / f"{prefix}{i}.csv"
        idn.save_log_csv(path, t + rng.uniform(0, 100), read(q, 2 * np.pi / 2**18, 0.0, rng)[:, None], u)
        paths.append(path)
    return paths


def test_joined_logs_are_cut_window_by_window_within_each_experiment():
    rng = np.random.default_rng(0)
    lengths = (401, 377, 523)
    logs = [
        idn.Log.from_arrays(np.arange(n) * DT + 5.0 * i, rng.normal(size=n).cumsum(), rng.normal(size=n), f"e{i}")
        for i, n in enumerate(lengths)
    ]
    log = idn.join_logs(logs)
    assert log.breaks == (401, 778) and log.sources == ["e0", "e1", "e2"] and log.source == "e0 + e1 + e2"
    np.testing.assert_allclose(np.diff(log.t), DT, rtol=1e-9)  # one clock, each experiment after the last
    model = idn.JointModel()
    prob = WindowedLog(log, model, ("fc",), model.start_values(logs[0]), FitSettings(window=0.1))
    w = prob.W
    assert w == 100 and prob.nwin == sum((n - 1) // w for n in lengths) == 4 + 3 + 5
    edges = [0, 401, 778, 1301]
    for s in prob.starts:  # every window, its first reading and its W after, inside one experiment
        seg = np.searchsorted(edges, s, side="right") - 1
        assert edges[seg] <= s and s + w < edges[seg + 1], s
    info = prob.window_info()
    assert [e["windows"] for e in info["logs"]] == [4, 3, 5]
    assert info["dropped_tail_samples"] == sum(n - 1 - ((n - 1) // w) * w for n in lengths)
    # the start velocity at an experiment's first sample is that experiment's own, one-sided
    v = local_velocity(log.q, DT, np.array([401]), half=6, breaks=log.breaks)
    np.testing.assert_allclose(v, local_velocity(logs[1].q, DT, np.array([0]), half=6), rtol=1e-12)
    with pytest.raises(idn.LogError, match="sample period"):
        idn.join_logs([logs[0], logs[1]._replace(dt=2 * DT)])


@pytest.mark.slow
def test_identify_fits_several_logs_together_and_validates_on_several(tmp_path, capsys):
    """Three short experiments fitted together recover fc and fv from wrong starts; two more are
    predicted k steps ahead, better than from the start values; the result reruns from itself."""
    fit_logs = experiments(tmp_path, (1300, 1100, 1200), seed=1, prefix="fit")
    val_logs = experiments(tmp_path, (900, 1000), seed=2, prefix="val")
    argv = ["identify", *map(str, fit_logs), "--fit", "fc,fv", "--window", "0.5", "--restarts", "0"]
    argv += ["--set", ",".join(f"{k}={v!r}" for k, v in START.as_dict().items())]
    argv += ["--validate", *map(str, val_logs), "--validate-horizon", "0.3"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 0, capsys.readouterr().err
    out = capsys.readouterr()
    assert "of 3 logs" in out.err and "stays on their windows" in out.err
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    for k in ("fc", "fv"):
        assert r["params"][k]["value"] == pytest.approx(getattr(TRUTH, k), rel=0.02), (k, r["params"][k])
    assert r["objective"] == "windows" and "training_free_run" not in r
    logs = r["windows"]["logs"]
    assert [e["source"] for e in logs] == list(map(str, fit_logs))
    assert [e["windows"] for e in logs] == [(n - 1) // 500 for n in (1300, 1100, 1200)]
    assert r["windows"]["count"] == sum(e["windows"] for e in logs)
    v = r["validation"]
    assert v["steps"] == 300 and v["windows"] == 899 // 300 + 999 // 300
    assert v["improves_on_start"] and v["rms"] < 0.5 * v["start_values"]["rms"], v
    assert "free_run" not in v  # one start per log: no single free run of several logs
    assert set(r["provenance"]["inputs_sha256"]) == set(map(str, fit_logs + val_logs))
    # the result as its own configuration: the same logs, the same fit
    assert main(["identify", "--config", str(tmp_path / "o" / "result.json"), "--out", str(tmp_path / "again")]) == 0
    again = json.loads((tmp_path / "again" / "result.json").read_text())
    for k in ("fc", "fv"):
        assert again["params"][k]["value"] == pytest.approx(r["params"][k]["value"], rel=1e-9)


def test_several_logs_refused_where_they_cannot_be_used(tmp_path, capsys):
    a, b = experiments(tmp_path, (300, 300), seed=3, prefix="e")
    slow = tmp_path / "slow.csv"
    log = idn.load_log(b)
    idn.save_log_csv(slow, 2 * log.t, log.q[:, 0], log.u)
    cases = [
        ([str(a), str(slow)], "sample period"),
        ([str(a), str(b), "--objective", "simulation"], "one whole log"),
        ([str(a), "--validate", str(b), str(slow)], "sample period"),
    ]
    for args, words in cases:
        out = tmp_path / "never"
        assert main(["identify", *args, "--out", str(out)]) == 2, args
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1 and not out.exists(), (args, err)
    with pytest.raises(ParameterError, match="one whole log"):
        idn.fit([idn.load_log(a), idn.load_log(b)], settings=FitSettings(objective="simulation"))
