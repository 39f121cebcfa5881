"""Dataset generation end to end on the tiny preset (160x120, 2x3 views): ground truth equals
the masks, determinism, resume/overwrite, occlusion knob, presets, command line."""

import json
import os

import numpy as np
import pytest
from writer_interrupt import writer_dies_at_frame

from minksort.cli import main as cli_main
from minksort.io.dataset import SequenceReader
from minksort.seeds import plant_seed
from minksort.sim.config import DEFAULTS, PRESET_DIR, resolve_config
from minksort.sim.generate import GENERATOR, generate_dataset


def files_of(d):
    out = {}
    for root, _, names in os.walk(d):
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, d)] = open(p, "rb").read()
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    summaries = generate_dataset(out, preset="tiny", plants=2, seed=0, progress=False)
    return out, summaries


def test_layout_and_summary(tiny):
    out, summaries = tiny
    assert [s["plant"] for s in summaries] == [0, 1]
    for i, s in enumerate(summaries):
        d = out / f"plant-{i:04d}"
        r = SequenceReader(d)
        assert r.is_complete()
        assert r.num_frames == s["views_reached"] == 6 and s["views_total"] == 6
        assert r.intrinsics["width"] == 160 and r.intrinsics["height"] == 120
        assert r.source["generator"] == GENERATOR and r.source["seed"] == 0
        assert r.source["plant_index"] == i and len(r.source["frames"]) == 6
        assert s["tomatoes"] > 0 and 0 < s["mean_visible_fraction"] <= 1
        assert (d / "contact-sheet.png").stat().st_size > 1000
        f = r.frame(1)
        assert f["rgb"].shape == (120, 160, 3) and f["depth"].shape == (120, 160)
        assert f["T_world_camera_true"] is not None and f["joints"].shape == (6,)
    a = SequenceReader(out / "plant-0000").gt_objects()["objects"]
    b = SequenceReader(out / "plant-0001").gt_objects()["objects"]
    assert a != b  # plants differ


def test_gt_boxes_equal_mask_boxes_and_visibility(tiny):
    out, _ = tiny
    r = SequenceReader(out / "plant-0000")
    gt = r.gt_rows()
    objs = r.gt_objects()
    vis = {(v["frame"], v["id"]): v for v in objs["visibility"]}
    rest = {o["id"]: np.array(o["centre"]) for o in objs["objects"]}
    assert len(gt) == len(vis) > 0
    min_pixels = r.source["min_pixels"]
    for n in range(1, r.num_frames + 1):
        inst = r.frame(n)["instances"]
        rows = gt[gt[:, 0] == n]
        listed = set(rows[:, 1].astype(int))
        ids, counts = np.unique(inst[inst > 0], return_counts=True)
        # exactly the fruits with >= min_pixels visible get a row
        assert listed == {int(i) for i, c in zip(ids, counts) if c >= min_pixels}
        for row in rows:
            ys, xs = np.nonzero(inst == row[1])
            box = [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
            np.testing.assert_array_equal(row[2:6], box)
            np.testing.assert_array_equal(row[6:9], [1, 1, 1])
            v = vis[(n, int(row[1]))]
            assert v["visible_pixels"] == len(xs)
            assert 0 < v["visible_fraction"] <= 1 and v["unoccluded_pixels"] >= v["visible_pixels"]
            # the frame's true centre is the swayed rest centre: millimetres away
            assert np.linalg.norm(row[9:12] - rest[int(row[1])]) < 0.02


def test_same_seed_same_bytes(tiny, tmp_path):
    out, _ = tiny
    # and the same bytes when the plants render in two processes at once
    summaries = generate_dataset(tmp_path, preset="tiny", plants=2, seed=0, progress=False, workers=2)
    assert [s["plant"] for s in summaries] == [0, 1] and not any(s["skipped"] for s in summaries)
    a, b = files_of(out), files_of(tmp_path)
    a = {k: v for k, v in a.items() if not k.endswith("summary.json")}  # timings live there
    b = {k: v for k, v in b.items() if not k.endswith("summary.json")}
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k] == b[k], k
    # plant 1 does not depend on how many plants were generated
    generate_dataset(tmp_path / "one", preset="tiny", plants=1, seed=0, progress=False)
    c = files_of(tmp_path / "one")
    for k, v in c.items():
        if not k.endswith("summary.json"):
            assert a[k] == v


def test_other_seed_other_bytes(tiny, tmp_path):
    out, _ = tiny
    generate_dataset(tmp_path, preset="tiny", plants=1, seed=1, progress=False)
    assert files_of(out)["plant-0000/gt.txt"] != files_of(tmp_path)["plant-0000/gt.txt"]


def test_clean_depth_switch(tmp_path):
    generate_dataset(tmp_path / "clean", preset="tiny", seed=0, clean_depth=True, progress=False,
                         overrides={"views.heights": 1, "views.angles": 1})
    generate_dataset(tmp_path / "noisy", preset="tiny", seed=0, progress=False,
                         overrides={"views.heights": 1, "views.angles": 1})
    c = SequenceReader(tmp_path / "clean" / "plant-0000").frame(1)
    n = SequenceReader(tmp_path / "noisy" / "plant-0000").frame(1)
    np.testing.assert_array_equal(c["rgb"], n["rgb"])
    both = (c["depth"] > 0) & (n["depth"] > 0)
    near = both & (c["depth"] < 0.8)
    far = both & (c["depth"] > 1.5)
    d_near = np.abs(c["depth"][near] - n["depth"][near]).mean()
    d_far = np.abs(c["depth"][far] - n["depth"][far]).mean()
    assert 0.0003 < d_near < 0.003 and d_far > 2 * d_near
    assert (n["depth"] == 0).sum() > (c["depth"] == 0).sum()


def test_resume_after_interruption_gives_identical_files(tiny, tmp_path, monkeypatch):
    out, _ = tiny

    with writer_dies_at_frame(4), pytest.raises(KeyboardInterrupt):
        generate_dataset(tmp_path, preset="tiny", plants=1, seed=0, progress=False)
    r = SequenceReader(tmp_path / "plant-0000")
    assert not r.is_complete() and r.num_frames == 3
    with pytest.raises(ValueError, match="resume"):
        generate_dataset(tmp_path, preset="tiny", plants=1, seed=0, progress=False)
    s = generate_dataset(tmp_path, preset="tiny", plants=1, seed=0, resume=True, progress=False)
    assert s[0]["views_rendered"] == 3
    a = {k: v for k, v in files_of(out).items() if k.startswith("plant-0000") and not k.endswith("summary.json")}
    b = {k: v for k, v in files_of(tmp_path).items() if not k.endswith("summary.json")}
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k] == b[k], k
    # resuming a complete dataset keeps it
    s = generate_dataset(tmp_path, preset="tiny", plants=1, seed=0, resume=True, progress=False)
    assert s[0]["skipped"]
    # a different dataset in the folder is refused unless overwrite
    with pytest.raises(ValueError, match="different dataset.*source"):
        generate_dataset(tmp_path, preset="tiny", plants=1, seed=5, resume=True, progress=False)
    generate_dataset(tmp_path, preset="tiny", plants=1, seed=5, overwrite=True, progress=False)
    assert SequenceReader(tmp_path / "plant-0000").source["seed"] == 5


def test_more_leaves_less_visible(tmp_path):
    fr = {}
    for preset in ("leaves-none", "leaves-extreme"):
        fr[preset] = np.mean([
            generate_dataset(tmp_path / f"{preset}-{seed}", preset=preset, seed=seed, width=160, height=120,
                                 progress=False, overrides={"views.heights": 2, "views.angles": 3})[0]["mean_visible_fraction"]
            for seed in range(3)
        ])
    assert fr["leaves-extreme"] < fr["leaves-none"] - 0.03


def test_bad_preset_key_names_the_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[plant]\nleaf_densiti = 2.0\n")
    with pytest.raises(ValueError, match="plant.leaf_densiti"):
        resolve_config(str(p))
    p.write_text("[plantt]\nleaf_density = 2.0\n")
    with pytest.raises(ValueError, match="plantt"):
        resolve_config(str(p))
    p.write_text('[plant]\nleaf_density = "lots"\n')
    with pytest.raises(ValueError, match="plant.leaf_density.*number"):
        resolve_config(str(p))
    p.write_text("[views]\nradius = -1.0\n")
    with pytest.raises(ValueError, match="views.radius.*> 0"):
        resolve_config(str(p))
    with pytest.raises(ValueError, match="realism.sway.*true or false"):
        resolve_config("tiny", {"realism.sway": 1})
    with pytest.raises(ValueError, match="unknown key 'plant.nope'"):
        generate_dataset(tmp_path / "x", preset="tiny", overrides={"plant.nope": 1}, progress=False)
    with pytest.raises(ValueError, match="seed"):
        generate_dataset(tmp_path / "x", preset="tiny", seed=-1, progress=False)
    with pytest.raises(ValueError, match="plants"):
        generate_dataset(tmp_path / "x", preset="tiny", plants=0, progress=False)
    with pytest.raises(ValueError, match="workers"):
        generate_dataset(tmp_path / "x", preset="tiny", workers=0, progress=False)
    with pytest.raises(ValueError, match="views"):
        generate_dataset(tmp_path / "x", preset="tiny", views=(2,), progress=False)
    with pytest.raises(ValueError, match="unknown preset 'nosuch'"):
        resolve_config("nosuch")
    assert not (tmp_path / "x").exists()


def test_default_preset_file_documents_every_key():
    import tomllib

    with open(os.path.join(PRESET_DIR, "default.toml"), "rb") as f:
        table = tomllib.load(f)
    assert {k: set(v) for k, v in table.items()} == {k: set(v) for k, v in DEFAULTS.items()}
    assert resolve_config("default") == DEFAULTS


def test_plant_seed_independent_of_count():
    assert plant_seed(0, 3) == plant_seed(0, 3) != plant_seed(1, 3)
    assert len({plant_seed(0, i) for i in range(50)}) == 50


def test_cli_generate_and_preview(tmp_path, capsys):
    rc = cli_main(["sim", "generate", "--preset", "tiny", "--out", str(tmp_path / "d"), "--views", "1x2",
                   "--no-progress", "--set", "plant.leaf_density=0.5"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "plant-0000" in out and "mean vis" in out
    r = SequenceReader(tmp_path / "d" / "plant-0000")
    assert r.num_frames == 2 and r.source["config"]["plant"]["leaf_density"] == 0.5
    rc = cli_main(["sim", "generate", "--preset", "tiny", "--out", str(tmp_path / "d"), "--set", "plant.bogus=1"])
    assert rc == 1 and "plant.bogus" in capsys.readouterr().err
    rc = cli_main(["sim", "preview", "--preset", "tiny", "--out", str(tmp_path / "p.png"), "--width", "320",
                   "--height", "240"])
    assert rc == 0
    from PIL import Image

    im = np.asarray(Image.open(tmp_path / "p.png"))
    assert im.shape == (240, 320, 3) and im.std() > 10
    json.dumps(r.source)  # source stays JSON-able
