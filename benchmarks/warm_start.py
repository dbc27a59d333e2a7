"""The command line's warm start: time to first output of two identical calls, with JAX's
persistent compilation cache on (a fresh cache folder) and off.

Run: python benchmarks/warm_start.py [--json FILE]. Each command runs in its own process, as a
user would run it; "first output" is the first line that reports a result of the command (the
file written, the first iteration, the first chunk of starts).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMMANDS = {
    "simulate": (["simulate", "--x0", "0,170deg,0,0", "--duration", "10", "--out", "{out}/s.csv"], "wrote "),
    "tune": (["tune", "--steps", "2", "--ics", "4", "--test-ics", "4", "--horizon", "2", "--out", "{out}/t"], "iter "),
    "doa": (["doa", "--grid", "q2=170deg:190deg:5", "dq2=-1:1:4", "--duration", "4", "--out", "{out}/d"], "  20/20"),
}


def first_output(argv: list[str], marker: str, env: dict) -> tuple[float, float]:
    """(seconds to the first line starting with ``marker``, seconds to the end) of one call."""
    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-m", "idapbc_jax", *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    first = float("nan")
    assert p.stdout is not None
    for line in p.stdout:
        if first != first and line.startswith(marker):
            first = time.perf_counter() - t0
    if p.wait() != 0:
        raise SystemExit(f"{' '.join(argv)} failed")
    return first, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, (argv, marker) in COMMANDS.items():
            for cache in (False, True):
                env = dict(os.environ, IDAPBC_CACHE_DIR=str(Path(tmp) / f"cache-{name}"))
                env.pop("IDAPBC_NO_CACHE", None)
                if not cache:
                    env["IDAPBC_NO_CACHE"] = "1"
                a = [x.format(out=tmp) for x in argv]
                (first1, total1), (first2, total2) = first_output(a, marker, env), first_output(a, marker, env)
                rows.append(
                    {
                        "command": name,
                        "cache": cache,
                        "first_call_to_first_output_s": first1,
                        "second_call_to_first_output_s": first2,
                        "speedup": first1 / first2,
                        "first_call_total_s": total1,
                        "second_call_total_s": total2,
                    }
                )
                print(
                    f"{name:9s} cache {'on ' if cache else 'off'}: first output {first1:6.2f} s -> {first2:6.2f} s "
                    f"({first1 / first2:.1f}x); whole call {total1:6.2f} s -> {total2:6.2f} s",
                    flush=True,
                )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
