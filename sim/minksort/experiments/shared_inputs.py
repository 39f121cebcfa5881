"""Inputs shared between runs that the same configuration determines.

A run's plants (``data/``), networks (``models/``) and detections and features
(``detections/`` and the detection covariance R) are each a function of a part of its
:class:`~.config.ExperimentConfig` and seed (:func:`input_key`). A new run whose part equals a
finished run's takes that run's files by hard link (:func:`share_inputs`) and its stages then
find their outputs in place, so runs that differ only downstream (a detector knob, a tracker
option, a threshold) re-render and re-train nothing. The calibration's candidates and a sweep's
cells share this way. Hard links are safe because every stage writes atomically (a new file
renamed over the old): a run never changes a file under another that shares it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Callable, Sequence

from .config import ExperimentConfig

__all__ = ["LEVELS", "input_key", "link_tree", "share_inputs"]

#: what a run's inputs are made of, each determined by more of the configuration than the last
LEVELS = ("data", "models", "detections")


def input_key(cfg: ExperimentConfig, seed: int, level: str) -> str:
    """What determines a level of a run's inputs: ``data`` (the plants), ``models`` (the
    networks: + training, detection options and R's source), ``detections`` (+ detector, the
    score floor of the detection files, the networks whose features they hold). What is not
    here (thresholds above the floor, tracker options, orders, subsets, lambdas) acts only
    downstream of the inputs."""
    if level not in LEVELS:
        raise ValueError(f"unknown input level {level!r} (one of {LEVELS})")
    d = {"seed": seed, "sim_preset": cfg.sim_preset, "sim_overrides": cfg.sim_overrides, "views": cfg.views,
         "width": cfg.width, "height": cfg.height, "min_pixels": cfg.min_pixels,
         "train_plants": cfg.train_plants, "test_plants": cfg.test_plants,
         "leaf_densities": cfg.leaf_densities, "leaf_density_key": cfg.leaf_density_key}
    if level in ("models", "detections"):
        # the networks learn from the training plants' ground-truth detections, made with the
        # detection options and R (a run's own R is estimated at its main threshold)
        d |= {"epochs": cfg.epochs, "net_options": cfg.net_options, "detect_options": cfg.detect_options,
              "detection_covariance": cfg.detection_covariance,
              "covariance_threshold": cfg.main_threshold if cfg.detection_covariance == "training" else None}
    if level == "detections":
        # the detection files keep the `paper` detections down to the lowest threshold
        d |= {"detector_overrides": cfg.detector_overrides, "detection_floor": cfg.detection_floor(),
              "losses": cfg.losses}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()


def link_tree(src: Path, dst: Path, pick: Callable[[Path], bool] = lambda p: True) -> int:
    """Hard-link (or copy, across devices) every file of ``src`` that ``pick`` accepts into
    ``dst``; files already there stay. The runs write atomically (a new file renamed over the
    old), so a linked file is never changed under the run that shares it."""
    n = 0
    for f in sorted(src.rglob("*")):
        if not f.is_file() or not pick(f) or ".tmp" in f.name:
            continue
        target = dst / f.relative_to(src)
        if target.exists():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(f, target)
        except OSError:
            shutil.copy2(f, target)
        n += 1
    return n


def share_inputs(out: Path, cfg: ExperimentConfig, seed: int, donors: Sequence[tuple]) -> dict:
    """Link into the new run ``out`` what a finished run of ``donors`` ((dir, cfg, seed) each)
    made from the same configuration: its plants (same scene and plants), networks (and
    training), detections and features (and detector). Returns what was shared per level."""
    out = Path(out)
    if (out / "config.json").exists():
        return {}  # a started run resumes with what it has
    shared: dict = {}
    for level, sub, pick in (("data", "data", lambda p: True),
                             ("models", "models", lambda p: p.name != "detection_covariance.json"),
                             ("detections", "detections", lambda p: True),
                             ("detections", "models", lambda p: p.name == "detection_covariance.json")):
        mine = input_key(cfg, seed, level)
        for d, dcfg, dseed in donors:
            if not (Path(d) / "results.json").exists() or input_key(dcfg, dseed, level) != mine:
                continue
            src = Path(d) / sub
            if src.is_dir():
                n = link_tree(src, out / sub, pick)
                if n:
                    shared[f"{level}:{sub}"] = str(d)
            break
    return shared
