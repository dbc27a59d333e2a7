"""The command line: outputs, the reproduction, and one-line errors."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from idapbc_jax.cli import main
from idapbc_jax.io import read_table_csv

HEADER = "t,q1,q2,dq1,dq2,u,z,z_hat,Hd"


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_simulate_sampled_csv_and_plot(tmp_path, capsys):
    csv, png = tmp_path / "s.csv", tmp_path / "s.png"
    rc, out, err = run_cli(
        capsys,
        "simulate",
        "--mode",
        "sampled",
        "--x0",
        "0,2.97,0,0",
        "--qd1",
        "-1.5708",
        "--duration",
        "0.5",
        "--out",
        str(csv),
        "--plot",
        str(png),
    )
    assert rc == 0, err
    assert csv.read_text().splitlines()[0] == HEADER
    tab = read_table_csv(csv)
    assert len(tab["t"]) == 200  # one row per 2.5 ms sample
    np.testing.assert_allclose(np.diff(tab["t"]), 2.5e-3, rtol=1e-9)
    assert np.abs(tab["u"]).max() <= 4.0 + 1e-9
    assert png.stat().st_size > 10_000


def test_simulate_continuous_rows_and_certificate(tmp_path, capsys):
    csv = tmp_path / "c.csv"
    rc, _, err = run_cli(
        capsys,
        "simulate",
        "--mode",
        "continuous",
        "--x0",
        "-0.2,2.9,0.1,0",
        "--qd1",
        "0",
        "--duration",
        "1",
        "--no-saturation",
        "--out",
        str(csv),
    )
    assert rc == 0, err
    tab = read_table_csv(csv)
    assert len(tab["t"]) == 1001 and tab["t"][-1] == pytest.approx(1.0)
    assert np.diff(tab["Hd"]).max() <= 1e-12  # Hd_total never increases
    assert tab["q1"][0] == pytest.approx(-0.2) and tab["dq1"][0] == pytest.approx(0.1)


def test_no_compensation_and_euler_observer(tmp_path, capsys):
    """Each switch against the same baseline run: one change at a time."""
    runs = {}
    for name, extra in (("base", []), ("nocomp", ["--no-compensation"]), ("euler", ["--observer", "euler"])):
        out = tmp_path / f"{name}.csv"
        rc, _, err = run_cli(capsys, "simulate", "--x0", "0,3.0,0,0", "--duration", "0.3", *extra, "--out", str(out))
        assert rc == 0, err
        runs[name] = read_table_csv(out)
    base, nocomp, euler = runs["base"], runs["nocomp"], runs["euler"]
    assert np.abs(base["z_hat"]).max() < 1e-2  # the exact observer stays within the bristle range
    assert not np.allclose(base["u"], nocomp["u"])  # the compensation acts
    np.testing.assert_allclose(base["z_hat"], nocomp["z_hat"], atol=1e-3)  # ... and only through u
    assert np.abs(euler["z_hat"]).max() > 1.0 or not np.all(np.isfinite(euler["z_hat"]))  # Euler diverges


def test_simulate_options_change_what_they_should(tmp_path, capsys):
    def sim(*extra, duration="0.4"):
        out = tmp_path / "o.csv"
        rc, _, err = run_cli(capsys, "simulate", "--x0", "0,3.0,0,0", "--duration", duration, *extra, "--out", str(out))
        assert rc == 0, err
        return read_table_csv(out)

    base = sim()
    assert len(sim("--ts", "0.005")["t"]) == 80 and len(base["t"]) == 160
    assert len(sim("--mode", "continuous", "--output-dt", "0.002")["t"]) == 201
    coarse = sim("--substeps", "5")
    assert 0 < np.abs(coarse["q2"] - base["q2"]).max() < 5e-3  # 0.5 ms against 0.1 ms steps (measured 1.7e-3 rad)
    noisy = [sim("--noise-pendulum", "1e-3", "--seed", s) for s in ("1", "1", "2")]
    np.testing.assert_array_equal(noisy[0]["u"], noisy[1]["u"])
    assert not np.allclose(noisy[0]["u"], noisy[2]["u"]) and not np.allclose(noisy[0]["u"], base["u"])
    jit = [sim("--jitter", "0.2", "--seed", s) for s in ("1", "2")]
    assert not np.allclose(jit[0]["q2"], base["q2"]) and not np.allclose(jit[0]["q2"], jit[1]["q2"])
    assert np.abs(jit[0]["q2"] - base["q2"]).max() < 0.05
    filt = sim("--velocity", "filtered")
    assert not np.allclose(filt["u"], base["u"]) and np.abs(filt["q2"] - base["q2"]).max() < 0.05
    # continuous time with saturation: a start that needs more than the motor has
    far = sim("--mode", "continuous", "--x0", "0,2.75,0,2", duration="1.0")
    assert np.abs(far["u"]).max() == pytest.approx(4.0) and np.all(np.abs(far["u"]) <= 4.0 + 1e-12)
    free = sim("--mode", "continuous", "--x0", "0,2.75,0,2", "--no-saturation", duration="1.0")
    assert abs(free["u"][0]) > 4.5  # the loop asks for more than the motor has


@pytest.mark.parametrize(
    "argv, words",
    [
        (["simulate", "--bogus"], "unknown option --bogus"),
        (["simulate", "--x0", "1,2,3", "--duration", "1", "--out", "a.csv"], "expected 4 values"),
        (["simulate", "--x0", "1,nan,0,0", "--duration", "1", "--out", "a.csv"], "finite"),
        (["simulate", "--x0", "1,x,0,0", "--duration", "1", "--out", "a.csv"], "numbers"),
        (["simulate", "--x0", "0,3,0,0", "--duration", "0", "--out", "a.csv"], "positive"),
        (["simulate", "--x0", "0,3,0,0", "--duration", "-2", "--out", "a.csv"], "positive"),
        (["simulate", "--x0", "0,3,0,0", "--duration", "1", "--qd1", "nan", "--out", "a.csv"], "finite"),
        (["simulate", "--x0", "0,3,0,0", "--duration", "1", "--out", "a.csv", "--k1", "1.2", "--k2", "1"], "(A1)"),
        (["simulate", "--x0", "0,3,0,0", "--duration", "1", "--out", "a.csv", "--k3", "0.1"], "(A3)"),
        (["simulate", "--x0", "0,3,0,0", "--duration", "1", "--out", "a.txt"], ".csv"),
        (
            ["simulate", "--mode", "fast", "--x0", "0,3,0,0", "--duration", "1", "--out", "a.csv"],
            "--mode: expected one of sampled, continuous, got 'fast'",
        ),
        (["info", "--kv", "-1"], "positive"),
        (["frobnicate"], "invalid choice"),
        ([], "command is required"),
    ],
)
def test_bad_input_one_line_nonzero(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, _, err = run_cli(capsys, *argv)
    assert rc != 0
    lines = [ln for ln in err.splitlines() if ln.startswith("idapbc:")]
    assert len(lines) == 1 and words in lines[0], err
    assert "Traceback" not in err


def test_start_outside_md_region_warns(tmp_path, capsys):
    rc, _, err = run_cli(
        capsys, "simulate", "--x0", "0,2.5,0,0", "--duration", "0.05", "--out", str(tmp_path / "w.csv")
    )
    assert rc == 0
    assert "warning" in err and "Md > 0" in err


def test_info_json(capsys):
    rc, out, _ = run_cli(capsys, "info", "--json")
    assert rc == 0
    rep = json.loads(out)
    assert rep["epsilon_rad"] == pytest.approx(0.5472, abs=1e-4)
    assert rep["epsilon_deg"] == pytest.approx(31.35, abs=0.01)
    assert rep["k3_bound"] == pytest.approx(0.1299, abs=1e-4)
    assert rep["A1"]["holds"] and rep["A3"]["holds"]
    lo, hi = rep["md_positive_q2_interval_rad"]
    assert lo < math.pi < hi
    assert len(rep["discrepancies"]) == 3
    rc, out, _ = run_cli(capsys, "info")
    assert rc == 0 and "epsilon" in out and "(A3)" in out


@pytest.mark.slow
def test_reproduce_shows_what_the_paper_showed(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "reproduce", "--out", str(tmp_path))
    assert rc == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    for case in ("compensated", "uncompensated"):
        for key in ("q1_mean_error_deg", "q1_peak_to_peak_deg", "q2_peak_to_peak_deg", "u_max"):
            assert isinstance(s[case][key], float)
        assert s[case]["u_max"] <= 4.0 + 1e-9
    c, u = s["compensated"], s["uncompensated"]
    # without compensation both joints keep oscillating ...
    assert u["q1_peak_to_peak_deg"] > 10.0 and u["q2_peak_to_peak_deg"] > 2.0
    # ... with it they settle near the target with a small residual
    assert c["q1_peak_to_peak_deg"] < 3.0 and abs(c["q1_mean_error_deg"]) < 1.0 and c["q2_peak_to_peak_deg"] < 1.5
    assert u["q1_peak_to_peak_deg"] > 10 * c["q1_peak_to_peak_deg"]
    for name in (
        "fig3_q1_uncompensated.png",
        "fig4_q2_uncompensated.png",
        "fig5_q1_compensated.png",
        "fig6_q2_compensated.png",
        "compensated.csv",
        "uncompensated.csv",
    ):
        assert (tmp_path / name).stat().st_size > 1000
    tab = read_table_csv(tmp_path / "compensated.csv")
    assert len(tab["t"]) == 8000
    # the table of docs/twin.md is what this command prints, to the digits it shows
    rows = {"without compensation": u, "with compensation": c}
    keys = ("q1_mean_error_deg", "q1_peak_to_peak_deg", "q2_peak_to_peak_deg", "u_max")
    page = (Path(__file__).resolve().parents[1] / "docs" / "twin.md").read_text()
    for line in page.splitlines():
        cells = [x.strip() for x in line.strip("|").split("|")]
        if cells[0] in rows:
            for key, cell in zip(keys, cells[1:]):
                text = cell.replace("°", "").replace("N·m", "").replace("−", "-").strip()
                half = 0.5 * 10.0 ** -len(text.split(".")[1]) if "." in text else 0.5
                assert abs(float(text) - rows[cells[0]][key]) <= half + 1e-9, (cells, key)
            rows.pop(cells[0])
    assert not rows, f"docs/twin.md has no row for {set(rows)}"


def test_console_entry_point_no_traceback(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "idapbc_jax", "simulate", "--x0", "0,3", "--duration", "1", "--out", "x.csv"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr


def test_an_unexpected_error_inside_a_fit_exits_1_not_as_bad_input(tmp_path, monkeypatch, capsys):
    """Only the log's and the settings' errors are bad input (exit 2); a ValueError raised by the
    fit's own arithmetic is the tool's fault: exit 1, its type named, the traceback on request."""
    import identification as idn
    from idapbc_jax.cli import _identify

    t = np.arange(2001) * 1e-3
    idn.save_log_csv(tmp_path / "j.csv", t, np.sin(t)[:, None], np.cos(t))

    def broken(*args, **kwargs):
        raise ValueError("math domain error")

    monkeypatch.setattr(_identify, "fit", broken)
    assert main(["identify", str(tmp_path / "j.csv"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "error (ValueError): math domain error" in err and "--traceback" in err
    assert not (tmp_path / "o" / "result.json").exists()
