"""A loop that fell says so: the verdict of a simulated run (fell, left the interval where Md ≻ 0,
not upright at the end), from tables made here, from the Python ``simulate`` and from the CLI."""

import json
import math

import numpy as np
import pytest

import idapbc_jax as ij
from idapbc_jax.cli import main


def table(q2):
    q2 = np.asarray(q2, dtype=float)
    return {"t": np.arange(q2.size) * 0.01, "q2": q2}


def test_the_verdict_of_tables_made_here():
    half = ij.admissible_q2_halfwidth(ij.Rig(), ij.Gains())
    up = ij.loop_verdict(ij.System(), table(np.full(300, math.pi) + 0.01 * np.sin(np.arange(300))))
    assert up.ok and not up.messages() and up.strip_halfwidth_rad == pytest.approx(half)
    # around the circle: 3π is upright too, and -π
    assert ij.loop_verdict(ij.System(), table(np.full(300, 3 * math.pi))).ok
    assert ij.loop_verdict(ij.System(), table(np.full(300, -math.pi))).ok
    # a fall from upright to hanging at 1 rad/s: out of the strip first, below the horizontal later
    q2 = math.pi - np.minimum(np.arange(400) * 0.01, math.pi)
    v = ij.loop_verdict(ij.System(), table(q2))
    assert v.left_strip and v.fell and not v.upright_at_end and not v.ok
    assert v.left_strip_at_s == pytest.approx(math.ceil(half / 0.01) * 0.01, abs=0.011)
    assert v.fell_at_s == pytest.approx(math.pi / 2, abs=0.011)
    assert any("fell" in m for m in v.messages())
    # a limit cycle wider than the strip, never falling: the strip and the end are said
    wide = ij.loop_verdict(ij.System(), table(math.pi + 1.0 * np.sin(np.arange(400) * 0.05)))
    assert wide.left_strip and not wide.fell and not wide.upright_at_end
    assert any("Md > 0" in m for m in wide.messages())
    assert not ij.loop_verdict(ij.System(), table([math.pi, np.nan])).finite


def test_simulate_warns_when_the_pendulum_falls(tmp_path, capsys):
    weak = ij.Experiment(torque_limit=0.3)
    with pytest.warns(ij.LoopWarning, match="fell"):
        ij.simulate(ij.System(), weak, [0, math.radians(170), 0, 0], 2.0)
    out = tmp_path / "fall.csv"
    assert (
        main(["simulate", "--x0", "0,170deg,0,0", "--duration", "2", "--torque-limit", "0.3", "--out", str(out)]) == 0
    )
    err = capsys.readouterr().err
    assert "idapbc: warning: the pendulum fell" in err
    verdict = json.loads(out.with_suffix(".meta.json").read_text())["verdict"]
    assert verdict["fell"] and not verdict["ok"]
    assert main(["simulate", "--x0", "0,170deg,0,0", "--duration", "2", "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err
    assert json.loads(out.with_suffix(".meta.json").read_text())["verdict"]["ok"]
