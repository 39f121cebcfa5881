"""The plug-in protocol's cost per frame: a tracker as an in-process class against the same
tracker as a ``cmd:`` process (the Python reference client, and the compiled Rust example when
built), 30 detections a frame, side by side in one run.

    .venv/bin/python benches/bench_plugins.py [--frames 2000] [--detections 30] [--inputs]

Prints milliseconds per frame (median of --repeat runs) and the difference to the class. The
class and the Python client run the same Python tracker, so their difference is the protocol's
cost with a Python client (JSON both ways, the pipe round trip); the compiled client's whole
time per frame (bench side included) bounds the protocol's cost with a fast client.

``--inputs`` adds the extra inputs a tracker may ask for, to the same nearest-centre tracker (which
ignores them) as a class and as a Python process: ``features`` (128-d) and ``crops`` (an RGB-D
crop of 40 x 40 pixels per detection from a 640 x 480 frame; the frame's images are made once, so
reading PNGs is not in the time): the difference is what sending them costs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> int:
    from minksort import Camera
    from minksort.pipeline.frames import track_frames
    from minksort.trackers.plugins import SequenceInfo, load_tracker

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--detections", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--inputs", action="store_true", help="also time the features and crops inputs")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n, f = args.detections, args.frames
    centres = rng.uniform(-0.5, 0.5, (n, 3)) + [0, 0, 1]
    frame = np.repeat(np.arange(1, f + 1), n)
    dets = {"frame": frame, "mean": np.tile(centres, (f, 1)) + rng.normal(0, 0.003, (n * f, 3)),
            "cov": np.tile(np.eye(3) * 1e-4, (n * f, 1, 1)), "box": np.tile([10.0, 10, 20, 20], (n * f, 1)),
            "score": rng.uniform(0.5, 1, n * f), "radius": np.full(n * f, 0.03)}
    K = {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    cam = Camera(K, np.eye(4))
    specs = {"class": "plugins.nearest:Nearest",
             "cmd (Python client)": f"cmd:{sys.executable} {ROOT / 'tests' / 'plugins' / 'nearest.py'}"}
    for profile in ("release", "debug"):
        exe = ROOT / "target" / profile / "nearest-tracker"
        if exe.exists():
            specs[f"cmd (Rust, {profile})"] = f"cmd:{exe}"
            break
    runs = {name: (spec, {}) for name, spec in specs.items()}
    if args.inputs:
        feats = rng.normal(size=(n * f, 128)).astype(np.float32)
        feats /= np.linalg.norm(feats, axis=1, keepdims=True)
        rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
        depth = rng.uniform(0.3, 1.0, (480, 640)).astype(np.float32)
        boxes = np.tile([100.0, 100, 40, 40], (n * f, 1))
        client = ROOT / "tests" / "plugins" / "nearest.py"
        for what, cls, extra in (("features", "NearestWantingFeatures", {"features": feats}),
                                 ("crops", "NearestWantingCrops", {"images": lambda k: (rgb, depth), "box": boxes})):
            runs[f"{what}: class"] = (f"plugins.nearest:{cls}", extra)
            runs[f"{what}: cmd (Python)"] = (f"cmd:{sys.executable} {client} --wants {what}", extra)
    res = {}
    for name, (spec, extra) in runs.items():
        d = dict(dets, box=extra["box"]) if "box" in extra else dets
        times = []
        for _ in range(args.repeat):
            with load_tracker(spec) as s:
                t0 = time.perf_counter()
                track_frames(s.sequence(SequenceInfo("bench", f, K)), d, list(range(1, f + 1)),
                             cameras=lambda k: cam, features=extra.get("features"), images=extra.get("images"))
                times.append((time.perf_counter() - t0) / f * 1000)
        res[name] = statistics.median(times)
    print(f"{n} detections a frame, {f} frames, median of {args.repeat}")
    for name, ms in res.items():
        ref = name.split(":")[0] + ": class" if ":" in name else "class"
        extra = "" if name == ref else f"  (+{ms - res[ref]:.3f} ms over the class)"
        print(f"  {name:24s} {ms:.3f} ms per frame{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
