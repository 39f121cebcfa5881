"""What a run did, step by step, as plain arrays (no rerun here): the tracker replayed over the
detections in processing order with the world model after every step, a tracks file mapped
back onto the detections it was made from, and the CLEAR-MOT errors (ID switches, false
positives, misses) frame by frame.

The replay is :func:`minksort.pipeline.tracking.tracker_steps` (the loop of ``track_sequence``)
with the world model kept after each step; :func:`steps_to_rows` turns it back into
those rows, and the tests hold the two equal. It is the package's one replay: ``minksort view``
draws it and ``minksort track --world-out`` writes its last step. The errors follow TrackEval's CLEAR matching (the rules
:mod:`minksort.evaluation` reproduces, docs/metrics.md): per frame, boxes match at IoU >= 0.5,
a pair that matched in the previous frame is kept first (score + 1000), Hungarian over the
rest; an ID switch is a ground-truth object matched to another track than the last one it was
matched to. So the switches, false positives and misses drawn are the ones ``minksort eval``
counts (IDSW, CLR_FP, CLR_FN).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = [
    "Step",
    "FrameErrors",
    "replay_tracker",
    "steps_from_tracks",
    "steps_to_rows",
    "box_iou",
    "clear_errors",
]

_EPS = np.finfo(float).eps
#: TrackEval's CLEAR match threshold (similarity >= 0.5).
MATCH_THRESHOLD = 0.5


@dataclass
class Step:
    """One processed frame."""

    step: int                    # 1-based position in processing order (the tracks file's frame)
    frame: int                   # the frame's number in the dataset
    det_index: np.ndarray        # (n,) indices into the detections of this frame's detections
    ids: np.ndarray              # (n,) the track id each got
    positions: np.ndarray        # (n, 3) the world centre of the object it went to, after the update
    objects: Optional[dict] = None  # the world model after the step (Tracker.objects()), or None
    created: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))    # new object ids
    matched: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))    # older objects with a detection
    unmatched: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # older objects without one


def _by_frame(frames: np.ndarray) -> dict:
    out: dict = {}
    for i, f in enumerate(frames):
        out.setdefault(int(f), []).append(i)
    return {f: np.asarray(v, dtype=np.int64) for f, v in out.items()}


def replay_tracker(dets: dict, frame_order: Sequence[int], appearance_weight: float = 0.0,
                   features: Optional[Any] = None, feature_gate: Optional[float] = None,
                   times: Optional[Sequence[float]] = None, **tracker_kwargs: Any) -> list[Step]:
    """Run the tracker as ``track_sequence`` does (the same loop,
    :func:`minksort.pipeline.tracking.tracker_steps`) and keep every step's world model."""
    from ..pipeline.tracking import tracker_steps

    steps = []
    known = np.zeros(0, np.int64)
    for k, f, idx, ids, tracker in tracker_steps(dets, frame_order, appearance_weight, features, feature_gate,
                                                 times, **tracker_kwargs):
        objs = {key: np.array(v) for key, v in tracker.objects().items()}
        where = {int(i): j for j, i in enumerate(objs["id"])}
        pos = np.asarray(objs["mean"])[[where[int(i)] for i in ids]].reshape(-1, 3)
        new = np.setdiff1d(ids, known)
        old_hit = np.intersect1d(ids, known)
        now = np.asarray(objs["id"], dtype=np.int64)
        steps.append(Step(k, f, idx, ids, pos, objs, created=new, matched=old_hit,
                          unmatched=np.setdiff1d(np.intersect1d(now, known), ids)))
        known = np.union1d(known, now)
    return steps


def steps_from_tracks(tracks: Any, dets: dict, frame_order: Sequence[int], where: str = "tracks") -> list[Step]:
    """A tracks file's rows (frames renumbered 1..K in processing order, as ``minksort track``
    writes them) mapped back onto the detections of ``frame_order``'s frames: row of step k ->
    the detection of frame ``frame_order[k-1]`` with the same box and score. ValueError when a
    row has no such detection (the file was made with another order, subset or detections)."""
    rows = np.asarray(tracks, dtype=np.float64)
    if rows.ndim != 2 or (len(rows) and rows.shape[1] < 7):
        raise ValueError(f"{where}: tracker rows must be (M, >= 7), got shape {rows.shape}")
    k_max = int(rows[:, 0].max()) if len(rows) else 0
    if k_max > len(frame_order):
        raise ValueError(f"{where}: rows up to frame {k_max}, but the order processes {len(frame_order)} frames "
                         f"(pass the --order/--seed/--subset the tracks were made with)")
    idx_of = _by_frame(np.asarray(dets["frame"], dtype=np.int64))
    boxes = np.asarray(dets["box"], dtype=np.float64)
    scores = np.asarray(dets["score"], dtype=np.float64)
    has_xyz = rows.shape[1] >= 13
    steps = []
    for k, f in enumerate(frame_order, start=1):
        r = rows[rows[:, 0] == k]
        cand = idx_of.get(int(f), np.zeros(0, np.int64))
        if len(r) != len(cand):
            raise ValueError(f"{where}: frame {k} has {len(r)} rows but dataset frame {f} has {len(cand)} detections "
                             f"(pass the --order/--seed/--subset/--threshold the tracks were made with)")
        # tracks files are sorted by id, detections are in detector order: match on box + score
        cost = (np.abs(r[:, None, 2:6] - boxes[cand][None, :, :]).sum(axis=2)
                + np.abs(r[:, None, 6] - scores[cand][None, :]))
        ri, ci = linear_sum_assignment(cost) if len(r) else (np.zeros(0, int), np.zeros(0, int))
        if len(r) and cost[ri, ci].max() > 1e-3:
            raise ValueError(f"{where}: frame {k}: a row's box/score matches no detection of dataset frame {f} "
                             f"(pass the --order/--seed/--subset the tracks were made with)")
        order = np.argsort(ci)
        ri, ci = ri[order], ci[order]
        pos = r[ri, 10:13] if has_xyz else np.full((len(ri), 3), np.nan)
        steps.append(Step(k, int(f), cand[ci], r[ri, 1].astype(np.int64), pos))
    return steps


def steps_to_rows(steps: Sequence[Step], dets: dict) -> np.ndarray:
    """The (M, 13) tracker rows of the steps (as ``track_sequence`` returns them)."""
    boxes = np.asarray(dets["box"], dtype=np.float64)
    scores = np.asarray(dets["score"], dtype=np.float64)
    out = []
    for s in steps:
        if len(s.det_index) == 0:
            continue
        r = np.empty((len(s.det_index), 13))
        r[:, 0] = s.step
        r[:, 1] = s.ids
        r[:, 2:6] = boxes[s.det_index]
        r[:, 6] = scores[s.det_index]
        r[:, 7:10] = -1
        r[:, 10:13] = s.positions
        out.append(r)
    return np.concatenate(out) if out else np.zeros((0, 13))


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) IoU of left/top/width/height boxes, computed as TrackEval does (docs/metrics.md)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    a1, b1 = a[:, :2] + a[:, 2:], b[:, :2] + b[:, 2:]
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a1[:, None, :], b1[None, :, :])
    inter = np.maximum(hi[..., 0] - lo[..., 0], 0) * np.maximum(hi[..., 1] - lo[..., 1], 0)
    area_a = (a1[:, 0] - a[:, 0]) * (a1[:, 1] - a[:, 1])
    area_b = (b1[:, 0] - b[:, 0]) * (b1[:, 1] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    ok = (area_a[:, None] > _EPS) & (area_b[None, :] > _EPS) & (union > _EPS)
    return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


@dataclass
class FrameErrors:
    """CLEAR-MOT outcome of one step (ids are the files' ids)."""

    step: int
    matches: list                 # [(gt_id, track_id)]
    id_switches: list             # [(gt_id, previous track_id, new track_id)]
    false_positives: np.ndarray   # row indices (into that step's tracker rows) matched to no GT
    missed: np.ndarray            # row indices (into that step's GT rows) matched to no track


def _rows(x: Any, ncol: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, ncol))
    if a.ndim != 2 or a.shape[1] < 6:
        raise ValueError(f"{what} must be (M, >= 6), got shape {a.shape}")
    return a


def clear_errors(gt_rows: Any, tracker_rows: Any) -> dict:
    """{step: FrameErrors} for every step that has GT or tracker rows. Both in processing order
    (frames 1..K), as ``minksort track`` writes them (``renumber_gt`` for the GT)."""
    gt, tr = _rows(gt_rows, 12, "gt rows"), _rows(tracker_rows, 13, "tracker rows")
    last_match: dict = {}       # gt id -> the track it was last matched to (IDSW)
    prev_step_match: dict = {}  # gt id -> its track in the previous step with data (kept first)
    out = {}
    steps = sorted({int(f) for f in gt[:, 0]} | {int(f) for f in tr[:, 0]})
    for k in steps:
        gi = np.flatnonzero(gt[:, 0] == k)
        ti = np.flatnonzero(tr[:, 0] == k)
        g_ids, t_ids = gt[gi, 1].astype(np.int64), tr[ti, 1].astype(np.int64)
        if len(gi) == 0 or len(ti) == 0:
            # TrackEval skips the matching (and keeps the previous step's pairs) in such a step
            out[k] = FrameErrors(k, [], [], np.arange(len(ti)), np.arange(len(gi)))
            continue
        sim = box_iou(gt[gi, 2:6], tr[ti, 2:6])
        keep = np.array([[prev_step_match.get(int(g)) == int(t) for t in t_ids] for g in g_ids])
        score = 1000.0 * keep + sim
        score[sim < MATCH_THRESHOLD - _EPS] = 0.0
        r, c = linear_sum_assignment(-score)
        ok = score[r, c] > _EPS
        r, c = r[ok], c[ok]
        matches, switches = [], []
        for a, b in zip(r, c):
            g, t = int(g_ids[a]), int(t_ids[b])
            if g in last_match and last_match[g] != t:
                switches.append((g, last_match[g], t))
            matches.append((g, t))
        for g, t in matches:
            last_match[g] = t
        prev_step_match = dict(matches)
        out[k] = FrameErrors(k, matches, switches, np.setdiff1d(np.arange(len(ti)), c),
                             np.setdiff1d(np.arange(len(gi)), r))
    return out
