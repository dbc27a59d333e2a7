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


def test_emps_mat_detected(shared_dir):
    log = idn.load_log(shared_dir / "data" / "emps" / "DATA_EMPS.mat", joints=1)
    assert log.q.shape[0] == 24841 and log.dt == pytest.approx(1e-3, rel=1e-4)
    assert np.abs(log.u).max() > 100  # force = gtau * vir, in N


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
