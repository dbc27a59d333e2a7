"""Fetch the EMPS benchmark's data into ../shared/data/emps (see docs/data.md).

    python tools/fetch_emps.py                      # download the benchmark's zip and extract it
    python tools/fetch_emps.py --url URL            # the zip from another address
    python tools/fetch_emps.py --zip EMPS.zip       # a zip downloaded by hand

The data: A. Janot, M. Gautier, M. Brunot, "Data set and reference models of EMPS", 2019 Workshop
on Nonlinear System Identification Benchmarks; https://www.nonlinearbenchmark.org/benchmarks/emps.
Standard library only. Not run by the CI; check the benchmark's page for the current link and the
data's terms.
"""

from __future__ import annotations

import argparse
import io
import sys
import urllib.request
import zipfile
from pathlib import Path

# the address the benchmark's official loader (the nonlinear_benchmarks package) downloads EMPS.zip from
DEFAULT_URL = "https://drive.google.com/uc?export=download&id=1zwoXYa9-3f8NQ0ohzmjpF7UxbNgRTHkS"
PAGE = "https://www.nonlinearbenchmark.org/benchmarks/emps"
REQUIRED = ("DATA_EMPS.mat", "DATA_EMPS_PULSES.mat")
KEEP = (".mat", ".txt", ".pdf")
DEST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "emps"


def download(url: str) -> bytes:
    request = urllib.request.Request(url, headers={"User-Agent": "idapbc-jax fetch_emps"})
    with urllib.request.urlopen(request, timeout=120) as response:
        return response.read()


def extract(data: bytes, dest: Path) -> list[Path]:
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        raise SystemExit(f"what was downloaded is not a zip file; take the zip's link from {PAGE} (--url)") from None
    members = {Path(m).name: m for m in archive.namelist() if not m.endswith("/")}
    missing = [n for n in REQUIRED if n not in members]
    if missing:
        raise SystemExit(f"the zip has no {', '.join(missing)}; is it the EMPS benchmark's? ({PAGE})")
    dest.mkdir(parents=True, exist_ok=True)
    written = []
    for name, member in sorted(members.items()):
        if name.endswith(KEEP) and not name.startswith("."):
            (dest / name).write_bytes(archive.read(member))
            written.append(dest / name)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--url", default=DEFAULT_URL, help="where to download the zip from")
    source.add_argument("--zip", type=Path, help="a zip file downloaded by hand")
    parser.add_argument("--dest", type=Path, default=DEST, help=f"where the files go (default {DEST})")
    args = parser.parse_args(argv)
    data = args.zip.read_bytes() if args.zip else download(args.url)
    for path in extract(data, args.dest):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
