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
    # a run's own R is estimated at its main threshold
    own = dataclasses.replace(cfg, detection_covariance="training")
    assert input_key(own, 0, "models") != input_key(dataclasses.replace(own, main_threshold=0.9), 0, "models")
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
