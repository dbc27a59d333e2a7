"""What the file says is what runs.

Every key of a configuration changes the run it names (simulate: the trajectory itself; doa: what
the sweep is given; tune: its training and evaluation twins; identify: the fitted model's start and
the closed loop, or a warning that names the keys the fit does not use), a flag overrides the file only when it is given, values are typed and checked
before any work, a command's own options can live in the file, and a result file given as
``--config`` to the command that wrote it runs that run again (and is refused by the others).
"""

import json
import math

import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax.cli import main
from idapbc_jax.io import CONFIG_KEYS, read_table_csv

X0 = "0,170deg,0,0"  # the paper's start: the torque saturates at first, so the limit and the clip matter

# A value other than the default for every key whose kind has no generic one, and the context in
# which the key acts (the filter's corner acts only in the filtered estimator).
EXPERIMENT_VALUES = {
    "qd1": ("-80deg", math.radians(-80)),
    "sample_period": (0.002, 0.002),
    "substeps": (10, 10),
    "integrator": ("midpoint", "midpoint"),
    "counts_arm": (0, 0),
    "counts_pendulum": (1024, 1024),
    "torque_limit": (3.0, 3.0),
    "saturate": (False, False),
    "compensation": (False, False),
    "velocity_estimator": ("filtered", "filtered"),
    "velocity_cutoff": (100.0, 100.0),
    "observer": ("euler", "euler"),
    "noise_arm": (1e-3, 1e-3),
    "noise_pendulum": (1e-3, 1e-3),
    "sample_jitter": (0.2, 0.2),
    "quantization": ("dither", "dither"),
}
CONTEXT = {("experiment", "velocity_cutoff"): {"experiment": {"velocity_estimator": "filtered"}}}
# a motor's keys act on a rig with a motor: one whose limit (gear kt voltage_limit / R) is the paper's 4 N m
MOTOR_CONTEXT = {"motor": {"voltage_limit": 800.0}}
CONTEXT.update({("motor", k): MOTOR_CONTEXT for k in ("kt", "km", "R", "gear", "compensate_back_emf")})
_DEFAULTS = {
    "rig": ij.Rig(),
    "model_rig": ij.Rig(),
    "friction": ij.Dahl(),
    "model_friction": ij.Dahl(),
    "gains": ij.Gains(),
    "motor": ij.Motor(voltage_limit=800.0),
}


def changed_value(table: str, key: str):
    """(the TOML value, the value the run must record) of a non-default value of [table] key."""
    if table == "experiment":
        return EXPERIMENT_VALUES[key]
    if (table, key) == ("motor", "compensate_back_emf"):
        return False, False
    v = float(getattr(_DEFAULTS[table], key)) * (1.15 if table != "gains" else 1.1)
    if v == 0.0:  # a default of none (the pendulum joint's friction b2): a desktop rig's ζ ≈ 0.04
        v = 0.0074
    return v, v


def toml(doc: dict) -> str:
    lines = []
    for table, values in doc.items():
        lines.append(f"[{table}]")
        for k, v in values.items():
            lines.append(f"{k} = {json.dumps(v) if not isinstance(v, bool) else str(v).lower()}")
    return "\n".join(lines) + "\n"


def merged(*docs: dict) -> dict:
    out: dict = {}
    for d in docs:
        for t, vals in d.items():
            out.setdefault(t, {}).update(vals)
    return out


UNUSED = {"l2"}  # the pendulum's length: recorded, but a1..a4 (eq. 28) use lc2 (checked below)
ALL_KEYS = [(t, k) for t, keys in CONFIG_KEYS.items() for k in keys if k not in UNUSED]


def each_key_changed(tmp_path):
    """(table, key, the value the run must record, a config file with that key changed) of each key."""
    for table, key in ALL_KEYS:
        context = CONTEXT.get((table, key), {})
        text_value, recorded = changed_value(table, key)
        conf = tmp_path / f"{table}.{key}.toml"
        conf.write_text(toml(merged(context, {table: {key: text_value}})))
        yield table, key, recorded, conf


def test_the_pendulum_length_is_not_in_the_model():
    a = [getattr(r, f"a{i}") for r in (ij.Rig(), ij.Rig(l2=2.0)) for i in range(1, 5)]
    assert a[:4] == a[4:]


def test_every_command_has_a_table_of_its_options():
    from idapbc_jax.cli import COMMANDS
    from idapbc_jax.io import COMMAND_TABLES

    assert set(COMMAND_TABLES) == {c.name for c in COMMANDS}


def test_every_key_has_a_changed_value_here():
    """A key added to the configuration without a case here fails this test."""
    assert set(EXPERIMENT_VALUES) == set(CONFIG_KEYS["experiment"])
    assert set(CONFIG_KEYS) == {"experiment", *_DEFAULTS}


def _simulate(tmp_path, name: str, doc: dict, *extra: str) -> tuple[dict, dict]:
    conf = tmp_path / f"{name}.toml"
    conf.write_text(toml(doc))
    out = tmp_path / f"{name}.csv"
    argv = ["simulate", "--config", str(conf), "--x0", X0, "--duration", "0.3", "--seed", "3", "--out", str(out)]
    assert main([*argv, *extra]) == 0, name
    return read_table_csv(out), json.loads(out.with_suffix(".meta.json").read_text())


@pytest.mark.slow
def test_every_config_key_changes_the_simulated_run(tmp_path, capsys):
    base_runs: dict = {}
    unchanged = []
    for table, key in ALL_KEYS:
        context = CONTEXT.get((table, key), {})
        ctx_name = json.dumps(context, sort_keys=True)
        if ctx_name not in base_runs:
            base_runs[ctx_name] = _simulate(tmp_path, f"base{len(base_runs)}", merged({"rig": {}}, context))[0]
        base = base_runs[ctx_name]
        text_value, recorded = changed_value(table, key)
        run, meta = _simulate(tmp_path, f"{table}.{key}", merged(context, {table: {key: text_value}}))
        expect = recorded if not key.startswith("counts_") else int(recorded)
        assert meta["config"][table][key] == (pytest.approx(expect) if isinstance(expect, float) else expect), key
        same_shape = run["t"].shape == base["t"].shape
        if same_shape and all(np.array_equal(run[c], base[c]) for c in ("q1", "q2", "dq1", "dq2", "u")):
            unchanged.append(f"[{table}] {key}")
    capsys.readouterr()
    assert not unchanged, f"these keys did not change the run: {unchanged}"


def test_a_flag_overrides_the_file_only_when_given(tmp_path, capsys):
    """The compensation switched off in the file stays off; --compensation switches it back on;
    and a run replayed from a --no-compensation result runs uncompensated."""
    off, meta_off = _simulate(tmp_path, "off", {"experiment": {"compensation": False}})
    on, meta_on = _simulate(tmp_path, "on", {"experiment": {"compensation": False}}, "--compensation")
    assert meta_off["config"]["experiment"]["compensation"] is False
    assert meta_on["config"]["experiment"]["compensation"] is True
    default, _ = _simulate(tmp_path, "default", {"rig": {}})
    np.testing.assert_array_equal(on["u"], default["u"])
    assert not np.array_equal(off["u"], default["u"])
    out = tmp_path / "nocomp.csv"
    argv = ["simulate", "--x0", X0, "--duration", "0.3", "--no-compensation", "--out", str(out)]
    assert main(argv) == 0
    again = tmp_path / "again.csv"
    assert main(["simulate", "--config", str(out.with_suffix(".meta.json")), "--out", str(again)]) == 0
    assert again.read_bytes() == out.read_bytes()
    assert json.loads(again.with_suffix(".meta.json").read_text())["config"]["experiment"]["compensation"] is False
    capsys.readouterr()


def test_a_commands_options_in_the_file_and_the_command_line_over_them(tmp_path, capsys):
    conf = tmp_path / "c.toml"
    conf.write_text(toml({"experiment": {"qd1": "-60deg"}, "simulate": {"x0": [0, "170deg", 0, 0], "duration": 0.2}}))
    out = tmp_path / "a.csv"
    assert main(["simulate", "--config", str(conf), "--out", str(out)]) == 0
    run = read_table_csv(out)
    assert run["t"][-1] == pytest.approx(0.2 - 0.0025)
    meta = json.loads(out.with_suffix(".meta.json").read_text())
    assert meta["config"]["experiment"]["qd1"] == pytest.approx(math.radians(-60))
    assert meta["config"]["simulate"] == {"x0": "0,170deg,0,0", "duration": "0.2"}
    assert meta["provenance"]["options"]["duration"] == 0.2
    assert main(["simulate", "--config", str(conf), "--duration", "0.1", "--out", str(out)]) == 0
    assert read_table_csv(out)["t"].size == 40  # the flag wins
    capsys.readouterr()


@pytest.mark.parametrize(
    "doc, words",
    [
        ({"experiment": {"saturate": "false"}}, "[experiment] saturate must be true or false"),
        ({"experiment": {"qd1": "-90 degrees"}}, "[experiment] qd1: expected an angle"),
        ({"experiment": {"qd1": True}}, "[experiment] qd1 must be a number in rad"),
        ({"experiment": {"integrator": "rk45"}}, "[experiment] integrator must be one of"),
        ({"experiment": {"substeps": 2.5}}, "[experiment] substeps must be a whole number"),
        (
            {"experiment": {"velocity_cutoff": 50.0}},
            "[experiment] velocity_cutoff = 50 rad/s is the corner of the filt",
        ),
        (
            {"experiment": {"velocity_estimator": "filtered", "velocity_cutoff": 0.0}},
            "[experiment] velocity_cutoff must be > 0 rad/s",
        ),
        ({"gains": {"kv": "15"}}, "[gains] kv must be a number"),
        ({"simulate": {"ts": 0.001}}, "[simulate] ts: a setting of the rig or the twin; write it as [experiment]"),
        ({"simulate": {"out": "x.csv"}}, "[simulate] out: outputs are given on the command line"),
        ({"simulate": {"duration": -1}}, "[simulate] duration: expected a positive number"),
        ({"simulate": {"bogus": 1}}, "[simulate] bogus: unknown option of idapbc simulate"),
        ({"simulate": {"mode": "fast"}}, "[simulate] mode: expected one of sampled, continuous"),
    ],
)
def test_bad_values_are_one_line_before_any_work(tmp_path, capsys, doc, words):
    conf = tmp_path / "bad.toml"
    conf.write_text(toml(doc))
    out = tmp_path / "new" / "x.csv"
    rc = main(["simulate", "--config", str(conf), "--x0", "0,3,0,0", "--duration", "0.1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "new").exists()  # nothing created
    if "simulate" not in doc:  # config and info read the same file the same way
        rc = main(["config", "--config", str(conf), "--out", str(tmp_path / "w.toml")])
        assert rc == 2 and words in capsys.readouterr().err and not (tmp_path / "w.toml").exists()
        assert main(["info", "--config", str(conf)]) == 2 and words in capsys.readouterr().err


def test_a_result_given_to_another_command_is_refused_in_one_line(tmp_path, capsys):
    fake = {"config": {"gains": ij.Gains().as_dict()}, "provenance": {"command": "tune"}}
    path = tmp_path / "result.json"
    path.write_text(json.dumps(fake))
    rc = main(["simulate", "--config", str(path), "--x0", "0,3,0,0", "--duration", "0.1", "--out", "x.csv"])
    err = capsys.readouterr().err
    assert rc == 2 and "a result of idapbc tune" in err and f"--gains {path}" in err and len(err.splitlines()) == 1
    fake["provenance"]["command"] = "identify"
    path.write_text(json.dumps(fake))
    assert main(["doa", "--config", str(path), "--out", str(tmp_path / "d")]) == 2
    assert f"--friction {path}" in capsys.readouterr().err and not (tmp_path / "d").exists()


def test_unexpected_errors_exit_1_with_the_traceback_on_request(tmp_path, capsys, monkeypatch):
    import idapbc_jax.cli._simulate as sim

    def broken(*a, **k):
        raise ZeroDivisionError("a bug, not the user's input")

    monkeypatch.setattr(sim, "simulate", broken)
    argv = ["simulate", "--x0", "0,3,0,0", "--duration", "0.1", "--out", str(tmp_path / "x.csv")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "error (ZeroDivisionError): a bug" in err and "Traceback" not in err and "--traceback" in err
    assert main(["--traceback", *argv]) == 1
    assert "Traceback (most recent call last)" in capsys.readouterr().err
    monkeypatch.setenv("IDAPBC_DEBUG", "1")
    assert main(argv) == 1
    assert "Traceback (most recent call last)" in capsys.readouterr().err


class _Stop(Exception):
    pass


def test_every_config_key_reaches_the_doa_sweep(tmp_path, capsys, monkeypatch):
    """What the sweep is given, for each key: the key's value (the sweep's own fidelity and its
    refusal of noise are said, not ignored)."""
    import idapbc_jax.cli._doa as doa

    seen: dict = {}

    def capture(system, experiment, starts, **kw):
        seen.update(system=system, experiment=experiment, fidelity=kw["fidelity"])
        raise _Stop

    monkeypatch.setattr(doa, "domain_of_attraction", capture)
    problems = []
    for table, key, recorded, conf in each_key_changed(tmp_path):
        seen.clear()
        rc = main(["doa", "--config", str(conf), "--grid", "q2=3:3.3:2", "dq2=-1:1:2", "--out", str(tmp_path / "d")])
        err = capsys.readouterr().err
        if key in ("noise_arm", "noise_pendulum", "sample_jitter"):
            if not (rc == 2 and "doa sweeps" in err):
                problems.append((key, "not refused", err))
            continue
        if not seen:
            problems.append((key, rc, err))
            continue
        if key in ("integrator", "substeps"):  # simulation's fidelity: the sweep says it runs its own
            if "the sweep runs" not in err:
                problems.append((key, "no warning"))
            continue
        obj = {"rig": "rig", "friction": "friction", "gains": "gains"}.get(table)
        if table == "experiment":
            got = _setting(seen["experiment"], key)
            want = None if key.startswith("counts_") and recorded == 0 else recorded
        else:
            got = getattr(getattr(seen["system"], obj or table), key)
            want = recorded
        if not _same(got, want):
            problems.append((table, key, got, want))
    assert not problems, problems
    # the sweep's own fidelity from the file's [doa] table
    conf = tmp_path / "fid.toml"
    conf.write_text(toml({"doa": {"integrator": "etdrk4", "substeps": 7}}))
    seen.clear()
    assert main(["doa", "--config", str(conf), "--grid", "q2=3:3.3:2", "--out", str(tmp_path / "d")]) == 1
    assert (seen["fidelity"].integrator.name, seen["fidelity"].substeps) == ("etdrk4", 7)
    assert not (tmp_path / "d").exists()
    capsys.readouterr()


def _furuta_log(tmp_path):
    """A short two-joint log (its values do not matter: the fit is replaced by a capture)."""
    import identification as idn

    t = np.arange(400) * 2.5e-3
    q = np.column_stack([0.1 * np.sin(3 * t), np.pi + 0.05 * np.cos(5 * t)])
    path = tmp_path / "furuta.csv"
    idn.save_log_csv(path, t, q, 0.5 * np.sin(7 * t))
    return path


def _setting(experiment, key: str):
    """The value of the ``[experiment]`` key ``key`` in ``experiment`` (the filter's corner is its
    estimator's own)."""
    if key == "velocity_cutoff":
        return experiment.velocity_estimator.cutoff
    return getattr(experiment, key)


def _same(got, want) -> bool:
    if isinstance(want, str) and hasattr(got, "name"):
        got = got.name  # a numerical method, recorded by its name in the registry
    return bool(got == (pytest.approx(want) if isinstance(want, float) else want))


def test_every_config_key_reaches_the_identification_or_is_said_unused(tmp_path, capsys, monkeypatch):
    """--model furuta --loop closed: each [rig] and [friction] key is the start of the fitted
    model (not the paper's), each controller key reaches the closed loop the fit simulates, and
    each [experiment] key the closed loop takes from the log or --substeps is named in a warning
    before the fit. In open loop the controller's keys are said unused, as are all of them for the
    joint model."""
    import idapbc_jax.cli._identify as ident

    seen: dict = {}

    class Loop:
        def __init__(self, system, experiment):
            seen.update(system=system, experiment=experiment)

        def prepare(self, log):
            return None

    def capture(log, model, names, values, settings, progress=None, noise=None, loop=None):
        seen.update(model=model, loop=loop)
        raise _Stop

    monkeypatch.setattr(ident, "ClosedLoop", Loop)
    monkeypatch.setattr(ident, "fit", capture)
    log = str(_furuta_log(tmp_path))
    problems = []
    for table, key, recorded, conf in each_key_changed(tmp_path):
        seen.clear()
        argv = ["identify", log, "--model", "furuta", "--loop", "closed", "--config", str(conf)]
        rc = main([*argv, "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        if rc != 1 or "model" not in seen:
            problems.append((table, key, rc, err))
            continue
        model, system, experiment = seen["model"], seen["system"], seen["experiment"]
        if table == "rig":
            ok = _same(getattr(model.rig, key), recorded) and _same(getattr(system.rig, key), recorded)
            ok = ok and (key != "I1" or _same(model.inertia, recorded))
        elif table == "friction":
            ok = _same(getattr(model, key), recorded) and _same(getattr(system.friction, key), recorded)
        elif table in ("gains", "model_rig", "model_friction"):
            obj = {
                "gains": system.gains,
                "model_rig": system.controller_rig,
                "model_friction": system.controller_friction,
            }
            ok = _same(getattr(obj[table], key), recorded)
        elif table == "motor":  # the model's back-EMF and the closed loop's drive
            ok = _same(getattr(model.motor, key), recorded) and _same(getattr(system.motor, key), recorded)
        elif key in ident._READ_FROM_THE_LOG:
            ok = f"[experiment] {key} are not used" in err or f"[experiment] {key}," in err
            ok = ok and (key != "sample_period" or "runs at the log's sample period" in err)
        else:
            want = None if key.startswith("counts_") and recorded == 0 else recorded
            ok = _same(_setting(experiment, key), want)
        if not ok:
            problems.append((table, key, err))
    assert not problems, problems
    # open loop: the controller's keys are said unused; the joint model uses none of the rig's
    for model, table, key, words in (
        ("furuta", "gains", "kv", "only with --loop closed"),
        ("furuta", "experiment", "torque_limit", "only with --loop closed"),
        ("joint", "friction", "fc", "the joint model starts from the log alone"),
    ):
        conf = tmp_path / "open.toml"
        conf.write_text(toml({table: {key: changed_value(table, key)[0]}}))
        argv = ["identify", log, "--model", model, "--config", str(conf), "--out", str(tmp_path / "o")]
        if model == "joint":
            argv[1] = str(tmp_path / "joint.csv")
            np.savetxt(
                argv[1],
                np.column_stack([np.arange(300) * 1e-3, np.sin(np.arange(300) * 0.01), np.ones(300)]),
                delimiter=",",
                header="t,q,u",
                comments="",
            )
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert f"[{table}] {key}" in err and words in err, err
    assert not (tmp_path / "o").exists()


def test_every_config_key_reaches_the_tuning_and_its_evaluation(tmp_path, capsys, monkeypatch):
    """What tune is given, for each key: the training twin (its plant scheme is --train-integrator
    and --train-substeps) and the held-out evaluation's twin (the file's) both carry the key's value."""
    import tuning as tn

    seen: dict = {}

    def capture_tune(system, experiment, starts, settings, progress=None, reach_starts=None):
        seen.update(system=system, train=tn.training_experiment(experiment, settings.objective))
        return object()

    def capture_evaluate(res, spec):
        seen.update(spec=spec)
        raise _Stop

    monkeypatch.setattr(tn, "tune", capture_tune)
    monkeypatch.setattr(tn, "evaluate", capture_evaluate)
    problems = []
    for table, key, recorded, conf in each_key_changed(tmp_path):
        seen.clear()
        argv = ["tune", "--config", str(conf), "--ics", "2", "--test-ics", "2", "--train-substeps", "3"]
        argv += ["--initial", "config"]  # the gains as given: a changed rig would otherwise get a design
        rc = main([*argv, "--out", str(tmp_path / f"t-{key}")])
        err = capsys.readouterr().err
        if rc != 1 or "spec" not in seen:
            problems.append((table, key, rc, err))
            continue
        spec = seen["spec"]
        if table == "experiment":
            want = None if key.startswith("counts_") and recorded == 0 else recorded
            ok = _same(_setting(spec.experiment, key), want)
            train_want = {"substeps": 3, "integrator": tn.TRAINING_SCHEME.integrator}.get(key, want)  # --train-*
            ok = ok and _same(_setting(seen["train"], key), train_want)
        else:
            obj = {"model_rig": "controller_rig", "model_friction": "controller_friction"}.get(table, table)
            ok = _same(getattr(getattr(seen["system"], obj), key), recorded)
            ok = ok and _same(getattr(getattr(spec.system, obj), key), recorded)
        if not ok:
            problems.append((table, key, err[-300:]))
    assert not problems, problems


def test_the_filters_corner_is_its_estimators_and_files_of_every_estimator_read_back(tmp_path):
    """velocity_cutoff is the filtered estimator's own leaf: a layer may give it before another
    names the estimator, a configuration writes it only for an estimator that has it, and the
    default corner that earlier versions wrote beside every estimator is still read."""
    from idapbc_jax.io import config_dict, config_toml, resolve_config
    from idapbc_jax.twin import BackwardDifference, FilteredDifference

    _, exp = resolve_config(
        ("file", {"experiment": {"velocity_cutoff": 50.0}}),
        ("flags", {"experiment": {"velocity_estimator": "filtered"}}),
    )
    assert exp.velocity_estimator == FilteredDifference(cutoff=50.0)
    assert config_dict(ij.System(), exp)["experiment"]["velocity_cutoff"] == 50.0
    assert "velocity_cutoff" not in config_dict(ij.System(), ij.Experiment())["experiment"]
    assert "\n# velocity_cutoff = ..." in config_toml()  # named, commented out, where it does not apply
    for written in (exp, ij.Experiment()):
        path = tmp_path / "c.toml"
        path.write_text(config_toml(ij.System(), written))
        assert ij.io.load_config(path)[1].velocity_estimator == written.velocity_estimator
    old = {"experiment": {"velocity_estimator": "backward", "velocity_cutoff": 200.0}}
    assert resolve_config(("an older file", old))[1].velocity_estimator == BackwardDifference()
    # a later layer's estimator without a corner drops the corner before it; a filtered one keeps it
    lower = ("file", {"experiment": {"velocity_estimator": "filtered", "velocity_cutoff": 50.0}})
    assert resolve_config(lower, ("flags", {"experiment": {"velocity_estimator": "backward"}}))[1] == ij.Experiment()
    kept = resolve_config(lower, ("flags", {"experiment": {"velocity_estimator": "filtered"}}))[1]
    assert kept.velocity_estimator.cutoff == 50.0
