"""One question about the random-order collapse: is it the association of the authors' code?

The paper's own tracker code is not public; the same authors' public tracker
(github.com/drapado/mot-detr, ``tracking/``: static 3D Kalman filter, Q per processed frame,
squared Mahalanobis with the track covariance, gate 7.8147) associates differently from the
paper's equations: gated pairs get +1e5, the Mahalanobis matrix is then divided by its
maximum, and every pair the Hungarian solver assigns is kept unless its cost reaches 1e4. With
no appearance term (3D-SORT) nothing reaches 1e4, so the position gate forbids nothing: every
detection is matched to *some* object whenever there are at least as many objects as
detections. A random frame order leaves many objects unseen at any step, so this could be the
collapse the paper reports.

This module replicates that association for 3D-SORT (``soft`` gate), beside the paper's hard
gate (``hard``, which reproduces :class:`minksort.Tracker` id for id: tests/test_public_code.py),
in plain NumPy/SciPy: it exists to answer this question on a finished experiment folder, not to
track (use :class:`minksort.Tracker`)::

    python -m minksort.experiments.public_code RUN_DIR [--threshold 0.5]

prints 3D-SORT's sequential and random HOTA / AssA / IDSW over the run's test plants and
subsets with both gates. The answer on the bench is in docs/results.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from ..evaluation import evaluate_sequences
from ..io.dataset import SequenceReader
from ..io.detections import load_detections, select_detections
from ..pipeline.orders import frame_order
from ..pipeline.tracking import renumber_gt
from ..tracking import CHI2_95_3DOF

__all__ = ["track_public_code", "compare_gates"]

#: what the public code adds to a gated pair's cost, and the cost from which an assigned pair
#: is dropped (tracking/cost.py and tracking/tracker.py of drapado/mot-detr)
GATE_PENALTY = 1e5
DROP_COST = 1e4


def _assign(cost: np.ndarray, gate: float, soft: bool) -> dict:
    """detection column -> object row."""
    from scipy.optimize import linear_sum_assignment

    if soft:
        c = cost.copy()
        c[c > gate] += GATE_PENALTY
        c /= c.max() if c.max() > 0 else 1.0
        rows, cols = linear_sum_assignment(c)
        return {int(j): int(i) for i, j in zip(rows, cols) if c[i, j] < DROP_COST}
    # the paper's equations: forbidden pairs never matched; among allowed pairs as many
    # matches as possible, then the least total cost (the big constant outweighs any sum of
    # allowed costs, so the solver never trades an allowed match for a smaller total)
    allowed = cost <= gate
    big = 1.0 + float(cost[allowed].sum()) if allowed.any() else 1.0
    c = np.where(allowed, cost - big, 0.0)
    rows, cols = linear_sum_assignment(c)
    return {int(j): int(i) for i, j in zip(rows, cols) if allowed[i, j]}


def track_public_code(dets: dict, order: Sequence[int], soft: bool = True, process_noise: float = 1e-3,
                      gate: float = CHI2_95_3DOF) -> np.ndarray:
    """3D-SORT over ``dets`` in ``order`` with the public code's (``soft``) or the paper's
    (hard) position gate; tracker rows as :func:`minksort.pipeline.tracking.track_sequence`."""
    by_frame: dict = {}
    for i, f in enumerate(np.asarray(dets["frame"])):
        by_frame.setdefault(int(f), []).append(i)
    means: list = []
    covs: list = []
    rows = []
    for k, f in enumerate(order, start=1):
        for c in covs:  # static model: every object's covariance grows by Q per processed frame
            c += process_noise * np.eye(3)
        idx = by_frame.get(int(f), [])
        if not idx:
            continue
        z, r = np.asarray(dets["mean"])[idx], np.asarray(dets["cov"])[idx]
        match = {}
        if means:
            m = np.asarray(means)
            cost = np.empty((len(means), len(idx)))
            for i in range(len(means)):
                d = z - m[i]
                cost[i] = np.einsum("nj,jk,nk->n", d, np.linalg.inv(covs[i]), d)
            match = _assign(cost, gate, soft)
        for j, det in enumerate(idx):
            if j in match:  # Kalman update (Joseph form, as the Rust tracker)
                i = match[j]
                p = covs[i]
                gain = p @ np.linalg.inv(p + r[j])
                means[i] = means[i] + gain @ (z[j] - means[i])
                a = np.eye(3) - gain
                covs[i] = a @ p @ a.T + gain @ r[j] @ gain.T
            else:
                means.append(z[j].copy())
                covs.append(r[j].copy())
                i = len(means) - 1
            rows.append([k, i + 1, *np.asarray(dets["box"])[det], float(np.asarray(dets["score"])[det]),
                         -1, -1, -1, *means[i]])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 13)


def compare_gates(run: Path, threshold: float = 0.5) -> dict:
    """{gate: {order: mean over subsets of HOTA, AssA, IDSW, DetRe, DetPr}} on ``run``'s test
    plants with the paper detector at ``threshold``."""
    run = Path(run)
    cfg = json.loads((run / "config.json").read_text())
    seed, cfg = int(cfg["seed"]), cfg["config"]
    plants = sorted((run / "data" / "test").glob("plant-*"))
    out: dict = {}
    for name, soft in (("hard", False), ("soft", True)):
        for order in cfg["orders"]:
            per_subset = []
            for s in range(cfg["subsets"]):
                pairs, lengths = [], []
                for p, d in enumerate(plants):
                    dets = load_detections(run / "detections" / "test" / f"{d.name}.paper.npz")
                    dets = select_detections(dets, dets["score"] >= threshold)
                    reader = SequenceReader(d)
                    proc = frame_order(reader.num_frames, order, seed, subset=s,
                                       fraction=cfg["subset_fraction"], plant=p)
                    pairs.append((renumber_gt(reader.gt_rows(), proc), track_public_code(dets, proc, soft=soft)))
                    lengths.append(len(proc))
                m = evaluate_sequences(pairs, seq_lengths=lengths)["COMBINED"]
                per_subset.append([m[k] for k in ("HOTA", "AssA", "IDSW", "DetRe", "DetPr")])
            out.setdefault(name, {})[order] = dict(zip(("HOTA", "AssA", "IDSW", "DetRe", "DetPr"),
                                                       np.mean(per_subset, axis=0).round(2).tolist()))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a finished experiment folder (its data/test and detections)")
    ap.add_argument("--threshold", type=float, default=0.5)
    args = ap.parse_args(argv)
    table = compare_gates(Path(args.run), args.threshold)
    print(f"{'gate':<6} {'order':<11} {'HOTA':>6} {'AssA':>6} {'IDSW':>7} {'DetRe':>6} {'DetPr':>6}")
    for gate, by_order in table.items():
        for order, m in by_order.items():
            print(f"{gate:<6} {order:<11} {m['HOTA']:>6.1f} {m['AssA']:>6.1f} {m['IDSW']:>7.1f} "
                  f"{m['DetRe']:>6.1f} {m['DetPr']:>6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
