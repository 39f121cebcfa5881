"""Inputs shared between runs that the same configuration determines.

A run's plants (``data/``), networks (``models/``) and detections and features
(``detections/`` and the detection covariance R) are each a function of a part of its
:class:`~.config.ExperimentConfig` and seed (:func:`input_key`). A new run whose part equals a
finished run's takes that run's files by hard link (:func:`share_inputs`) and its stages then
find their outputs in place, so runs that differ only downstream (a detector knob, a tracker
option, a threshold) re-render and re-train nothing. The calibration's candidates and a sweep's
cells share this way, and any runs through an :class:`InputCache` folder. Hard links are safe because every stage writes atomically (a new file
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

__all__ = ["LEVELS", "PARTS", "input_key", "link_tree", "share_inputs", "InputCache", "INPUT_CACHE_ENV"]

#: what a run's inputs are made of, each determined by more of the configuration than the last
LEVELS = ("data", "models", "detections")
#: the environment variable naming the default input cache of ``minksort experiment`` / ``sweep``
INPUT_CACHE_ENV = "MINKSORT_INPUT_CACHE"


def input_key(cfg: ExperimentConfig, seed: int, level: str) -> str:
    """What determines a level of a run's inputs: ``data`` (the plants), ``models`` (the
    networks: + training and detection options), ``detections`` (+ detector, the score floor of
    the detection files, R's source and threshold, the networks whose features they hold). What is not
    here (thresholds above the floor, tracker options, orders, subsets, lambdas) acts only
    downstream of the inputs."""
    if level not in LEVELS:
        raise ValueError(f"unknown input level {level!r} (one of {LEVELS})")
    d = {"seed": seed, "sim_preset": cfg.sim_preset, "sim_overrides": cfg.sim_overrides, "views": cfg.views,
         "width": cfg.width, "height": cfg.height, "min_pixels": cfg.min_pixels,
         "train_plants": cfg.train_plants, "test_plants": cfg.test_plants,
         "leaf_densities": cfg.leaf_densities, "leaf_density_key": cfg.leaf_density_key}
    if level in ("models", "detections"):
        # the networks learn from the clouds, centres and labels of the training plants'
        # ground-truth detections (made with the detection options; R sets only their covariances,
        # which training does not read)
        d |= {"epochs": cfg.epochs, "net_options": cfg.net_options, "detect_options": cfg.detect_options}
        if cfg.patience:
            # (only when on: the keys of runs without early stopping stay what they were)
            d["patience"] = cfg.patience
    if level == "detections":
        # the detection files keep the `paper` detections down to the lowest threshold, and carry
        # R's covariances (a run's own R is estimated at its main threshold)
        d |= {"detector_overrides": cfg.detector_overrides, "detection_floor": cfg.detection_floor(),
              "losses": cfg.losses, "detection_covariance": cfg.detection_covariance,
              "covariance_threshold": cfg.main_threshold if cfg.detection_covariance == "training" else None}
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


#: which files of a run make up each level: (level, folder, which files of it)
PARTS = (("data", "data", lambda p: True),
         ("models", "models", lambda p: p.name != "detection_covariance.json"),
         ("detections", "detections", lambda p: True),
         ("detections", "models", lambda p: p.name == "detection_covariance.json"))


def share_inputs(out: Path, cfg: ExperimentConfig, seed: int, donors: Sequence[tuple]) -> dict:
    """Link into the new run ``out`` what a finished run of ``donors`` ((dir, cfg, seed) each)
    made from the same configuration: its plants (same scene and plants), networks (and
    training), detections and features (and detector). Returns what was shared per level."""
    out = Path(out)
    if (out / "config.json").exists():
        return {}  # a started run resumes with what it has
    shared: dict = {}
    for level, sub, pick in PARTS:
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


class InputCache:
    """Finished runs' inputs kept by key across runs: ``ROOT/<level>/<key>/`` holds, by hard
    link, the files of that level as a run folder holds them (``data/``, ``models/``,
    ``detections/``) and ``entry.json`` (what determined them; its modification time is the
    entry's last use). A new run takes what matches (:meth:`fetch`), a finished run adds what
    is missing (:meth:`store`); with ``max_bytes``, the least recently used entries go first
    when the cache grows past it (:meth:`trim`). Every operation holds the cache's lock, so
    runs in parallel share it safely; an entry appears whole or not at all (built beside and
    renamed)."""

    def __init__(self, root: "str | os.PathLike", max_bytes: "int | None" = None):
        self.root = Path(root)
        if max_bytes is not None and max_bytes < 0:
            raise ValueError(f"a cache size limit must be >= 0 bytes, got {max_bytes}")
        self.max_bytes = max_bytes

    def _lock(self):
        from ..io.lock import folder_flock

        self.root.mkdir(parents=True, exist_ok=True)
        return folder_flock(str(self.root))

    def entry(self, level: str, key: str) -> Path:
        return self.root / level / key

    def fetch(self, out: "str | os.PathLike", cfg: ExperimentConfig, seed: int) -> dict:
        """Link into the new run ``out`` every level the cache holds for its configuration
        (nothing into a run already started). Returns ``{level: key}`` of what was used."""
        out = Path(out)
        if (out / "config.json").exists() or not self.root.is_dir():
            return {}
        used: dict = {}
        with self._lock():
            for level, sub, pick in PARTS:
                key = input_key(cfg, seed, level)
                entry = self.entry(level, key)
                if not (entry / "entry.json").exists():
                    continue
                if (entry / sub).is_dir():
                    link_tree(entry / sub, out / sub, pick)
                os.utime(entry / "entry.json")
                used[level] = key
        return used

    def store(self, run: "str | os.PathLike", cfg: ExperimentConfig, seed: int) -> dict:
        """Add the inputs of the finished run ``run`` that the cache does not hold yet; then
        trim to ``max_bytes``. Returns ``{level: key}`` of the entries added."""
        run = Path(run)
        if not (run / "results.json").exists():
            raise ValueError(f"{run}: not a finished run (no results.json); only finished runs are cached")
        added: dict = {}
        with self._lock():
            for level in LEVELS:
                key = input_key(cfg, seed, level)
                entry = self.entry(level, key)
                if entry.exists():
                    os.utime(entry / "entry.json")
                    continue
                tmp = entry.with_name(f".tmp-{key}-{os.getpid()}")
                shutil.rmtree(tmp, ignore_errors=True)
                n = sum(link_tree(run / sub, tmp / sub, pick) for lv, sub, pick in PARTS
                        if lv == level and (run / sub).is_dir())
                if not n:
                    shutil.rmtree(tmp, ignore_errors=True)
                    continue
                (tmp / "entry.json").write_text(json.dumps({"level": level, "key": key, "seed": seed,
                                                            "from": str(run.resolve())}, indent=1))
                tmp.rename(entry)
                added[level] = key
            if self.max_bytes is not None:
                self._trim(self.max_bytes)
        return added

    def entries(self) -> list[dict]:
        """Every entry: level, key, bytes, last use (seconds since the epoch), newest first."""
        out = []
        for level in LEVELS:
            d = self.root / level
            for e in sorted(d.iterdir()) if d.is_dir() else []:
                if e.name.startswith(".") or not (e / "entry.json").exists():
                    continue
                size = sum(f.stat().st_size for f in e.rglob("*") if f.is_file())
                out.append({"level": level, "key": e.name, "bytes": size,
                            "used": (e / "entry.json").stat().st_mtime, "path": e})
        return sorted(out, key=lambda x: -x["used"])

    def trim(self, max_bytes: int) -> list[dict]:
        """Remove the least recently used entries until the cache holds at most ``max_bytes``."""
        with self._lock():
            return self._trim(max_bytes)

    def clear(self) -> list[dict]:
        """Remove every entry."""
        return self.trim(0)

    def _trim(self, max_bytes: int) -> list[dict]:
        entries = self.entries()
        total = sum(e["bytes"] for e in entries)
        removed = []
        for e in reversed(entries):  # least recently used first
            if total <= max_bytes:
                break
            shutil.rmtree(e["path"])
            total -= e["bytes"]
            removed.append(e)
        return removed
