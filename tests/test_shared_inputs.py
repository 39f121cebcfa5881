"""Inputs shared between runs the same configuration determines (experiments/shared_inputs.py):
only between equal parts of the configuration, and a run that shares gives the results it gives
alone."""

from __future__ import annotations

import dataclasses
import json
import os

import pytest

from minksort.experiments.config import get_preset
from minksort.experiments.shared_inputs import input_key, share_inputs
from minksort.experiments.sweep import run_sweep


def test_inputs_are_shared_only_between_equal_configurations(tmp_path):
    cfg = get_preset("tiny")
    donor = tmp_path / "donor"
    for sub, name in (("data/test/plant-0000", "gt.txt"), ("models", "ce.safetensors"),
                      ("models", "detection_covariance.json"), ("detections/test", "plant-0000.paper.npz")):
        (donor / sub).mkdir(parents=True, exist_ok=True)
        (donor / sub / name).write_text(name)
    donors = [(donor, cfg, 0)]
    assert share_inputs(tmp_path / "a", cfg, 0, donors) == {}  # the donor has not finished
    (donor / "results.json").write_text("{}")
    shared = share_inputs(tmp_path / "b", cfg, 0, donors)
    assert set(shared) == {"data:data", "models:models", "detections:detections", "detections:models"}
    assert os.path.samefile(donor / "data/test/plant-0000/gt.txt", tmp_path / "b/data/test/plant-0000/gt.txt")
    # another detector: plants and networks, not detections nor R
    other = dataclasses.replace(cfg, detector_overrides={"bias": 1.0})
    share_inputs(tmp_path / "c", other, 0, donors)
    assert (tmp_path / "c/models/ce.safetensors").exists()
    assert not (tmp_path / "c/models/detection_covariance.json").exists()
    assert not (tmp_path / "c/detections").exists()
    # another seed or scene: nothing
    assert share_inputs(tmp_path / "d", cfg, 1, donors) == {}
    scene = dataclasses.replace(cfg, sim_overrides={"views.radius": 0.3})
    assert share_inputs(tmp_path / "e", scene, 0, donors) == {}


def test_the_levels_nest_and_an_unknown_level_is_refused():
    cfg = get_preset("tiny")
    other = dataclasses.replace(cfg, epochs=cfg.epochs + 1)
    assert input_key(cfg, 0, "data") == input_key(other, 0, "data")
    assert input_key(cfg, 0, "models") != input_key(other, 0, "models")
    assert input_key(cfg, 0, "detections") != input_key(other, 0, "detections")
    later = dataclasses.replace(cfg, tracker_options={"position_gate": 9.0}, main_threshold=0.9,
                                thresholds=(min(cfg.thresholds), 0.9))
    assert all(input_key(cfg, 0, lv) == input_key(later, 0, lv) for lv in ("data", "models", "detections"))
    # the detection files keep detections down to the lowest threshold: another floor, other files
    floor = dataclasses.replace(cfg, thresholds=(0.3,), main_threshold=0.3)
    assert input_key(cfg, 0, "models") == input_key(floor, 0, "models")
    assert input_key(cfg, 0, "detections") != input_key(floor, 0, "detections")
    # a run's own R is estimated at its main threshold: other detections (their covariances), the
    # same networks (training reads no covariance)
    own = dataclasses.replace(cfg, detection_covariance="training")
    higher = dataclasses.replace(own, main_threshold=0.9)
    assert input_key(own, 0, "detections") != input_key(higher, 0, "detections")
    assert input_key(own, 0, "models") == input_key(higher, 0, "models") == input_key(cfg, 0, "models")
    with pytest.raises(ValueError, match="unknown input level"):
        input_key(cfg, 0, "tracks")


SWEEP = """
base = "tiny"
seed = 0
[base_overrides]
losses = []
[[cell]]
name = "base"
[[cell]]
name = "gate-9"
tracker_options = { "position_gate" = 9.0 }
[[cell]]
name = "floor-0.3"
thresholds = [0.3, 0.5]
[[cell]]
name = "l515"
sim_overrides = { "sensor.model" = "l515" }
"""


def _tables(run) -> dict:
    r = json.loads((run / "results.json").read_text())
    return {k: v for k, v in r.items() if k != "seconds"}


def test_sweep_cells_share_inputs_and_get_the_results_they_get_alone(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SWEEP)
    shared, alone = tmp_path / "shared", tmp_path / "alone"
    logged: list = []
    run_sweep(spec, shared, workers=1, progress=False, log=logged.append)
    run_sweep(spec, alone, workers=1, progress=False, log=lambda _: None, share=False)
    cells = shared / "cells"
    plant = "data/test/plant-0000/gt.txt"
    # the tracker-option cell took the base cell's plants and detections; the sensor cell took nothing
    assert os.path.samefile(cells / "base" / plant, cells / "gate-9" / plant)
    dets = sorted((cells / "base" / "detections").rglob("*.npz"))
    assert dets and all(os.path.samefile(d, cells / "gate-9" / d.relative_to(cells / "base")) for d in dets)
    assert not os.path.samefile(cells / "base" / plant, cells / "l515" / plant)
    # another detection floor: the plants, not the detections
    assert os.path.samefile(cells / "base" / plant, cells / "floor-0.3" / plant)
    assert not any(os.path.samefile(d, cells / "floor-0.3" / d.relative_to(cells / "base")) for d in dets)
    assert any("shared: data:data of base" in line for line in logged)
    # without sharing every cell made its own files, with the same results
    assert not os.path.samefile(alone / "cells" / "base" / plant, alone / "cells" / "gate-9" / plant)
    for name in ("base", "gate-9", "floor-0.3", "l515"):
        assert _tables(cells / name) == _tables(alone / "cells" / name), name
    assert _tables(cells / "base") != _tables(cells / "gate-9")  # the option did change the tracks


def _fake_run(root, cfg, files: dict, finished: bool = True):
    """A run folder holding ``files`` (relative path -> text), finished or not."""
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    if finished:
        (root / "results.json").write_text("{}")
    return root


def test_the_input_cache_keeps_each_level_by_key_and_gives_it_to_a_new_run(tmp_path):
    from minksort.experiments.shared_inputs import InputCache

    cfg = get_preset("tiny")
    run = _fake_run(tmp_path / "run", cfg, {"data/test/plant-0000/gt.txt": "gt", "models/ce.safetensors": "net",
                                            "models/detection_covariance.json": "R",
                                            "detections/test/plant-0000.paper.npz": "dets"})
    cache = InputCache(tmp_path / "cache")
    assert cache.fetch(tmp_path / "new0", cfg, 0) == {}  # nothing yet
    added = cache.store(run, cfg, 0)
    assert set(added) == {"data", "models", "detections"}
    assert cache.store(run, cfg, 0) == {}  # already held
    det = cache.entry("detections", input_key(cfg, 0, "detections"))
    assert (det / "models" / "detection_covariance.json").exists() and not (det / "models" / "ce.safetensors").exists()
    # another detector: plants and networks from the cache, no detections
    other = dataclasses.replace(cfg, detector_overrides={"bias": 1.0})
    assert set(cache.fetch(tmp_path / "new", other, 0)) == {"data", "models"}
    assert os.path.samefile(run / "data/test/plant-0000/gt.txt", tmp_path / "new/data/test/plant-0000/gt.txt")
    assert not (tmp_path / "new" / "detections").exists()
    assert not (tmp_path / "new" / "models" / "detection_covariance.json").exists()
    # a run already started takes nothing; an unfinished run is not stored
    (tmp_path / "started").mkdir()
    (tmp_path / "started" / "config.json").write_text("{}")
    assert cache.fetch(tmp_path / "started", cfg, 0) == {}
    with pytest.raises(ValueError, match="not a finished run"):
        cache.store(_fake_run(tmp_path / "half", cfg, {"data/x": "x"}, finished=False), cfg, 0)


def test_the_input_cache_trims_the_least_recently_used_first(tmp_path):
    from minksort.experiments.shared_inputs import InputCache

    cache = InputCache(tmp_path / "cache")
    cfgs = [dataclasses.replace(get_preset("tiny"), sim_overrides={"views.radius": r}) for r in (0.30, 0.31, 0.32)]
    for i, cfg in enumerate(cfgs):
        cache.store(_fake_run(tmp_path / f"run{i}", cfg, {"data/test/a.bin": "x" * 1000}), cfg, 0)
    keys = [input_key(c, 0, "data") for c in cfgs]
    for k, t in zip(keys, (1002, 1000, 1001)):  # last used: 1, then 2, then 0
        os.utime(cache.entry("data", k) / "entry.json", (t, t))
    assert [e["key"] for e in cache.entries()] == [keys[0], keys[2], keys[1]]  # most recent first
    sizes = {e["key"]: e["bytes"] for e in cache.entries()}
    removed = cache.trim(sizes[keys[0]] + sizes[keys[2]])
    assert [e["key"] for e in removed] == [keys[1]]
    assert not cache.entry("data", keys[1]).exists() and cache.entry("data", keys[0]).exists()
    # a limit on the cache trims as it stores
    limited = InputCache(tmp_path / "cache", max_bytes=0)
    limited.store(tmp_path / "run1", cfgs[1], 0)
    assert limited.entries() == []
    with pytest.raises(ValueError, match="size limit"):
        InputCache(tmp_path / "c2", max_bytes=-1)


def test_experiments_through_the_input_cache_get_the_results_they_get_alone(tmp_path, capsys):
    from minksort.cli import main as cli_main

    cache = tmp_path / "cache"
    base = ["experiment", "--preset", "tiny", "--no-progress", "--input-cache", str(cache)]
    assert cli_main(base + ["--out", str(tmp_path / "a")]) == 0
    assert cli_main(base + ["--out", str(tmp_path / "b"), "--trackers", "3d-sort+tentative"]) == 0
    assert cli_main(["experiment", "--preset", "tiny", "--no-progress", "--out", str(tmp_path / "alone"),
                     "--trackers", "3d-sort+tentative"]) == 0
    plant = "data/test/plant-0000/gt.txt"
    assert os.path.samefile(tmp_path / "a" / plant, tmp_path / "b" / plant)
    assert not os.path.samefile(tmp_path / "a" / plant, tmp_path / "alone" / plant)
    assert _tables(tmp_path / "b") == _tables(tmp_path / "alone")
    capsys.readouterr()
    assert cli_main(["cache", "list", "--cache", str(cache)]) == 0
    listed = capsys.readouterr().out
    assert "data" in listed and "detections" in listed and "3 entries" in listed
    assert cli_main(["cache", "clear", "--cache", str(cache)]) == 0
    assert "removed 3 entries" in capsys.readouterr().out
    # the runs keep their files: the cache only held links
    assert (tmp_path / "b" / plant).exists()
    assert cli_main(["cache", "list", "--cache", str(tmp_path / "none")]) == 1
    assert "no such cache folder" in capsys.readouterr().err
    assert cli_main(["experiment", "--preset", "tiny", "--out", str(tmp_path / "c"), "--input-cache-max-gb", "1"]) == 1
    assert "needs --input-cache" in capsys.readouterr().err


def test_training_reads_no_covariance_so_networks_do_not_depend_on_r():
    """What lets networks be shared across R (input_key's models level): the training set of
    detections is the same whatever their covariances."""
    import numpy as np

    from minksort.perception.training import training_set

    rng = np.random.default_rng(0)
    dets = {"gt_id": np.array([1, 0, 2]), "mean": rng.normal(size=(3, 3)),
            "clouds": [rng.normal(size=(5, 6)).astype(np.float32) for _ in range(3)],
            "cov": np.stack([np.eye(3) * 1e-4] * 3)}
    other = dict(dets, cov=np.stack([np.eye(3) * 4e-4] * 3))
    a, b = training_set([(0, dets)]), training_set([(0, other)])
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0])) and len(a[0]) == 2
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])


def test_early_stopping_keys_the_networks_and_leaves_the_keys_of_runs_without_it():
    import hashlib
    import json

    cfg = get_preset("tiny")
    stopped = dataclasses.replace(cfg, patience=3)
    assert input_key(cfg, 0, "data") == input_key(stopped, 0, "data")
    assert input_key(cfg, 0, "models") != input_key(stopped, 0, "models")
    # without early stopping the key is the one runs had before the option existed (caches of
    # earlier runs stay valid): the models key of those fields alone
    d = {"seed": 0, "sim_preset": cfg.sim_preset, "sim_overrides": cfg.sim_overrides, "views": cfg.views,
         "width": cfg.width, "height": cfg.height, "min_pixels": cfg.min_pixels,
         "train_plants": cfg.train_plants, "test_plants": cfg.test_plants,
         "leaf_densities": cfg.leaf_densities, "leaf_density_key": cfg.leaf_density_key,
         "epochs": cfg.epochs, "net_options": cfg.net_options, "detect_options": cfg.detect_options}
    assert input_key(cfg, 0, "models") == hashlib.sha256(
        json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()
