"""Scene presets: every key the simulator knows with its default, TOML presets, overrides.

A scene preset (``minksort/sim/presets/NAME.toml``, package data; or any TOML file) lists the
keys it changes; ``resolve_config`` layers DEFAULTS <- preset <- ``--set`` overrides and
validates every value (an unknown key or a bad value is an error naming it).
"""

from __future__ import annotations

import copy
import math
import os
from importlib import resources
from typing import Any

from ..io.toml import load_toml
from .arm import ARM_DEFAULTS
from .helios import HELIOS_DEFAULTS
from .motion import MOTION_DEFAULTS
from .plants import FRUIT_DEFAULTS, PLANT_DEFAULTS, SIZE_MODELS
from .scene import LOOKS, SCENE_DEFAULTS
from .sensor import SENSOR_DEFAULTS, SENSOR_MODELS, sensor_params

__all__ = ["DEFAULTS", "PRESET_DIR", "scene_presets", "load_preset", "resolve_config", "sensor_of"]

#: The shipped scene presets (a Traversable: works from a source tree and from a wheel).
PRESET_DIR = resources.files("minksort.sim") / "presets"

#: Every preset key with its default; a preset (TOML) or an override may set only these.
DEFAULTS: dict[str, dict[str, Any]] = {
    "camera": {"width": 640, "height": 480, "hfov_deg": 70.0},
    "views": {"heights": 10, "angles": 10, "radius": 0.32, "height_margin": 0.08, "arc_deg": 180.0},
    "row": {"plant_x": 0.67, "plant_y": 0.0, "neighbours": 0, "spacing": 0.5, "behind": 0, "behind_distance": 0.5},
    "plant": copy.deepcopy(PLANT_DEFAULTS),
    "fruit": copy.deepcopy(FRUIT_DEFAULTS),
    "helios": copy.deepcopy(HELIOS_DEFAULTS),
    "scene": copy.deepcopy(SCENE_DEFAULTS),
    "arm": {k: copy.deepcopy(v) for k, v in ARM_DEFAULTS.items() if k not in ("limits_deg", "home_deg")},
    "ik": {"damping": 0.02, "max_iterations": 150, "tol_position": 5e-4, "tol_rotation_deg": 0.2, "restarts": 4},
    "realism": {
        "hand_eye": True, "hand_eye_translation": 0.002, "hand_eye_rotation_deg": 0.3,
        "joint_noise": True, "joint_noise_deg": 0.02,
        "sway": True, "truss_sway": 0.003, "fruit_sway": 0.001, "leaf_sway_deg": 1.0,
        "lighting": True, "light_dir_deg": 15.0, "light_intensity": 0.25,
        # automatic exposure across the arc (sim/exposure.py): stops between facing the sun and
        # the perpendicular view; 0 = off (judgement: no source for its size)
        "exposure_ev": 0.0,
        "depth_noise": True,
        # errors that change along the path (sim/motion.py, docs/plant-motion.md): off here
        "plant_motion": False,
        "hand_eye_drift": False, "hand_eye_drift_translation": 0.0003, "hand_eye_drift_rotation_deg": 0.03,
    },
    # the physics of the robot-induced plant motion (realism.plant_motion)
    "motion": copy.deepcopy(MOTION_DEFAULTS),
    # the ``ideal`` sensor's parameters (the bench's original depth model)
    "depth_noise": copy.deepcopy(SENSOR_DEFAULTS["ideal"]),
    # the depth camera: model "ideal" (the [depth_noise] table) or "l515" (the keys below;
    # docs/sensor-model.md gives every value's source)
    "sensor": {"model": "ideal", **copy.deepcopy(SENSOR_DEFAULTS["l515"])},
}

# values that must be > 0 / >= 0 (key -> strict)
_POSITIVE = {
    "camera.width": True, "camera.height": True, "camera.hfov_deg": True, "views.heights": True,
    "views.angles": True, "views.radius": True, "views.arc_deg": True, "plant.internode": True,
    "plant.radius_min": True, "plant.radius_max": True, "plant.leaf_size": True, "plant.stem_radius": True,
    "plant.truss_every": True, "plant.fruits_min": False, "plant.fruits_max": True, "plant.leaf_density": False,
    "plant.leaflet_pairs": False, "row.neighbours": False, "row.spacing": True,
    "row.behind": False, "row.behind_distance": True, "ik.max_iterations": True,
    "scene.fruit_segments": True, "depth_noise.max_range": True, "depth_noise.min_range": False,
    "realism.hand_eye_drift_translation": False, "realism.hand_eye_drift_rotation_deg": False,
    "realism.exposure_ev": False,
    "motion.stem_hook_height": False, "motion.stem_frequency_hz": True, "motion.stem_damping_ratio": False,
    "motion.truss_frequency_hz": True, "motion.truss_damping_ratio": False, "motion.leaf_frequency_hz": True,
    "motion.leaf_damping_ratio": False, "motion.tissue_density": True, "motion.leaf_area_density": True,
    "motion.friction": False, "motion.arm_speed": True, "motion.joint_speed_deg": True,
    "motion.min_move_seconds": False, "motion.dwell_seconds": False, "motion.approach_distance": False,
    "motion.timestep": True,
    "fruit.ripeness_spread": False, "fruit.gradient_min": False, "fruit.gradient_max": False,
    "fruit.shoulder_green_max": False, "fruit.blotch_max": False, "fruit.gloss_min": False, "fruit.gloss_max": False,
    "fruit.oblateness_max": False, "fruit.lobe_probability": False, "fruit.lobe_depth_max": False,
    "fruit.calyx_probability": False, "fruit.size_spread": False, "fruit.size_gradient": False,
}

#: keys that moved to another section: named in the error instead of "unknown key"
_MOVED = {f"plant.{k}": f"fruit.{k}" for k in ("oblateness_max", "lobe_probability", "lobe_depth_max",
                                              "calyx_probability", "blotch_max", "ripeness_spread")}


#: Upper bounds of the integer keys: far beyond any greenhouse scene, they keep a typo or a
#: corrupt file from asking for a 10^30-view path or a 10^9-pixel camera.
_INT_MAX = {"camera.width": 16384, "camera.height": 16384, "views.heights": 1000, "views.angles": 1000,
            "row.neighbours": 100, "row.behind": 100, "plant.truss_every": 1000, "plant.fruits_min": 1000,
            "plant.fruits_max": 1000, "fruit.blotch_max": 100, "plant.leaflet_pairs": 100,
            "scene.fruit_segments": 1024, "ik.max_iterations": 100_000, "ik.restarts": 1000,
            "sensor.multipath_window_px": 1001}
#: every other number: metres, degrees, densities, seconds all lie far inside this
_FLOAT_MAX = 1e6


def _check_value(key: str, value: Any, default: Any, where: str) -> Any:
    def bad(msg):
        shown = repr(value)
        return ValueError(f"{where}: {key}: {msg} (got {shown[:60]}{'...' if len(shown) > 60 else ''})")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad("must be true or false")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad("must be a string")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("must be an integer")
        limit = _INT_MAX.get(key.split("[")[0], 10**9)
        if abs(value) > limit:
            raise bad(f"must be at most {limit} in magnitude")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("must be a number")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond float range
            raise bad("must be finite") from None
        if not math.isfinite(value):
            raise bad("must be finite")
        if abs(value) > _FLOAT_MAX:
            raise bad(f"must be at most {_FLOAT_MAX:g} in magnitude")
    elif isinstance(default, list):
        if not isinstance(value, list) or len(value) != len(default):
            raise bad(f"must be a list of {len(default)}")
        return [_check_value(f"{key}[{i}]", v, d, where) for i, (v, d) in enumerate(zip(value, default))]
    if key in _POSITIVE:
        strict = _POSITIVE[key]
        if (strict and not value > 0) or (not strict and value < 0):
            raise bad("must be > 0" if strict else "must be >= 0")
    return value


def _apply(cfg: dict, table: dict, where: str, prefix: str = "") -> None:
    for k, v in table.items():
        key = f"{prefix}{k}"
        if prefix == "":
            if k in ("name", "description"):
                continue
            if k not in cfg or not isinstance(v, dict):
                raise ValueError(f"{where}: unknown key {key!r} (sections: {', '.join(sorted(cfg))})")
            _apply(cfg[k], v, where, f"{k}.")
            continue
        if k not in cfg:
            raise ValueError(f"{where}: unknown key {key!r}" + _moved(key))
        cfg[k] = _check_value(key, v, cfg[k], where)


def _moved(key: str) -> str:
    return f" (it is now {_MOVED[key]!r})" if key in _MOVED else ""


def scene_presets() -> list[str]:
    """Names of the scene presets shipped with the package."""
    return sorted(p.name[:-5] for p in PRESET_DIR.iterdir() if p.name.endswith(".toml"))


def load_preset(preset: str) -> tuple[str, dict]:
    """(name, table) of a scene preset given by name (shipped in ``minksort/sim/presets``,
    found through importlib.resources, so an installed wheel has them) or by a file path."""
    if os.sep in preset or preset.endswith(".toml"):
        path = preset
    else:
        res = PRESET_DIR / f"{preset}.toml"
        if not res.is_file():
            raise ValueError(f"unknown preset {preset!r} (available: {', '.join(scene_presets())})")
        path = str(res)
    return os.path.splitext(os.path.basename(path))[0], load_toml(path, "preset file")


def resolve_config(preset: str = "default", overrides: dict | None = None) -> dict:
    """DEFAULTS <- preset file <- overrides ({"plant.leaf_density": 1.5, ...}); validated."""
    cfg = copy.deepcopy(DEFAULTS)
    name, table = load_preset(preset)
    # a preset from a file is named by its path, a shipped one by its name
    where = f"preset file {preset}" if (os.sep in preset or preset.endswith(".toml")) else f"preset {name}"
    _apply(cfg, table, where)
    for key, v in (overrides or {}).items():
        parts = str(key).split(".")
        if len(parts) != 2 or parts[0] not in cfg or parts[1] not in cfg[parts[0]]:
            raise ValueError(f"overrides: unknown key {key!r}" + _moved(str(key)))
        cfg[parts[0]][parts[1]] = _check_value(key, v, cfg[parts[0]][parts[1]], "overrides")
    if overrides:
        where += " with overrides"
    p = cfg["plant"]
    if p["radius_min"] > p["radius_max"]:
        raise ValueError(f"{where}: plant.radius_min: must not exceed plant.radius_max")
    if p["fruits_min"] > p["fruits_max"]:
        raise ValueError(f"{where}: plant.fruits_min: must not exceed plant.fruits_max")
    if p["stem_bottom"] >= p["stem_top"]:
        raise ValueError(f"{where}: plant.stem_bottom: must be below plant.stem_top")
    f = cfg["fruit"]
    for lo, hi in (("gloss_min", "gloss_max"), ("gradient_min", "gradient_max")):
        if f[lo] > f[hi]:
            raise ValueError(f"{where}: fruit.{lo}: must not exceed fruit.{hi}")
    for k in ("lobe_probability", "calyx_probability"):
        if f[k] > 1:
            raise ValueError(f"{where}: fruit.{k}: must be a probability in [0, 1] (got {f[k]})")
    if f["size_model"] not in SIZE_MODELS:
        raise ValueError(f"{where}: fruit.size_model: must be one of {', '.join(SIZE_MODELS)} (got {f['size_model']!r})")
    if cfg["scene"]["look"] not in LOOKS:
        raise ValueError(f"{where}: scene.look: must be one of {', '.join(LOOKS)} (got {cfg['scene']['look']!r})")
    s = cfg["sensor"]
    if s["model"] not in SENSOR_MODELS:
        raise ValueError(f"{where}: sensor.model: must be one of {', '.join(SENSOR_MODELS)} (got {s['model']!r})")
    try:
        sensor_params("ideal", cfg["depth_noise"])  # errors name the key
        sensor_params("l515", {k: v for k, v in s.items() if k != "model"})
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    return cfg


def sensor_of(cfg: dict) -> tuple[str, dict]:
    """(model, parameters) of a resolved config's depth camera, for :func:`sensor.apply_sensor`."""
    model = cfg["sensor"]["model"]
    if model == "ideal":
        return model, dict(cfg["depth_noise"])
    return model, {k: v for k, v in cfg["sensor"].items() if k != "model"}
