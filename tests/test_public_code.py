"""The replica of the public code's association (experiments/public_code.py)."""

import numpy as np

from minksort.experiments.public_code import track_public_code
from minksort.pipeline.tracking import track_sequence


def _dets(frames, means, sd=0.01):
    m = len(frames)
    return {"frame": np.asarray(frames, np.int64), "mean": np.asarray(means, float),
            "cov": np.tile(np.eye(3) * sd ** 2, (m, 1, 1)), "box": np.tile([1.0, 2.0, 3.0, 4.0], (m, 1)),
            "score": np.ones(m)}


def _random_scene(seed, frames=30, objects=12):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.3, 0.3, (objects, 3))
    fr, me = [], []
    for f in range(1, frames + 1):
        seen = rng.random(objects) < 0.4
        for c in centres[seen]:
            fr.append(f)
            me.append(c + rng.normal(0, 0.01, 3))
        if rng.random() < 0.3:  # a false positive somewhere
            fr.append(f)
            me.append(rng.uniform(-0.3, 0.3, 3))
    return _dets(fr, me)


def test_hard_gate_is_the_tracker_id_for_id():
    for seed in range(3):
        dets = _random_scene(seed)
        for order in (list(range(1, 31)), list(np.random.default_rng(seed).permutation(30) + 1)):
            ours = track_sequence(dets, order)
            replica = track_public_code(dets, order, soft=False)
            assert np.array_equal(ours[:, :2], replica[:, :2])
            assert np.allclose(ours[:, 10:], replica[:, 10:], atol=1e-9)


def test_soft_gate_matches_a_detection_far_outside_the_gate():
    # one object at the origin, then a detection 1 m away (squared Mahalanobis ~ 1e4 >> 7.8)
    dets = _dets([1, 2], [[0, 0, 0], [1.0, 0, 0]])
    hard = track_public_code(dets, [1, 2], soft=False)
    soft = track_public_code(dets, [1, 2], soft=True)
    assert hard[:, 1].tolist() == [1, 2]       # the paper: a new object
    assert soft[:, 1].tolist() == [1, 1]       # the public code: the gate forbids nothing


def test_soft_gate_makes_new_objects_only_for_detections_beyond_the_object_count():
    dets = _dets([1, 2, 2, 2], [[0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 0.001]])
    soft = track_public_code(dets, [1, 2], soft=True)
    ids = soft[:, 1].tolist()
    assert ids[0] == 1 and ids[3] == 1         # the near detection keeps the object
    assert sorted(ids[1:3]) == [2, 3]          # two extra detections, two new objects
