"""Legal but degenerate inputs through every command that takes them.

Each case is a sequence (analytic frames, tests/synthetic_scene.py, or a tiny rendered scene)
that is legal and degenerate: no fruit, no fruit in view, one object, one view, every fruit
beyond the sensor's range (no depth: every sphere fit fails), empty and one-line tracks files,
a subset smaller than the sequence, a bag with one message per topic. Every command that takes
it (``detect``, ``track``, ``track --world-out``, ``eval``, ``view``, ``export coco``, ``import
rosbag``, ``sim export-mesh``, ``experiment``, ``bench run``) runs in this process exactly as the
``minksort`` script runs it (``minksort.cli.main``), and must give the right output (empty where
empty is right, checked) or an error naming what is missing: exit 1 with one ``minksort ...:
error:`` line, never an exception (a traceback) out of ``main``, and no output file left behind
by a failed command. ``hypothesis`` draws more such sequences for the first half of the chain.
The matrix and its counts: docs/reliability.md, "Degenerate inputs".
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))

from synthetic_scene import default_scene, scene_frame  # noqa: E402

from minksort.cli import main as cli_main  # noqa: E402
from minksort.io.dataset import SequenceReader, SequenceWriter  # noqa: E402
from minksort.io.detections import load_detections  # noqa: E402

HAS_RERUN = importlib.util.find_spec("rerun") is not None
HAS_ROSBAGS = importlib.util.find_spec("rosbags") is not None


def write_degenerate(seq_dir: Path, frames: int, spheres: list, depth: bool = True) -> int:
    """A complete sequence of ``frames`` analytic views of ``spheres`` (possibly none, possibly
    out of view); ``depth`` False: no depth return anywhere (every fruit beyond the sensor's
    range). Returns the number of GT rows."""
    fr = scene_frame(1, spheres or [(99, (50.0, 50.0, 50.0), 0.01)])
    w = SequenceWriter(seq_dir, fr["intrinsics"], depth_scale=0.0001, source={"generator": "tests.degenerate"})
    gt, vis = [], []
    for n in range(1, frames + 1):
        fr = scene_frame(n, spheres or [(99, (50.0, 50.0, 50.0), 0.01)])
        inst = fr["instances"] if spheres else np.zeros_like(fr["instances"])
        d = fr["depth"] if depth else np.zeros_like(fr["depth"])
        w.write_frame(n, fr["rgb"], d, inst, fr["T_world_camera"], fr["T_world_camera"])
        for sid, c, _ in spheres:
            m = inst == sid
            if m.sum() == 0:
                continue
            rows, cols = np.nonzero(m)
            gt.append([n, sid, cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1,
                       1, 1, 1, *c])
            vis.append({"frame": n, "id": sid, "visible_pixels": int(m.sum()), "visible_fraction": 1.0})
    objs = {"objects": [{"id": s, "centre": list(c), "radius": r, "ripeness": 1.0} for s, c, r in spheres],
            "visibility": vis}
    w.finish(np.array(gt, float).reshape(-1, 12), objs)
    return len(gt)


#: name -> (frames, spheres, depth)
CASES = {
    "no-fruit": (3, [], True),
    "no-fruit-in-view": (3, [(1, (0.6, 3.0, 1.0), 0.03)], True),
    "behind-the-camera": (3, [(1, (-0.5, 0.0, 1.0), 0.03)], True),
    "one-object": (3, [(1, (0.6, 0.0, 1.0), 0.03)], True),
    "one-view": (1, None, True),
    "beyond-sensor-range": (3, None, False),
}


def _run(argv: list[str], capsys) -> tuple[int, str]:
    """``minksort argv`` in this process: (exit code, stderr); its stdout in ``_run.out``. An
    exception out of main fails."""
    rc = cli_main([str(a) for a in argv])
    cap = capsys.readouterr()
    err, _run.out = cap.err, cap.out
    assert "Traceback" not in err
    if rc != 0:
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        assert lines and "error:" in lines[-1], err
    return rc, err


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("degenerate")
    out = {}
    for name, (frames, spheres, depth) in CASES.items():
        spheres = default_scene() if spheres is None else spheres
        seq = root / name
        out[name] = (seq, write_degenerate(seq, frames, spheres, depth))
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_detect_track_eval_on(case, cases, tmp_path, capsys):
    seq, n_gt = cases[case]
    dets = tmp_path / "dets.npz"
    rc, _ = _run(["detect", "--dataset", seq, "--detector", "gt", "--out", dets, "--quiet"], capsys)
    assert rc == 0
    d = load_detections(dets)
    n_det = len(d["frame"])
    if case == "beyond-sensor-range":
        assert n_det == 0  # no depth: no cloud to fit, no detection (not a NaN centre)
    else:
        assert n_det == n_gt
    assert np.all(np.isfinite(d["mean"])) and np.all(np.isfinite(d["cov"]))
    tracks, gt_out, world = tmp_path / "t.txt", tmp_path / "g.txt", tmp_path / "w.json"
    rc, _ = _run(["track", "--dataset", seq, "--detections", dets, "--out", tracks, "--gt-out", gt_out,
                  "--world-out", world], capsys)
    assert rc == 0
    rows = [ln for ln in tracks.read_text().splitlines() if ln.strip()]
    assert len(rows) == n_det
    objects = json.loads(world.read_text())["objects"]
    assert len(objects) == (0 if n_det == 0 else len({int(r.split(",")[1]) for r in rows}))
    rc, _ = _run(["eval", "--gt", gt_out, "--tracker", tracks, "--json"], capsys)
    assert rc == 0
    m = json.loads(_run.out)
    if n_det == 0:  # nothing matched: TrackEval's HOTA 0 with LocA 100, every GT row missed
        assert m["HOTA"] == 0.0 and m["LocA"] == 100.0 and m["CLR_FN"] == n_gt and m["CLR_FP"] == 0
    else:  # GT-mask detections: every GT row found once, one object per tomato
        assert m["CLR_FN"] == 0 and m["CLR_FP"] == 0 and m["IDSW"] == 0 and m["HOTA"] > 50
    rc, _ = _run(["export", "coco", "--dataset", seq, "--out", tmp_path / "coco.json"], capsys)
    assert rc == 0
    coco = json.loads((tmp_path / "coco.json").read_text())
    assert len(coco["images"]) == SequenceReader(seq).num_frames and len(coco["annotations"]) == n_gt
    if HAS_RERUN:
        rc, _ = _run(["view", "--dataset", seq, "--detections", dets, "--tracks", tracks, "--out",
                      tmp_path / "run.rrd", "--no-images"], capsys)
        assert rc == 0 and (tmp_path / "run.rrd").stat().st_size > 0


def test_eval_and_view_of_empty_and_one_line_tracks_files(cases, tmp_path, capsys):
    seq, n_gt = cases["one-object"]
    dets = tmp_path / "dets.npz"
    assert _run(["detect", "--dataset", seq, "--detector", "gt", "--out", dets, "--quiet"], capsys)[0] == 0
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    rc, _ = _run(["eval", "--gt", seq / "gt.txt", "--tracker", empty, "--json"], capsys)
    assert rc == 0
    m = json.loads(_run.out)
    assert m["HOTA"] == 0.0 and m["CLR_FN"] == n_gt
    # one line: the first frame's detection, reported as object 1
    full = tmp_path / "t.txt"
    assert _run(["track", "--dataset", seq, "--detections", dets, "--out", full], capsys)[0] == 0
    one = tmp_path / "one.txt"
    one.write_text(full.read_text().splitlines()[0] + "\n")
    assert _run(["eval", "--gt", seq / "gt.txt", "--tracker", one, "--json"], capsys)[0] == 0
    if HAS_RERUN:
        # the viewer checks a tracks file against its detections: the empty one is wrong for a
        # sequence with detections, and says so; on the no-fruit sequence it is right
        rc, err = _run(["view", "--dataset", seq, "--detections", dets, "--tracks", empty, "--out",
                        tmp_path / "a.rrd", "--no-images"], capsys)
        assert rc == 1 and "rows but dataset frame" in err and not (tmp_path / "a.rrd").exists()
        nf, _ = cases["no-fruit"]
        nd = tmp_path / "nd.npz"
        assert _run(["detect", "--dataset", nf, "--detector", "gt", "--out", nd, "--quiet"], capsys)[0] == 0
        assert _run(["view", "--dataset", nf, "--detections", nd, "--tracks", empty, "--out", tmp_path / "b.rrd",
                     "--no-images"], capsys)[0] == 0


def test_a_subset_smaller_than_the_sequence(cases, tmp_path, capsys):
    seq, _ = cases["one-view"]
    dets = tmp_path / "dets.npz"
    assert _run(["detect", "--dataset", seq, "--detector", "gt", "--out", dets, "--quiet"], capsys)[0] == 0
    rc, err = _run(["track", "--dataset", seq, "--detections", dets, "--out", tmp_path / "t.txt", "--subset", "0",
                    "--subset-fraction", "0.5"], capsys)
    # a 50 % subset of one view is that view (a subset never has no frame)
    assert rc == 0
    assert len((tmp_path / "t.txt").read_text().splitlines()) == len(load_detections(dets)["frame"])


@pytest.mark.skipif(not HAS_ROSBAGS, reason="the rosbag extra is not installed")
@pytest.mark.parametrize("case", ["one-view", "no-fruit"])
def test_import_rosbag_of_a_bag_with_one_message_per_topic(case, cases, tmp_path, capsys):
    from bag_writer import BagWriter

    seq, _ = cases[case]
    r = SequenceReader(seq)
    f = r.frame(1)
    opt = "camera_color_optical_frame"
    bag = tmp_path / "one.bag"
    b = BagWriter(bag)
    s = 10**18
    b.tf([("base_link", opt, f["T_world_camera"])], s, static=True)
    b.info("/camera/color/camera_info", s, opt, r.intrinsics)
    b.image("/camera/color/image_raw", s, opt, f["rgb"], "rgb8")
    raw = np.rint(f["depth"].astype(np.float64) / r.depth_scale).astype(np.uint16)
    b.image("/camera/aligned_depth_to_color/image_raw", s, opt, raw, "16UC1")
    b.close()
    out = tmp_path / "imported"
    rc, err = _run(["import", "rosbag", bag, "--out", out, "--world-frame", "base_link", "--quiet"], capsys)
    assert rc == 0, err
    got = SequenceReader(out)
    assert got.is_complete() and got.num_frames == 1
    np.testing.assert_array_equal(got.frame(1)["rgb"], f["rgb"])
    np.testing.assert_allclose(got.frame(1)["T_world_camera"], f["T_world_camera"], atol=1e-9)


def test_sim_export_mesh_of_a_plant_without_fruit(tmp_path, capsys):
    pytest.importorskip("trimesh")
    out = tmp_path / "plant.glb"
    # no truss on the stem: no fruit (plant.fruits_max must stay > 0)
    rc, err = _run(["sim", "export-mesh", "--preset", "tiny", "--set", "plant.truss_every=1000", "--views", "1x1",
                    "--out", out], capsys)
    assert rc == 0 and out.stat().st_size > 0


def test_experiment_on_plants_without_fruit_is_refused_by_name(tmp_path):
    pytest.importorskip("mujoco")
    from minksort.experiments.config import get_preset
    from minksort.experiments.runner import Experiment

    cfg = get_preset("tiny", sim_overrides={"plant.truss_every": 1000})
    with pytest.raises(ValueError, match="no ground-truth detections on the training plants"):
        Experiment(cfg, tmp_path / "run", seed=3, progress=False, log=lambda m: None).run()
    assert not (tmp_path / "run" / "results.json").exists()


def test_bench_run_on_a_one_view_suite(tmp_path, capsys):
    pytest.importorskip("mujoco")
    suite = tmp_path / "one-view.toml"
    suite.write_text('name = "one-view"\nversion = 1\ndescription = "one view"\nseed = 0\nplants = 1\n'
                     'views = [1, 1]\nwidth = 160\nheight = 120\nmin_pixels = 20\norders = ["sequential", "random"]\n'
                     'subsets = 2\nthreshold = 0.5\n[[condition]]\nname = "tiny"\nscene = "tiny"\n')
    out = tmp_path / "card"
    rc, err = _run(["bench", "run", "--suite", suite, "--tracker", "3d-sort", "--out", out, "--cache",
                    tmp_path / "cache"], capsys)
    assert rc == 0, err
    card = json.loads((out / "card.json").read_text())
    tiny = card["conditions"]["tiny"]
    # one view: both orders process the same single frame
    assert tiny["sequential"]["HOTA"]["mean"] == tiny["random"]["HOTA"]["mean"]
    assert (out / "card.md").exists()


# -- more sequences, drawn ------------------------------------------------------------------------
_sphere = st.tuples(st.sampled_from([1, 2, 3]),
                    st.tuples(st.floats(-1.0, 2.0), st.floats(-1.0, 1.0), st.floats(0.5, 1.5)),
                    st.floats(0.005, 0.05))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.integers(1, 3), spheres=st.lists(_sphere, max_size=3, unique_by=lambda s: s[0]),
       depth=st.booleans())
def test_drawn_degenerate_sequences_never_break_detect_track_eval(tmp_path_factory, capsys, frames, spheres, depth):
    root = tmp_path_factory.mktemp("drawn")
    seq = root / "seq"
    n_gt = write_degenerate(seq, frames, [(i, tuple(c), r) for i, c, r in spheres], depth)
    dets, tracks, gt_out = root / "d.npz", root / "t.txt", root / "g.txt"
    assert _run(["detect", "--dataset", seq, "--detector", "gt", "--out", dets, "--quiet"], capsys)[0] == 0
    d = load_detections(dets)
    assert len(d["frame"]) <= n_gt and np.all(np.isfinite(d["mean"]))
    assert _run(["track", "--dataset", seq, "--detections", dets, "--out", tracks, "--gt-out", gt_out,
                 "--world-out", root / "w.json"], capsys)[0] == 0
    assert _run(["eval", "--gt", gt_out, "--tracker", tracks, "--json"], capsys)[0] == 0
