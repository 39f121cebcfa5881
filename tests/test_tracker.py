"""minksort.Tracker from Python: hand-computed cases, hard gates, bad inputs, MOT files, and
agreement with the NumPy/SciPy reference implementation in benches/bench_tracker.py."""

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import minksort

R = 0.01  # detection variance of the hand-computed cases
P2 = 0.011  # object variance after one predict (R + q, q = 1e-3)


def iso(n, v=R):
    return np.tile(np.eye(3) * v, (n, 1, 1))


def pts(*xs):
    return np.array([[x, 0.0, 1.0] for x in xs])


def load_bench():
    path = Path(__file__).resolve().parents[1] / "benches" / "bench_tracker.py"
    spec = importlib.util.spec_from_file_location("bench_tracker", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


# ---- hand-computed cases -----------------------------------------------------------------

def test_two_objects_hand_computed():
    t = minksort.Tracker()
    ids = t.step(pts(0.0, 1.0), iso(2))
    assert ids.dtype == np.int64 and ids.tolist() == [1, 2]
    # C_pos (0.02^2 / 0.011 and 0.03^2 / 0.011) allowed, the crossed pairs gated
    assert t.step(pts(1.02, 0.03), iso(2)).tolist() == [2, 1]
    o = t.objects()
    k = P2 / (P2 + R)
    assert o["id"].tolist() == [1, 2]
    np.testing.assert_allclose(o["mean"][:, 0], [k * 0.03, 1.0 + k * 0.02], atol=1e-12)
    np.testing.assert_allclose(o["cov"][0], np.eye(3) * P2 * R / (P2 + R), atol=1e-12)
    assert o["hits"].tolist() == [2, 2]
    assert o["mean"].shape == (2, 3) and o["cov"].shape == (2, 3, 3) and o["box"].shape == (2, 4)


def test_three_objects_where_greedy_fails():
    # A=0, B=0.25, C=3; frame 2: d0=0.1 (A 0.91, B 2.05), d1=-0.15 (A 2.05, B gated), d2=3.01.
    # Greedy takes A-d0 and strands d1; the optimum matches all three.
    t = minksort.Tracker()
    t.step(pts(0.0, 0.25, 3.0), iso(3))
    assert t.step(pts(0.1, -0.15, 3.01), iso(3)).tolist() == [2, 1, 3]
    assert len(t) == 3
    k = P2 / (P2 + R)
    np.testing.assert_allclose(t.objects()["mean"][:, 0], [-0.15 * k, 0.25 - 0.15 * k, 3.0 + 0.01 * k], atol=1e-12)


def test_far_detection_starts_a_new_object():
    t = minksort.Tracker()
    t.step(pts(0.0), iso(1))
    assert t.step(pts(10.0), iso(1)).tolist() == [2]
    o = t.objects()
    assert o["hits"].tolist() == [1, 1]
    assert o["time_since_update"].tolist() == [1, 0]


@pytest.mark.parametrize("lam", [0.0, 0.5, 1.0])
def test_position_gate_is_a_mask_whatever_lambda(lam):
    """The published-code bug: a penalty constant, then division by the matrix maximum,
    turned gated pairs back into cheap ones. Here a pair just outside the gate has a perfect
    feature match and a far object makes the maximum huge: it must never be assigned."""
    red, blue = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    for gate in (None, 0.5):
        t = minksort.Tracker(appearance_weight=lam, feature_gate=gate)
        t.step(pts(0.0, 100.0), iso(2), features=np.array([red, blue]))
        # 0.3^2 / 0.011 = 8.18 > 7.8147
        assert t.step(pts(0.3), iso(1), features=np.array([red])).tolist() == [3]
        assert t.last_stats()["position_allowed"] == 0
        # 0.29^2 / 0.011 = 7.65: inside, matched
        t = minksort.Tracker(appearance_weight=lam, feature_gate=gate)
        t.step(pts(0.0, 100.0), iso(2), features=np.array([red, blue]))
        assert t.step(pts(0.29), iso(1), features=np.array([red])).tolist() == [1]


@pytest.mark.parametrize("lam", [0.0, 0.5, 1.0])
def test_feature_gate_is_a_mask_when_appearance_is_used(lam):
    t = minksort.Tracker(appearance_weight=lam, feature_gate=0.2)
    t.step(pts(0.0), iso(1), features=[[1.0, 0.0]])
    ids = t.step(pts(0.0), iso(1), features=[[0.0, 1.0]])  # same place, orthogonal feature
    assert ids.tolist() == ([1] if lam == 0.0 else [2])


@pytest.mark.parametrize("budget", [None, 2])
def test_features_may_start_after_the_first_frames(budget):
    # objects made from featureless frames start their galleries at the first features (a
    # gallery of the wrong dimension used to panic in the Rust core once its budget was full)
    t = minksort.Tracker(appearance_weight=0.5, gallery_budget=budget)
    assert t.step(pts(0.0), iso(1)).tolist() == [1]
    for _ in range(4):
        assert t.step(pts(0.0), iso(1), features=[[1.0, 0.0]]).tolist() == [1]


def test_appearance_resolves_a_crossing():
    feats = np.array([[1.0, 0, 0], [0, 1.0, 0]])

    def run(lam):
        t = minksort.Tracker(appearance_weight=lam)
        t.step(pts(0.0, 0.05), iso(2), features=feats)
        return t.step(pts(0.045, 0.005), iso(2), features=feats).tolist()

    assert run(0.0) == [2, 1]
    assert run(0.5) == [1, 2]


def test_gallery_distances_only_for_position_allowed_pairs():
    t = minksort.Tracker(appearance_weight=0.5)
    m = np.array([[float(i), 0.0, 1.0] for i in range(10)])
    f = np.ones((10, 4))
    t.step(m, iso(10), features=f)
    t.step(m, iso(10), features=f)
    s = t.last_stats()
    assert (s["pairs"], s["position_allowed"], s["feature_distances"], s["matched"]) == (100, 10, 10, 10)


def test_options_gallery_budget_max_age_innovation():
    t = minksort.Tracker(appearance_weight=0.5, gallery_budget=2)
    for _ in range(4):
        t.step(pts(0.0), iso(1), features=[[1.0, 0.0]])
    assert t.objects()["gallery_size"].tolist() == [2]

    t = minksort.Tracker(max_age=1)
    t.step(pts(0.0, 5.0), iso(2))
    t.step(pts(5.0), iso(1))
    assert len(t) == 2
    t.step(pts(5.0), iso(1))
    assert t.objects()["id"].tolist() == [2]

    # 0.4^2 / 0.011 = 14.5 gated with P, 0.4^2 / 0.021 = 7.62 allowed with P + R
    for cov, expect in (("track", [2]), ("innovation", [1])):
        t = minksort.Tracker(covariance=cov)
        t.step(pts(0.0), iso(1))
        assert t.step(pts(0.4), iso(1)).tolist() == expect


def test_boxes_scores_and_zero_detections():
    t = minksort.Tracker()
    assert t.step(np.zeros((0, 3)), np.zeros((0, 3, 3))).tolist() == []
    assert t.step([], []).shape == (0,)
    t.step(pts(0.0), iso(1), boxes=[[1, 2, 3, 4]], scores=[0.7])
    t.step(pts(0.0), iso(1))  # no box: the old one stays
    o = t.objects()
    assert o["box"].tolist() == [[1, 2, 3, 4]] and o["score"].tolist() == [0.7]
    t.step(np.zeros((0, 3)), np.zeros((0, 3, 3)), boxes=np.zeros((0, 4)), features=np.zeros((0, 8)))
    assert t.objects()["time_since_update"].tolist() == [1]
    assert np.isnan(minksort.Tracker().objects()["box"]).all()  # empty, still the right keys
    assert set(t.objects()) >= {"id", "mean", "cov", "box", "hits"}


def test_input_types_float32_lists_and_views():
    rng = np.random.default_rng(0)
    m = rng.uniform(0, 2, (6, 3))
    f = rng.standard_normal((6, 16))
    a, b, c = (minksort.Tracker(appearance_weight=0.5) for _ in range(3))
    a.step(m, iso(6), features=f)
    b.step(m.tolist(), iso(6).tolist(), features=f.astype(np.float32))
    wide = np.zeros((6, 6))
    wide[:, ::2] = m  # a non-contiguous view
    c.step(wide[:, ::2], iso(6), features=np.asfortranarray(f))
    m2 = m + 0.01
    ids = [t.step(m2, iso(6), features=f).tolist() for t in (a, b, c)]
    assert ids[0] == ids[1] == ids[2] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_array_equal(a.objects()["mean"], c.objects()["mean"])
    np.testing.assert_array_equal(a.objects()["mean"], b.objects()["mean"])


# ---- id stability ------------------------------------------------------------------------

def test_ids_stable_over_100_noisy_frames_with_misses():
    rng = np.random.default_rng(3)
    truth = np.array([[x * 0.3, y * 0.3, 1.0] for x in range(6) for y in range(5)])
    sigma = 0.01
    t = minksort.Tracker()
    id_of = {}
    for _ in range(100):
        seen = np.flatnonzero(rng.uniform(size=len(truth)) > 0.3)
        m = truth[seen] + sigma * rng.standard_normal((len(seen), 3))
        ids = t.step(m, iso(len(seen), sigma**2))
        for k, i in zip(seen, ids):
            assert id_of.setdefault(int(k), int(i)) == i, f"id switch for object {k}"
    assert len(t) == len(truth)


def test_same_input_same_ids_as_the_numpy_scipy_reference():
    bench = load_bench()
    assert bench.check_identical(seeds=range(2), frames=25, objects=40, detections=15, dim=16) == 8


# ---- bad inputs --------------------------------------------------------------------------

def snapshot(t):
    return {k: v.copy() for k, v in t.objects().items()}, t.feature_dim


def assert_same(a, b):
    assert a[1] == b[1]
    assert a[0].keys() == b[0].keys()
    for k in a[0]:
        np.testing.assert_array_equal(a[0][k], b[0][k])


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(means=np.zeros((2, 2))), "means"),
        (dict(means=np.zeros(3)), "means"),
        (dict(covs=iso(3)), "covs"),
        (dict(covs=np.zeros((2, 3))), "covs"),
        (dict(boxes=np.zeros((2, 3))), "boxes"),
        (dict(scores=np.zeros(3)), "scores"),
        (dict(features=np.ones((3, 4))), "features"),
        (dict(features=np.ones(8)), "features"),
        (dict(means=np.array([[0, 0, np.nan], [1, 0, 0]])), "means"),
        (dict(covs=np.array([np.eye(3) * R, np.diag([R, R, np.inf])])), "covs"),
        (dict(covs=np.array([np.eye(3) * R, [[R, 0.003, 0], [0, R, 0], [0, 0, R]]])), "not symmetric"),
        (dict(covs=np.array([np.eye(3) * R, np.diag([R, -R, R])])), "not positive definite"),
        (dict(covs=np.array([np.eye(3) * R, np.zeros((3, 3))])), "not positive definite"),
        (dict(boxes=np.array([[0, 0, 1, 1], [0, np.inf, 1, 1]])), "boxes"),
        (dict(scores=np.array([0.5, np.nan])), "scores"),
        (dict(features=np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]])), "zero norm"),
        (dict(features=np.array([[1.0, 0, 0, 0], [np.nan, 0, 0, 1]])), "features"),
        (dict(features=np.ones((2, 5))), "dimension 5 differs from earlier frames (4)"),
    ],
)
def test_bad_step_input_raises_and_changes_nothing(change, field):
    t = minksort.Tracker(appearance_weight=0.5)
    t.step(pts(0.0, 1.0), iso(2), features=np.eye(2, 4))
    before = snapshot(t)
    args = dict(means=pts(0.01, 1.01), covs=iso(2), boxes=None, features=np.eye(2, 4), scores=None)
    args.update(change)
    with pytest.raises(ValueError, match=field.split(" ")[0] if field in ("means", "covs") else None) as exc:
        t.step(**args)
    assert field in str(exc.value)
    assert_same(before, snapshot(t))
    # and the tracker carries on exactly like one that never saw the bad call
    twin = minksort.Tracker(appearance_weight=0.5)
    twin.step(pts(0.0, 1.0), iso(2), features=np.eye(2, 4))
    good = dict(means=pts(1.01, 0.02), covs=iso(2), features=np.eye(2, 4)[::-1])
    assert t.step(**good).tolist() == twin.step(**good).tolist() == [2, 1]
    assert_same(snapshot(t), snapshot(twin))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(appearance_weight=1.5), "appearance_weight"),
        (dict(appearance_weight=-0.01), "appearance_weight"),
        (dict(appearance_weight=float("nan")), "appearance_weight"),
        (dict(position_gate=0.0), "position_gate"),
        (dict(feature_gate=-1.0), "feature_gate"),
        (dict(process_noise=float("inf")), "process_noise"),
        (dict(covariance="diagonal"), "covariance"),
        (dict(gallery_budget=0), "gallery_budget"),
        (dict(max_age=-1), "max_age"),
        (dict(process_noise_clock="wall"), "process_noise_clock"),
    ],
)
def test_bad_config_raises_value_error_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        minksort.Tracker(**kwargs)


def test_config_is_readable():
    t = minksort.Tracker(appearance_weight=0.3, feature_gate=0.4, covariance="innovation", gallery_budget=7)
    assert (t.appearance_weight, t.feature_gate, t.covariance, t.gallery_budget, t.max_age) == (0.3, 0.4, "innovation", 7, None)
    assert t.position_gate == minksort.CHI2_95_3DOF == 7.8147
    assert "appearance_weight=0.3" in repr(t)


# ---- process noise on the recording-time clock -------------------------------------------

def test_recording_time_clock():
    Q = 1e-3
    assert minksort._native.TRACKER_DEFAULTS["process_noise_clock"] == "step"
    assert minksort.Tracker().process_noise_clock == "step"
    t = minksort.Tracker(process_noise_clock="recording_time")
    assert t.process_noise_clock == "recording_time" and "recording_time" in repr(t)
    # object 1 created at frame 10; frames from elsewhere on the plant processed in between
    t.step(pts(0.0), iso(1), time=10)
    for time in (50.0, 90.0, 3.0, 70.0, 31.0, 77.0):
        t.step(pts(5.0 + time), iso(1), time=time)
        np.testing.assert_allclose(t.objects()["cov"][0], np.eye(3) * (R + Q * abs(time - 10)), atol=1e-15)
    # at frame 12 it has gained 2Q, not one Q per processed step
    t.step(pts(), iso(0), time=12.0)
    np.testing.assert_allclose(t.objects()["cov"][0], np.eye(3) * (R + 2 * Q), atol=1e-15)
    assert t.step(pts(0.011), iso(1), time=12.0).tolist() == [1]
    p = R + 2 * Q
    o = t.objects()
    np.testing.assert_allclose(o["mean"][0, 0], 0.011 * p / (p + R), atol=1e-15)
    np.testing.assert_allclose(o["cov"][0], np.eye(3) * p * R / (p + R), atol=1e-15)
    assert list(o) == list(minksort.Tracker().objects())  # objects() keys unchanged

    # the time is validated and a refused step changes nothing
    before = snapshot(t)
    for time, message in ((None, "time: required"), (float("nan"), "time: must be finite"),
                          (float("inf"), "time: must be finite")):
        with pytest.raises(ValueError, match=message):
            t.step(pts(0.0), iso(1), time=time)
        assert_same(before, snapshot(t))
    step = minksort.Tracker()
    step.step(pts(0.0), iso(1))
    with pytest.raises(ValueError, match="time: given"):
        step.step(pts(0.0), iso(1), time=2.0)
    assert step.objects()["time_since_update"].tolist() == [0]


def test_recording_time_in_recording_order_matches_the_step_clock():
    rng = np.random.default_rng(3)
    truth = np.array([[0.3 * (k % 5), 0.3 * (k // 5), 1.0] for k in range(20)])
    a = minksort.Tracker()
    b = minksort.Tracker(process_noise_clock="recording_time")
    for frame in range(1, 41):
        seen = rng.random(len(truth)) > 0.3
        m = truth[seen] + rng.normal(0.0, 0.01, (seen.sum(), 3))
        assert a.step(m, iso(len(m), 1e-4)).tolist() == b.step(m, iso(len(m), 1e-4), time=frame).tolist()
    oa, ob = a.objects(), b.objects()
    assert oa["id"].tolist() == ob["id"].tolist() and len(oa["id"]) == 20
    np.testing.assert_allclose(oa["cov"], ob["cov"], rtol=1e-13, atol=0)


def test_track_sequence_passes_original_frame_numbers_as_times():
    from minksort.pipeline.tracking import track_sequence

    # frames 1, 5, 9 processed as 1, 9, 5. The tomato at 0 (frame 1) is seen 0.33 away in
    # frame 9: 0.33^2 / (R + 8 Q) = 6.05 passes the gate over the 8 recorded frames, while
    # 0.33^2 / (R + Q) = 9.9 (one processed step, the step clock) does not.
    dets = {"frame": np.array([1, 5, 9]), "mean": pts(0.0, 10.0, 0.33), "cov": iso(3),
            "box": np.ones((3, 4)), "score": np.ones(3)}
    order = [1, 9, 5]
    rec = track_sequence(dets, order, process_noise_clock="recording_time")
    assert rec[:, 1].tolist() == [1, 1, 2]
    assert rec[:, 0].tolist() == [1, 2, 3]  # rows renumbered in processing order, as before
    explicit = track_sequence(dets, order, process_noise_clock="recording_time", times=[1, 9, 5])
    np.testing.assert_array_equal(rec, explicit)
    by_step = track_sequence(dets, order, process_noise_clock="recording_time", times=[1, 2, 3])
    assert by_step[:, 1].tolist() == track_sequence(dets, order)[:, 1].tolist() == [1, 2, 3]
    with pytest.raises(ValueError, match="times"):
        track_sequence(dets, order, process_noise_clock="recording_time", times=[1.0])
    with pytest.raises(ValueError, match="time: given"):
        track_sequence(dets, order, times=[1.0, 2.0, 3.0])


# ---- MOT files ---------------------------------------------------------------------------

def test_write_mot_from_frames_and_array(tmp_path):
    frames = [
        {"frame": 2, "ids": [5, 3], "boxes": [[10, 20, 30, 40], [1.5, 2.5, 3.5, 4.5]],
         "means": [[0.1, 0.2, 0.3], [1, 2, 3]], "scores": [0.9, 0.8]},
        {"frame": 1, "ids": np.array([3]), "boxes": np.array([[0, 0, 1, 1]]), "means": np.array([[1, 2, 3]])},
        {"frame": 3, "ids": [], "boxes": np.zeros((0, 4)), "means": np.zeros((0, 3))},
    ]
    path = tmp_path / "tracks.txt"
    minksort.write_mot(path, frames)
    lines = path.read_text().splitlines()
    assert lines[0] == "1,3,0.0000,0.0000,1.0000,1.0000,1,-1,-1,-1,1.000000,2.000000,3.000000"
    assert [ln.split(",")[:2] for ln in lines] == [["1", "3"], ["2", "3"], ["2", "5"]]
    rows = np.loadtxt(path, delimiter=",")
    assert rows.shape == (3, 13)
    np.testing.assert_allclose(rows[2, 2:7], [10, 20, 30, 40, 0.9])
    # the same rows as an array give the same bytes
    again = tmp_path / "again.txt"
    minksort.write_mot(again, rows[::-1])
    assert again.read_bytes() == path.read_bytes()
    assert sorted(os.listdir(tmp_path)) == ["again.txt", "tracks.txt"]  # no temp files left


def test_write_mot_from_a_tracker_run(tmp_path):
    t = minksort.Tracker()
    frames = []
    for n in range(1, 4):
        m = pts(0.0, 1.0) + 0.001 * n
        boxes = np.array([[10.0 * n, 5, 20, 20], [100, 5, 20, 20]])
        ids = t.step(m, iso(2), boxes=boxes)
        frames.append({"frame": n, "ids": ids, "boxes": boxes, "means": m})
    minksort.write_mot(tmp_path / "t.txt", frames)
    rows = np.loadtxt(tmp_path / "t.txt", delimiter=",")
    assert rows[:, 1].tolist() == [1, 2, 1, 2, 1, 2]
    np.testing.assert_array_equal(rows, np.concatenate([minksort.mot_rows(**f) for f in frames]))


def test_write_mot_gt(tmp_path):
    path = tmp_path / "gt.txt"
    minksort.write_mot_gt(path, [{"frame": 1, "ids": [7], "boxes": [[1, 2, 3, 4]], "means": [[0.5, 0.25, 1]],
                                  "visibility": [0.5]}])
    assert path.read_text() == "1,7,1.0000,2.0000,3.0000,4.0000,1,1,0.5,0.500000,0.250000,1.000000\n"
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    minksort.write_mot_gt(tmp_path / "gt2.txt", rows)
    assert (tmp_path / "gt2.txt").read_bytes() == path.read_bytes()


@pytest.mark.parametrize(
    "rows, message",
    [
        (np.zeros((2, 12)), "expected shape"),
        ([{"frame": 1, "ids": [1], "boxes": [[0, 0, 1]], "means": [[0, 0, 0]]}], "'boxes' has shape"),
        ([{"frame": 1, "ids": [1], "means": [[0, 0, 0]]}], "missing key 'boxes'"),
        ([{"frame": 0, "ids": [1], "boxes": [[0, 0, 1, 1]], "means": [[0, 0, 0]]}], "frame"),
        ([{"frame": 1, "ids": [1.5], "boxes": [[0, 0, 1, 1]], "means": [[0, 0, 0]]}], "id"),
        ([{"frame": 1, "ids": [1], "boxes": [[0, 0, np.nan, 1]], "means": [[0, 0, 0]]}], "NaN"),
    ],
)
def test_write_mot_rejects_bad_rows_and_keeps_the_old_file(tmp_path, rows, message):
    path = tmp_path / "tracks.txt"
    path.write_text("old\n")
    with pytest.raises(ValueError, match=message):
        minksort.write_mot(path, rows)
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["tracks.txt"]


# ---- demo --------------------------------------------------------------------------------

def test_demo_scores_a_perfect_and_a_switched_run():
    from minksort.experiments.toy import make_scene, score

    scene = make_scene(seed=1, trusses=2, per_truss=3, frames=5, miss_rate=0.0, false_positives=0.0)
    perfect = [truth.copy() for truth in scene.truth]  # tracker ids = true ids
    s = score(scene, perfect)
    assert s == {"objects_created": 6, "true_objects_seen": 6, "id_switches": 0, "fragmented": 0,
                 "merged_ids": 0, "false_positive_objects": 0}
    swapped = [t.copy() for t in scene.truth]
    last = swapped[-1]
    a, b = np.flatnonzero(last == 1)[0], np.flatnonzero(last == 2)[0]
    last[a], last[b] = 2, 1  # the last frame swaps tomatoes 1 and 2
    s = score(scene, swapped)
    assert (s["id_switches"], s["fragmented"], s["merged_ids"]) == (2, 2, 2)


def test_demo_command_is_deterministic(tmp_path):
    import subprocess

    cmd = [sys.executable, "-m", "minksort", "demo", "--frames", "15", "--seed", "3", "--out", str(tmp_path)]
    outs = [subprocess.run(cmd, capture_output=True, text=True, check=True).stdout for _ in range(2)]
    strip = lambda s: [ln for ln in s.splitlines() if "time" not in ln]  # noqa: E731
    assert strip(outs[0]) == strip(outs[1])
    assert "id switches" in outs[0] and "objects created" in outs[0]
    rows = np.loadtxt(tmp_path / "minksort.txt", delimiter=",")
    assert rows.shape[1] == 13 and rows[:, 0].max() == 15
    assert np.loadtxt(tmp_path / "gt.txt", delimiter=",").shape[1] == 12
    bad = subprocess.run([sys.executable, "-m", "minksort", "demo", "--frames", "0"], capture_output=True, text=True)
    assert bad.returncode == 1 and "--frames must be >= 1" in bad.stderr
