"""The `realistic` bench is the primary set of the pre-registered calibration, as recorded
(experiments/calibration/bench-v1.result.json; docs/calibration.md)."""

import json

import pytest
from test_calibrate import CAL  # noqa: E402  (tests/ is on the path under pytest's rootdir)

from minksort.experiments.calibrate import candidate_config, load_spec
from minksort.experiments.config import CALIBRATED_DETECTOR, get_preset
from minksort.sim.config import resolve_config

SPEC = CAL / "bench-v1.toml"
RECORD = CAL / "bench-v1.result.json"


@pytest.fixture(scope="module")
def record():
    return json.loads(RECORD.read_text())


@pytest.fixture(scope="module")
def spec():
    return load_spec(SPEC)


def test_realistic_is_the_chosen_bench_of_the_primary_set(record, spec):
    assert record["primary"] == spec.primary == "B"
    knobs = record["sets"]["B"]["chosen"]["knobs"]
    cfg = candidate_config(spec, knobs, "predict")
    # the scene: realistic alone resolves to exactly what the calibration's chosen bench ran
    assert resolve_config("realistic") == resolve_config(cfg.sim_preset, cfg.sim_overrides)
    # the detector and the camera: the experiment presets on realistic
    assert CALIBRATED_DETECTOR == cfg.detector_overrides
    paper = get_preset("paper")
    assert paper.sim_preset == "realistic" and paper.detector_overrides == cfg.detector_overrides
    assert (paper.width, paper.height) == (cfg.width, cfg.height) == (640, 360)
    assert paper.detection_covariance == cfg.detection_covariance == "training"
    quick = get_preset("quick")
    assert quick.detector_overrides == CALIBRATED_DETECTOR and quick.width * 9 == quick.height * 16


def test_the_record_chooses_what_its_numbers_say(record):
    for name, s in record["sets"].items():
        eligible = [c for c in s["candidates"] if c["eligible"]]
        best = min(eligible, key=lambda c: c["loss"])
        assert s["chosen"]["candidate"] == best["name"], name
        # each fitted target's z from its bench and paper values
        for c in s["candidates"]:
            for f in c["fits"]:
                if f["fit"]:
                    assert f["met"] == (abs(f["z"]) <= 1.0)
    # nested: each set's first candidate is the chosen point of the set it extends
    for name, s in record["sets"].items():
        if s["extends"]:
            assert s["candidates"][0]["knobs"] == record["sets"][s["extends"]]["chosen"]["knobs"]


def test_the_record_holds_no_random_order_value(record):
    for s in record["sets"].values():
        for c in s["candidates"]:
            assert not any("random" in f["target"] for f in c["fits"])
    assert record["search_seed"] == 1000


def test_realistic_v0_is_the_preset_before_the_calibration():
    # the old realistic, values unchanged (suite v1 and the pinned measurements use it)
    v0 = resolve_config("realistic-v0")
    assert v0["realism"]["hand_eye_translation"] == 0.02 and v0["sensor"]["bias_fruit"] == 0.017
    assert v0["camera"]["height"] == 480 and v0["fruit"]["size_model"] == "independent"
