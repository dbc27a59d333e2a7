"""Every result reruns from its own provenance: its recorded command line, run again in a fresh
folder, writes the same bytes; and the result given as ``--config`` to the command that wrote it
runs the same run (its data files byte for byte, its result the same but for the provenance).

``SOURCE_DATE_EPOCH`` fixes the time a result records, as reproducible builds do; the measured
speeds a result reports (starts per second, seconds) are the one thing allowed to differ.
"""

import json
import shutil

import numpy as np
import pytest

from idapbc_jax.cli import main

VOLATILE = {"created_utc", "starts_per_second", "elapsed_s", "seconds", "wall_s", "time_s", "argv"}
"""Keys whose values are the run's time or speed (and the command line, which a rerun changes)."""


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _files(folder):
    return {p.relative_to(folder).as_posix(): p for p in sorted(folder.rglob("*")) if p.is_file()}


def _json_same(x, y, strict: bool) -> bool:
    jx, jy = (_strip(json.loads(v)) for v in (x, y))
    if not strict:
        jx.pop("provenance", None), jy.pop("provenance", None)
    return jx == jy


def _npz_same(x, y, strict: bool) -> bool:
    """The same arrays, and the same metadata but for the volatile keys (and the provenance)."""
    with np.load(x) as zx, np.load(y) as zy:
        if set(zx.files) != set(zy.files):
            return False
        for k in zx.files:
            if k == "metadata":
                if not _json_same(str(zx[k]).encode(), str(zy[k]).encode(), strict):
                    return False
            elif not np.array_equal(zx[k], zy[k], equal_nan=zx[k].dtype.kind == "f"):
                return False
    return True


def _csv_same(x, y) -> bool:
    """The same table but for columns of wall time (seconds)."""
    rx, ry = (v.decode().splitlines() for v in (x, y))
    head = rx[0].split(",")
    keep = [i for i, h in enumerate(head) if h.strip() not in VOLATILE]
    return rx[0] == ry[0] and [[r.split(",")[i] for i in keep] for r in rx] == [
        [r.split(",")[i] for i in keep] for r in ry
    ]


def _same(a, b, names, json_strict=True):
    """Byte-identical files; where they differ, JSON and NPZ compared without the volatile keys,
    CSV without the columns of wall time."""
    diff = []
    for name in names:
        x, y = a[name].read_bytes(), b[name].read_bytes()
        if x == y:
            continue
        if name.endswith(".json") and _json_same(x, y, json_strict):
            continue
        if name.endswith(".npz") and _npz_same(a[name], b[name], json_strict):
            continue
        if name.endswith(".csv") and _csv_same(x, y):
            continue
        diff.append(name)
    return diff


# (inputs made first in the folder, the command, the result file that records it, the outputs)
CHAIN = [
    ["excite", "--duration", "1.5", "--out", "profile.csv"],
    ["simulate", "--torque", "profile.csv", "--sigma0", "1800", "--noise-arm", "5e-6", "--out", "log.csv"],
]
COMMANDS = {
    "simulate": (
        ["simulate", "--x0", "0,170deg,0,0", "--duration", "0.5", "--no-compensation", "--out", "out/r.csv"],
        "out/r.meta.json",
    ),
    "open_loop": (
        [
            "simulate",
            "--torque",
            "profile.csv",
            "--fc",
            "0.6",
            "--seed",
            "2",
            "--noise-pendulum",
            "1e-4",
            "--out",
            "out/log.csv",
        ],
        "out/log.meta.json",
    ),
    "reproduce": (
        ["reproduce", "--duration", "1", "--window", "0.5", "--ts", "0.005", "--out", "out"],
        "out/summary.json",
    ),
    "identify": (
        [
            "identify",
            "log.csv",
            "--model",
            "furuta",
            "--fit",
            "fc,fv",
            "--window",
            "0.5",
            "--max-iter",
            "3",
            "--gn-iter",
            "2",
            "--objective",
            "windows",
            "--restarts",
            "0",
            "--out",
            "out",
        ],
        "out/result.json",
    ),
    "tune": (
        [
            "tune",
            "--steps",
            "1",
            "--ics",
            "2",
            "--test-ics",
            "2",
            "--horizon",
            "0.5",
            "--allow-unstable",
            "--out",
            "out",
        ],
        "out/result.json",
    ),
    "design": (["design", "--starts", "2", "--box-fraction", "0.3", "--out", "out"], "out/result.json"),
    "doa": (
        [
            "doa",
            "--grid",
            "q2=170deg:190deg:3",
            "dq2=-1:1:2",
            "--duration",
            "2",
            "--window",
            "0.5",
            "--no-certify",
            "--out",
            "out",
        ],
        "out/summary.json",
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_result_reruns_from_its_own_provenance(name, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1797552000")
    first = tmp_path / "first"
    first.mkdir()
    monkeypatch.chdir(first)
    for argv in CHAIN:
        assert main(argv) == 0, argv
    argv, result = COMMANDS[name]
    assert main(argv) == 0, capsys.readouterr().err
    made = _files(first / "out")
    recorded = json.loads((first / result).read_text())
    assert recorded["provenance"]["argv"] == argv

    # 1. its recorded command line, in a fresh folder holding the same inputs: the same bytes
    second = tmp_path / "second"
    second.mkdir()
    for p in first.iterdir():
        if p.is_file():
            shutil.copy(p, second / p.name)
    monkeypatch.chdir(second)
    assert main(recorded["provenance"]["argv"]) == 0
    again = _files(second / "out")
    assert set(again) == set(made)
    assert not _same(made, again, sorted(made)), _same(made, again, sorted(made))

    # 2. the result as --config of its own command, into another folder: the same run
    monkeypatch.chdir(first)
    assert (
        main([argv[0], "--config", result, "--out", "rerun" + ("/r.csv" if result.endswith(".meta.json") else "")]) == 0
    )
    rerun = _files(first / "rerun")
    common = [k for k in made if k in rerun] if not result.endswith(".meta.json") else []
    if result.endswith(".meta.json"):
        (src,) = [k for k in made if k.endswith(".csv")]
        assert (first / "rerun" / "r.csv").read_bytes() == made[src].read_bytes()
        a = _strip(json.loads(made[src.replace(".csv", ".meta.json")].read_text()))
        b = _strip(json.loads((first / "rerun" / "r.meta.json").read_text()))
        assert a["config"] == b["config"] and {k: v for k, v in a.items() if k != "provenance"} == {
            k: v for k, v in b.items() if k != "provenance"
        }
    else:
        assert set(common) == set(made), set(made) - set(rerun)
        assert not _same(made, rerun, common, json_strict=False), _same(made, rerun, common, json_strict=False)
    capsys.readouterr()
