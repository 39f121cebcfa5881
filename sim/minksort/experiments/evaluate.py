"""The one way the protocol evaluates a tracker configuration: plants x orders x subsets.

A :class:`Cell` is one tracker configuration (:class:`~minksort.trackers.TrackerSetup`) on one
set of plants with one selection of detections (detector, score threshold, recall
subsampling). :func:`evaluate_trackers` runs every cell on every (order, subset), each job
tracking every plant of the cell in the run's processing order of that subset
(:func:`~minksort.pipeline.orders.frame_order` with the run's seed, subset fraction and the
plant's index), renumbering the ground truth the same way, and evaluating TrackEval-combined
over the plants, in memory. Every stage of the protocol and every study calls it; the jobs go
to the context's engine (the run's one worker pool) and depend only on their arguments, so the
numbers do not depend on the number of workers or where they ran.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from ..evaluation import evaluate_sequences
from ..io.detections import select_detections
from ..pipeline.frames import track_frames
from ..pipeline.orders import frame_order
from ..pipeline.tracking import renumber_gt
from ..progress import progress_bar
from ..seeds import Protocol, protocol_rng
from ..trackers import TrackerSetup
from .context import RunContext, context_key, worker_context

__all__ = ["Cell", "evaluate_trackers", "evaluate_cell", "cell_sequences", "combined_scalars", "selected_detections", "metrics_by_visibility",
           "metrics_by_bins", "visibility_bin_labels", "views_since_seen", "gt_range", "gt_visibility", "MIN_PARALLEL_JOBS"]

#: fewer jobs than this run in this process: starting workers (a fresh interpreter each, then
#: loading the plants) costs more than ~40 jobs of 30-60 ms (benches/bench_protocol.py)
MIN_PARALLEL_JOBS = 64


@dataclass(frozen=True)
class Cell:
    """One tracker configuration on one set of plants and one selection of detections."""

    setup: TrackerSetup
    #: plant folders (their order is the plant index of the processing orders)
    plants: tuple
    detector: str = "paper"
    #: keep detections scoring at least this (None: all)
    threshold: Optional[float] = None
    #: keep each detection with this probability (seeded per plant, subset and recall)
    keep_recall: float = 1.0
    #: keep only detections of tomatoes that gt.txt lists in their frame (training plants'
    #: ground-truth masks keep every masked tomato, gt.txt only those above the pixel floor)
    listed_only: bool = False
    #: also evaluate per ground-truth visibility bin (edges)
    gt_ignore_bins: Optional[tuple] = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "plants", tuple(str(p) for p in self.plants))
        if self.gt_ignore_bins is not None:
            object.__setattr__(self, "gt_ignore_bins", tuple(float(b) for b in self.gt_ignore_bins))


def evaluate_trackers(ctx: RunContext, cells: Sequence[Cell], orders: Sequence[str], subsets: Sequence[int],
                      desc: str = "track+eval") -> list[list[dict]]:
    """Per cell, the result of every (order, subset) in ``orders x subsets`` order:
    ``{"combined": TrackEval-combined scalar metrics}`` (and ``"visibility_bins"`` with
    ``Cell.gt_ignore_bins``)."""
    for cell in cells:
        ctx.prepare(cell.setup, [Path(p) for p in cell.plants], cell.detector)
    keys = [(o, s) for o in orders for s in subsets]
    jobs = [(cell, o, s) for cell in cells for o, s in keys]
    engine = ctx.engine
    if engine is None or not engine.parallel(len(jobs), MIN_PARALLEL_JOBS):
        res = [evaluate_cell(ctx, *job) for job in progress_bar(jobs, desc=desc, enabled=ctx.progress)]
    else:
        # jobs are ~10-50 ms: hand them out in chunks so that the pool's round trips stay small
        chunk = max(1, len(jobs) // (8 * engine.slots))
        key = context_key(ctx)
        res = engine.map(_job, [(key, *job) for job in jobs], desc=desc, progress=ctx.progress, chunksize=chunk)
    n = len(keys)
    return [res[i * n:(i + 1) * n] for i in range(len(cells))]


def evaluate_cell(ctx: RunContext, cell: Cell, order: str, subset: int) -> dict:
    """One job: every plant of ``cell`` on one order and subset, combined over the plants."""
    pairs, seq_lengths, vis_by_seq = cell_sequences(ctx, cell, order, subset)
    result = {"combined": _scalars(evaluate_sequences(pairs, seq_lengths=seq_lengths)["COMBINED"])}
    if cell.gt_ignore_bins is not None:
        result["visibility_bins"] = metrics_by_visibility(pairs, seq_lengths, vis_by_seq, cell.gt_ignore_bins)
    return result


def cell_sequences(ctx: RunContext, cell: Cell, order: str, subset: int) -> tuple[list, list, list]:
    """Every plant of ``cell`` tracked on one order and subset: per plant the (renumbered GT,
    tracks) pair, the number of processed frames and (with ``gt_ignore_bins``) the visible
    fraction of each GT row; what :func:`evaluate_cell` evaluates combined."""
    setup = cell.setup
    pairs, seq_lengths, vis_by_seq = [], [], []
    for p, d in enumerate(Path(x) for x in cell.plants):
        inp, keep = selected_detections(ctx, cell, p, subset)
        dets = inp.detections
        feats = ctx.features(d, cell.detector, setup.features)[keep] if setup.uses_features else None
        processed = frame_order(inp.num_frames, order, ctx.seed, subset=subset,
                                fraction=ctx.cfg.subset_fraction, plant=p)
        cameras = ctx.cameras(d) if setup.needs_cameras else None
        rows = track_frames(setup.build(ctx.cfg.tracker_options), select_detections(dets, keep), processed,
                            features=feats, cameras=cameras)
        gt = renumber_gt(inp.gt_rows, processed)
        pairs.append((gt.reshape(-1, 12) if gt.size else np.zeros((0, 12)),
                      rows.reshape(-1, 13) if rows.size else np.zeros((0, 13))))
        seq_lengths.append(len(processed))
        if cell.gt_ignore_bins is not None:
            vis_by_seq.append(gt_visibility(inp.visibility, gt, processed))
    return pairs, seq_lengths, vis_by_seq


def selected_detections(ctx: RunContext, cell: Cell, p: int, subset: int = 0) -> tuple:
    """The inputs of the cell's plant ``p`` and the mask of its detections the cell tracks on
    ``subset`` (the recall subsampling is seeded per plant, subset and recall)."""
    inp = ctx.plant_inputs(Path(cell.plants[p]), cell.detector)
    dets = inp.detections
    keep = np.ones(len(dets["frame"]), bool)
    if cell.threshold is not None:
        keep &= dets["score"] >= cell.threshold
    if cell.keep_recall < 1.0:
        rng = protocol_rng(ctx.seed, Protocol.RECALL, p, subset, int(round(cell.keep_recall * 1000)))
        keep &= rng.random(len(keep)) < cell.keep_recall
    if cell.listed_only:
        listed = {(int(f), int(i)) for f, i in np.asarray(inp.gt_rows)[:, :2]}
        keep &= np.array([(int(f), int(i)) in listed for f, i in zip(dets["frame"], dets["gt_id"])], bool)
    return inp, keep


def _job(args: tuple) -> dict:
    """Worker entry of :func:`evaluate_trackers`: ``(context key, cell, order, subset)``."""
    key, cell, order, subset = args
    return evaluate_cell(worker_context(key), cell, order, subset)


def metrics_by_bins(pairs: list, seq_lengths: list, values: list, edges: Sequence[float],
                    labels: Optional[Sequence[str]] = None) -> dict:
    """Combined scalar metrics per bin ``[lo, hi)`` of ``edges`` over a per-GT-row quantity: a GT
    row outside the bin is ignored (as MOTChallenge ignores a zero-marked row, so a tracker box
    matched to it is neither a false positive nor counted), a row whose value is NaN is in no bin.
    ``values``: per sequence, one value per GT row of that sequence's (renumbered) GT.
    ``labels``: one name per bin (default ``"lo-hi"``)."""
    if len(edges) < 2 or any(b <= a for a, b in zip(edges[:-1], edges[1:])):
        raise ValueError(f"bin edges must be at least two and increasing, got {list(edges)}")
    if labels is not None and len(labels) != len(edges) - 1:
        raise ValueError(f"{len(edges) - 1} bins need as many labels, got {len(labels)}")
    if len(values) != len(pairs) or any(len(v) != len(g) for v, (g, _) in zip(values, pairs)):
        raise ValueError("values must hold one value per GT row of every sequence")
    names = labels if labels is not None else [f"{lo:g}-{hi:g}" for lo, hi in zip(edges[:-1], edges[1:])]
    bins = {}
    for name, lo, hi in zip(names, edges[:-1], edges[1:]):
        masks = [~((np.asarray(v) >= lo) & (np.asarray(v) < hi)) for v in values]
        res = evaluate_sequences(pairs, seq_lengths=seq_lengths, gt_ignore=masks)
        bins[name] = _scalars(res["COMBINED"])
    return bins


def metrics_by_visibility(pairs: list, seq_lengths: list, visibility: list, edges: Sequence[float]) -> dict:
    """Combined scalar metrics per ground-truth visibility bin ``[lo, hi)`` of ``edges``
    (:func:`metrics_by_bins`). ``visibility``: per sequence, the visible fraction of each of its
    renumbered GT rows (:func:`gt_visibility`)."""
    return metrics_by_bins(pairs, seq_lengths, visibility, edges, visibility_bin_labels(edges))


def visibility_bin_labels(edges: Sequence[float]) -> list[str]:
    """``"0.75-1.00"``-style names of visible-fraction bins (the top edge, above 1 so that 1.0
    falls in the last bin, shown as 1.00)."""
    return [f"{lo:.2f}-{min(hi, 1.0):.2f}" for lo, hi in zip(edges[:-1], edges[1:])]


def views_since_seen(gt_rows_renumbered: np.ndarray) -> np.ndarray:
    """Per renumbered GT row (frames 1..K in processing order): the processing steps since the
    same object was last in the ground truth, 0 at its first sight. Sequential order on a
    path gives mostly 1; random order spreads it: the gap a tracker has to bridge."""
    g = np.asarray(gt_rows_renumbered)
    out = np.zeros(len(g))
    last: dict = {}
    if not len(g):
        return out
    for i in np.lexsort((g[:, 1], g[:, 0])):
        f, obj = int(g[i, 0]), int(g[i, 1])
        out[i] = f - last[obj] if obj in last else 0.0
        last[obj] = f
    return out


def gt_range(gt_rows_renumbered: np.ndarray, order: Sequence[int], pose: Callable[[int], np.ndarray]) -> np.ndarray:
    """Per renumbered GT row: the distance (m) from the camera of its frame to the object's true
    centre (GT columns x, y, z; NaN when the file has none). ``pose``: the sequence's frame
    number -> ``T_world_camera``."""
    g = np.asarray(gt_rows_renumbered)
    out = np.full(len(g), np.nan)
    if not len(g) or g.ndim != 2 or g.shape[1] < 12:
        return out
    for f in np.unique(g[:, 0]).astype(int):
        sel = g[:, 0] == f
        t = np.asarray(pose(int(order[f - 1])))[:3, 3]
        out[sel] = np.linalg.norm(g[sel, 9:12] - t, axis=1)
    return out


def gt_visibility(lookup: dict, gt_rows_renumbered: np.ndarray, order: list[int]) -> np.ndarray:
    """Visible fraction of each renumbered GT row; ``lookup``: (frame, id) -> visible fraction."""
    out = np.empty(len(gt_rows_renumbered))
    for i, row in enumerate(gt_rows_renumbered):
        out[i] = lookup.get((order[int(row[0]) - 1], int(row[1])), 1.0)
    return out


def combined_scalars(pairs: list, seq_lengths: list) -> dict:
    """The TrackEval-combined scalar metrics of (GT, tracks) pairs (:func:`cell_sequences`)."""
    return _scalars(evaluate_sequences(pairs, seq_lengths=seq_lengths)["COMBINED"])


def _scalars(m: dict) -> dict:
    return {k: v for k, v in m.items() if not isinstance(v, (list, tuple, np.ndarray))}
