"""One question about the random-order collapse: is it the association of the authors' code?

The paper's own tracker code is not public. The same authors' public tracker
(github.com/drapado/mot-detr, ``tracking/``: static 3D Kalman filter, Q = 0.001 I per processed
frame, squared Mahalanobis with the track covariance, gate 7.8147) differs from the paper's
equations in two ways that a random frame order could make costly:

* **soft gate**: gated pairs get +1e5, the Mahalanobis matrix is then divided by its maximum,
  and every pair the Hungarian solver assigns is kept unless its cost reaches 1e4; without an
  appearance term nothing reaches 1e4, so the position gate forbids nothing;
* **tentative objects**: a new track starts *tentative* (deep_sort's ``n_init``; the world
  model uses ``n_init=1``) and is deleted when it is not matched in the next processed frame;
  matched once, it is confirmed and kept for ever. In recording order the next frame is the
  neighbouring viewpoint, which sees the same tomato again; in random order it is anywhere on
  the path, and a tomato seen for the first time is usually deleted and comes back under a
  new id.

This module replicates the association with either rule switched on or off, in plain
NumPy/SciPy, with the paper's appearance term (gallery minimum cosine distance, gate tau):
with both rules off it reproduces :class:`minksort.Tracker` id for id
(tests/test_public_code.py). It exists to answer this question on a finished experiment
folder, not to track (use :class:`minksort.Tracker`)::

    python -m minksort.experiments.public_code RUN_DIR [--threshold 0.5]

prints sequential and random HOTA / AssA / IDSW over the run's test plants and subsets for
3D-SORT and the run's MinkSORT models under each rule. The answer is in docs/results.md.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..evaluation import evaluate_sequences
from ..io.dataset import SequenceReader
from ..io.detections import load_detections, select_detections
from ..pipeline.orders import frame_order
from ..pipeline.tracking import renumber_gt
from ..tracking import CHI2_95_3DOF

__all__ = ["track_public_code", "compare_rules", "RULES"]

#: what the public code adds to a gated pair's cost, and the cost from which an assigned pair
#: is dropped (tracking/cost.py and tracking/tracker.py of drapado/mot-detr)
GATE_PENALTY = 1e5
DROP_COST = 1e4
#: cosine distance of a pair without features (minksort.Tracker's MISSING_FEATURE_DISTANCE)
MISSING_FEATURE_DISTANCE = 1.0

#: the variants compared: name -> (soft gate, tentative objects)
RULES = {"paper": (False, False), "tentative": (False, True), "soft-gate": (True, False),
         "public-code": (True, True)}


@dataclass
class _Object:
    id: int
    mean: np.ndarray
    cov: np.ndarray
    gallery: list = field(default_factory=list)
    confirmed: bool = True


def _assign(pos: np.ndarray, feat: Optional[np.ndarray], feat_ok: np.ndarray, lam: float, gate: float,
            soft: bool) -> dict:
    """detection column -> object row."""
    from scipy.optimize import linear_sum_assignment

    if soft:
        p = pos.copy()
        p[p > gate] += GATE_PENALTY
        p /= p.max() if p.max() > 0 else 1.0
        c = (1 - lam) * p
        if lam > 0:
            c = c + lam * np.where(feat_ok, feat, feat + GATE_PENALTY)
        rows, cols = linear_sum_assignment(c)
        return {int(j): int(i) for i, j in zip(rows, cols) if c[i, j] < DROP_COST}
    # the paper's equations: forbidden pairs never matched; among allowed pairs as many
    # matches as possible, then the least total cost (the constant outweighs any sum of
    # allowed costs, so the solver never trades an allowed match for a smaller total)
    allowed = (pos <= gate) & feat_ok
    cost = (1 - lam) * pos + (lam * feat if lam > 0 else 0.0)
    big = 1.0 + float(cost[allowed].sum()) if allowed.any() else 1.0
    rows, cols = linear_sum_assignment(np.where(allowed, cost - big, 0.0))
    return {int(j): int(i) for i, j in zip(rows, cols) if allowed[i, j]}


def track_public_code(dets: dict, order: Sequence[int], soft_gate: bool = True, tentative: bool = True,
                      features: Optional[np.ndarray] = None, appearance_weight: float = 0.0,
                      feature_gate: Optional[float] = None, process_noise: float = 1e-3,
                      gate: float = CHI2_95_3DOF) -> np.ndarray:
    """Tracks ``dets`` in ``order`` with the public code's rules switched on or off; tracker
    rows as :func:`minksort.pipeline.tracking.track_sequence` (frames renumbered 1..K)."""
    lam = float(appearance_weight)
    if lam > 0 and features is None:
        raise ValueError("appearance_weight > 0 needs features")
    feats = None if features is None else np.asarray(features, np.float64)
    if feats is not None:
        feats = feats / np.maximum(np.linalg.norm(feats, axis=1, keepdims=True), 1e-12)
    frames = np.asarray(dets["frame"])
    means, covs = np.asarray(dets["mean"], np.float64), np.asarray(dets["cov"], np.float64)
    boxes, scores = np.asarray(dets["box"], np.float64), np.asarray(dets["score"], np.float64)
    by_frame: dict = {}
    for i, f in enumerate(frames):
        by_frame.setdefault(int(f), []).append(i)
    objects: list[_Object] = []
    next_id = 1
    rows = []
    for k, f in enumerate(order, start=1):
        for o in objects:  # static model: every covariance grows by Q per processed frame
            o.cov = o.cov + process_noise * np.eye(3)
        idx = by_frame.get(int(f), [])
        match: dict = {}
        if idx and objects:
            z = means[idx]
            pos = np.empty((len(objects), len(idx)))
            for i, o in enumerate(objects):
                d = z - o.mean
                pos[i] = np.einsum("nj,jk,nk->n", d, np.linalg.inv(o.cov), d)
            feat = np.full_like(pos, MISSING_FEATURE_DISTANCE)
            feat_ok = np.ones(pos.shape, bool)
            if lam > 0:
                for i, o in enumerate(objects):
                    if o.gallery:
                        feat[i] = (1.0 - np.asarray(o.gallery) @ feats[idx].T).min(axis=0)
                        if feature_gate is not None:
                            feat_ok[i] = feat[i] <= feature_gate
            match = _assign(pos, feat if lam > 0 else None, feat_ok, lam, gate, soft_gate)
        matched = set(match.values())
        for j, det in enumerate(idx):
            if j in match:  # Kalman update (Joseph form, as the Rust tracker)
                o = objects[match[j]]
                gain = o.cov @ np.linalg.inv(o.cov + covs[det])
                o.mean = o.mean + gain @ (means[det] - o.mean)
                a = np.eye(3) - gain
                o.cov = a @ o.cov @ a.T + gain @ covs[det] @ gain.T
                o.confirmed = True
            else:
                o = _Object(next_id, means[det].copy(), covs[det].copy(), confirmed=not tentative)
                next_id += 1
                objects.append(o)
            if feats is not None:
                o.gallery.append(feats[det])
            rows.append([k, o.id, *boxes[det], scores[det], -1, -1, -1, *o.mean])
        if tentative:  # an unconfirmed object missed in this frame is deleted (new ones stay)
            n_old = len(objects) - (len(idx) - len(match))
            objects = [o for i, o in enumerate(objects) if o.confirmed or i in matched or i >= n_old]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 13)


def compare_rules(run: Path, threshold: float = 0.5, rules: Sequence[str] = tuple(RULES)) -> list[dict]:
    """One row per model x rule x order on ``run``'s test plants (paper detector at
    ``threshold``; the run's chosen lambdas and feature gates): means over subsets of HOTA,
    AssA, IDSW, DetRe, DetPr."""
    run = Path(run)
    saved = json.loads((run / "config.json").read_text())
    seed, cfg = int(saved["seed"]), saved["config"]
    results = json.loads((run / "results.json").read_text()) if (run / "results.json").exists() else {}
    models = [None] + [loss for loss in cfg["losses"] if loss in results.get("chosen_lambda", {})]
    plants = sorted((run / "data" / "test").glob("plant-*"))
    inputs = []
    for d in plants:
        dets = load_detections(run / "detections" / "test" / f"{d.name}.paper.npz")
        keep = dets["score"] >= threshold
        feats = {loss: np.load(run / "detections" / "test" / f"{d.name}.paper.{loss.replace('+', '_')}.npy")[keep]
                 for loss in models if loss}
        reader = SequenceReader(d)
        inputs.append((select_detections(dets, keep), feats, reader.num_frames, reader.gt_rows()))
    out = []
    for loss in models:
        lam = results["chosen_lambda"][loss] if loss else 0.0
        tau = results["feature_gates"][loss] if loss else None
        for rule in rules:
            soft, tentative = RULES[rule]
            for order in cfg["orders"]:
                per_subset = []
                for s in range(cfg["subsets"]):
                    pairs, lengths = [], []
                    for p, (dets, feats, n, gt_rows) in enumerate(inputs):
                        proc = frame_order(n, order, seed, subset=s, fraction=cfg["subset_fraction"], plant=p)
                        rows = track_public_code(dets, proc, soft_gate=soft, tentative=tentative,
                                                 features=feats.get(loss), appearance_weight=lam,
                                                 feature_gate=tau)
                        pairs.append((renumber_gt(gt_rows, proc), rows))
                        lengths.append(len(proc))
                    m = evaluate_sequences(pairs, seq_lengths=lengths)["COMBINED"]
                    per_subset.append([m[k] for k in ("HOTA", "AssA", "IDSW", "DetRe", "DetPr")])
                mean = np.mean(per_subset, axis=0)
                out.append({"model": f"MinkSORT ({loss})" if loss else "3D-SORT", "rule": rule, "order": order,
                            **dict(zip(("HOTA", "AssA", "IDSW", "DetRe", "DetPr"), mean.round(2).tolist())),
                            "HOTA_per_subset": [round(x[0], 3) for x in per_subset]})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a finished experiment folder (its data/test, detections, results.json)")
    ap.add_argument("--threshold", type=float, default=0.5)
    ap.add_argument("--rules", nargs="+", default=list(RULES), choices=list(RULES))
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args(argv)
    rows = compare_rules(Path(args.run), args.threshold, args.rules)
    print("| model | rule | order | HOTA | AssA | IDSW | DetRe | DetPr |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['rule']} | {r['order']} | {r['HOTA']:.2f} | {r['AssA']:.2f} | "
              f"{r['IDSW']:.1f} | {r['DetRe']:.2f} | {r['DetPr']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
