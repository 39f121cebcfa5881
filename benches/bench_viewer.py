"""Viewer benchmark: how long ``minksort view`` takes to log a 100-view plant and how large the
.rrd file is, with and without the images.

One plant of the default preset (10 x 10 views, 640 x 480) is generated (or taken from
``--data``), detected with the paper's simulated detector and tracked in random order; then
``load_run`` (read the sequence, replay the tracker keeping every step's world model, CLEAR
errors) and ``log_run`` to an .rrd file are timed separately, ``--repeat`` times (median).

    .venv/bin/python benches/bench_viewer.py [--data DIR/plant-0000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a sequence folder (default: generate one, 10x10 views)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from minksort.io.detections import save_detections
    from minksort.io.mot import write_mot
    from minksort.perception.localise import detect_sequence
    from minksort.pipeline.orders import frame_order
    from minksort.pipeline.tracking import track_sequence
    from minksort.sim.generate import generate_dataset
    from minksort.viewer.log import load_run, log_run

    with tempfile.TemporaryDirectory() as tmp:
        seq = args.data
        if seq is None:
            t0 = time.perf_counter()
            generate_dataset(tmp, preset="default", plants=1, seed=0, progress=False)
            seq = os.path.join(tmp, "plant-0000")
            print(f"generated {seq} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        dets = detect_sequence(seq, "paper", threshold=0.5, seed=0, progress=False)
        dets_path, tracks_path = os.path.join(tmp, "dets.npz"), os.path.join(tmp, "tracks.txt")
        save_detections(dets_path, dets)
        from minksort.io.dataset import SequenceReader

        n = SequenceReader(seq).num_frames
        write_mot(tracks_path, track_sequence(dets, frame_order(n, "random", seed=0)))
        print(f"{n} views, {len(dets['frame'])} detections", file=sys.stderr)
        rows = []
        for images, plant in ((True, True), (False, True), (False, False)):
            t_load, t_log, size = [], [], 0
            for r in range(args.repeat):
                out = os.path.join(tmp, f"run-{r}.rrd")
                t0 = time.perf_counter()
                run = load_run(seq, detections=dets_path, tracks=tracks_path, order="random", seed=0)
                t1 = time.perf_counter()
                s = log_run(run, out=out, images=images, plant=plant)
                t2 = time.perf_counter()
                t_load.append(t1 - t0)
                t_log.append(t2 - t1)
                size = os.path.getsize(out)
                os.unlink(out)
            rows.append((images, plant, statistics.median(t_load), statistics.median(t_log), size, s))
    print(f"{'images':>6} {'plant':>5} {'load+replay s':>13} {'log s':>7} {'total s':>7} {'ms/view':>7} {'MB':>7}")
    for images, plant, tl, tg, size, s in rows:
        print(f"{'yes' if images else 'no':>6} {'yes' if plant else 'no':>5} {tl:>13.2f} {tg:>7.2f} {tl + tg:>7.2f} "
              f"{1000 * (tl + tg) / s['steps']:>7.1f} {size / 1e6:>7.2f}")
    s = rows[0][5]
    print(f"steps {s['steps']}, detections {s['detections']}, objects {s['objects_last']}, ID switches "
          f"{s['id_switches']}, FP {s['false_positives']}, missed {s['missed']}, plant fruits {s['plant_fruits']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
