"""The replica of the public code's association rules (experiments/public_code.py)."""

import numpy as np

from minksort.experiments.public_code import track_public_code
from minksort.pipeline.tracking import track_sequence


def _dets(frames, means, sd=0.01):
    m = len(frames)
    return {"frame": np.asarray(frames, np.int64), "mean": np.asarray(means, float),
            "cov": np.tile(np.eye(3) * sd ** 2, (m, 1, 1)), "box": np.tile([1.0, 2.0, 3.0, 4.0], (m, 1)),
            "score": np.ones(m)}


def _random_scene(seed, frames=30, objects=12, dim=8):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.3, 0.3, (objects, 3))
    looks = rng.normal(size=(objects, dim))
    fr, me, fe = [], [], []
    for f in range(1, frames + 1):
        for c, look in zip(centres, looks):
            if rng.random() < 0.4:
                fr.append(f)
                me.append(c + rng.normal(0, 0.01, 3))
                fe.append(look + rng.normal(0, 0.3, dim))
        if rng.random() < 0.3:  # a false positive somewhere
            fr.append(f)
            me.append(rng.uniform(-0.3, 0.3, 3))
            fe.append(rng.normal(size=dim))
    return _dets(fr, me), np.asarray(fe, np.float32)


def test_paper_rules_are_the_tracker_id_for_id():
    for seed in range(3):
        dets, feats = _random_scene(seed)
        for order in (list(range(1, 31)), list(np.random.default_rng(seed).permutation(30) + 1)):
            for lam, tau in ((0.0, None), (0.5, 0.6)):
                kw = dict(features=feats, appearance_weight=lam, feature_gate=tau) if lam else {}
                ours = track_sequence(dets, order, **kw)
                replica = track_public_code(dets, order, soft_gate=False, tentative=False, **kw)
                assert np.array_equal(ours[:, :2], replica[:, :2]), (seed, lam)
                assert np.allclose(ours[:, 10:], replica[:, 10:], atol=1e-9)


def test_soft_gate_matches_a_detection_far_outside_the_gate():
    # one object at the origin, then a detection 1 m away (squared Mahalanobis ~ 1e4 >> 7.8)
    dets = _dets([1, 2], [[0, 0, 0], [1.0, 0, 0]])
    hard = track_public_code(dets, [1, 2], soft_gate=False, tentative=False)
    soft = track_public_code(dets, [1, 2], soft_gate=True, tentative=False)
    assert hard[:, 1].tolist() == [1, 2]       # the paper: a new object
    assert soft[:, 1].tolist() == [1, 1]       # the public code: the gate forbids nothing


def test_soft_gate_makes_new_objects_only_for_detections_beyond_the_object_count():
    dets = _dets([1, 2, 2, 2], [[0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 0.001]])
    ids = track_public_code(dets, [1, 2], soft_gate=True, tentative=False)[:, 1].tolist()
    assert ids[0] == 1 and ids[3] == 1         # the near detection keeps the object
    assert sorted(ids[1:3]) == [2, 3]          # two extra detections, two new objects


def test_tentative_object_missed_in_the_next_frame_is_deleted():
    # a tomato seen in frames 1 and 3 (not 2): with tentative objects it is deleted after
    # frame 2 and comes back under a new id; seen in 1 and 2 it is confirmed and kept
    gap = _dets([1, 3], [[0, 0, 0], [0, 0, 0.001]])
    assert track_public_code(gap, [1, 2, 3], soft_gate=False, tentative=False)[:, 1].tolist() == [1, 1]
    assert track_public_code(gap, [1, 2, 3], soft_gate=False, tentative=True)[:, 1].tolist() == [1, 2]
    kept = _dets([1, 2, 4], [[0, 0, 0], [0, 0, 0.001], [0, 0, 0.002]])
    assert track_public_code(kept, [1, 2, 3, 4], soft_gate=False, tentative=True)[:, 1].tolist() == [1, 1, 1]
