"""`minksort track ... --world-out`: the final world model as JSON (documented schema) and as
coloured spheres (.ply, .glb) that trimesh reads back."""

import json

import numpy as np
import pytest

from minksort.cli import main as cli_main
from minksort.io.world import WORLD_FORMAT, id_colour, read_world, world_model, write_world
from minksort.sim.generate import generate_dataset


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("world")
    generate_dataset(out, preset="tiny", plants=1, seed=1, progress=False)
    seq = out / "plant-0000"
    dets = out / "dets.npz"
    assert cli_main(["detect", "--dataset", str(seq), "--detector", "gt", "--out", str(dets), "--quiet"]) == 0
    return seq, dets, out


def track(run, tmp_path, world, *extra):
    seq, dets, _ = run
    tracks = tmp_path / "tracks.txt"
    assert cli_main(["track", "--dataset", str(seq), "--detections", str(dets), "--out", str(tracks),
                     "--world-out", str(world), *extra]) == 0
    return np.loadtxt(tracks, delimiter=",", ndmin=2)


@pytest.mark.parametrize("order", ["sequential", "random"])
def test_world_json_is_the_final_tracker_state(run, tmp_path, order):
    world = tmp_path / "world.json"
    rows = track(run, tmp_path, world, "--order", order, "--seed", "2")
    doc = json.loads(world.read_text())
    assert doc["format"] == WORLD_FORMAT and doc["frame"] == "world" and doc["units"] == "m"
    meta = doc["meta"]
    assert (meta["order"], meta["seed"], meta["subset"], meta["plant"], meta["threshold"], meta["features"],
            meta["appearance_weight"]) == (order, 2, None, 0, None, None, 0.0)
    processed = meta["frames_processed"]
    assert sorted(processed) == list(range(1, 7)) and (order == "random") == (processed != sorted(processed))
    objs = {o["id"]: o for o in doc["objects"]}
    assert sorted(objs) == sorted(set(rows[:, 1].astype(int)))
    for oid, o in objs.items():
        mine = rows[rows[:, 1] == oid]
        # a static model: the mean moves only at updates, so it is the last row's position
        # (the tracks file holds 6 decimals)
        np.testing.assert_allclose(o["mean"], mine[-1, 10:13], rtol=0, atol=5e-7)
        assert o["hits"] == len(mine)
        assert o["frames_seen"] == sorted(processed[int(k) - 1] for k in mine[:, 0])
        C = np.array(o["covariance"])
        np.testing.assert_allclose(C, C.T, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(C) > 0)
        assert 0.01 < o["radius"] < 0.06 and o["last_score"] == 1.0 and len(o["last_box"]) == 4
        assert o["time_since_update"] >= 0 and o["gallery_size"] == 0


def test_world_ply_and_glb_are_coloured_spheres(run, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    track(run, tmp_path, tmp_path / "w.json")
    doc = json.loads((tmp_path / "w.json").read_text())
    means = {o["id"]: np.array(o["mean"]) for o in doc["objects"]}
    for ext in ("ply", "glb"):
        path = tmp_path / f"w.{ext}"
        track(run, tmp_path, path)
        first = path.read_bytes()
        track(run, tmp_path, path)
        assert path.read_bytes() == first  # same run, same bytes
        if ext == "ply":
            mesh = trimesh.load(path, process=False)
            parts = mesh.split(only_watertight=False)
            assert len(parts) == len(means)
            got = sorted(tuple(np.round(p.vertices.mean(axis=0), 9)) for p in parts)
            want = sorted(tuple(np.round(m, 9)) for m in means.values())
            np.testing.assert_allclose(got, want, atol=1e-6)
            colours = {tuple(c[:3]) for c in np.asarray(mesh.visual.vertex_colors)}
            assert colours == {id_colour(i) for i in means}
        else:
            scene = trimesh.load(path)
            assert sorted(scene.graph.nodes_geometry) == sorted(f"tomato-{i}" for i in means)
            for i, m in means.items():
                geom_name = scene.graph[f"tomato-{i}"][1]
                g = scene.geometry[geom_name]
                centre = (scene.graph[f"tomato-{i}"][0] @ np.append(g.vertices.mean(axis=0), 1.0))[:3]
                np.testing.assert_allclose(centre, m, atol=1e-6)


def test_world_out_rejects_unknown_extension_and_keeps_extra_tracker_fields(run, tmp_path):
    seq, dets, _ = run
    with pytest.raises(ValueError, match=r"world.obj: world-model files are .json, .ply, .glb"):
        write_world(str(tmp_path / "world.obj"), {"objects": []})
    assert cli_main(["track", "--dataset", str(seq), "--detections", str(dets), "--out", str(tmp_path / "t.txt"),
                     "--world-out", str(tmp_path / "world.obj")]) == 1
    assert not (tmp_path / "t.txt").exists()  # refused before tracking
    objs = {"id": np.array([4, 9]), "mean": np.zeros((2, 3)), "cov": np.tile(np.eye(3), (2, 1, 1)),
            "box": np.full((2, 4), np.nan), "score": np.array([np.nan, 0.5]), "hits": np.array([1, 2]),
            "existence": np.array([0.25, 0.75])}
    doc = world_model(objs, frames_seen={9: {3, 1}})
    assert doc["objects"][0]["last_box"] is None and doc["objects"][0]["last_score"] is None
    assert doc["objects"][1]["frames_seen"] == [1, 3] and doc["objects"][0]["frames_seen"] == []
    assert [o["existence"] for o in doc["objects"]] == [0.25, 0.75]
    write_world(str(tmp_path / "x.json"), doc)
    assert json.loads((tmp_path / "x.json").read_text()) == doc


def test_world_model_replay_must_give_the_runs_rows(run):
    from minksort.cli.track import final_world_model
    from minksort.io.detections import load_detections
    from minksort.pipeline.tracking import track_sequence

    _, dets_path, _ = run
    dets = load_detections(str(dets_path))
    order = [3, 1, 2, 6, 5, 4]
    rows = track_sequence(dets, order)
    objects, seen, _ = final_world_model(dets, order, rows)
    assert sorted(int(i) for i in objects["id"]) == sorted(set(rows[:, 1].astype(int)))
    assert {f for fs in seen.values() for f in fs} <= set(order)
    other = rows.copy()
    other[-1, 1] += 100  # a run whose last detection went elsewhere: not this replay's
    with pytest.raises(RuntimeError, match="other rows than the run"):
        final_world_model(dets, order, other)


def test_read_world_round_trip_and_bad_objects(tmp_path):
    objs = {"id": np.array([4, 9]), "mean": np.array([[0.5, 0.1, 0.3], [0.6, -0.1, 0.4]]),
            "cov": np.array([np.eye(3) * 1e-4, np.eye(3) * 2e-4]), "hits": np.array([3, 1]),
            "existence": np.array([0.9, 0.2])}
    path = tmp_path / "w.json"
    write_world(str(path), world_model(objs))
    back = read_world(str(path))
    for key in ("id", "mean", "cov", "hits", "existence"):
        np.testing.assert_array_equal(back[key], objs[key], err_msg=key)
    assert "active" not in back
    good = json.loads(path.read_text())
    for change, message in (({"id": "x"}, r"objects\[1\]: id must be an integer"),
                            ({"id": 4}, r"objects\[1\]: id 4 listed twice"),
                            ({"mean": ["a", 0, 0]}, r"objects\[1\]: mean must be 3 finite numbers"),
                            ({"covariance": [[1, 0], [0, 1]]}, r"objects\[1\]: covariance must be 3 x 3"),
                            ({"existence": "high"}, r"objects\[1\]: existence high is not a number"),
                            ({"active": 1}, r"objects\[1\]: active 1 is not a boolean")):
        doc = json.loads(json.dumps(good))
        doc["objects"][1].update(change)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(doc))
        with pytest.raises(ValueError, match=r"bad.json: " + message):
            read_world(str(bad))
    bad.write_text("{")
    with pytest.raises(ValueError, match=r"bad.json: invalid JSON"):
        read_world(str(bad))


def test_world_radius_prefers_the_fitted_radii_then_the_trackers():
    from minksort.io.world import DEFAULT_RADIUS, world_model

    objs = {"id": [1, 2, 3], "mean": np.zeros((3, 3)), "cov": np.tile(np.eye(3), (3, 1, 1)),
            "radius": [0.03, None, float("nan")]}
    doc = world_model(objs, radius={3: 0.025})
    assert [o["radius"] for o in doc["objects"]] == [0.03, DEFAULT_RADIUS, 0.025]
