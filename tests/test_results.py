"""The result files own their schema: identify's result.json is :class:`identification.FitResult`'s,
doa's summary.json and result.npz :class:`idapbc_jax.doa.DoaReport`'s; each reads back what it
wrote and refuses, in one line, a file of another kind, and ``--friction`` takes only what fits.
Fast: synthetic results, no simulation."""

import dataclasses
import json
import math

import numpy as np
import pytest

import idapbc_jax as ij
import identification as idn
from idapbc_jax.cli import main
from idapbc_jax.doa import DoaReport, DoaResult
from idapbc_jax.io import ResultError, load_config, result_kind
from identification._problem import WindowedLog as _Problem
from identification._report import _stages_text


def fit_result(**changes) -> idn.FitResult:
    """A Dahl joint fit of three parameters, every field the file holds set (a NaN among them)."""
    values = {"sigma0": 1234.5, "fc": 0.512, "fv": 0.0875}
    fixed = {"inertia": 0.031, "offset": 0.0}
    model = idn.JointModel().with_parameters(**values, **fixed)
    corr = np.array([[1.0, -0.25, 0.125], [-0.25, 1.0, 0.5], [0.125, 0.5, 1.0]])
    base = dict(
        model=model,
        names=("sigma0", "fc", "fv"),
        values=values,
        std={"sigma0": 12.5, "fc": 0.003, "fv": math.nan},
        correlation=corr,
        fixed=fixed,
        loss=1.75,
        rms=2.5e-5,
        r2=0.999875,
        history=(10.0, 3.0, 1.75),
        stopped="rtol+gauss-newton(2)",
        warnings=("fv: the standard error is nan",),
        identifiable={"sigma0": True, "fc": True, "fv": False},
        seconds=3.25,
        noise=(idn.MeasurementNoise("grid", 2 * math.pi / 4096, 0.0),),
        stages={"windows": {"rms": 2.5e-5, "r2": 0.999875, "stopped": "rtol+gauss-newton(2)", "iterations": 2}},
        start={"values": {**values, **fixed}, "sigma0_from": "presliding"},
        objective="windows",
        source="log.csv",
        settings=idn.FitSettings(window=1.0, substeps=2, objective="windows"),
        windows={"count": 11, "samples": 400, "window_s": 1.0, "dropped_tail_samples": 399, "dropped_tail_s": 0.9975},
        validation={"loss": 2.0, "rms": 3e-5, "r2": 0.99, "windows": 5, "source": "val.csv"},
        config={"friction": {"sigma0": 2764.0, "fc": 0.745, "fv": 0.144}},
        provenance={"command": "identify", "argv": ["identify", "log.csv"]},
    )
    return idn.FitResult(**{**base, **changes})


def doa_report(with_arrays: bool = True, **summary_changes) -> DoaReport:
    """A doa run of four starts, one failed (NaN settling time), not certified, not refined."""
    starts = np.array([[-1.5, 3.0, 0, 0, 0], [-1.5, 3.1, 0, 0, 0], [-1.5, 3.2, 0, 0, 0], [-1.5, 3.3, 0, 0, 0]])
    conv = np.array([False, True, True, True])
    result = DoaResult(
        starts=starts,
        converged=conv,
        settling_time=np.array([math.nan, 1.5, 0.75, 1.25]),
        finite=np.ones(4, bool),
        final_error=np.arange(16.0).reshape(4, 4) / 10,
        decided_at=np.array([2.0, 1.5, 0.75, 1.25]),
        seconds=0.5,
        starts_per_second=8.0,
        simulated=0.625,
    )
    summary = {
        "starts": 4,
        "converged": 3,
        "fraction_converged": 0.75,
        "uncertain": None,
        "fraction_uncertain": None,
        "seconds": 0.5,
        "starts_per_second": 8.0,
        "simulated_fraction": 0.625,
        "lyapunov_level": 0.0125,
        "lyapunov_q2_interval_rad": [3.0, 3.3],
        "settling_time_median_s": 1.25,
        "settings": {"mode": "sampled", "duration_s": 2.0, "varied": ["q2"]},
        "flips": None,
        "refinement": None,
        **summary_changes,
    }
    if not with_arrays:
        return DoaReport(summary, config={"gains": {"k1": 1.0}}, provenance={"command": "doa"})
    in_lyap = np.array([False, True, True, False])
    return DoaReport(summary, result, in_lyap, config={"gains": {"k1": 1.0}}, provenance={"command": "doa"})


TUNE_LIKE = {"gains": {"initial": ij.Gains().as_dict(), "tuned": ij.Gains().as_dict()}, "cost": {}}
CONFIG_LIKE = {"rig": {"l1": 0.252}, "friction": {"sigma0": 1000.0, "fc": 0.5, "fv": 0.1}}


def as_file(doc) -> dict:
    """The document as it comes back from a file (tuples as lists, NaN as null)."""
    return json.loads(json.dumps(doc))


# ---------------------------------------------------------------------------
# FitResult


@pytest.mark.parametrize(
    "result",
    [
        fit_result(),
        fit_result(
            model=idn.FurutaModel(rig=ij.Rig(l1=0.3)).with_parameters(sigma0=1234.5, fc=0.512, fv=0.0875),
            fixed={},
            loop={"loop": "closed", "compensation_switches_s": [3.0], "gains": ij.Gains().as_dict()},
            settings=idn.FitSettings(window=1.0, objective="windows"),  # reprofile: the closed loop's default
            validation=None,
            config=None,
        ),
        fit_result(
            model=idn.joint_model("lugre", asymmetric=True).with_parameters(
                sigma0=1234.5, fc=0.512, fv=0.0875, fc_neg=0.45
            ),
            fixed={"fc_neg": 0.45},
            comparison={"labels": ["lugre-asymmetric", "dahl-asymmetric"], "best": "lugre-asymmetric"},
            objective="both",
        ),
    ],
    ids=["joint", "furuta-closed-loop", "lugre-asymmetric"],
)
def test_a_fit_result_reads_back_from_its_json_as_it_was(result, tmp_path):
    doc = as_file(result.to_json())
    back = idn.FitResult.from_json(doc)
    assert back == result
    assert back.model == dataclasses.replace(result.model)  # the model's class and every parameter
    assert idn.FitResult.load(result.save(tmp_path / "r.json")) == result
    # == can fail: one number changed, one warning more, another rig
    assert dataclasses.replace(result, loss=result.loss * (1 + 1e-12)) != result
    assert dataclasses.replace(result, warnings=(*result.warnings, "x")) != result
    if isinstance(result.model, idn.FurutaModel):
        other = idn.FurutaModel().with_parameters(**result.values)
        assert dataclasses.replace(result, model=other) != result
        assert doc["rig"]["l1"] == 0.3 and back.model.rig.l1 == 0.3
        assert back.settings is not None and back.settings.reprofile == idn.REPROFILE_CLOSED_LOOP


def test_the_fit_result_file_keeps_the_keys_readers_use():
    r = fit_result()
    doc = as_file(r.to_json())
    assert doc["kind"] == "identify" and result_kind(doc) == "identify"
    assert doc["params"]["fc"] == {"value": r.values["fc"], "std": r.std["fc"], "identifiable": True}
    assert doc["params"]["fv"]["std"] is None  # NaN is written as null, and read back as NaN
    assert doc["fixed"] == r.fixed and doc["log"] == "log.csv" and doc["window_s"] == 1.0
    assert doc["iterations"] == len(r.history) - 1 and doc["history"] == list(r.history)
    assert doc["settings"]["window_s"] == 1.0 and doc["settings"]["reprofile"] == 0  # open loop: none
    assert doc["windows"]["dropped_tail_s"] == r.windows["dropped_tail_s"]
    assert doc["validation"] == r.validation and doc["provenance"] == r.provenance and doc["config"] == r.config
    assert doc["noise"] == [{"kind": "grid", "step": r.noise[0].step, "sigma": 0.0, "std": r.noise[0].std}]
    # an older file (no kind, history or windows) is still an identify result
    old = {k: v for k, v in doc.items() if k not in ("kind", "history", "windows")}
    back = idn.FitResult.from_json(old)
    assert back.values == r.values and back.windows is None and back.history == ()


def test_a_fit_result_is_frozen_and_checks_what_it_holds():
    r = fit_result()
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.loss = 0.0  # type: ignore[misc]
    assert isinstance(r.warnings, tuple) and isinstance(r.history, tuple)
    with pytest.raises(ij.ParameterError, match="one entry per fitted name"):
        fit_result(std={"sigma0": 1.0})
    with pytest.raises(ij.ParameterError, match="correlation"):
        fit_result(correlation=np.eye(2))
    with pytest.raises(ij.ParameterError, match="differ from the fitted or fixed values"):
        fit_result(fixed={"inertia": 0.5, "offset": 0.0})  # the model holds 0.031


@pytest.mark.parametrize(
    "doc, what",
    [
        (as_file(doa_report(False).to_json()), "a result of idapbc doa"),
        (TUNE_LIKE, "a result of idapbc tune"),
        (CONFIG_LIKE, "a configuration"),
        ({"config": CONFIG_LIKE}, "a configuration"),
        ({"labels": ["dahl"], "best": "dahl", "criteria": "AIC", "provenance": {"command": "identify"}}, "the model"),
        ({"anything": 1}, "not a result file of idapbc"),
        ([1, 2], "not a result file of idapbc"),
    ],
    ids=["doa", "tune", "config", "config-in-json", "comparison", "other", "list"],
)
def test_a_fit_result_refuses_a_file_of_another_kind_in_one_line(doc, what):
    with pytest.raises(ResultError) as e:
        idn.FitResult.from_json(doc, source="x.json")
    msg = str(e.value)
    assert msg.startswith(f"x.json: {what}") and "not a result of idapbc identify" in msg and "\n" not in msg


def test_an_identify_file_with_a_missing_entry_is_one_line():
    doc = as_file(fit_result().to_json())
    del doc["noise"]
    with pytest.raises(ResultError, match=r"^x.json: a result of idapbc identify without the entry 'noise'$"):
        idn.FitResult.from_json(doc, source="x.json")


# ---------------------------------------------------------------------------
# units, stages, windows: what the report says


def test_units_are_those_of_the_model():
    rotary = fit_result(model=idn.FurutaModel().with_parameters(sigma0=1234.5, fc=0.512, fv=0.0875), fixed={})
    u = rotary.to_json()["units"]
    assert (u["sigma0"], u["fc"], u["fv"], u["position"]) == ("N m/rad", "N m", "N m s/rad", "rad")
    joint = fit_result().to_json()["units"]
    assert joint["fc"] == "N m or N" and "or" in joint["position"]  # a joint model cannot know which
    assert idn.UNITS_PRISMATIC["sigma0"] == "N/m" and idn.UNITS_PRISMATIC["fv"] == "N s/m"
    assert not (set(rotary.model.units.values()) & {"N m or N", "rad or m"})


@pytest.mark.parametrize(("kind", "fc", "position"), [("prismatic", "N", "m"), ("rotary", "N m", "rad")])
def test_a_joint_model_told_its_kind_gives_its_units_and_reads_back_as_itself(kind, fc, position):
    model = idn.JointModel(kind=kind).with_parameters(sigma0=1234.5, fc=0.512, fv=0.0875, inertia=0.031, offset=0.0)
    res = fit_result(model=model)
    doc = res.to_json()
    assert doc["joint"] == kind and doc["units"]["fc"] == fc and doc["units"]["position"] == position
    back = idn.FitResult.from_json(json.loads(json.dumps(doc)))
    assert back.model.joint_kind == kind and back == res
    assert idn.FitResult.from_json(fit_result().to_json()).model.joint_kind == "rotary or prismatic"
    with pytest.raises(ij.ParameterError, match="a joint is one of"):
        idn.JointModel(kind="linear")


def test_the_loss_legend_names_only_the_stages_that_ran():
    windows = fit_result()  # windows alone, L-BFGS then Levenberg-Marquardt
    assert _stages_text(windows) == "L-BFGS, then Levenberg-Marquardt"
    stages = {**windows.stages, "simulation": {"rms": 1e-5, "r2": 0.9999, "stopped": "rtol", "iterations": 3}}
    both = dataclasses.replace(windows, stages=stages, objective="both")
    assert "output error" in _stages_text(both) and _stages_text(both).startswith("L-BFGS")
    only_oe = dataclasses.replace(windows, stages={"simulation": stages["simulation"]}, objective="simulation")
    assert _stages_text(only_oe) == "output error (Levenberg-Marquardt)"
    no_lbfgs = {"windows": {**windows.stages["windows"], "stopped": "no L-BFGS+gauss-newton(3)"}}
    assert _stages_text(dataclasses.replace(windows, stages=no_lbfgs)) == "Levenberg-Marquardt"


def test_the_windows_say_how_much_of_the_log_they_leave_out():
    """A log of 1200 samples at 10 ms spans 11.99 s: eleven whole windows of 1 s, and the last
    0.99 s (99 samples after the end of the eleventh) in none."""
    dt, n = 0.01, 1200
    t = np.arange(n) * dt
    log = idn.Log.from_arrays(t, np.sin(t), np.cos(t))
    model = idn.JointModel()
    prob = _Problem(log, model, ("fc",), model.start_values(log), idn.FitSettings(window=1.0))
    info = prob.window_info()
    whole = int((t[-1] - t[0]) // 1.0 + 1e-9)
    assert info["count"] == prob.nwin == whole
    assert info["dropped_tail_samples"] == n - 1 - whole * 100
    assert info["dropped_tail_s"] == pytest.approx(t[-1] - whole * 1.0)
    fits = _Problem(log._replace(t=t[:1101], q=log.q[:1101], u=log.u[:1101]), model, ("fc",), prob.start, prob.settings)
    assert fits.window_info()["dropped_tail_samples"] == 0  # 11 s exactly: nothing left out


@pytest.mark.parametrize(("n", "dt", "window"), [(3200, 2.5e-3, 0.5), (1200, 0.01, 1.0), (4001, 1e-3, 0.5)])
def test_a_window_that_leaves_less_of_the_log_out_is_named_and_does(n, dt, window):
    """A log of 8 s at 400 Hz (3200 samples, 3199 intervals: no 0.5 s tiling fits it) leaves its last
    199 samples out of windows of 200; the advice names the window within a quarter of the asked one
    that leaves the fewest out (found here by brute force over every length), and that window, asked
    for, leaves that many out. A log the windows tile exactly gets no advice."""
    t = np.arange(n) * dt
    log = idn.Log.from_arrays(t, np.sin(t), np.cos(t))
    model = idn.JointModel()
    prob = _Problem(log, model, ("fc",), model.start_values(log), idn.FitSettings(window=window))
    w = prob.W
    tails = {k: (n - 1) % k for k in range(int(np.floor(w * 0.75)), int(np.ceil(w * 1.25)) + 1)}
    fits = prob.window_that_fits()
    if (n - 1) % w == 0:
        assert fits is None
        return
    assert fits is not None and fits[1] == min(tails.values()) < (n - 1) % w
    samples, left = fits
    again = _Problem(log, model, ("fc",), prob.start, idn.FitSettings(window=float(f"{samples * dt:.6g}")))
    assert again.W == samples and again.window_info()["dropped_tail_samples"] == left
    from identification._fit import _window_advice

    assert f"({samples} samples) leaves {left} sample" in _window_advice(prob)


# ---------------------------------------------------------------------------
# DoaReport


def test_a_doa_report_reads_back_from_its_files_as_it_was(tmp_path):
    r = doa_report()
    assert DoaReport.from_json(as_file(r.to_json())) == dataclasses.replace(r, result=None, in_lyapunov=None)
    paths = r.save(tmp_path)
    assert [p.name for p in paths] == ["result.npz", "summary.json"]
    back = DoaReport.load(tmp_path)
    assert back == r
    assert back.result is not None and back.result.uncertain is None and back.result.evaluated is None
    np.testing.assert_array_equal(back.result.settling_time, r.result.settling_time)  # the NaN kept
    # == can fail: one verdict flipped, another summary number
    assert back != dataclasses.replace(r, result=r.result._replace(converged=~r.result.converged))
    assert back != doa_report(lyapunov_level=0.0126)
    # the keys readers use
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["kind"] == "doa" and summary["fraction_converged"] == 0.75 and summary["config"] == r.config
    assert summary["units"]["settling_time"] == "s"
    with np.load(tmp_path / "result.npz") as f:
        assert list(f["names"]) == ["q1", "q2", "dq1", "dq2", "z"] and f["in_lyapunov"].sum() == 2
        assert json.loads(str(f["metadata"]))["provenance"] == r.provenance


def test_a_certified_refined_doa_report_keeps_its_uncertain_and_evaluated_starts(tmp_path):
    base = doa_report()
    assert base.result is not None
    res = base.result._replace(uncertain=np.array([True, False, False, False]), evaluated=np.array([1, 0, 1, 1], bool))
    r = dataclasses.replace(base, result=res, summary={**base.summary, "uncertain": 1, "refinement": {"levels": 1}})
    r.save(tmp_path)
    back = DoaReport.load(tmp_path)
    assert back == r and back != base
    np.testing.assert_array_equal(back.result.evaluated, res.evaluated)


@pytest.mark.parametrize(
    "doc, what",
    [
        (as_file(fit_result().to_json()), "a result of idapbc identify"),
        (TUNE_LIKE, "a result of idapbc tune"),
        (CONFIG_LIKE, "a configuration"),
    ],
    ids=["identify", "tune", "config"],
)
def test_a_doa_report_refuses_a_file_of_another_kind_in_one_line(doc, what):
    with pytest.raises(ResultError) as e:
        DoaReport.from_json(doc, source="x.json")
    msg = str(e.value)
    assert msg.startswith(f"x.json: {what}") and "not a result of idapbc doa" in msg and "\n" not in msg


def test_a_doa_report_checks_what_it_holds():
    r = doa_report()
    with pytest.raises(ij.ParameterError, match="lacks"):
        DoaReport({"starts": 4})
    with pytest.raises(ij.ParameterError, match="both"):
        DoaReport(r.summary, r.result)
    with pytest.raises(ij.ParameterError, match="in_lyapunov"):
        DoaReport(r.summary, r.result, np.ones(3, bool))
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.summary = {}  # type: ignore[misc]


# ---------------------------------------------------------------------------
# --friction and --model-friction take identify's result or a configuration, nothing else


def test_friction_from_an_identify_result_and_refusals_of_other_results(tmp_path, capsys):
    fit = fit_result().save(tmp_path / "fit" / "result.json")
    out = tmp_path / "rig.toml"
    assert main(["config", "--friction", str(fit), "--model-friction", str(fit), "--out", str(out)]) == 0
    system, _ = load_config(out)
    r = fit_result()
    for k in ("sigma0", "fc", "fv"):
        assert float(getattr(system.friction, k)) == r.values[k]
        assert float(getattr(system.model_friction, k)) == r.values[k]
    assert main(["config", "--friction", str(out), "--out", str(tmp_path / "again.toml")]) == 0  # a config
    capsys.readouterr()
    tune = tmp_path / "tune.json"
    tune.write_text(json.dumps({**TUNE_LIKE, "provenance": {"command": "tune"}}))
    doa = tmp_path / "doa"
    doa_report().save(doa)
    lugre = fit_result(
        model=idn.joint_model("lugre").with_parameters(sigma0=1234.5, fc=0.512, fv=0.0875, inertia=0.031, offset=0.0)
    ).save(tmp_path / "lugre.json")
    for flag, path, words in (
        ("--friction", tune, "a result of idapbc tune"),
        ("--friction", doa / "summary.json", "a result of idapbc doa"),
        ("--model-friction", tune, "a result of idapbc tune"),
        ("--friction", lugre, "symmetric Dahl model"),
    ):
        target = tmp_path / "x.toml"
        assert main(["config", flag, str(path), "--out", str(target)]) == 2
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and words in lines[0] and flag in lines[0], err
        assert not target.exists()  # refused before any work
    x = tmp_path / "s.csv"
    assert main(["simulate", "--x0", "0,3.1,0,0", "--duration", "0.01", "--friction", str(tune), "--out", str(x)]) == 2
    assert "a result of idapbc tune" in capsys.readouterr().err and not x.exists()
