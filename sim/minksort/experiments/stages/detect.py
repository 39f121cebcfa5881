"""Stage: every plant's detections by each detector (the simulated ``paper`` detector with its
scores kept, thresholds applied later; ground-truth masks for the recall experiment)."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from ...io.detections import save_detections
from ...perception.detectors import GroundTruthDetector
from ...perception.localise import detect_sequence
from ...progress import progress_bar
from ...sim.detector import SimulatedDetector
from ..context import RunContext, context_key, worker_context
from .covariance import covariance_params

__all__ = ["run", "detect_one"]


def run(ctx: RunContext, plant_dirs: list[Path], detectors: Iterable[str]) -> None:
    jobs = [(d, det) for d in plant_dirs for det in detectors]
    todo = [(d, det) for d, det in jobs if not ctx.layout.detections_path(d, det).exists()]
    engine = ctx.engine

    def go():
        if engine is not None and engine.parallel(len(todo), 2):
            # one file per job, written by the worker (atomically); the bytes depend only on
            # the job's seed, not on which process ran it
            key = context_key(ctx)
            engine.map(_job, [(key, d, det) for d, det in todo], desc="detect", progress=ctx.progress)
        else:
            for d, det in progress_bar(todo, desc="detect", enabled=ctx.progress):
                detect_one(ctx, d, det)

    ctx.stages.run("detect", not todo, go, detail=f"{len(todo)} of {len(jobs)} files")


def detect_one(ctx: RunContext, d: Path, det: str) -> None:
    """Detections of one plant with one detector, written to their file."""
    cfg = ctx.cfg
    threshold = cfg.detection_floor()
    # On test plants, ground-truth masks get the same pixel floor as gt.txt, so that a tomato
    # the ground truth leaves out is not scored as a false positive; the training set keeps
    # every masked tomato (exact labels, more views).
    floor = cfg.min_pixels if Path(d).parent.name.startswith("test") else 1
    seed = ctx.detector_seed(d)
    spec = (GroundTruthDetector(min_pixels=floor) if det == "gt"
            else SimulatedDetector(det, seed=seed, **cfg.detector_overrides))
    options = dict(cfg.detect_options)
    cov = covariance_params(ctx)
    if cov is not None:
        options["cov_params"] = cov
    dets = detect_sequence(d, detector=spec, threshold=threshold if det == "paper" else 0.0,
                           seed=seed, **options)
    save_detections(ctx.layout.detections_path(d, det), dets)


def _job(args: tuple) -> None:
    """Worker entry: ``(context key, plant_dir, detector)``."""
    key, d, det = args
    detect_one(worker_context(key), d, det)
