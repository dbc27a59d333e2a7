"""Logs: formats, and one clear error per problem."""

import numpy as np
import pytest

import identification as idn


def write(path, header, rows):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def good_rows(n=100, dt=0.001):
    return [(i * dt, 0.001 * i, 0.5) for i in range(n)]


def test_csv_npz_roundtrip(tmp_path):
    t = np.arange(200) * 0.0025
    q = np.stack([np.sin(t), np.cos(t)], axis=1)
    u = np.sin(3 * t)
    idn.save_log_csv(tmp_path / "f.csv", t, q, u)
    log = idn.load_log(tmp_path / "f.csv", joints=2)
    assert log.q.shape == (200, 2) and log.dt == pytest.approx(0.0025)
    np.testing.assert_allclose(log.u, u, rtol=1e-10)
    np.savez(tmp_path / "j.npz", t=t, q=q[:, 0], u=u)
    log = idn.load_log(tmp_path / "j.npz", joints=1)
    assert log.q.shape == (200, 1)


def test_emps_mat_detected(shared_dir, tmp_path):
    emps = shared_dir / "data" / "emps"
    log = idn.load_log(emps / "DATA_EMPS.mat", joints=1)
    assert log.q.shape[0] == 24841 and log.dt == pytest.approx(1e-3, rel=1e-4)
    assert np.abs(log.u).max() > 100  # force = gtau * vir, in N
    # a prismatic drive (m, N): the format names the joint, and experiments joined keep it where they agree
    assert log.joint == "prismatic"
    assert idn.join_logs([log, idn.load_log(emps / "DATA_EMPS_PULSES.mat")]).joint == "prismatic"
    idn.save_log_csv(tmp_path / "a.csv", log.t[:200], log.q[:200, 0], log.u[:200])
    csv = idn.load_log(tmp_path / "a.csv")
    assert csv.joint is None and idn.join_logs([log, csv]).joint is None


@pytest.mark.parametrize(
    "header, rows, words",
    [
        ("t,q", [(r[0], r[1]) for r in good_rows()], "missing the column 'u'"),
        ("t,x,u", good_rows(), "position column"),
        ("t,q,u", good_rows()[:10], "at least"),
        ("t,q,u", good_rows()[:50] + [(0.048, 0.0, 0.5)] + good_rows()[51:], "do not increase"),
        ("t,q,u", [(i * 0.001 * (1.5 if i > 60 else 1), 0.0, 0.0) for i in range(100)], "uneven"),
        ("t,q,u", good_rows()[:40] + [(0.040, "nan", 0.5)] + good_rows()[41:], "NaN"),
        ("t,q,u", good_rows()[:40] + [(0.040, "", 0.5)] + good_rows()[41:], "NaN"),
        ("t,q,u", good_rows()[:40] + [(0.040, "abc", 0.5)] + good_rows()[41:], "not a number"),
    ],
)
def test_bad_logs_name_file_and_problem(tmp_path, header, rows, words):
    p = write(tmp_path / "bad.csv", header, rows)
    with pytest.raises(idn.LogError) as e:
        idn.load_log(p, joints=1)
    assert words in str(e.value) and "bad.csv" in str(e.value)


def test_unknown_format_and_missing_file(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(idn.LogError, match="unknown log format"):
        idn.load_log(tmp_path / "x.txt")
    with pytest.raises(idn.LogError, match="no such file"):
        idn.load_log(tmp_path / "nope.csv")


def test_furuta_log_needs_q2(tmp_path):
    p = write(tmp_path / "j.csv", "t,q1,u", good_rows())
    with pytest.raises(idn.LogError, match="'q2'"):
        idn.load_log(p, joints=2)


def test_excitation_profile_within_limit_and_has_all_phases():
    t, u = idn.excitation_profile(20.0, 2.5e-3, 0.745, 4.0)
    assert t.size == 8000 and np.abs(u).max() <= 4.0
    first = np.abs(u[: int(0.25 * 8000)]).max()
    assert first < 0.745  # presliding phase stays below breakaway
    assert np.abs(u[-3000:]).max() > 2 * 0.745  # sliding phase
    with pytest.raises(ValueError):
        idn.excitation_profile(-1.0)


def _write_log(path, header, rows, delimiter=",", comments=()):
    lines = [f"# {c}" for c in comments] + [delimiter.join(header)]
    lines += [delimiter.join(f"{v:.12g}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_csv_headers_in_any_case_with_comments_and_sniffed_delimiters(tmp_path):
    t = np.arange(200) * 1e-3
    rows = np.column_stack([t, np.sin(t), np.cos(t)])
    for delim, name in ((",", "comma"), (";", "semicolon"), ("\t", "tab"), (" ", "space")):
        path = tmp_path / f"{name}.csv"
        _write_log(path, ["T", "Q", "U"], rows, delim, comments=("logged on the rig", "units: s, rad, N m"))
        log = idn.load_log(path)
        np.testing.assert_allclose(log.q[:, 0], np.sin(t), atol=1e-12)
        assert log.dt == pytest.approx(1e-3)


def test_columns_are_mapped_and_scaled_and_named_in_errors(tmp_path):
    t = np.arange(200) * 2e-3
    path = tmp_path / "rig.csv"
    _write_log(path, ["time_s", "Theta_mrad", "torque"], np.column_stack([t, 1000 * np.sin(t), 0.5 + 0 * t]))
    log = idn.load_log(path, columns=idn.parse_columns("t=time_s,q=theta_mrad*0.001,u=torque"))
    np.testing.assert_allclose(log.q[:, 0], np.sin(t), rtol=1e-10)
    with pytest.raises(idn.LogError, match="missing the position column"):
        idn.load_log(path)
    with pytest.raises(idn.LogError, match="--columns names 'angle'"):
        idn.load_log(path, columns={"t": "time_s", "q": "angle", "u": "torque"})
    with pytest.raises(idn.LogError, match="scale 'x' is not a number"):
        idn.load_log(path, columns={"t": "time_s", "q": "theta_mrad*x", "u": "torque"})
    with pytest.raises(idn.LogError, match="unknown log column 'v'"):
        idn.parse_columns("v=speed")


def test_logs_from_arrays_and_mappings_are_checked_like_files():
    t = np.arange(100) * 1e-3
    log = idn.Log.from_arrays(t, np.column_stack([t, 2 * t]), np.ones(100))
    assert log.joints == 2 and log.dt == pytest.approx(1e-3)
    data = {"Time": t, "q1": t, "Q2": 2 * t, "u": np.ones(100)}  # a dict, a DataFrame or an NPZ alike
    assert idn.Log.from_mapping(data, joints=2, columns={"t": "time"}).q.shape == (100, 2)
    bad = t.copy()
    bad[50] = bad[49]
    with pytest.raises(idn.LogError, match="do not increase at sample 50"):
        idn.Log.from_arrays(bad, t, np.ones(100))
    with pytest.raises(idn.LogError, match="at least"):
        idn.Log.from_arrays(t[:10], t[:10], t[:10])


def test_identify_cli_takes_a_mapped_log(tmp_path, capsys):
    from idapbc_jax.cli import main

    (tmp_path / "x.csv").write_text("time,q,u\n0,0,0\n")
    rc = main(["identify", str(tmp_path / "x.csv"), "--columns", "t=time,speed=q", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown log column 'speed'" in err and len(err.strip().splitlines()) == 1


def rig_record(n=400, dt=0.004):
    """A desktop rig's experiment as its acquisition stores it: angles in degrees, input in volts."""
    t = np.arange(n) * dt
    return t, np.degrees(0.3 * np.sin(2 * t)), np.degrees(np.pi + 0.1 * np.cos(5 * t)), 5 * np.sign(np.sin(7 * t))


COLUMNS = {"q1": "arm*0.017453292519943295", "q2": "pendulum*0.017453292519943295", "u": "voltage*0.005"}


def test_labview_tdms_channels_with_waveform_timing_are_read_and_mapped(tmp_path, monkeypatch):
    """A TDMS file as LabVIEW writes it: one group of waveform channels (start and increment as
    properties, no time channel); each channel by its name or GROUP/NAME, scaled by --columns."""
    nptdms = pytest.importorskip("nptdms")
    t, arm, pend, volt = rig_record()
    timing = {"wf_start_offset": 0.0, "wf_increment": 0.004}
    channels = [
        nptdms.ChannelObject("Rig", "Arm", arm, properties=timing),
        nptdms.ChannelObject("Rig", "Pendulum", pend, properties=timing),
        nptdms.ChannelObject("Rig", "Voltage", volt, properties=timing),
    ]
    with nptdms.TdmsWriter(tmp_path / "run.tdms") as w:
        w.write_segment([nptdms.GroupObject("Rig"), *channels])
    log = idn.load_log(tmp_path / "run.tdms", joints=2, columns={**COLUMNS, "q1": "Rig/Arm*0.017453292519943295"})
    assert log.dt == pytest.approx(0.004) and log.t.size == t.size
    np.testing.assert_allclose(log.t, t, atol=1e-12)
    np.testing.assert_allclose(log.q[:, 0], np.radians(arm), rtol=1e-12)
    np.testing.assert_allclose(log.q[:, 1], np.radians(pend), rtol=1e-12)
    np.testing.assert_allclose(log.u, 0.005 * volt, rtol=1e-12)
    # without the reader: one line saying what to install
    monkeypatch.setitem(__import__("sys").modules, "nptdms", None)
    with pytest.raises(idn.LogError, match=r"npTDMS.*idapbc-jax\[tdms\]"):
        idn.load_log(tmp_path / "run.tdms", joints=2, columns=COLUMNS)


def test_quarc_and_simulink_mat_files_give_their_signals_as_columns(tmp_path):
    """QUARC's To File (a matrix, time in row 1) and Simulink's structure with time; the columns
    are NAME_1 .. NAME_k, in MATLAB's numbering, and t from the time."""
    scipy_io = pytest.importorskip("scipy.io")
    t, arm, pend, volt = rig_record()
    scipy_io.savemat(tmp_path / "quarc.mat", {"rig": np.vstack([t, arm, pend, volt])})
    log = idn.load_log(
        tmp_path / "quarc.mat",
        2,
        {"q1": "rig_2*0.017453292519943295", "q2": "rig_3*0.017453292519943295", "u": "rig_4*0.005"},
    )
    np.testing.assert_allclose(log.t, t)
    np.testing.assert_allclose(log.q, np.radians(np.column_stack([arm, pend])), rtol=1e-12)
    signals = {"values": np.column_stack([arm, pend, volt]), "label": "", "dimensions": 3}
    scipy_io.savemat(tmp_path / "simulink.mat", {"sim": {"time": t[:, None], "signals": signals}})
    cols = {"q1": "sim_1*0.017453292519943295", "q2": "sim_2*0.017453292519943295", "u": "sim_3*0.005"}
    log = idn.load_log(tmp_path / "simulink.mat", 2, cols)
    np.testing.assert_allclose(log.t, t)
    np.testing.assert_allclose(log.u, 0.005 * volt, rtol=1e-12)
    with pytest.raises(idn.LogError, match="missing the column 'q1'"):  # unmapped, the names say what is there
        idn.load_log(tmp_path / "simulink.mat", 2)
