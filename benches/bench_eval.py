"""TrackEval vs `minksort.evaluate` on the same MOTChallenge files, side by side.

One sequence of --frames frames x --objects objects with realistic tracker errors (box jitter,
misses, false positives, id switches, fragmentation), written as our 12/13-column MOTChallenge
files. TrackEval 1.3 runs end to end as a user would run it (MotChallenge2DBox, MOT17
preprocessing, HOTA + CLEAR + Identity, reading the files); minksort.evaluate reads the same files.
Every metric is checked identical (1e-9) before the times are reported.

    .venv/bin/python benches/bench_eval.py                 # 1000 frames x 200 objects
    .venv/bin/python benches/bench_eval.py --frames 100    # quicker
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import minksort  # noqa: E402
from test_eval_trackeval import assert_same, make_sequence, trackeval_run  # noqa: E402  (same harness as the tests)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--objects", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=5, help="minksort runs (best is reported)")
    args = ap.parse_args()

    gt, tr = make_sequence(args.seed, n_objects=args.objects, n_frames=args.frames, miss=0.1, fp=0.05,
                           switch=0.003, frag=0.005, jitter=3.0, area=(1920, 1080))
    print(f"sequence: {args.frames} frames, {args.objects} objects, {len(gt)} GT rows, {len(tr)} tracker rows")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        te_per, _ = trackeval_run(tmp, {"seq": (gt, tr, args.frames)})
        t_te = time.perf_counter() - t0
        gpath = tmp / "te_gt" / "seq" / "gt" / "gt.txt"
        tpath = tmp / "te_trackers" / "trk" / "data" / "seq.txt"
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            ours = minksort.evaluate(gpath, tpath, seq_length=args.frames)
            times.append(time.perf_counter() - t0)
        assert_same(ours, te_per["seq"], label="benchmark")
    t_ours = min(times)
    print(f"identical: all metrics equal TrackEval's to 1e-9 "
          f"(HOTA {ours['HOTA']:.4f}, MOTA {ours['MOTA']:.4f}, IDF1 {ours['IDF1']:.4f})")
    print(f"TrackEval 1.3 (files -> HOTA+CLEAR+Identity): {t_te:8.3f} s")
    print(f"minksort.evaluate (files -> same metrics):    {t_ours:8.3f} s  (best of {args.repeat})")
    print(f"speed-up: {t_te / t_ours:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
