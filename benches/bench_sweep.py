"""A sweep over tracker options against one cell of it, side by side, with and without shared inputs.

Three runs of ``minksort sweep`` as a user types them, in one loop of fresh processes and fresh
folders (interpreter start included): one cell (the base), the same base and four more cells
that change only a tracker option or the detector threshold (``--cells 5``), with the cells'
inputs shared (the default) and with ``--no-share``; then the shared sweep once more into its
finished folder (a second identical run: only the tables are written). Each sweep's results are
checked equal cell for cell between sharing and not. Prints wall seconds and the ratios to the
one-cell run (the goal: five cells <= 1.3x one cell; the rerun only the report).

    .venv/bin/python benches/bench_sweep.py                   # base quick, 5 cells
    .venv/bin/python benches/bench_sweep.py --base tiny       # seconds, a smoke run
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: the four cells beside the base: two tracker options, two detector thresholds (main tables)
OTHERS = ('tracker_options = { "position_gate" = 9.0 }',
          'tracker_options = { "max_age" = 3 }',
          "main_threshold = 0.1\nthresholds = [0.1]",
          "main_threshold = 0.9\nthresholds = [0.9]")


def sweep_file(base: str, cells: int) -> str:
    lines = [f'base = "{base}"', "seed = 0", "[[cell]]", 'name = "base"']
    for i, change in enumerate(OTHERS[:cells - 1]):
        lines += ["[[cell]]", f'name = "cell-{i + 1}"', change]
    return "\n".join(lines) + "\n"


def minksort() -> list:
    script = Path(sys.executable).with_name("minksort")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "minksort"]


def timed(cmd: list) -> float:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if out.returncode != 0:
        raise SystemExit(f"failed ({out.returncode}): {' '.join(cmd)}\n{out.stderr[-2000:]}")
    return time.perf_counter() - t0


def cell_tables(run: Path) -> dict:
    return {c.name: {k: v for k, v in json.loads((c / "results.json").read_text()).items() if k != "seconds"}
            for c in sorted((run / "cells").iterdir())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="quick", help="the base experiment preset")
    ap.add_argument("--cells", type=int, default=5, choices=range(2, len(OTHERS) + 2))
    ap.add_argument("--workers", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        one, many = tmp / "one.toml", tmp / "many.toml"
        one.write_text(sweep_file(args.base, 1))
        many.write_text(sweep_file(args.base, args.cells))
        base = minksort() + ["sweep", "--no-progress", "--workers", str(args.workers)]
        t = {"one cell": timed(base + [str(one), "--out", str(tmp / "one")]),
             f"{args.cells} cells, shared": timed(base + [str(many), "--out", str(tmp / "shared")]),
             f"{args.cells} cells, --no-share": timed(base + [str(many), "--out", str(tmp / "alone"), "--no-share"]),
             f"{args.cells} cells, shared, again": timed(base + [str(many), "--out", str(tmp / "shared")])}
        if cell_tables(tmp / "shared") != cell_tables(tmp / "alone"):
            raise SystemExit("the shared sweep's results differ from the unshared one's")
    print(f"minksort sweep on base {args.base!r} (wall seconds, fresh processes; results equal with and "
          "without sharing):")
    for name, secs in t.items():
        print(f"  {name:28s} {secs:8.1f} s  {secs / t['one cell']:5.2f}x one cell")
    return 0


if __name__ == "__main__":
    sys.exit(main())
