"""``minksort view``: a tiny generated run logged into rerun and read back with rerun's own .rrd
reader (entity paths, counts per step, the errors `minksort eval` counts, a hand-made ID
switch where it happened); the replay equals track_sequence; bad input; the missing extra."""

import json
import os
import sys
from collections import defaultdict

import numpy as np
import pytest

from minksort import evaluate_arrays
from minksort.cli import main as cli_main
from minksort.io.dataset import SequenceReader
from minksort.io.detections import save_detections
from minksort.io.mot import write_mot
from minksort.io.world import read_world
from minksort.perception.localise import detect_sequence
from minksort.pipeline.orders import frame_order
from minksort.pipeline.tracking import renumber_gt, track_sequence
from minksort.sim.generate import generate_dataset
from minksort.viewer.log import ELLIPSOID_SCALE, ENTITIES, covariance_ellipsoids, load_run
from minksort.viewer.replay import clear_errors, replay_tracker, steps_to_rows

rr = pytest.importorskip("rerun", minversion="0.23")


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer")
    generate_dataset(out, preset="tiny", plants=1, seed=0, progress=False)
    d = out / "plant-0000"
    # the paper's simulated detector: misses, false positives and (in random order) a switch
    dets = detect_sequence(str(d), "paper", threshold=0.5, seed=0, progress=False)
    save_detections(str(out / "dets.npz"), dets)
    return d, out / "dets.npz", dets


def read_rrd(path):
    """{(entity, column): {step: value}} of an .rrd file, read with rerun's chunk reader
    (static rows under step None; image buffers as their byte count)."""
    from rerun.chunk import RrdReader

    out = defaultdict(dict)
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        steps = batch.column("step").to_pylist() if "step" in names else [None] * batch.num_rows
        for n in names:
            if ":" not in n:
                continue
            col = batch.column(n)
            if "buffer" in n:
                vals = [None if v is None else len(v) for v in col.to_pylist()]
            else:
                vals = col.to_pylist()
            for s, v in zip(steps, vals):
                if v is not None:
                    out[(chunk.entity_path.lstrip("/"), n)][s] = v
    return out


def counts(data, entity, column):
    return {s: len(v) for s, v in data[(entity, column)].items()}


def test_random_order_run_reads_back(seq, tmp_path):
    d, dets_path, dets = seq
    reader = SequenceReader(d)
    order = frame_order(reader.num_frames, "random", seed=3)
    rows = track_sequence(dets, order)
    write_mot(tmp_path / "tracks.txt", rows)
    out = tmp_path / "run.rrd"
    assert cli_main(["view", "--dataset", str(d), "--detections", str(dets_path), "--tracks",
                     str(tmp_path / "tracks.txt"), "--order", "random", "--seed", "3", "--out", str(out)]) == 0
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]
    data = read_rrd(out)
    entities = {e for e, _ in data}
    for name in ("ENTITY_CAMERA", "ENTITY_IMAGE", "ENTITY_RGB", "ENTITY_DEPTH", "ENTITY_INSTANCES", "ENTITY_BOXES",
                 "ENTITY_PATH", "ENTITY_DET_CENTRES", "ENTITY_DET_COV", "ENTITY_OBJECTS", "ENTITY_CREATED",
                 "ENTITY_MATCHED", "ENTITY_UNMATCHED", "ENTITY_GT", "ENTITY_SWITCHES", "ENTITY_FP", "ENTITY_MISSED"):
        assert ENTITIES[name] in entities, name
    K = len(order)
    steps = list(range(1, K + 1))
    # one camera pose and one image of each kind per step, on both timelines
    assert sorted(data[("world/camera", "Transform3D:translation")]) == steps
    for ent, col in (("world/camera/image/rgb", "Image:buffer"), ("world/camera/image/depth", "DepthImage:buffer"),
                     ("world/camera/image/instances", "SegmentationImage:buffer")):
        assert sorted(data[(ent, col)]) == steps
    for k, f in enumerate(order, start=1):
        T = reader.frame(f)["T_world_camera"]
        np.testing.assert_allclose(data[("world/camera", "Transform3D:translation")][k][0], T[:3, 3], atol=1e-6)
    # detections per step = the frame's detections, labelled with the tracks' ids
    n_det = {k: int(np.sum(dets["frame"] == f)) for k, f in enumerate(order, start=1)}
    assert counts(data, "world/camera/image/detections", "Boxes2D:half_sizes") == n_det
    assert counts(data, "world/detections/centres", "Points3D:positions") == n_det
    assert counts(data, "world/detections/covariances", "Ellipsoids3D:half_sizes") == n_det
    for k in steps:
        ids = sorted(rows[rows[:, 0] == k, 1].astype(int))
        assert sorted(int(x) for x in data[("world/detections/centres", "Points3D:labels")].get(k, [])) == ids
    # the world model never forgets: objects after step k = the ids seen up to step k
    objects = {k: len(np.unique(rows[rows[:, 0] <= k, 1])) for k in steps}
    assert counts(data, "world/model/objects", "Ellipsoids3D:centers") == objects
    created = {k: objects[k] - objects.get(k - 1, 0) for k in steps}
    assert counts(data, "world/model/created", "Points3D:positions") == created
    # ground truth: one centre per GT row of the frame
    gt = renumber_gt(reader.gt_rows(), order)
    assert counts(data, "world/gt/centres", "Points3D:positions") == {k: int(np.sum(gt[:, 0] == k)) for k in steps}
    # the errors drawn are the ones the metrics count
    m = evaluate_arrays(gt, rows)
    assert sum(counts(data, "world/errors/id_switches", "LineStrips3D:strips").values()) == m["IDSW"]
    assert sum(counts(data, "world/errors/false_positives", "Points3D:positions").values()) == m["CLR_FP"]
    assert sum(counts(data, "world/errors/missed", "Points3D:positions").values()) == m["CLR_FN"]
    assert m["CLR_FP"] > 0 and m["CLR_FN"] > 0  # the case exercises both
    # the plant: one mesh per fruit of the plant, plus its organs
    fruit_meshes = {e for e in entities if e.startswith("world/plant/fruit")}
    assert len(fruit_meshes) == len(reader.source["main_plant_fruit_ids"])
    assert "world/plant/organs" in entities
    # the path: the processed camera centres, static
    assert len(data[("world/camera_path", "LineStrips3D:strips")][None][0]) == K


def test_hand_made_id_switch_shows_where_it_happened(seq, tmp_path):
    d, _, _ = seq
    reader = SequenceReader(d)
    gt = reader.gt_rows()  # sequential order: steps are frames
    counts_per_id = {int(i): int(np.sum(gt[:, 1] == i)) for i in np.unique(gt[:, 1])}
    g = max(counts_per_id, key=lambda i: (counts_per_id[i], -i))  # an object seen in the most frames
    frames_g = sorted(int(f) for f in gt[gt[:, 1] == g, 0])
    assert len(frames_g) >= 3
    switch_at = frames_g[1]
    rows = np.zeros((len(gt), 13))
    rows[:, 0], rows[:, 1], rows[:, 2:6], rows[:, 6], rows[:, 7:10], rows[:, 10:13] = (
        gt[:, 0], gt[:, 1], gt[:, 2:6], 1.0, -1, gt[:, 9:12])
    late = (gt[:, 1] == g) & (gt[:, 0] >= switch_at)
    rows[late, 1] = 999  # the tracker hands object g a new id from its second frame on
    write_mot(tmp_path / "tracks.txt", rows)
    out = tmp_path / "switch.rrd"
    assert cli_main(["view", "--dataset", str(d), "--tracks", str(tmp_path / "tracks.txt"), "--no-images",
                     "--no-plant", "--out", str(out)]) == 0
    data = read_rrd(out)
    strips = {k: v for k, v in data[("world/errors/id_switches", "LineStrips3D:strips")].items() if v}
    assert list(strips) == [switch_at] and len(strips[switch_at]) == 1
    assert data[("world/errors/id_switches", "LineStrips3D:labels")][switch_at] == [f"gt {g}: {g} -> 999"]
    a, b = np.array(strips[switch_at][0])
    prev = gt[(gt[:, 1] == g) & (gt[:, 0] == frames_g[0]), 9:12][0]  # where track g last was
    new = gt[(gt[:, 1] == g) & (gt[:, 0] == switch_at), 9:12][0]     # where track 999 is
    np.testing.assert_allclose(a, prev, atol=1e-5)
    np.testing.assert_allclose(b, new, atol=1e-5)
    assert evaluate_arrays(gt, rows)["IDSW"] == 1
    # tracks alone: no world model, no covariances, but every box and centre
    assert ("world/model/objects", "Ellipsoids3D:centers") not in data
    assert sum(counts(data, "world/detections/centres", "Points3D:positions").values()) == len(rows)
    assert sum(counts(data, "world/errors/false_positives", "Points3D:positions").values()) == 0
    assert ("world/camera/image/rgb", "Image:buffer") not in data


@pytest.mark.parametrize("order", ["sequential", "random"])
def test_replay_is_track_sequence(seq, order):
    _, _, dets = seq
    fo = frame_order(6, order, seed=1)
    steps = replay_tracker(dets, fo)
    np.testing.assert_array_equal(steps_to_rows(steps, dets), track_sequence(dets, fo))
    assert [s.frame for s in steps] == fo
    seen = set()
    for s in steps:  # created / matched / unmatched partition the world model
        now = {int(i) for i in s.objects["id"]}
        assert set(s.created.tolist()) == now - seen
        assert set(s.matched.tolist()) | set(s.unmatched.tolist()) == seen
        assert not set(s.matched.tolist()) & set(s.unmatched.tolist())
        seen = now


def test_clear_errors_hand_made():
    # GT 1 and 2 in three frames; the tracker swaps their ids in frame 2, misses 2 in frame 3 and
    # adds a box that overlaps nothing
    gt = np.array([[f, i, 10 + 50 * i, 10, 20, 20, 1, 1, 1, 0, 0, 0] for f in (1, 2, 3) for i in (1, 2)], float)
    tr = [[1, 7, 60, 10, 20, 20], [1, 8, 110, 10, 20, 20], [2, 8, 60, 10, 20, 20], [2, 7, 110, 10, 20, 20],
          [3, 8, 60, 10, 20, 20], [3, 9, 300, 300, 10, 10]]
    tr = np.array([r + [1, -1, -1, -1, 0, 0, 0] for r in tr], float)
    e = clear_errors(gt, tr)
    assert e[1].id_switches == [] and sorted(e[1].matches) == [(1, 7), (2, 8)]
    assert sorted(e[2].id_switches) == [(1, 7, 8), (2, 8, 7)]
    assert e[3].id_switches == [] and list(e[3].missed) == [1] and list(e[3].false_positives) == [1]
    m = evaluate_arrays(gt, tr)
    assert (m["IDSW"], m["CLR_FP"], m["CLR_FN"]) == (2, 1, 1)
    # a pair matched in the previous step is kept although another box overlaps better: no
    # switch, the better box is a false positive (TrackEval's score + 1000)
    gt = np.array([[f, 1, 10, 10, 20, 20, 1, 1, 1, 0, 0, 0] for f in (1, 2)], float)
    tr = np.array([[1, 7, 10, 10, 20, 20], [2, 7, 13, 10, 20, 20], [2, 8, 10, 10, 20, 20]], float)
    tr = np.hstack([tr, np.tile([1, -1, -1, -1, 0, 0, 0], (3, 1))])
    e = clear_errors(gt, tr)
    assert e[2].matches == [(1, 7)] and e[2].id_switches == [] and list(e[2].false_positives) == [1]
    m = evaluate_arrays(gt, tr)
    assert (m["IDSW"], m["CLR_FP"]) == (0, 1)


def test_tracks_of_another_order_are_refused(seq, tmp_path):
    d, dets_path, dets = seq
    write_mot(tmp_path / "t.txt", track_sequence(dets, frame_order(6, "random", seed=5)))
    with pytest.raises(ValueError, match="--order"):
        load_run(str(d), detections=str(dets_path), tracks=str(tmp_path / "t.txt"), order="sequential")
    assert cli_main(["view", "--dataset", str(d), "--detections", str(dets_path), "--tracks", str(tmp_path / "t.txt"),
                     "--out", str(tmp_path / "x.rrd")]) == 1
    assert not os.path.exists(tmp_path / "x.rrd")


def test_interrupted_logging_leaves_a_temporary_of_the_package(seq, tmp_path, monkeypatch):
    import minksort.viewer.log as log
    from minksort.io.atomic import remove_temporaries

    d, _, _ = seq
    seen = []

    def killed(rr, rec, run, *a):
        rec.flush()
        seen.extend(remove_temporaries(tmp_path))  # what a run's clean-up takes after a kill
        raise KeyboardInterrupt

    monkeypatch.setattr(log, "_log_all", killed)
    with pytest.raises(KeyboardInterrupt):
        log.log_run(load_run(str(d)), out=str(tmp_path / "run.rrd"), images=False, plant=False)
    assert [os.path.basename(p) for p in seen] == [f".run.rrd.tmp-{os.getpid()}"]
    assert os.listdir(tmp_path) == []


def test_runs_of_one_sequence_are_separate_recordings(seq, tmp_path):
    from rerun.chunk import RrdReader

    d, dets_path, _ = seq
    ids = []
    for order, name in (("sequential", "a"), ("random", "b"), ("sequential", "c")):
        out = tmp_path / f"{name}.rrd"
        assert cli_main(["view", "--dataset", str(d), "--detections", str(dets_path), "--order", order,
                         "--no-images", "--no-plant", "--out", str(out)]) == 0
        (entry,) = RrdReader(str(out)).recordings()
        ids.append(entry.recording_id)
    # rerun merges recordings of one id: two runs opened together must not share one, and the
    # same run keeps its id (same input, same recording)
    assert ids[0] == ids[2] != ids[1] and all(i.startswith("plant-0000-") for i in ids)


def test_covariance_ellipsoids():
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [0.3, -0.5, 1.1]).as_matrix()
    cov = R @ np.diag([4e-4, 1e-4, 9e-4]) @ R.T
    half, quat = covariance_ellipsoids([cov])
    Q = Rotation.from_quat(quat[0]).as_matrix()
    np.testing.assert_allclose(Q @ np.diag((half[0] / ELLIPSOID_SCALE) ** 2) @ Q.T, cov, atol=1e-12)
    np.testing.assert_allclose(sorted(half[0]), ELLIPSOID_SCALE * np.array([0.01, 0.02, 0.03]))


def test_world_file_with_existence(seq, tmp_path):
    d, _, _ = seq
    from minksort.io.world import world_model, write_world

    # as `track --world-out` writes it, with the visibility-aware tracker's extra keys
    w = world_model({"id": np.array([3, 5]), "mean": np.array([[0.6, 0.0, 0.3], [0.7, 0.1, 0.2]]),
                     "cov": np.array([np.eye(3) * 1e-4, np.eye(3) * 4e-4]), "hits": np.array([4, 1]),
                     "existence": np.array([0.9, 0.1]), "active": np.array([True, False])})
    write_world(str(tmp_path / "w.json"), w)
    out = tmp_path / "w.rrd"
    assert cli_main(["view", "--dataset", str(d), "--world", str(tmp_path / "w.json"), "--no-images", "--no-plant",
                     "--out", str(out)]) == 0
    data = read_rrd(out)
    assert data[("world/model/final", "Ellipsoids3D:labels")][None] == ["3 e=0.90", "5 e=0.10 (inactive)"]
    np.testing.assert_allclose(data[("world/model/final", "Ellipsoids3D:half_sizes")][None][1],
                               [0.02 * ELLIPSOID_SCALE] * 3, rtol=1e-6)
    bad = dict(w)
    bad["objects"] = [{"id": 1, "mean": [0, 0]}]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"bad.json: objects\[0\]"):
        read_world(str(tmp_path / "bad.json"))
    (tmp_path / "other.json").write_text(json.dumps(dict(w, format="something-else/2")))
    with pytest.raises(ValueError, match="minksort-world/1"):
        read_world(str(tmp_path / "other.json"))
    with pytest.raises(OSError, match="none.json: file missing"):
        read_world(str(tmp_path / "none.json"))


def test_missing_rerun_names_the_extra(seq, tmp_path, monkeypatch, capsys):
    d, _, _ = seq
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    from minksort.viewer import require_rerun

    with pytest.raises(ImportError, match=r"minksort\[viewer\]"):
        require_rerun()
    assert cli_main(["view", "--dataset", str(d), "--out", str(tmp_path / "x.rrd")]) == 1
    assert "minksort[viewer]" in capsys.readouterr().err
