"""What making dataset writes durable costs: the same work with fsync on and with ``os.fsync``
replaced by a no-op, side by side (ABAB...), each run in a fresh subprocess.

Two workloads:

* ``generate``: ``minksort sim generate --preset tiny --plants 2 --views 2x2`` (the kill tests'
  input: rendering dominates);
* ``writer``: ``SequenceWriter`` alone writing 200 frames of 160 x 120 (rgb, depth, instances;
  random pixels, so PNG barely compresses) and finishing: the I/O path with nothing else in it.

``--size 640x480`` runs both at the default camera size (generate: the default preset,
2 plants x 2 x 2 views).

Each run prints its wall time and the number of fsync calls (files and folders); the script
prints the medians and the ratio with / without.

    .venv/bin/python benches/bench_fsync.py                 # both, 5 pairs each
    .venv/bin/python benches/bench_fsync.py --pairs 3 --size 640x480 --frames 50
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, os, sys, time
mode, workload, out, W, H, frames = sys.argv[1], sys.argv[2], sys.argv[3], *map(int, sys.argv[4:7])
calls = [0]
real = os.fsync
def counted(fd):
    calls[0] += 1
    if mode == "fsync":
        real(fd)
os.fsync = counted
import numpy as np
if workload == "generate":
    from minksort.sim.generate import generate_dataset
    t0 = time.perf_counter()
    generate_dataset(out, preset="tiny" if (W, H) == (160, 120) else "default", plants=2, views=(2, 2),
                     width=W, height=H, progress=False)
    dt = time.perf_counter() - t0
else:
    from minksort.io.dataset import SequenceWriter
    K = {"fx": 200.0, "fy": 200.0, "cx": W / 2, "cy": H / 2, "width": W, "height": H}
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 1.5, (H, W))
    inst = rng.integers(0, 8, (H, W)).astype(np.uint16)
    t0 = time.perf_counter()
    w = SequenceWriter(out, K, source={"generator": "bench_fsync"})
    for n in range(1, frames + 1):
        w.write_frame(n, rgb, depth, inst, np.eye(4))
    w.finish(None, None)
    dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "fsyncs": calls[0]}))
"""


def run(mode: str, workload: str, size: tuple, frames: int) -> dict:
    out = tempfile.mkdtemp(prefix=f"bench-fsync-{mode}-", dir=os.environ.get("BENCH_DIR"))
    target = os.path.join(out, "ds")
    try:
        r = subprocess.run([sys.executable, "-c", CHILD, mode, workload, target, *map(str, size), str(frames)], check=True,
                           capture_output=True, text=True)
        return json.loads(r.stdout.strip().splitlines()[-1])
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--only", choices=["generate", "writer"])
    ap.add_argument("--size", default="160x120", help="frame size WxH (generate: the tiny preset at 160x120, "
                    "else the default preset at this size)")
    ap.add_argument("--frames", type=int, default=200, help="frames of the writer workload")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    for workload in (["generate", "writer"] if args.only is None else [args.only]):
        got = {"fsync": [], "nofsync": []}
        for k in range(args.pairs):
            # alternate which goes first, so a load change hits both sides alike
            order = ("fsync", "nofsync") if k % 2 == 0 else ("nofsync", "fsync")
            for mode in order:
                r = run(mode, workload, size, args.frames)
                got[mode].append(r)
                print(f"{workload:8s} {args.size} {mode:8s} {r['seconds']:8.3f} s  fsync calls {r['fsyncs']}", flush=True)
        med = {m: statistics.median(x["seconds"] for x in v) for m, v in got.items()}
        print(f"{workload} {args.size}: median with fsync {med['fsync']:.3f} s, without {med['nofsync']:.3f} s, "
              f"ratio {med['fsync'] / med['nofsync']:.2f} ({got['fsync'][0]['fsyncs']} fsync calls), "
              f"{time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
