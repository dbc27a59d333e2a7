"""Gains for a rig that is not the paper's: the design in the rig's natural units, checked in its
sampled twin and by an independent one; the tool says where it cannot stabilise a rig, and doa
counts the starts inside L_V(c*) that the sampled loop loses."""

import dataclasses
import json
import math

import numpy as np
import pytest

import idapbc_jax as ij
from benchmarks.design_rigs import case_system, draw_rigs, judge_design
from idapbc_jax.cli import main
from tuning import PAPER_SCALED, DesignSettings, design_gains, natural_units

# the common desktop rig: arm 85 mm / 95 g, pendulum 129 mm / 24 g (rods), friction and torque at its scale
DESKTOP = """[rig]
l1 = 0.085
m1 = 0.095
lc1 = 0.0425
I1 = 5.72e-5
l2 = 0.129
m2 = 0.024
lc2 = 0.0645
I2 = 3.33e-5
[friction]
sigma0 = 7.4
fc = 0.002
fv = 0.0015
[experiment]
sample_period = 0.005
counts_arm = 2048
counts_pendulum = 2048
torque_limit = 0.1
"""


def test_natural_units_carry_the_paper_gains_exactly():
    assert natural_units(ij.Rig()).unscaled(PAPER_SCALED) == ij.Gains()
    # a rig c times heavier in every mass and inertia: a2 and a4 scale by c, tau stays; so do k3, kp, kv
    c = 7.0
    rig = ij.Rig()
    heavy = rig.replace(m1=rig.m1 * c, m2=rig.m2 * c, I1=rig.I1 * c, I2=rig.I2 * c)
    u, uh = natural_units(rig), natural_units(heavy)
    assert uh.time == pytest.approx(u.time, rel=1e-12) and uh.torque == pytest.approx(c * u.torque, rel=1e-12)
    g = uh.unscaled(PAPER_SCALED)
    for k, scale in {"k1": 1, "k2": 1, "k3": c, "kp": c, "kv": c}.items():
        assert float(getattr(g, k)) == pytest.approx(scale * float(getattr(ij.Gains(), k)), rel=1e-9), k


@pytest.mark.slow
def test_design_doa_tune_and_simulate_on_the_desktop_rig(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rig.toml").write_text(DESKTOP)
    assert main(["design", "--config", "rig.toml", "--starts", "24", "--out", "design"]) == 0
    out = capsys.readouterr().out
    d = json.loads((tmp_path / "design" / "result.json").read_text())
    assert d["status"] == "stabilised" and d["kind"] == "design"
    assert ij.admissibility(ij.io.load_config("rig.toml")[0].rig, ij.Gains(**d["gains"]), d["delta"]).ok
    # the doa command the design prints, on more starts than it checked
    doa = out[out.index("idapbc doa ") :].split("\n")[0].split()[1:]
    doa[doa.index("--samples") + 1] = "300"
    assert main([*doa, "--out", "doa"]) == 0
    s = json.loads((tmp_path / "doa" / "summary.json").read_text())
    assert s["fraction_converged"] >= 0.9
    assert s["converged_in_lyapunov_estimate"] + s["certificate_violations"] == s["starts_in_lyapunov_estimate"]
    # tune, from the same config with no gains: it starts from the design, not from the paper's gains
    assert main(["tune", "--config", "rig.toml", "--steps", "2", "--ics", "4", "--test-ics", "8", "--out", "tune"]) == 0
    err = capsys.readouterr().err
    t = json.loads((tmp_path / "tune" / "result.json").read_text())
    assert "designed for the rig" in err and t["settings"]["initial_gains"]["from"] == "design"
    assert t["settings"]["initial_gains"]["design_status"] == "stabilised"
    assert t["gains"]["initial"] == pytest.approx(d["gains"], rel=1e-9) and t["stabilised"]
    assert t["cost"]["held_out"]["initial_converged_fraction"] >= 0.9, t["cost"]["held_out"]
    # and one start of the box in simulate with the tuned gains: upright, no warning
    assert (
        main(
            [
                "simulate",
                "--config",
                "rig.toml",
                "--gains",
                "tune/result.json",
                "--x0",
                "0,3.0,0,0",
                "--duration",
                "6",
                "--out",
                "run.csv",
            ]
        )
        == 0
    )
    assert "warning" not in capsys.readouterr().err
    assert json.loads((tmp_path / "run.meta.json").read_text())["verdict"]["ok"]


@pytest.mark.slow
def test_the_paper_gains_on_the_desktop_rig_fail_and_say_so(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rig.toml").write_text(DESKTOP)
    assert main(["simulate", "--config", "rig.toml", "--x0", "0,3.0,0,0", "--duration", "4", "--out", "run.csv"]) == 0
    assert "idapbc: warning: the pendulum" in capsys.readouterr().err
    assert not json.loads((tmp_path / "run.meta.json").read_text())["verdict"]["ok"]
    argv = ["doa", "--config", "rig.toml", "--samples", "64", "--box", "q2=3.0:3.3", "dq2=-1:1", "--duration", "4"]
    assert main([*argv, "--out", "doa"]) == 0
    err = capsys.readouterr().err
    s = json.loads((tmp_path / "doa" / "summary.json").read_text())
    assert s["certificate_violations"] == s["starts_in_lyapunov_estimate"] - s["converged_in_lyapunov_estimate"]
    if s["certificate_violations"]:
        assert "the estimate certifies the continuous-time loop without saturation" in err
        with np.load(tmp_path / "doa" / "result.npz") as z:
            assert int(z["certificate_violation"].sum()) == s["certificate_violations"]
            np.testing.assert_array_equal(z["certificate_violation"], z["in_lyapunov"] & ~z["converged"])


@pytest.mark.slow
def test_random_rigs_are_stabilised_or_reported(tmp_path):
    """Rigs drawn by code that knows nothing of the package: each design is either stabilised in
    its own twin and then in the independent numba twin too, or says that it is not."""
    settings = DesignSettings(starts=16, factors=(1.0, 0.5, 2.0, 0.25))
    for case in draw_rigs(4, 11):
        system, exp = case_system(case)
        d = design_gains(system.rig, exp, system, settings)
        if d.ok:
            ind, _ = judge_design(case, d, float(exp.qd1), 12)
            assert ind >= 0.8, (case, d.gains, d.adopted, ind)
            if d.adopted is not None:  # the configured loop did not hold the box, and the design says so
                assert d.configured_fraction < settings.required and "the configured loop does not" in d.warnings[0]
                if d.adopted == "gains":  # the wide search's, judged like the others
                    assert d.wide_search is not None and d.wide_search["converged_fraction"] == d.converged_fraction
        else:
            assert d.warnings and "no gains tried stabilise" in d.warnings[0]
            assert d.status in ("partial", "failed") and d.converged_fraction < 1.0
            missed = round((1.0 - d.converged_fraction) * (settings.starts + 4))  # 4 corners
            assert d.fell + d.unsettled == missed and "fell or ran away" in d.warnings[1]


def test_a_design_that_fails_exits_3_and_says_so(tmp_path, capsys, monkeypatch):
    """A rig whose torque limit cannot hold its pendulum: the design runs, says so, and exits 3."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "weak.toml").write_text(DESKTOP.replace("torque_limit = 0.1", "torque_limit = 0.0003"))
    rc = main(["design", "--config", "weak.toml", "--starts", "4", "--required", "0.99", "--out", "d"])
    err = capsys.readouterr().err
    d = json.loads((tmp_path / "d" / "result.json").read_text())
    assert rc == 3 and d["status"] in ("partial", "failed") and "no gains tried stabilise" in err, err
    assert math.isfinite(d["converged_fraction"]) and d["converged_fraction"] < 0.99
    lost = d["not_converged"]  # the pendulum falls: the design says so, not "a limit cycle"
    assert lost["fell"] > lost["did_not_settle"] and "mostly falls" in err, (lost, err)
    assert d["suggestion"]["what"] == "box" and "on a box half as wide" in err  # and tries a smaller box


def test_a_loop_that_falls_from_the_box_is_designed_for_a_smaller_box_that_it_holds():
    """A rig of the random draw that samples slowly for its pendulum (Ts/tau 0.066): most of its
    unconverged starts fall, so the design searches a box half as wide, whose gains hold it; the
    design is then that box (stabilised, and it says that the configured box is not held), and the
    independent numba twin agrees on it."""
    system, exp = case_system(case := draw_rigs(40, 2026)[2])
    d = design_gains(system.rig, exp, system)
    assert d.ok and d.adopted == "box" and d.experiment_settings == {}, (d.status, d.adopted)
    assert d.configured_fraction < 0.9 <= d.converged_fraction
    sg = d.suggestion
    assert sg is not None and sg["what"] == "box" and sg["box_fraction"] == DesignSettings().box_fraction / 2
    assert d.box == {k: tuple(v) for k, v in sg["box"].items()} and d.gains.as_dict() == sg["gains"]
    assert "the configured loop does not stabilise the check box" in d.warnings[0]
    assert "mostly falls" in d.warnings[1] and "so the design holds a box half as wide" in d.warnings[-1]
    kept = design_gains(system.rig, exp, system, DesignSettings(adopt=False, wide_candidates=0))
    assert kept.status == "partial" and kept.fell > kept.unsettled and kept.suggestion == sg
    w, w_small = kept.box["q2"][1] - math.pi, d.box["q2"][1] - math.pi
    assert w_small == pytest.approx(w / 2)
    ind, _ = judge_design(case, d, float(exp.qd1), 12)  # the half box's gains on the half box
    assert ind >= 0.8, ind


def test_a_loop_that_stays_up_unsettled_is_designed_with_the_filtered_estimator():
    """A rig of the random draw (1 024 counts at 2 ms) whose backward-difference loop leaves part
    of the box oscillating: the design filters the velocity estimate at 10/tau, with gains that
    converge from the box, and says so; its result brings the filter with the gains, and the
    filtered loop is checked here in rollouts of the box's corners (not the design's sweep) and
    in the independent numba twin."""
    from tuning import GainDesign
    from tuning._design import SUGGESTED_CUTOFFS_TAU, check_fidelity

    system, exp = case_system(case := draw_rigs(40, 2026)[5])
    d = design_gains(system.rig, exp, system)
    assert d.ok and d.adopted == "filter", (d.status, d.adopted)
    cutoff = SUGGESTED_CUTOFFS_TAU[0] / d.units.time
    assert d.experiment_settings == {"velocity_estimator": "filtered", "velocity_cutoff": pytest.approx(cutoff)}
    assert d.configured_fraction < 0.9 <= d.converged_fraction and d.suggestion["gains"] == d.gains.as_dict()
    assert "stayed up" in d.warnings[1] and "so the design filters the velocity estimate" in d.warnings[-1]
    assert GainDesign.from_json(json.loads(json.dumps(d.to_json()))) == d
    assert d.configured_gains != d.gains  # the configured loop's best, which tune starts from
    filtered = d.apply(exp)
    assert filtered.velocity_estimator.name == "filtered" and float(
        filtered.velocity_estimator.cutoff
    ) == pytest.approx(cutoff)
    twin = check_fidelity(filtered, d.units).apply(filtered)
    sys_f = system.replace(gains=d.gains)
    n = int(round(d.duration / exp.sample_period))
    for q2 in d.box["q2"]:
        for dq2 in d.box["dq2"]:
            x0 = ij.initial_state(sys_f.rig, float(exp.qd1), q2, 0.0, dq2)
            xf = np.asarray(ij.rollout(sys_f, twin, x0, n).x_final)
            dq = np.asarray(ij.velocities(sys_f.rig, xf[:2], xf[2:4]))
            assert abs(xf[0] - float(exp.qd1)) < d.tolerance.angle and abs(xf[1] - math.pi) < d.tolerance.angle
            assert np.abs(dq).max() < d.tolerance.velocity, (q2, dq2, xf, dq)
    ind, _ = judge_design(case, d, float(exp.qd1), 12)
    assert ind >= 0.9, ind


def _adopted_filter_design(**fields):
    """A design that adopted the filtered estimator (63 rad/s), made up: the fields a test needs."""
    from idapbc_jax.doa import Tolerance
    from tuning import GainDesign

    base = dict(
        gains=ij.Gains(kv=6.0),
        scaled={},
        units=natural_units(ij.Rig()),
        delta=0.15,
        box={"q2": (3.0, 3.3), "dq2": (-1.0, 1.0)},
        duration=10.0,
        converged_fraction=0.95,
        status="stabilised",
        tried=(),
        tolerance=Tolerance(),
        adopted="filter",
        experiment_settings={"velocity_estimator": "filtered", "velocity_cutoff": 63.0},
        configured_fraction=0.5,
    )
    return GainDesign(**{**base, **fields})


def test_gains_from_a_design_bring_the_velocity_filter_they_were_designed_for(tmp_path, capsys, monkeypatch):
    """``--gains design/result.json`` of a design that adopted the filtered estimator runs its
    gains with that estimator (and says so), and the provenance records what ran; a flag wins."""
    monkeypatch.chdir(tmp_path)
    d = _adopted_filter_design()
    (tmp_path / "design.json").write_text(json.dumps(d.to_json()))
    argv = ["simulate", "--gains", "design.json", "--x0", "0,175deg,0,0", "--duration", "0.2"]
    assert main([*argv, "--out", "f.csv"]) == 0
    assert "the gains with the settings they were designed for" in capsys.readouterr().err
    conf = json.loads((tmp_path / "f.meta.json").read_text())["config"]
    assert conf["experiment"]["velocity_estimator"] == "filtered" and conf["experiment"]["velocity_cutoff"] == 63.0
    assert conf["gains"]["kv"] == 6.0
    assert main([*argv, "--velocity", "backward", "--out", "b.csv"]) == 0
    assert (
        json.loads((tmp_path / "b.meta.json").read_text())["config"]["experiment"]["velocity_estimator"] == "backward"
    )


def test_tune_starts_from_the_configured_loops_best_where_the_design_needs_the_filter(monkeypatch):
    """Tuning runs the configured experiment: where the rig's design adopted the filtered
    estimator, its initial gains are the configured loop's best candidate, and a warning names
    the settings that would tune the design's own loop."""
    from tuning import _design

    best, other = ij.Gains(kv=5.0), ij.Gains(kv=9.0)
    tried = (
        {"gains": other.as_dict(), "converged_fraction": 0.2},
        {"gains": best.as_dict(), "converged_fraction": 0.6},
        {"gains": ij.Gains(kv=3.0).as_dict(), "converged_fraction": 0.6},
    )
    fake = _adopted_filter_design(gains=ij.Gains(kv=7.0), tried=tried, configured_fraction=0.6)
    monkeypatch.setattr(_design, "design_gains", lambda *a, **k: fake)
    rig = ij.Rig().replace(m2=0.3)
    system, record, warns = _design.initial_gains(ij.System(rig=rig), ij.Experiment())
    assert system.gains == best and record["design_status"] == "partial"
    assert record["design_converged_fraction"] == 0.6
    assert 'velocity_estimator = "filtered", velocity_cutoff = 63' in warns[-1]
    adopted_box = dataclasses.replace(fake, adopted="box", experiment_settings={})
    monkeypatch.setattr(_design, "design_gains", lambda *a, **k: adopted_box)
    system, record, _ = _design.initial_gains(ij.System(rig=rig), ij.Experiment())
    assert system.gains == fake.gains and record["design_status"] == "stabilised"


def test_the_design_tells_a_fall_from_a_loop_that_stays_up_without_settling():
    """not_converged splits the starts that did not converge by the sweep's own bounds: beyond
    fail_angle, fail_arm, fail_velocity or not finite is a fall; inside them with no verdict is a
    start that stayed up (a limit cycle); the warning says which dominates and how large it is."""
    from idapbc_jax.doa import DoaResult, Tolerance
    from tuning._design import _failure_text, not_converged

    tol = Tolerance()
    errors = np.array(
        [
            [0.0, 0.0, 0.0, 0.0],  # converged
            [0.1, 0.04, 0.9, 0.1],  # up, oscillating: did not settle
            [0.12, 0.03, 0.2, 0.8],  # up, oscillating
            [0.3, 1.7, 2.0, 9.0],  # beyond fail_angle: fell
            [7.0, 0.1, 0.3, 0.2],  # the arm ran away
            [0.0, 0.1, 60.0, 0.0],  # beyond fail_velocity
            [np.nan, np.nan, np.nan, np.nan],  # not finite
        ]
    )
    n = errors.shape[0]
    r = DoaResult(
        starts=np.zeros((n, 5)),
        converged=np.array([True] + [False] * (n - 1)),
        settling_time=np.full(n, np.nan),
        finite=np.array([True] * (n - 1) + [False]),
        final_error=errors,
        decided_at=np.full(n, 5.0),
        seconds=0.0,
        starts_per_second=0.0,
    )
    assert not_converged(r, tol) == (4, 2)
    assert "mostly falls" in _failure_text(r, *not_converged(r, tol), tol, 5.0)
    up = r._replace(
        finite=np.ones(n, bool), final_error=np.where(np.isnan(errors), 0.05, errors)[[0, 1, 2, 1, 2, 1, 3]]
    )
    assert not_converged(up, tol) == (1, 5)
    text = _failure_text(up, *not_converged(up, tol), tol, 5.0)
    assert "limit cycle" in text and f"{math.degrees(0.12):.2g} deg off on the arm" in text, text


def test_a_design_that_fails_says_whether_the_encoders_keep_it_from_settling():
    """A rig of the random draw (1 024 counts at 9.5 ms) whose loop stays up in a limit cycle: the
    design checks its best gains again with ideal encoders, which settle the whole box, and says
    that the encoders' resolution is what stops it. Its advice holds: with 4 096 counts the same
    design stabilises the box (and makes no such check); with a torque limit the loop cannot hold
    the box with, ideal encoders help (0 to 58 % measured) but do not stabilise it, and the design says
    so. One candidate each, without the filter's search, for the suite's time."""
    system, exp = case_system(draw_rigs(40, 2026)[16])
    one = DesignSettings(factors=(1.0,), suggest_filter=False, suggest_box=False, wide_candidates=0)
    coarse = design_gains(system.rig, exp, system, one)
    assert not coarse.ok and coarse.ideal_encoder_fraction is not None and coarse.ideal_encoder_fraction >= 0.9
    said = [w for w in coarse.warnings if w.startswith("with ideal encoders")]
    assert len(said) == 1 and "1024 counts/rev" in said[0] and "is what keeps this loop from settling" in said[0]
    assert coarse.to_json()["ideal_encoders_converged_fraction"] == coarse.ideal_encoder_fraction
    fine = design_gains(system.rig, exp.replace(counts_arm=4096, counts_pendulum=4096), system, one)
    assert fine.ok and fine.ideal_encoder_fraction is None
    assert not any("ideal encoders" in w for w in fine.warnings)
    weak = design_gains(system.rig, exp.replace(torque_limit=float(exp.torque_limit) / 8), system, one)
    assert not weak.ok and weak.ideal_encoder_fraction is not None
    assert weak.converged_fraction < weak.ideal_encoder_fraction < 0.9
    assert any(w.endswith("but they alone do not stabilise it") for w in weak.warnings), weak.warnings
    from tuning._design import _encoder_text

    assert _encoder_text(0.2, 0.2, 0.9, exp, coarse.tolerance).endswith("the encoders are not what stops it")


def test_a_design_result_reads_back_as_itself_and_refuses_others():
    from idapbc_jax.doa import Tolerance
    from idapbc_jax.io import ResultError
    from tuning import GainDesign

    d = GainDesign(
        gains=ij.Gains(k3=0.3),
        scaled={"k1": 0.7, "k2": 0.7, "k3": 20.0, "kp": 0.3, "kv": 150.0},
        units=natural_units(ij.Rig()),
        delta=0.15,
        box={"q2": (3.0, 3.3), "dq2": (-1.0, 1.0)},
        duration=10.0,
        converged_fraction=0.75,
        status="partial",
        tried=({"kp_factor": 1.0, "kv_factor": 1.0, "converged_fraction": 0.75},),
        tolerance=Tolerance(velocity=0.9),
        warnings=("a warning",),
        fell=3,
        unsettled=2,
        ideal_encoder_fraction=0.95,
    )
    again = GainDesign.from_json(json.loads(json.dumps(d.to_json())))
    assert again == d
    for other in ({"kind": "identify"}, {"gains": {"initial": {}, "tuned": {}}}, {"rig": {"l1": 0.3}}):
        with pytest.raises(ResultError, match="not a result of idapbc design"):
            GainDesign.from_json(other, "x.json")
    broken = d.to_json()
    del broken["box"]
    with pytest.raises(ResultError, match="without a valid 'box'"):
        GainDesign.from_json(broken, "x.json")


def test_info_says_what_is_out_of_proportion_with_the_rig(tmp_path, capsys):
    """The paper's friction, torque limit and gains on the desktop rig are flagged; the desktop
    rig's own friction and torque are not, nor is anything on the paper's rig."""
    paper_defaults = tmp_path / "desk.toml"
    paper_defaults.write_text(DESKTOP.split("[friction]")[0])
    assert main(["info", "--config", str(paper_defaults)]) == 0
    flagged = {ln.split(" is ")[0].split("warning: ")[1] for ln in capsys.readouterr().err.splitlines()}
    assert flagged == {"torque limit / a4", "fc / a4", "fv / sqrt(a2 a4)", "k3 / a2", "kp / a4", "kv / sqrt(a2 a4)"}
    own = tmp_path / "own.toml"
    own.write_text(DESKTOP)
    assert main(["info", "--config", str(own), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    off = {r["what"] for r in rep["scales"]["ratios"] if r["out_of_proportion"]}
    assert off == {"k3 / a2", "kp / a4", "kv / sqrt(a2 a4)"}  # only the paper's gains are left
    u = natural_units(ij.io.load_config(own)[0].rig)
    assert rep["scales"]["time"] == pytest.approx(u.time) and rep["scales"]["torque"] == pytest.approx(u.torque)
    assert main(["info"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_design_no_adopt_and_wide_search_reach_the_designs_settings(tmp_path, capsys, monkeypatch):
    """``--no-adopt`` and ``--wide-search`` (and ``[design] no_adopt``, ``wide_search``) reach the
    design's settings: its searches are only reported, and the wide one tries that many sets; a
    bad count is refused in one line before any work."""
    from idapbc_jax.cli import _design as cli_design
    from tuning import WIDE_CANDIDATES

    seen = []

    def fake(rig, experiment, system, settings):
        seen.append((settings.adopt, settings.wide_candidates))
        raise ij.ParameterError("stop here")

    monkeypatch.setattr(cli_design, "design_gains", fake)
    monkeypatch.chdir(tmp_path)
    for argv in (["design", "--out", "a"], ["design", "--no-adopt", "--out", "b"], ["design", "--wide-search", "0"]):
        assert main([*argv, "--out", "a"] if "--out" not in argv else argv) == 2
    (tmp_path / "c.toml").write_text("[design]\nno_adopt = true\nwide_search = 7\n")
    assert main(["design", "--config", "c.toml", "--out", "c"]) == 2
    assert seen == [(True, WIDE_CANDIDATES), (False, WIDE_CANDIDATES), (True, 0), (False, 7)]
    capsys.readouterr()
    assert main(["design", "--wide-search", "-1", "--out", "d"]) == 2
    err = capsys.readouterr().err
    assert "--wide-search" in err and len(err.strip().splitlines()) == 1 and len(seen) == 4
    assert not (tmp_path / "d").exists()


def test_where_the_scaled_gains_fail_a_wide_search_over_all_five_gains_designs_the_loop():
    """A rig of the random draw (1 024 counts at 9.5 ms) that the scaled paper's gains do not
    stabilise (a limit cycle; the filter's search does not settle it either): a random search over
    all five gains, admissible on the whole box, finds gains that do (BENCHMARKS.md, "Gains for
    any rig"). The design is then those gains, says so, records the search in result.json, reads
    back as itself, and the independent numba twin agrees. Without the filter's search here, for
    the suite's time; the search's draws come from their own named stream of the design's seed.

    On this limit-cycle rig which set the search ends at depends on the last bits of the
    arithmetic, so on the machine's instruction set (BENCHMARKS.md, "Gains for any rig"): with seed
    0, XLA's AVX2 code ends at 0.88 after all 192 sets where SSE4.2 code holds the box. With seed 2
    the search holds it under SSE4.2, AVX and AVX2 (101-119 sets), and the numba twin agrees from
    48 random starts (0.94-1.00; from 12 the gains found under AVX gave 0.75)."""
    from tuning import GainConstraints, GainDesign, satisfies

    system, exp = case_system(case := draw_rigs(40, 2026)[16])
    settings = DesignSettings(factors=(1.0,), suggest_filter=False, suggest_box=False, seed=2)
    d = design_gains(system.rig, exp, system, settings)
    assert d.ok and d.adopted == "gains" and d.configured_fraction < 0.9 <= d.converged_fraction, (
        d.status,
        d.wide_search,
    )
    ws = d.wide_search
    assert ws is not None and ws["gains"] == d.gains.as_dict() and 1 <= ws["candidates"] <= settings.wide_candidates
    assert d.configured_gains == d.gains and d.experiment_settings == {} and ws["experiment"] == {}
    half = (d.box["q2"][1] - d.box["q2"][0]) / 2
    assert satisfies(system.rig, d.gains, GainConstraints(delta=d.delta))  # (A1), (A3) for the design's delta
    assert ij.admissibility(system.rig, d.gains, d.delta).epsilon - d.delta >= half  # Md > 0 on the whole box
    assert "with the scaled paper's gains" in d.warnings[0] and "so the design is the wide search's" in d.warnings[-1]
    assert GainDesign.from_json(json.loads(json.dumps(d.to_json()))) == d
    ind, _ = judge_design(case, d, float(exp.qd1), 48)
    assert ind >= 0.8, ind
    # reported, not adopted, where the design keeps to the scaled gains
    kept = design_gains(system.rig, exp, system, dataclasses.replace(settings, adopt=False))
    assert not kept.ok and kept.adopted is None and kept.wide_search == ws
    assert "no gains tried stabilise" in kept.warnings[0] and any("which stabilise the box" in w for w in kept.warnings)


def test_design_prints_the_smaller_box_its_wide_search_holds(tmp_path, capsys, monkeypatch):
    """A design whose wide search holds only a smaller box (made up) says so on its status line,
    prints that box in its ``doa`` command, and writes it in result.json."""
    from idapbc_jax.cli import _design as cli_design

    box = {"q2": (3.05, 3.23), "dq2": (-0.9, 0.9)}
    wide = {"gains": ij.Gains(kv=6.0).as_dict(), "converged_fraction": 1.0, "experiment": {}, "candidates": 5}
    wide |= {"box_fraction": 0.125, "box": {k: list(v) for k, v in box.items()}, "whole_box_converged_fraction": 0.5}
    fake = _adopted_filter_design(
        adopted="gains", experiment_settings={}, box=box, converged_fraction=1.0, wide_search=wide
    )
    monkeypatch.setattr(cli_design, "design_gains", lambda *a, **k: fake)
    monkeypatch.chdir(tmp_path)
    assert main(["design", "--out", "d"]) == 0
    out = capsys.readouterr().out
    assert "with the wide search's gains, on a smaller box (0.125 of the strip" in out, out
    assert "--box q2=3.05:3.23 dq2=-0.9:0.9" in out, out
    assert json.loads((tmp_path / "d" / "result.json").read_text())["box"] == {k: list(v) for k, v in box.items()}
    # where no box held, the warning gives each smaller box's fraction after the whole box's
    from tuning._design import _wide_text

    failed = {k: v for k, v in wide.items() if k not in ("box_fraction", "box", "whole_box_converged_fraction")}
    failed |= {"converged_fraction": 0.52, "spread": 10.0}
    failed["smaller_boxes"] = [{"box_fraction": 0.25, "converged_fraction": 0.81}]
    text = _wide_text(failed, adopted=False, required=0.9)
    assert "reach 52 % at best; on a box of 0.25 of the strip, 81 %" in text, text
    # 81 % on the smaller box is within 10 points of the 90 % asked: other draws may hold it
    assert "its best, 81 %, is within 10 points of the 90 % that stabilises" in text, text
    assert "another --seed draws other sets" in text
    # the best is named, not the last box: here a smaller box after it reaches less
    last_lower = _wide_text(
        failed | {"smaller_boxes": [*failed["smaller_boxes"], {"box_fraction": 0.125, "converged_fraction": 0.6}]},
        False,
        0.9,
    )
    assert "0.125 of the strip, 60 %; its best, 81 %, is within 10 points" in last_lower, last_lower
    far = _wide_text(failed | {"smaller_boxes": [{"box_fraction": 0.25, "converged_fraction": 0.75}]}, False, 0.9)
    assert "reach 52 % at best; on a box of 0.25 of the strip, 75 %" in far and "another --seed" not in far


def test_where_the_loop_falls_and_the_wide_search_holds_no_box_as_wide_it_holds_a_smaller_one():
    """A rig of the random draw that samples slowly for its pendulum (Ts/tau 0.09): the scaled
    paper's gains fall from most of the box and of the half box, and the wide search holds neither
    box; on a box a quarter as wide it does (BENCHMARKS.md, "Gains for any rig"). The design is
    those gains on that box, says so in its warnings and result.json, reads back as itself, and
    the independent numba twin agrees. Fewer sets than the default, for the suite's time."""
    from tuning import GainDesign

    system, exp = case_system(case := draw_rigs(40, 2026)[6])
    settings = DesignSettings(wide_candidates=24)
    d = design_gains(system.rig, exp, system, settings)
    ws = d.wide_search
    assert d.ok and d.adopted == "gains" and ws is not None, (d.status, d.adopted, ws)
    # the configured loop mostly fell: the scaled gains were searched again on the half box, in vain
    assert d.suggestion is not None and d.suggestion["what"] == "box" and d.suggestion["converged_fraction"] < 0.9
    assert ws["box_fraction"] == settings.box_fraction / 4, ws
    assert d.box == {k: tuple(v) for k, v in ws["box"].items()} and d.converged_fraction == ws["converged_fraction"]
    assert ws["whole_box_converged_fraction"] < 0.9 <= d.converged_fraction
    half = (d.box["q2"][1] - d.box["q2"][0]) / 2
    assert ij.admissibility(system.rig, d.gains, d.delta).epsilon - d.delta >= half  # Md > 0 on the box it holds
    assert d.configured_gains != d.gains  # the scaled gains, on the configured box
    assert "a smaller box" in d.warnings[-1] and "which is the design's box" in d.warnings[-1], d.warnings
    assert GainDesign.from_json(json.loads(json.dumps(d.to_json()))) == d
    ind, _ = judge_design(case, d, float(exp.qd1), 12)
    assert ind >= 0.8, ind
