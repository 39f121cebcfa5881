"""Do hand-made features carry identity? Nearest-neighbour retrieval on a finished run's test plants.

    .venv/bin/python benches/feature_retrieval.py RUN

For the colour histogram, the D2 shape histogram, both concatenated (:mod:`minksort.features`)
and the run's networks: over the ``paper`` detections that cover a ground-truth tomato, per
test plant, the share whose nearest other detection in feature space (cosine) is the same
tomato, overall and among detections with another tomato closer than 10 cm in 3D (the
neighbours position alone confuses) -- the recipe of ``Experiment.feature_diagnostics``, which
gives the networks' numbers of the run's report. Reads the run only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from minksort.experiments.baselines import run_info
from minksort.features import colour_histogram, colour_shape_histogram, shape_histogram
from minksort.io.detections import load_detections

HAND_MADE = {
    "colour histogram": colour_histogram,
    "shape (D2) histogram": shape_histogram,
    "colour + shape histogram": colour_shape_histogram,
}


def retrieval(feats: np.ndarray, ids: np.ndarray, pos: np.ndarray, radius: float = 0.1) -> tuple:
    """(hits, total, near hits, near total) of nearest-other-detection retrieval."""
    f = np.asarray(feats, np.float64)
    f = f / np.linalg.norm(f, axis=1, keepdims=True)
    dist = 1.0 - f @ f.T
    np.fill_diagonal(dist, np.inf)
    nearest = np.argmin(dist, axis=1)
    same = ids[:, None] == ids[None, :]
    np.fill_diagonal(same, False)
    close = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2) < radius
    np.fill_diagonal(close, False)
    near_hits = near_total = 0
    for i in np.flatnonzero((close & ~same).any(axis=1)):
        cand = np.flatnonzero(close[i])
        near_total += 1
        near_hits += int(ids[cand[np.argmin(dist[i, cand])]] == ids[i])
    return int(np.sum(ids[nearest] == ids)), len(f), near_hits, near_total


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    args = ap.parse_args(argv)
    info = run_info(args.run)
    layout = info.layout
    losses = [loss for loss in info.cfg.get("losses", []) if loss]
    totals: dict[str, list] = {}
    for d in layout.plant_dirs("test"):
        dets = load_detections(layout.detections_path(d, "paper"))
        ok = dets["gt_id"] > 0
        if ok.sum() < 2:
            continue
        ids, pos = dets["gt_id"][ok], dets["mean"][ok]
        clouds = [c for c, k in zip(dets["clouds"], ok) if k]
        kinds = {name: fn(clouds) for name, fn in HAND_MADE.items()}
        for loss in losses:
            path = layout.features_path(d, "paper", loss)
            if path.exists():
                kinds[f"network {loss}"] = np.load(path)[ok]
        for name, f in kinds.items():
            t = totals.setdefault(name, [0, 0, 0, 0])
            for k, v in enumerate(retrieval(f, ids, pos)):
                t[k] += v
    print(f"{args.run}: test plants, paper detections of real tomatoes")
    print("| features | dim | nearest is the same tomato (all) | (another tomato within 10 cm) |")
    print("|---|---|---|---|")
    for name, (h, n, nh, nn) in totals.items():
        dim = {"colour histogram": 64, "shape (D2) histogram": 16, "colour + shape histogram": 80}.get(name, "")
        print(f"| {name} | {dim} | {h / n:.3f} ({h} / {n}) | {nh / nn:.3f} ({nh} / {nn}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
