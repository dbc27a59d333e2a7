"""Gain tuning from the command line: its result files, its options and its bad input."""

import csv
import json
import math

import numpy as np
import pytest
from test_tuning import RIG, SYS

import idapbc_jax as ij
import tuning as tn
from idapbc_jax.cli import main
from idapbc_jax.doa import RandomStarts, initial_states
from idapbc_jax.twin import FilteredDifference


def test_tune_cli_small(tmp_path, capsys):
    argv = ["tune", "--steps", "1", "--ics", "2", "--test-ics", "2", "--horizon", "0.25", "--velocity", "filtered"]
    rc = main([*argv, "--tune-cutoff", "--allow-unstable", "--out", str(tmp_path)])  # 0.25 s: nothing settles
    out, err = capsys.readouterr()
    assert rc == 0, err
    r = json.loads((tmp_path / "result.json").read_text())
    assert set(r["gains"]["initial"]) == set(ij.GAIN_NAMES) and set(r["gains"]["tuned"]) == set(ij.GAIN_NAMES)
    for split in ("train", "held_out"):
        assert {"initial", "tuned"} <= set(r["cost"][split])
    assert all(v > 0 for v in r["margins"]["tuned"].values() if isinstance(v, float))
    # trained on the dithered 5-sub-step twin, evaluated on the exact one: this can fail
    assert r["cost"]["train"]["tuned"] <= r["cost"]["train"]["initial"] * 1.001
    # the tuned gains are judged with their own velocity filter corner
    vc = r["velocity_cutoff"]
    assert vc["initial"] == FilteredDifference().cutoff and vc["tuned"] != vc["initial"]
    assert r["config"]["experiment"]["velocity_estimator"] == "filtered"
    for name in ("history.csv", "cost_history.png", "responses.png", "held_out_costs.png"):
        assert (tmp_path / name).stat().st_size > 100
    assert (tmp_path / "history.csv").read_text().splitlines()[0].startswith("iteration,cost,k1,k2,k3,kp,kv")


@pytest.mark.slow
def test_tune_cli_pareto_front_in_one_vmapped_run(tmp_path, capsys):
    """--pareto accuracy,reach: three weightings tuned together. Each point is admissible, its
    held-out accuracy is cost_report's (effort weight 0) and its reach certified_reach's for its
    gains; more weight on reach gives more reach; each point's training cost falls; the dominance
    verdict follows from the values."""
    from idapbc_jax.certificate import certified_reach

    argv = ["tune", "--pareto", "accuracy,reach", "--points", "3", "--steps", "2", "--ics", "2", "--test-ics", "2"]
    assert main([*argv, "--horizon", "1.0", "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "pareto.json").read_text())
    front = r["pareto"]
    assert len(front["points"]) == 3 and (tmp_path / "pareto.png").stat().st_size > 10_000
    exp = ij.Experiment()
    seed = tn.stream_seed(0, "held_out_starts")
    test = initial_states(SYS, RandomStarts(tn.TRAINING_RANGES, n=2, seed=seed, relative=True).points(exp))
    n = ij.sample_count(1.0, exp.sample_period)
    for pt in front["points"]:
        assert sum(pt["weights"].values()) == pytest.approx(1.0)
        g = ij.Gains(**pt["gains"])
        assert tn.satisfies(RIG, g, tn.GainConstraints())
        acc = tn.cost_report(SYS.replace(gains=g), exp, test, n, tn.CostWeights(u=0.0))["mean_cost"]
        assert pt["accuracy"] == pytest.approx(acc, rel=1e-9)
        assert pt["reach"] == pytest.approx(float(certified_reach(SYS.replace(gains=g), exp).area), rel=1e-9)
    # mostly accuracy, mostly reach: more reach; every point lowered its own scalarised training
    # cost (after 2 Adam steps, sign-like, accuracy need not order the points: measured, it does not)
    first, last = front["points"][0], front["points"][-1]
    assert last["reach"] > first["reach"]
    assert np.all(np.array(front["history"][-1]) < np.array(front["history"][0]))
    init = front["initial"]
    beats = [
        i for i, pt in enumerate(front["points"]) if pt["accuracy"] <= init["accuracy"] and pt["reach"] >= init["reach"]
    ]
    assert front["dominating_points"] == beats and front["initial_dominated"] == bool(beats)
    assert "Table I gains dominated" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["tune", "--fix", "k9", "--out", "o"], "unknown gain"),
        (["tune", "--box", "q1=1:0", "--out", "o"], "LO <= HI"),
        (["tune", "--box", "q1=0:1:3", "--out", "o"], "needs 2 values"),
        (["tune", "--steps", "0", "--out", "o"], "whole number"),
        (["tune", "--pareto", "accuracy", "--out", "o"], "2 or 3 objectives"),
        (["tune", "--pareto", "accuracy,speed", "--out", "o"], "unknown objective"),
        (["tune", "--pareto", "accuracy,reach", "--robust", "--out", "o"], "does not combine with --robust"),
        (["tune", "--robust", "--spread", "0", "--out", "o"], "needs a --spread, a --rig-spread"),
        (["tune", "--draw-noise", "1e-3", "--out", "o"], "add --robust"),
        (["tune", "--sampled-reach-weight", "1", "--mode", "continuous", "--out", "o"], "needs the sampled twin"),
        (["tune", "--pareto", "accuracy,reach", "--sampled-reach-weight", "1", "--out", "o"], "does not combine"),
        (["tune", "--robust", "--draw-jitter", "1.5", "--out", "o"], "fraction in [0, 1)"),
        (
            ["tune", "--robust", "--draw-noise", "1e-3", "--noise-arm", "2e-3", "--out", "o"],
            "below the experiment's own",
        ),
        (["tune", "--aggregate", "cvar", "--cvar-alpha", "2", "--out", "o"], "alpha must be in (0, 1]"),
        (["tune", "--tune-cutoff", "--out", "o"], "tune_cutoff needs the sampled twin with the 'filtered'"),
        (["tune", "--robust", "--spread", "1.5", "--out", "o"], "must be in [0, 1)"),
        (["tune", "--friction", "negative.toml", "--out", "o"], "Dahl.fc must be > 0"),
        (["tune", "--gains", "fit.json", "--out", "o"], "an identify result"),
    ],
)
def test_tune_cli_bad_input(argv, words, capsys, tmp_path, monkeypatch):
    """Each refused in one line, and before the output folder is made."""
    monkeypatch.chdir(tmp_path)
    fit = {"params": {k: {"value": v} for k, v in (("sigma0", 2000.0), ("fc", -0.5), ("fv", 0.1))}}
    (tmp_path / "negative.toml").write_text("[friction]\nsigma0 = 2000.0\nfc = -0.5\nfv = 0.1\n")
    (tmp_path / "fit.json").write_text(json.dumps({**fit, "provenance": {"command": "identify"}}))
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc != 0 and words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_tune_cli_robust_worst_case_continuous_with_halfwidth(tmp_path, capsys):
    """The options no other test runs: --robust --aggregate max, --mode continuous, --halfwidth,
    --rig-spread, --reach-weight. The reach term makes the certified (q2, q̇2) area of L_V(c*) grow
    from the paper's gains, iteration by iteration in history.csv; result.json's certified level is
    lyapunov_estimate's for each gain set."""
    from idapbc_jax.certificate import lyapunov_estimate

    argv = ["tune", "--steps", "2", "--ics", "2", "--test-ics", "2", "--horizon", "0.5", "--robust", "--draws", "3"]
    argv += ["--rig-spread", "0.1", "--reach-weight", "2"]
    argv += ["--aggregate", "max", "--mode", "continuous", "--halfwidth", "25deg", "--allow-unstable"]
    argv += ["--out", str(tmp_path)]
    assert main(argv) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "result.json").read_text())
    assert r["settings"]["robustness"]["aggregate"] == "max" and r["settings"]["objective"]["mode"] == "continuous"
    assert r["settings"]["constraints"]["halfwidth"] == pytest.approx(math.radians(25))
    tuned = ij.Gains(**r["gains"]["tuned"])
    assert ij.admissible_q2_halfwidth(RIG, tuned) >= math.radians(25)  # Md > 0 on the asked half-width
    hp = r["cost"]["held_out_plants"]
    assert hp["draws"] == len(hp["tuned"]["per_draw"]) == 8 and hp["spread"]["rig"] == 0.1
    for label in ("initial", "tuned"):
        assert hp[label]["worst"] == pytest.approx(max(hp[label]["per_draw"]))
        assert hp[label]["worst_over_nominal"] == pytest.approx(hp[label]["worst"] / hp[label]["nominal"])
    # the held-out plants are not the training draws (nominal, all -spread, all +spread) ...
    spread = tn.PlantSpread(friction=(0.2,) * 3, rig=0.1, draws=8)
    held = tn.draw_plants(0, SYS, ij.Experiment(), spread, held_out=True)
    np.testing.assert_allclose(hp["friction"]["fc"], np.asarray(held.frictions.fc), rtol=1e-12)
    np.testing.assert_allclose(hp["rig"]["m2"], np.asarray(held.rigs.m2), rtol=1e-12)
    assert not np.isclose(np.asarray(hp["friction"]["fc"])[:, None], [0.745, 0.745 * 0.8, 0.745 * 1.2]).any()
    # ... and each is a plant other than the nominal: the initial gains' costs differ from draw to draw
    assert np.ptp(hp["initial"]["per_draw"]) > 1e-6
    out = capsys.readouterr().out
    assert "held-out cost over 8 plants not trained on" in out and "certified L_V(c*)" in out
    c = r["certified"]
    for label in ("initial", "tuned"):
        est = lyapunov_estimate(ij.System(gains=ij.Gains(**r["gains"][label])), ij.Experiment())
        assert c[label]["level"] == pytest.approx(est.level, rel=1e-9)
    with open(tmp_path / "history.csv") as f:
        areas = [float(row["certified_area"]) for row in csv.DictReader(f)]
    assert areas[0] == pytest.approx(c["initial"]["area"]) and r["settings"]["objective"]["reach_weight"] == 2.0


def test_tune_cli_robust_over_sensor_noise_and_jitter(tmp_path, capsys):
    """--robust --draw-noise --draw-jitter (the friction and rig nominal): training runs over the
    drawn sensors, and the 8 held-out draws are new levels with a noise of their own; each held-out
    cost is that of a rollout of its experiment by hand (ideal encoders, so no rounding amplifies
    the order of XLA's sums), and every draw moves the cost of the Table I gains."""
    argv = ["tune", "--steps", "1", "--ics", "2", "--test-ics", "3", "--horizon", "1", "--robust", "--spread", "0"]
    argv += ["--draw-noise", "3e-4,6e-4", "--draw-jitter", "0.2", "--counts-arm", "0", "--counts-pendulum", "0"]
    argv += ["--w-failure", "0"]  # 1 s: the accuracy and effort terms, which the noise raises
    assert main([*argv, "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "result.json").read_text())
    spread = r["settings"]["robustness"]["spread"]
    assert spread["noise"] == [3e-4, 6e-4] and spread["jitter"] == 0.2 and spread["friction"] is None
    assert any("--horizon 1 s is shorter" in w for w in r["warnings"])  # in the file as on stderr
    hp = r["cost"]["held_out_plants"]
    lv = np.array([hp["sensors"][k] for k in ("noise_arm", "noise_pendulum", "sample_jitter")]).T
    assert lv.shape == (8, 3) and np.all(lv >= 0) and np.all(lv <= [3e-4, 6e-4, 0.2])
    assert not np.isclose(lv, [3e-4, 6e-4, 0.2]).all(axis=1).any()  # not the training's heavy corner
    seeds = r["provenance"]["seeds"]
    assert seeds["seed"] == 0 and {"plant_sensors", "noise", "held_out_sensors", "held_out_noise"} <= set(
        seeds["streams"]
    )
    exp = ij.Experiment(counts_arm=None, counts_pendulum=None)
    seed = tn.stream_seed(0, "held_out_starts")
    test = initial_states(SYS, RandomStarts(tn.TRAINING_RANGES, n=3, seed=seed, relative=True).points(exp))
    for i in (0, 5):
        e = exp.replace(noise_arm=lv[i, 0], noise_pendulum=lv[i, 1], sample_jitter=lv[i, 2])
        w = tn.CostWeights(failure=0.0)
        by_hand = tn.cost_report(SYS, e, test, 400, w, key=tn.stream_key(0, "held_out_noise"))["mean_cost"]
        assert hp["initial"]["per_draw"][i] == pytest.approx(by_hand, rel=1e-8)
    # every draw moves the cost (either way: a little noise dithers the friction, and lowers it here)
    assert np.abs(np.array(hp["initial"]["per_draw"]) / hp["initial"]["nominal"] - 1).min() > 1e-3
    assert "held-out cost over 8 plants not trained on" in capsys.readouterr().out


def test_tune_cli_sampled_reach_term_and_its_held_out_sweep(tmp_path, capsys):
    """--sampled-reach-weight: history.csv carries the smooth reach S of every iterate, the first
    the library's sampled_reach at the initial gains on the training twin (5 sub-steps, dithered
    encoders of the stream reach_dither, reach starts of the stream reach_starts); result.json's
    held-out converged fractions are the DoA sweep's on the starts of the stream
    held_out_reach_starts; the summary prints the smooth fraction tuned for beside them."""
    from idapbc_jax.doa import SweepFidelity, sweep

    argv = ["tune", "--steps", "1", "--ics", "2", "--test-ics", "2", "--horizon", "1", "--w-failure", "0"]
    argv += ["--sampled-reach-weight", "5", "--reach-ics", "4", "--reach-horizon", "1.5", "--reach-test-ics", "16"]
    assert main([*argv, "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "result.json").read_text())
    with open(tmp_path / "history.csv") as f:
        smooth = [float(row["sampled_reach"]) for row in csv.DictReader(f)]
    exp = ij.Experiment()
    box = RandomStarts(tn.REACH_RANGES, n=4, seed=tn.stream_seed(0, "reach_starts"), relative=True)
    reach = initial_states(SYS, box.points(exp))
    train = tn.training_experiment(exp, tn.ObjectiveSettings()).replace(quantization="dither")
    s0, _ = tn.sampled_reach(SYS, train, reach, 600, key=tn.stream_key(0, "reach_dither"))
    assert len(smooth) == 2 and smooth[0] == pytest.approx(float(s0), rel=1e-9) and 0 < smooth[0] < 1
    sr = r["sampled_reach"]
    seed = tn.stream_seed(0, "held_out_reach_starts")
    held = RandomStarts(tn.REACH_RANGES, n=16, seed=seed, relative=True).points(exp)
    for label in ("initial", "tuned"):
        v = sweep(SYS.replace(gains=ij.Gains(**r["gains"][label])), SweepFidelity().apply(exp), held, 8.0)
        assert sr[label]["converged_fraction"] == pytest.approx(float(np.mean(v.converged)))
        lo, hi = sr[label]["ci95"]
        assert lo <= sr[label]["converged_fraction"] <= hi
    assert {"reach_starts", "held_out_reach_starts", "reach_dither"} <= set(r["provenance"]["seeds"]["streams"])
    assert r["settings"]["reach_box"] == {k: list(v) for k, v in tn.REACH_RANGES.items()}
    out = capsys.readouterr().out
    best = smooth[r["best_iteration"]]
    assert "held-out starts of the reach box" in out
    assert f"smooth sampled reach of the training reach starts {100 * smooth[0]:.1f} % -> {100 * best:.1f} %" in out
    assert tn.TuneResult.from_json(tmp_path / "result.json").tuned == ij.Gains(**r["gains"]["tuned"])
