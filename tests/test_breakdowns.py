"""Breakdowns of the metrics by a per-GT-row quantity (the bench card's figures): the bins
partition the rows, the all-covering bin is the plain evaluation, and the quantities match
hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from minksort.evaluation import evaluate_sequences
from minksort.experiments.evaluate import combined_scalars, gt_range, metrics_by_bins, views_since_seen


def _gt(rows):
    """(frame, id, x, y, z) -> 12-column GT rows with a 10 px box per id."""
    out = np.zeros((len(rows), 12))
    for i, (f, obj, x, y, z) in enumerate(rows):
        out[i] = [f, obj, 10 * obj, 10, 10, 10, 1, 1, 1, x, y, z]
    return out


def _tracks(gt, swap_at=None):
    """Tracker rows on the GT boxes; ids 1 and 2 exchanged from frame ``swap_at`` on."""
    t = np.zeros((len(gt), 13))
    for i, g in enumerate(gt):
        tid = int(g[1])
        if swap_at is not None and g[0] >= swap_at and tid in (1, 2):
            tid = 3 - tid
        t[i] = [g[0], tid, *g[2:6], 1.0, -1, -1, -1, *g[9:12]]
    return t


def test_views_since_seen_counts_processing_steps_and_zero_at_first_sight():
    gt = _gt([(1, 1, 0, 0, 0), (1, 2, 0, 0, 0), (2, 1, 0, 0, 0), (5, 1, 0, 0, 0), (5, 2, 0, 0, 0), (6, 3, 0, 0, 0)])
    assert views_since_seen(gt).tolist() == [0, 0, 1, 3, 4, 0]
    # row order does not matter: the same answer per row
    perm = np.array([5, 3, 0, 4, 1, 2])
    assert views_since_seen(gt[perm]).tolist() == [0, 3, 0, 4, 0, 1]
    assert views_since_seen(np.zeros((0, 12))).shape == (0,)


def test_gt_range_is_the_distance_from_the_frames_camera():
    gt = _gt([(1, 1, 3.0, 4.0, 0.0), (2, 1, 0.0, 0.0, 2.0), (2, 2, 1.0, 0.0, 0.0)])
    poses = {7: np.eye(4), 9: np.eye(4)}
    poses[9][:3, 3] = [0.0, 0.0, 1.0]
    got = gt_range(gt, [7, 9], lambda n: poses[n])
    assert got == pytest.approx([5.0, 1.0, math.sqrt(2.0)])
    # 9-column ground truth has no centres: NaN, in no bin
    assert np.isnan(gt_range(gt[:, :9], [7, 9], lambda n: poses[n])).all()


def _sequence():
    rows = [(f, obj, 0, 0, 0) for f in range(1, 9) for obj in (1, 2) if not (obj == 2 and f in (3, 4, 5))]
    gt = _gt(rows)
    return gt, _tracks(gt, swap_at=6)


def test_an_all_covering_bin_is_the_plain_evaluation_and_bins_partition_the_rows():
    gt, tr = _sequence()
    pairs, lengths = [(gt, tr)], [8]
    vals = [views_since_seen(gt)]
    whole = metrics_by_bins(pairs, lengths, vals, (0.0, math.inf))
    assert whole["0-inf"] == combined_scalars(pairs, lengths)
    parts = metrics_by_bins(pairs, lengths, vals, (0.0, 1.0, 2.0, math.inf))
    assert list(parts) == ["0-1", "1-2", "2-inf"]
    assert sum(p["CLR_TP"] + p["CLR_FN"] for p in parts.values()) == len(gt)
    # first sights (one row per object) are associated trivially; the swap at frame 6 breaks the
    # association of the rows seen one step before
    assert parts["0-1"]["AssA"] == 100.0 and parts["1-2"]["AssA"] < 100.0
    assert whole["0-inf"]["AssA"] < 100.0


def test_a_bin_ignores_the_rows_outside_it_like_a_zero_marked_row():
    gt, tr = _sequence()
    vals = views_since_seen(gt)
    inside = (vals >= 1.0) & (vals < 2.0)
    got = metrics_by_bins([(gt, tr)], [8], [vals], (1.0, 2.0))["1-2"]
    ref = evaluate_sequences([(gt, tr)], seq_lengths=[8], gt_ignore=[~inside])["COMBINED"]
    assert got["HOTA"] == ref["HOTA"] and got["CLR_TP"] == int(inside.sum())


def test_nan_rows_are_in_no_bin():
    gt, tr = _sequence()
    vals = np.full(len(gt), np.nan)
    got = metrics_by_bins([(gt, tr)], [8], [vals], (0.0, math.inf))["0-inf"]
    assert got["CLR_TP"] == 0 and got["CLR_FN"] == 0


@pytest.mark.parametrize("edges, labels, values, message", [
    ((1.0,), None, None, "at least two and increasing"),
    ((0.0, 2.0, 1.0), None, None, "at least two and increasing"),
    ((0.0, 1.0), ["a", "b"], None, "need as many labels"),
    ((0.0, 1.0), None, [np.zeros(3)], "one value per GT row"),
])
def test_bad_bins_are_a_clear_error(edges, labels, values, message):
    gt, tr = _sequence()
    with pytest.raises(ValueError, match=message):
        metrics_by_bins([(gt, tr)], [8], values or [np.zeros(len(gt))], edges, labels)
