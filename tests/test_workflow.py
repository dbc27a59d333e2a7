"""The uses connected: the README's workflow block (excite -> twin log -> identify -> tune -> doa ->
simulate), run exactly as written, with each result feeding the next and each rerunnable from its
own file; the configuration file; the compilation cache of the command line."""

import hashlib
import json
import os
import shlex
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from conftest import REPO
from test_readme import blocks

import idapbc_jax as ij
import identification as idn
from idapbc_jax.cli import main
from idapbc_jax.io import config_dict, config_toml, load_config

TRUTH = {"sigma0": 1800.0, "fc": 0.55, "fv": 0.21}  # the README's twin log


def run_lines(lines, cwd, monkeypatch):
    monkeypatch.chdir(cwd)
    for line in lines:
        argv = shlex.split(line)
        assert argv[0] == "idapbc"
        assert main(argv[1:]) == 0, line


@pytest.mark.slow
def test_the_readme_workflow_chains_and_every_step_reruns_from_its_file(tmp_path, monkeypatch, capsys):
    lines = [ln for ln in blocks("bash workflow")[0].splitlines() if ln.strip()]
    run_lines(lines, tmp_path, monkeypatch)
    capsys.readouterr()

    fit = json.loads((tmp_path / "fit" / "result.json").read_text())
    fitted = {k: v["value"] for k, v in fit["params"].items()}
    for k, truth in TRUTH.items():  # recovered from the twin's log (the friction is not the paper's)
        assert abs(fitted[k] / truth - 1) < (0.05 if k == "sigma0" else 0.01), (k, fitted[k])
        assert abs(fitted[k] - truth) < 4 * fit["params"][k]["std"] + 0.002 * truth, k
        assert fit["params"][k]["identifiable"], k
    # the 12 s log holds 11 whole windows of 1 s, and the fit says that the rest is not fitted; 30 + 10
    # iterations are too few for the stopping criterion here, and the fit says so too: it stopped on
    # its cap, and its residuals are still above the reading error (nothing else)
    assert len(fit["warnings"]) == 3, fit["warnings"]
    assert "not fitted" in fit["warnings"][0]
    assert "iteration cap" in fit["warnings"][1] and "times the reading error" in fit["warnings"][2]
    samples = len((tmp_path / "twin_log.csv").read_text().splitlines()) - 1
    w = fit["windows"]
    assert w["count"] == (samples - 1) // w["samples"] and w["dropped_tail_samples"] == (samples - 1) % w["samples"] > 0
    assert idn.FitResult.load(tmp_path / "fit" / "result.json").to_json() == fit  # the file is the result's own
    assert (
        fit["provenance"]["inputs_sha256"]["twin_log.csv"]
        == hashlib.sha256((tmp_path / "twin_log.csv").read_bytes()).hexdigest()
    )
    log_meta = json.loads((tmp_path / "twin_log.meta.json").read_text())
    assert log_meta["config"]["friction"] == TRUTH  # the twin's plant: what identify had to find

    tuned = json.loads((tmp_path / "tuned" / "result.json").read_text())
    assert tuned["config"]["friction"] == pytest.approx(fitted, rel=1e-12)  # tuned for the fitted friction
    assert tuned["gains"]["initial"] == ij.Gains().as_dict()
    gains = tuned["gains"]["tuned"]
    assert gains != tuned["gains"]["initial"]
    assert tuned["cost"]["held_out"]["tuned"] <= tuned["cost"]["held_out"]["initial"]

    doa = json.loads((tmp_path / "doa" / "summary.json").read_text())
    assert doa["config"]["gains"] == pytest.approx(gains, rel=1e-12)
    assert doa["config"]["friction"] == pytest.approx(fitted, rel=1e-12)
    assert doa["converged_in_lyapunov_estimate"] == doa["starts_in_lyapunov_estimate"] > 0
    assert doa["settings"]["gains"] == pytest.approx(gains, rel=1e-12)

    meta = json.loads((tmp_path / "run.meta.json").read_text())
    assert meta["config"]["gains"] == pytest.approx(gains, rel=1e-12)
    assert meta["config"]["friction"] == pytest.approx(fitted, rel=1e-12)
    assert meta["columns"]["q2"] == "rad" and meta["provenance"]["units"]["torque"] == "N m"
    run = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1)
    assert abs(np.degrees(run[-1, 2]) - 180) < 3 and abs(np.degrees(run[-1, 1]) + 90) < 5  # settled upright

    # rerun the last step from its file alone: its recorded command line, and its configuration
    argv = meta["provenance"]["argv"]
    again = argv[: argv.index("--out")] + ["--out", "again.csv"]
    assert main(again) == 0
    assert (tmp_path / "again.csv").read_bytes() == (tmp_path / "run.csv").read_bytes()
    x0 = argv[argv.index("--x0") + 1]
    assert main(["simulate", "--config", "run.meta.json", "--x0", x0, "--duration", "10", "--out", "conf.csv"]) == 0
    assert (tmp_path / "conf.csv").read_bytes() == (tmp_path / "run.csv").read_bytes()
    for folder in ("fit", "tuned", "doa"):
        assert (tmp_path / folder / "summary.png").stat().st_size > 20_000


def test_config_file_round_trip_and_flags_override(tmp_path, capsys):
    path = tmp_path / "rig.toml"
    assert main(["config", "--out", str(path), "--fc", "0.6", "--counts-arm", "0", "--k3", "0.3"]) == 0
    text = path.read_text()
    assert "# N m, Coulomb level" in text and "counts_arm = 0" in text
    doc = tomllib.loads(text)
    assert doc["friction"]["fc"] == 0.6 and doc["gains"]["k3"] == 0.3
    system, exp = load_config(path)
    assert float(system.friction.fc) == 0.6 and exp.counts_arm is None and float(system.gains.k3) == 0.3
    # an edited config drives a run; a flag overrides it
    path.write_text(text.replace("sample_period = 0.0025", "sample_period = 0.005"))
    out = tmp_path / "s.csv"
    assert main(["simulate", "--config", str(path), "--x0", "0,3.0,0,0", "--duration", "0.1", "--out", str(out)]) == 0
    meta = json.loads(out.with_suffix(".meta.json").read_text())
    assert meta["config"]["experiment"]["sample_period"] == 0.005 and meta["config"]["friction"]["fc"] == 0.6
    assert len(np.loadtxt(out, delimiter=",", skiprows=1)) == 20
    argv = ["simulate", "--config", str(path), "--ts", "0.0025", "--x0", "0,3.0,0,0", "--duration", "0.1"]
    assert main([*argv, "--out", str(out)]) == 0
    assert len(np.loadtxt(out, delimiter=",", skiprows=1)) == 40
    assert config_toml().count("[") >= 4
    # a [model_rig] the controller believes: read, and written back into the run's resolved config
    path.write_text(text + "\n[model_rig]\nm2 = 0.35\n")
    system, _ = load_config(path)
    assert float(system.model_rig.m2) == 0.35 and float(system.rig.m2) == ij.Rig().m2
    assert main(["simulate", "--config", str(path), "--x0", "0,3.0,0,0", "--duration", "0.1", "--out", str(out)]) == 0
    meta = json.loads(out.with_suffix(".meta.json").read_text())
    assert meta["config"]["model_rig"]["m2"] == 0.35 and "model_rig" not in config_dict(ij.System(), ij.Experiment())
    # and it changes the run, against the same config without it
    (tmp_path / "matched.toml").write_text(text)
    matched = tmp_path / "m.csv"
    argv = ["simulate", "--config", str(tmp_path / "matched.toml"), "--x0", "0,3.0,0,0", "--duration", "0.1"]
    assert main([*argv, "--out", str(matched)]) == 0
    a, b = (np.loadtxt(f, delimiter=",", skiprows=1) for f in (out, matched))
    assert a.shape == b.shape and np.abs(a - b).max() > 1e-6


@pytest.mark.parametrize(
    "content, words",
    [
        ("[rig]\nl1 = 0.3\n[frobnicate]\n", "unknown table"),
        ("[friction]\nmu = 1\n", "unknown key 'mu' in [friction]"),
        ("[friction]\nfc = -1\n", "fc must be > 0"),
        ("[experiment]\ncounts_arm = 1\n", "counts_arm must be 0 (ideal)"),
        ("[experiment\n", "not valid TOML"),
    ],
)
def test_bad_config_is_one_line_naming_the_key(tmp_path, capsys, content, words):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    rc = main(["simulate", "--config", str(path), "--x0", "0,3,0,0", "--duration", "0.1", "--out", "x.csv"])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err


def test_friction_and_gains_files_are_checked(tmp_path, capsys):
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"kind": "identify", "params": {"fc": {"value": 0.5}}, "fixed": {"fv": 0.1}}))
    rc = main(["simulate", "--friction", str(fit), "--x0", "0,3,0,0", "--duration", "0.1", "--out", "x.csv"])
    err = capsys.readouterr().err
    assert rc == 2 and "a result of idapbc identify without" in err and len(err.splitlines()) == 1, err
    tuned = tmp_path / "tuned.json"
    bad = {"k1": 1.2, "k2": 1.0, "k3": 0.2, "kp": 0.2, "kv": 15}
    tuned.write_text(json.dumps({"result": "tune", "gains": {"initial": ij.Gains().as_dict(), "tuned": bad}}))
    rc = main(["simulate", "--gains", str(tuned), "--x0", "0,3,0,0", "--duration", "0.1", "--out", "x.csv"])
    assert rc == 2 and "(A1)" in capsys.readouterr().err
    # identify's result.json has friction parameters, no tuned gains: refused in one line
    rc = main(["simulate", "--gains", str(fit), "--x0", "0,3,0,0", "--duration", "0.1", "--out", "x.csv"])
    err = capsys.readouterr().err
    assert rc == 2 and "an identify result" in err and len(err.strip().splitlines()) == 1


def test_checks_before_work(tmp_path, capsys):
    rc = main(["simulate", "--x0", "0,3,0,0", "--duration", "1e7", "--out", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "GB" in err and "--duration" in err
    assert not (tmp_path / "x.csv").exists()
    rc = main(["excite", "--duration", "20", "--fc", "10", "--out", str(tmp_path / "p.csv")])
    assert rc == 0 and "cannot make the joint slide" in capsys.readouterr().err
    tune = ["tune", "--horizon", "0.5", "--steps", "1", "--ics", "2", "--test-ics", "4", "--out", str(tmp_path / "t")]
    assert main([*tune, "--box", "q2=-0.7:0.7", "--allow-unstable"]) == 0
    err = capsys.readouterr().err
    assert "shorter than the closed loop's settling" in err and "beyond the interval where Md > 0" in err
    # every start 2 rad off: none can settle in 0.5 s, and a lower cost is not reported as success
    assert main([*tune, "--box", "q1=2:2.5"]) == 3
    err = capsys.readouterr().err
    assert "no held-out start converged" in err and "a lower cost is not a working controller" in err
    assert json.loads((tmp_path / "t" / "result.json").read_text())["stabilised"] is False


@pytest.mark.slow
def test_the_compilation_cache_is_filled_and_changes_no_result(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "IDAPBC_NO_CACHE"}
    env["IDAPBC_CACHE_DIR"] = str(tmp_path / "cache")
    argv = [sys.executable, "-m", "idapbc_jax", "simulate", "--x0", "0,3.0,0,0", "--duration", "0.5"]
    outs = []
    for i in range(2):
        out = tmp_path / f"{i}.csv"
        r = subprocess.run([*argv, "--out", str(out)], env=env, cwd=REPO, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_bytes())
        if i == 0:
            assert any((tmp_path / "cache").iterdir()), "nothing was cached"
    assert outs[0] == outs[1]


def test_a_second_tune_call_loads_the_traced_objective_and_gives_the_same_result(tmp_path):
    """The warm start of #12: with the cache on, the first call keeps the traced objective (a
    jax.export program) beside the compiled code, the second loads it; both give the iterates and
    the tuned gains of a call with the cache off, which traces with plain jax.jit."""
    argv = [sys.executable, "-m", "idapbc_jax", "tune", "--steps", "1", "--ics", "2", "--test-ics", "2"]
    argv += ["--horizon", "1"]
    runs = []
    for i, cached in enumerate((False, True, True)):
        env = {k: v for k, v in os.environ.items() if k != "IDAPBC_NO_CACHE"}
        env["IDAPBC_CACHE_DIR"] = str(tmp_path / "cache")
        if not cached:
            env["IDAPBC_NO_CACHE"] = "1"
        out = tmp_path / f"t{i}"
        r = subprocess.run([*argv, "--out", str(out)], env=env, cwd=REPO, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        history = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3, 4, 5, 6))
        runs.append((history, json.loads((out / "result.json").read_text())["gains"]["tuned"]))
        kept = list((tmp_path / "cache" / "programs").glob("tune-objective-*.jaxexport"))
        assert len(kept) == (0 if i == 0 else 1), kept
    for history, tuned in runs[1:]:
        np.testing.assert_allclose(history, runs[0][0], rtol=1e-12)  # the cost and gains of each iterate
        assert tuned == pytest.approx(runs[0][1], rel=1e-12)
