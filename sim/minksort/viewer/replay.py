"""What a run did, step by step, as plain arrays (no rerun here): the tracker replayed over the
detections in processing order with the world model after every step, a tracks file mapped
back onto the detections it was made from, and the CLEAR-MOT errors (ID switches, false
positives, misses) frame by frame.

The replay is :func:`minksort.pipeline.tracking.tracker_steps` (the loop of ``track_sequence``)
with the world model kept after each step; :func:`steps_to_rows` turns it back into
those rows, and the tests hold the two equal. It is the package's one replay: ``minksort view``
draws it and ``minksort track --world-out`` writes its last step. The errors are
:func:`minksort.evaluation.clear_events`: the events of the Rust CLEAR metric itself, after the
same MOTChallenge preprocessing (zero-marked and non-evaluated ground truth not scored, tracker
rows on distractors removed), so the switches, false positives and misses drawn are the ones
``minksort eval`` counts (IDSW, CLR_FP, CLR_FN); docs/metrics.md has the matching rules.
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
    "clear_errors",
]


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
    if rows.size == 0:  # an empty tracks file (no detection was reported): (0, 13), not (0, 0)
        rows = np.zeros((0, 13))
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


def clear_errors(gt_rows: Any, tracker_rows: Any, gt_ignore: Any = None) -> dict:
    """{step: FrameErrors} for every step that has GT or tracker rows. Both in processing order
    (frames 1..K), as ``minksort track`` writes them (``renumber_gt`` for the GT); ``gt_ignore``
    as :func:`minksort.evaluation.evaluate`'s. The events are
    :func:`minksort.evaluation.clear_events`'s (boxes, IoU), so rows that ``minksort eval`` does
    not score (zero-marked or distractor GT, tracker rows removed on a distractor) are neither
    missed nor false positives."""
    from ..evaluation import clear_events

    gt, tr = _rows(gt_rows, 12, "gt rows"), _rows(tracker_rows, 13, "tracker rows")
    # the box columns and GT's conf/class are what the events read: the world centres (NaN when
    # a file has none) stay out
    events = clear_events(gt[:, :9], tr[:, :10], gt_ignore=gt_ignore)
    gt_step, tr_step = gt[:, 0].astype(np.int64), tr[:, 0].astype(np.int64)
    out = {}
    for k in sorted(set(gt_step.tolist()) | set(tr_step.tolist())):
        e = events[k - 1]
        # the events name rows of the whole tables; FrameErrors the rows of the step
        gi, ti = np.flatnonzero(gt_step == k), np.flatnonzero(tr_step == k)
        matches = [(int(g), int(t)) for g, t in e["matches"]]
        switches = [(g, int(p), t) for (g, t), p, s in zip(matches, e["previous"], e["switch"]) if s]
        out[k] = FrameErrors(k, matches, switches, np.searchsorted(ti, e["fp_rows"]),
                             np.searchsorted(gi, e["fn_rows"]))
    return out
