"""The colour stream's automatic exposure across the arc (minksort.sim.exposure): the gain of a
view against the analytic form, and a rendered plant whose RGB is the unexposed one times each
view's gain while depth, masks and ground truth stay the same bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from minksort.io.dataset import SequenceReader
from minksort.sim.config import resolve_config
from minksort.sim.exposure import apply_exposure, exposure_gain
from minksort.sim.generate import generate_dataset


def test_the_gain_is_two_to_the_stops_times_the_cosine_to_the_sun():
    down = [0.0, 0.0, -1.0]  # the sun straight above: its light travels down
    assert exposure_gain([0, 0, 1], down, 1.0) == pytest.approx(0.5)  # looking at the sun
    assert exposure_gain([0, 0, -1], down, 1.0) == pytest.approx(2.0)  # away from it
    assert exposure_gain([1, 0, 0], down, 1.5) == pytest.approx(1.0)  # across
    tilt = [math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))]
    assert exposure_gain(tilt, down, 2.0) == pytest.approx(2 ** (-2.0 * math.sin(math.radians(60))))
    assert exposure_gain([3, 0, 4], [0, 0, -7], 1.0) == pytest.approx(2 ** -0.8)  # lengths do not matter
    assert exposure_gain([0, 0, 1], down, 0.0) == 1.0
    with pytest.raises(ValueError, match="non-zero"):
        exposure_gain([0, 0, 0], down, 1.0)


def test_applying_a_gain_rounds_and_clips_and_gain_one_is_the_image():
    rgb = np.array([[[0, 100, 200], [255, 1, 2]]], dtype=np.uint8)
    assert apply_exposure(rgb, 1.0) is rgb
    np.testing.assert_array_equal(apply_exposure(rgb, 1.5), [[[0, 150, 255], [255, 2, 3]]])
    np.testing.assert_array_equal(apply_exposure(rgb, 0.5), [[[0, 50, 100], [128, 0, 1]]])
    assert apply_exposure(rgb, 0.5).dtype == np.uint8


def test_a_rendered_plant_is_the_unexposed_one_times_each_view_s_gain(tmp_path):
    ov = {"views.heights": 1, "views.angles": 3, "realism.lighting": False}
    generate_dataset(tmp_path / "off", preset="tiny", seed=0, progress=False, overrides=ov)
    generate_dataset(tmp_path / "on", preset="tiny", seed=0, progress=False, overrides={**ov, "realism.exposure_ev": 1.0})
    off, on = SequenceReader(tmp_path / "off" / "plant-0000"), SequenceReader(tmp_path / "on" / "plant-0000")
    sun = np.asarray(resolve_config("tiny")["scene"]["sun_dir"], dtype=np.float64)
    gains = []
    for n in range(1, off.num_frames + 1):
        a, b = off.frame(n), on.frame(n)
        np.testing.assert_array_equal(a["depth"], b["depth"])
        np.testing.assert_array_equal(a["instances"], b["instances"])
        g = exposure_gain(a["T_world_camera_true"][:3, 2], sun, 1.0)
        gains.append(g)
        np.testing.assert_array_equal(b["rgb"], apply_exposure(a["rgb"], g))
    assert (tmp_path / "off" / "plant-0000" / "gt.txt").read_bytes() == (tmp_path / "on" / "plant-0000" / "gt.txt").read_bytes()
    # the views along the arc face the sun differently: the colour changes with the viewpoint
    assert max(gains) - min(gains) > 0.05, gains
