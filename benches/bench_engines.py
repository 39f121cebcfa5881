"""One experiment preset from nothing on the local engine and on Ray, side by side: the overhead.

    .venv/bin/python benches/bench_engines.py --preset quick --out runs/bench-engines [--repeat 1]

Each repetition runs the preset into a fresh folder per engine (alternating the order, so that a
change in the machine's load hits both), timing the whole call: for ``ray`` that includes
starting a local Ray on this machine (``ray.init``, every core, no dashboard) and stopping it.
Prints the wall time per engine and stage (from each run's stages.json), the Ray start-up
alone, and whether the two engines' results.json agree (they must: same config, same seed).
Every run uses the same folder path (moved aside after), so the detection files, which record
their sequence's absolute path, can be compared byte for byte too.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import time
from pathlib import Path


def _run(preset: str, out: Path, engine: str, workers: int) -> float:
    from minksort.experiments.config import get_preset
    from minksort.experiments.runner import Experiment

    t0 = time.perf_counter()
    exp = Experiment(get_preset(preset), out, seed=0, workers=workers, progress=False, log=lambda _: None,
                     engine=engine)
    exp.run()  # closes the engine (stops the local Ray it started)
    return time.perf_counter() - t0


def _stages(out: Path) -> dict:
    got: dict = {}
    for e in json.loads((out / "stages.json").read_text())["stages"]:
        name = e["stage"].split(":")[0]
        got[name] = got.get(name, 0.0) + e["seconds"]
    return got


def _results(out: Path) -> dict:
    r = json.loads((out / "results.json").read_text())
    r.pop("seconds")
    return r


def _ray_startup() -> float:
    import logging

    import ray

    t0 = time.perf_counter()
    ray.init(address="local", include_dashboard=False, logging_level=logging.WARNING)
    ray.get(ray.remote(lambda: 1).remote())  # one task: a worker process is up
    dt = time.perf_counter() - t0
    ray.shutdown()
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--out", required=True, help="scratch folder (emptied)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--workers", type=int, default=0, help="local processes / local Ray CPUs (0: every core)")
    args = ap.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    base = Path(args.out).absolute()
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    walls: dict = {"local": [], "ray": []}
    stages: dict = {"local": [], "ray": []}
    kept: dict = {}
    for k in range(args.repeat):
        for engine in (("local", "ray") if k % 2 == 0 else ("ray", "local")):
            run = base / "run"
            load = os.getloadavg()[0]
            wall = _run(args.preset, run, engine, args.workers)
            walls[engine].append(wall)
            stages[engine].append(_stages(run))
            print(f"{engine:5s} repeat {k}: {wall:7.1f} s (load {load:.1f} at start)", flush=True)
            dest = base / f"{engine}-{k}"
            run.rename(dest)
            kept.setdefault(engine, dest)
    same = _results(kept["local"]) == _results(kept["ray"])
    startup = _ray_startup()
    print(f"\npreset {args.preset}, {os.cpu_count()} cores; results.json equal across engines: {same}")
    print(f"local Ray start-up (ray.init + first task): {startup:.1f} s\n")
    names = list(dict.fromkeys(n for e in stages.values() for s in e for n in s))
    print("| stage | local (s) | ray (s) |\n|---|---|---|")
    for n in names:
        cols = [statistics.median(s.get(n, 0.0) for s in stages[e]) for e in ("local", "ray")]
        print(f"| {n} | {cols[0]:.1f} | {cols[1]:.1f} |")
    med = {e: statistics.median(w) for e, w in walls.items()}
    print(f"| **whole call** | **{med['local']:.1f}** | **{med['ray']:.1f}** |")
    print(f"\nray / local: {med['ray'] / med['local']:.2f}x ({med['ray'] - med['local']:+.1f} s)")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
