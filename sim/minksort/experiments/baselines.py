"""Baselines that are fair to the paper, and the visibility-aware world model, measured on a
finished experiment run (issue 14)::

    python -m minksort.experiments.baselines RUN [--workers N]

``RUN`` is a finished ``minksort experiment`` folder (:mod:`.layout`: data, detections,
features, models, ``results.json``). Its test plants are tracked with exactly the run's
subsets and orders (:func:`~minksort.pipeline.orders.frame_order` with the run's seed,
subset fraction and plant index; :func:`~minksort.pipeline.tracking.renumber_gt`;
:func:`~minksort.evaluation.evaluate_sequences` combined over the plants: the loop of
``Experiment.run_config``), with these configurations:

* ``3D-SORT``: the paper's baseline (no features, Q = 1e-3 per step, gate chi2(0.95, 3)).
* ``3D-SORT tuned``: process noise x position gate chosen on the run's TRAINING plants
  (:data:`Q_GRID` x :data:`GATE_GRID`, criterion mean HOTA over both orders and the subsets).
* ``colour histogram``: :func:`minksort.colour_histogram` of each detection's cloud in the
  MinkSORT gallery; its gate by :func:`minksort.features.feature_gate` on the training plants'
  ground-truth-mask clouds by tomato, its lambda from the run's grid on the training plants.
* ``colour + shape histogram``: :func:`minksort.colour_shape_histogram` (the colour histogram
  and a D2 shape distribution of the cloud side by side), gate and lambda as the colour
  histogram's (ground-truth-mask clouds, the run's lambda grid, training plants).
* ``MinkSORT (CE)``, ``MinkSORT (CE+centre)``: as the run (its chosen lambda and gate).
* ``3D-SORT + frustum`` / ``+ occlusion`` and ``<best features> + frustum`` / ``+ occlusion``:
  the visibility-aware world model with its default evidence constants; the best features
  are the feature configuration with the highest training-plant HOTA.
* ``... + occlusion (fitted evidence)`` (3D-SORT and the best features), only when the evidence
  constants do not fit the training plants' match rates (below): increments refitted to them.
* ``combination``: the best features with visibility (off / frustum / occlusion / fitted, when
  there is one), process noise and gate chosen jointly on the training plants.
* ``combination, chosen per order``: the same grid, its cell chosen on the training plants for
  each processing order alone (the order is known before a run starts).

Nothing is chosen on test plants. Stars: two-sided paired t-tests over the subsets
(:func:`.stats.paired_ttest`, ``scipy.stats.ttest_rel``) against 3D-SORT and against MinkSORT
(CE+centre), per order.

Two checks ride along. *Evidence*: the visibility constants assume that an object expected
visible is matched with probability ~0.7 when it is a real tomato and ~0.2 when it is a
spurious one (``existence_hit = ln(0.7/0.2)``, ``existence_miss = ln(0.3/0.8)``); the rates are
measured on the test plants (and the training plants, where a refit would be made) and the
verdict says whether the defaults fit (both pooled rates within :data:`RATE_TOLERANCE`).
*Lambda per detector*: lambda chosen on the training
plants with ground-truth masks as detections, against the paper detector's lambda, on the test
plants' ground-truth-mask detections.

Outputs (atomic, :mod:`minksort.io.atomic`): ``RUN/baselines/baselines.md`` (tables),
``baselines.json`` (every number, per subset; written last: its presence marks the outputs
complete) and ``idsw.png`` (IDSW per configuration and order); depth images are cached per
plant in ``RUN/baselines/cache/`` (float32 stacks, memory-mapped by every worker).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from .. import Camera, Tracker, colour_histogram, colour_shape_histogram
from ..evaluation import evaluate_sequences
from ..features import FeatureNet, feature_gate
from ..io.atomic import atomic_save_npy, atomic_write_json, atomic_write_text, file_digest
from ..io.dataset import SequenceReader
from ..io.detections import load_detections, select_detections
from ..io.lock import output_lock
from ..perception.training import training_set
from ..pipeline.orders import frame_order
from ..pipeline.tracking import renumber_gt, track_sequence
from ..tracking import CHI2_95_3DOF
from .layout import RunLayout
from .paper import BASELINE, model_name
from .stages import jsonable
from .stats import paired_ttest, significance_stars

__all__ = ["Q_GRID", "GATE_GRID", "MODEL_LOSSES", "HISTOGRAM", "COLOUR_SHAPE", "REFERENCE", "PER_ORDER", "TrackerSetup",
           "Baselines", "choose_cell", "assumed_match_rates", "write_outputs", "main"]

#: process noise per step (the paper: 1e-3; docs/results.md found 1e-4 better for 3D-SORT)
Q_GRID = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3)
#: squared-Mahalanobis gates: the chi-square 0.95 (the paper's, the tracker's own constant),
#: 0.99 and 0.999 quantiles with 3 degrees of freedom
GATE_GRID = (CHI2_95_3DOF, 11.3449, 16.2662)
#: the run's networks in the table (the issue's)
MODEL_LOSSES = ("ce", "ce+center")
#: the features name of the colour histogram
HISTOGRAM = "histogram"
#: the colour histogram's configurations: its gate from ground-truth-mask clouds (the
#: networks' recipe) or from the paper detector's clouds
HISTOGRAM_NAME = "colour histogram"
HISTOGRAM_DETECTOR_GATE_NAME = "colour histogram (detector gate)"
#: the features name of the colour and shape histograms side by side, and its configuration
COLOUR_SHAPE = "histogram+shape"
COLOUR_SHAPE_NAME = "colour + shape histogram"
#: the hand-made features (computed from the detections' clouds, not embedded by a network)
HAND_MADE = {HISTOGRAM: colour_histogram, COLOUR_SHAPE: colour_shape_histogram}
#: the second reference of the stars
REFERENCE = model_name("ce+center")
VISIBILITY_MODES = ("off", "frustum", "occlusion")
#: the occlusion test with evidence increments refitted to the training plants' match rates
FITTED_OCCLUSION = "occlusion (fitted evidence)"
# the combination's grid chosen for each processing order alone
PER_ORDER = "combination, chosen per order"
METRICS = ("HOTA", "AssA", "IDSW", "DetRe", "DetPr", "MOTA")
#: fewer jobs than this run in this process (a spawned worker's start and first loads cost
#: about as much as 50 small jobs)
MIN_PARALLEL_JOBS = 48
#: a measured rate this close to the assumed one counts as fitting
RATE_TOLERANCE = 0.1


# ---- what is tracked ---------------------------------------------------------------------------

@dataclass(frozen=True)
class TrackerSetup:
    """One tracker configuration: features (None, a loss of the run, :data:`HISTOGRAM` or
    :data:`COLOUR_SHAPE`),
    their weight and gate, the visibility mode and other Tracker keyword arguments (sorted
    (key, value) pairs, so that the setup is hashable and pickles small)."""

    features: Optional[str] = None
    appearance_weight: float = 0.0
    feature_gate: Optional[float] = None
    visibility: str = "off"
    options: tuple = ()

    def with_options(self, **kw: Any) -> "TrackerSetup":
        opts = dict(self.options)
        opts.update(kw)
        return TrackerSetup(self.features, self.appearance_weight, self.feature_gate,
                            self.visibility, tuple(sorted(opts.items())))

    def with_visibility(self, visibility: str) -> "TrackerSetup":
        return TrackerSetup(self.features, self.appearance_weight, self.feature_gate,
                            visibility, self.options)

    def describe(self) -> dict:
        return {"features": self.features, "lambda": self.appearance_weight,
                "feature_gate": self.feature_gate, "visibility": self.visibility,
                **dict(self.options)}


@dataclass(frozen=True)
class Job:
    run: str
    split: str
    detector: str
    setup: TrackerSetup
    order: str
    subset: int


# ---- one process's view of the run (loaded once, reused by every job) -----------------------

def _file_key(path: Path) -> tuple:
    st = Path(path).stat()
    return (str(path), st.st_mtime_ns, st.st_size)


@dataclass
class RunInfo:
    out: Path
    cfg: dict
    seed: int
    results: dict
    layout: RunLayout


@functools.lru_cache(maxsize=8)
def _run_info_cached(results_key: tuple) -> RunInfo:
    out = Path(results_key[0]).parent
    try:
        saved = json.loads((out / "config.json").read_text())
        results = json.loads((out / "results.json").read_text())
        cfg, seed = saved["config"], int(saved["seed"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{out}: not a readable experiment run ({exc})") from None
    for key in ("chosen_lambda", "feature_gates", "runs"):
        if key not in results:
            raise ValueError(f"{out / 'results.json'}: no {key!r} (not a finished experiment run)")
    return RunInfo(out, cfg, seed, results, RunLayout(out, cfg))


def run_info(run: "str | os.PathLike") -> RunInfo:
    """The run's configuration, seed, results and layout; ValueError unless it is finished."""
    path = Path(run) / "results.json"
    if not path.exists():
        raise ValueError(f"{run}: no results.json (the experiment has not finished)")
    return _run_info_cached(_file_key(path))


@dataclass
class PlantInputs:
    """One plant's tracking inputs: detections as tracked (``keep`` of the file's rows),
    ground truth, frame count and its reader (intrinsics, poses)."""

    reader: SequenceReader
    num_frames: int
    gt_rows: np.ndarray
    dets: dict
    keep: np.ndarray
    det_path: Path


def _selection(dets: dict, gt_rows: np.ndarray, cfg: dict, split: str, detector: str) -> np.ndarray:
    """Which detections a run tracks: the paper detector at the main threshold (as the run's
    main table); ground-truth masks all on test plants (the run's gt experiment at recall 1),
    on training plants only those of tomatoes in gt.txt (the training detections kept every
    masked tomato, the test ones only those above gt.txt's pixel floor)."""
    if detector == "paper":
        return np.asarray(dets["score"]) >= float(cfg["main_threshold"])
    if detector == "gt" and split == "test":
        return np.ones(len(dets["frame"]), bool)
    if detector == "gt":
        listed = {(int(f), int(i)) for f, i in np.asarray(gt_rows)[:, :2]}
        return np.array([(int(f), int(i)) in listed for f, i in zip(dets["frame"], dets["gt_id"])], bool)
    raise ValueError(f"detector must be 'paper' or 'gt', got {detector!r}")


@functools.lru_cache(maxsize=32)
def _plant_cached(seq_key: tuple, det_key: tuple, results_key: tuple, split: str,
                  detector: str) -> PlantInputs:
    info = _run_info_cached(results_key)
    reader = SequenceReader(Path(seq_key[0]).parent)
    gt = reader.gt_rows()
    if gt is None:
        raise ValueError(f"{reader.seq_dir}: no gt.txt (the baselines evaluate against it)")
    dets = load_detections(det_key[0])
    keep = _selection(dets, gt, info.cfg, split, detector)
    return PlantInputs(reader, reader.num_frames, gt, select_detections(dets, keep), keep, Path(det_key[0]))


def plant_dirs(run: "str | os.PathLike", split: str) -> list[Path]:
    return run_info(run).layout.plant_dirs(split)


def plant_inputs(run: "str | os.PathLike", split: str, p: int, detector: str) -> PlantInputs:
    info = run_info(run)
    d = info.layout.plant_dirs(split)[p]
    det_path = info.layout.detections_path(d, detector)
    if not det_path.exists():
        raise ValueError(f"{det_path}: missing (the run has no {detector} detections of {d.name})")
    return _plant_cached(_file_key(d / "sequence.json"), _file_key(det_path),
                         _file_key(info.out / "results.json"), split, detector)


def cache_dir(run: "str | os.PathLike") -> Path:
    return Path(run) / "baselines" / "cache"


def _embedded_path(run: Path, split: str, p: int, detector: str, loss: str) -> Path:
    """The run's own features file when the run embedded these detections, else the cache's."""
    info = run_info(run)
    d = info.layout.plant_dirs(split)[p]
    own = info.layout.features_path(d, detector, loss)
    if own.exists():
        return own
    return cache_dir(run) / split / own.name


def ensure_embedded(run: "str | os.PathLike", split: str, p: int, detector: str, loss: str) -> Path:
    """Features of a plant's detections by the run's network of ``loss``: the run's file, or
    one computed here into the cache (the run embeds the training plants' paper detections
    only), recomputed when the model or the detections changed."""
    run = Path(run)
    info = run_info(run)
    path = _embedded_path(run, split, p, detector, loss)
    d = info.layout.plant_dirs(split)[p]
    det_path = info.layout.detections_path(d, detector)
    model = info.layout.model_path(loss)
    if path.parent != cache_dir(run) / split:
        return path
    side = path.with_suffix(".json")
    want = {"model": file_digest(model), "detections": file_digest(det_path)}
    if path.exists() and side.exists() and json.loads(side.read_text()) == want:
        return path
    dets = load_detections(det_path)
    net = FeatureNet.load(str(model))
    feats = (net.embed(dets["clouds"], centres=dets["mean"]) if len(dets["clouds"])
             else np.zeros((0, 1), np.float32))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save_npy(path, np.asarray(feats, np.float32))
    atomic_write_text(side, json.dumps(want))
    return path


@functools.lru_cache(maxsize=32)
def _features_cached(source_key: tuple, det_key: tuple, kind: str) -> np.ndarray:
    if kind in HAND_MADE:
        dets = load_detections(det_key[0])
        return HAND_MADE[kind](dets["clouds"])
    feats = np.load(source_key[0])
    return feats


def plant_features(run: "str | os.PathLike", split: str, p: int, detector: str, kind: str) -> np.ndarray:
    """(M, D) features of the tracked detections (:func:`plant_inputs`) of one plant."""
    plant = plant_inputs(run, split, p, detector)
    if kind in HAND_MADE:
        source = plant.det_path
    else:
        source = _embedded_path(Path(run), split, p, detector, kind)
        if not source.exists():
            raise ValueError(f"{source}: missing (features of {kind} for {plant.det_path.name})")
    feats = _features_cached(_file_key(source), _file_key(plant.det_path), kind)
    if len(feats) != len(plant.keep):
        raise ValueError(f"{source}: {len(feats)} features for the {len(plant.keep)} detections of "
                         f"{plant.det_path}")
    return feats[plant.keep]


# ---- depth cache ---------------------------------------------------------------------------------

def depth_cache_path(run: "str | os.PathLike", split: str, p: int) -> Path:
    return cache_dir(run) / split / f"plant-{p:04d}.depth.npy"


def ensure_depth_cache(run: "str | os.PathLike", split: str, p: int) -> Path:
    """Every frame's depth of one plant as one (N, H, W) float32 stack (exactly
    ``SequenceReader.depth``), written once (atomically) and memory-mapped by every job: the
    depth PNGs are the expensive input of the visibility runs (~10 ms a frame to decode)."""
    path = depth_cache_path(run, split, p)
    d = run_info(run).layout.plant_dirs(split)[p]
    reader = SequenceReader(d)
    shape = (reader.num_frames, reader.intrinsics["height"], reader.intrinsics["width"])
    side = path.with_suffix(".json")
    want = {"sequence": file_digest(d / "sequence.json"), "shape": list(shape)}
    if path.exists() and side.exists():
        try:
            if json.loads(side.read_text()) == want and np.load(path, mmap_mode="r").shape == shape:
                return path
        except (OSError, ValueError):
            pass  # unreadable: rebuilt below
    stack = np.empty(shape, np.float32)
    for n in range(1, reader.num_frames + 1):
        stack[n - 1] = reader.depth(n)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save_npy(path, stack)
    atomic_write_text(side, json.dumps(want))
    return path


@functools.lru_cache(maxsize=16)
def _depth_cached(key: tuple) -> np.ndarray:
    return np.load(key[0], mmap_mode="r")


def plant_cameras(run: "str | os.PathLike", split: str, p: int) -> Callable[[int], Camera]:
    """Frame number -> Camera(intrinsics, pose, cached depth) of one plant."""
    path = depth_cache_path(run, split, p)
    if not path.exists():
        raise ValueError(f"{path}: missing (ensure_depth_cache first)")
    stack = _depth_cached(_file_key(path))
    reader = plant_inputs(run, split, p, "paper").reader

    def camera(n: int) -> Camera:
        return Camera(reader.intrinsics, reader.pose(n), stack[int(n) - 1])

    return camera


# ---- one job: every plant of a split on one subset and order --------------------------------------

def run_job(job: Job) -> dict:
    """Track every plant of ``job.split`` on one subset/order (as ``Experiment.run_config``),
    TrackEval-combined metrics over the plants (scalars only)."""
    info = run_info(job.run)
    cfg, setup = info.cfg, job.setup
    pairs, lengths = [], []
    for p in range(len(info.layout.plant_dirs(job.split))):
        plant = plant_inputs(job.run, job.split, p, job.detector)
        use_features = setup.features is not None and setup.appearance_weight > 0
        feats = plant_features(job.run, job.split, p, job.detector, setup.features) if use_features else None
        processed = frame_order(plant.num_frames, job.order, info.seed, subset=job.subset,
                                fraction=cfg["subset_fraction"], plant=p)
        cameras = plant_cameras(job.run, job.split, p) if setup.visibility != "off" else None
        rows = track_sequence(
            plant.dets, processed, appearance_weight=setup.appearance_weight if use_features else 0.0,
            features=feats, feature_gate=setup.feature_gate if use_features else None,
            visibility=setup.visibility, cameras=cameras,
            **{**(cfg.get("tracker_options") or {}), **dict(setup.options)})
        gt = renumber_gt(plant.gt_rows, processed)
        pairs.append((gt.reshape(-1, 12) if gt.size else np.zeros((0, 12)),
                      rows.reshape(-1, 13) if rows.size else np.zeros((0, 13))))
        lengths.append(len(processed))
    m = evaluate_sequences(pairs, seq_lengths=lengths)["COMBINED"]
    return {k: float(v) for k, v in m.items() if isinstance(v, (int, float, np.integer, np.floating))}


# ---- choices ------------------------------------------------------------------------------------

def choose_cell(cells: Sequence[Any], scores: Sequence[Sequence[float]]) -> tuple[int, list[float]]:
    """Index of the cell with the highest mean score (ties: the first, i.e. the grid's order),
    and every cell's mean."""
    means = [float(np.mean(s)) if len(s) else -math.inf for s in scores]
    if len(cells) != len(scores) or not cells:
        raise ValueError("choose_cell needs one score list per cell, at least one cell")
    best = 0
    for i, m in enumerate(means):
        if m > means[best] + 1e-12:
            best = i
    return best, means


def assumed_match_rates(hit: float, miss: float) -> tuple[float, float]:
    """The match rates (real object, spurious object) that evidence increments ``hit`` =
    ln(a / b) and ``miss`` = ln((1 - a) / (1 - b)) assume: (a, b)."""
    eh, em = math.exp(hit), math.exp(miss)
    b = (1.0 - em) / (eh - em)
    return b * eh, b


def fitted_increments(real: float, spurious: float) -> dict:
    """Evidence increments that measured match rates imply (log-odds, as the defaults')."""
    real = min(max(real, 1e-3), 1 - 1e-3)
    spurious = min(max(spurious, 1e-3), 1 - 1e-3)
    hit = math.log(real / spurious)
    cap = Tracker(visibility="occlusion").visibility_options["existence_max"]
    # a new object starts as one matched step would leave it (as the defaults), below the cap
    return {"existence_hit": hit, "existence_miss": math.log((1 - real) / (1 - spurious)),
            "existence_initial": min(hit, cap)}


def _summary(per_subset: list[dict]) -> dict:
    out = {}
    for m in METRICS:
        vals = [r[m] for r in per_subset]
        out[m] = float(np.mean(vals))
        out[m + "_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        out[m + "_subsets"] = vals
    return out


# ---- the whole measurement -----------------------------------------------------------------------

@dataclass
class Baselines:
    """Every configuration on ``run``'s test plants, chosen on its training plants."""

    run: Path
    workers: int = 1
    log: Callable[[str], None] = print
    q_grid: Sequence[float] = Q_GRID
    gate_grid: Sequence[float] = GATE_GRID
    _pool: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.run = Path(self.run)
        self.info = run_info(self.run)
        self.cfg = self.info.cfg
        self.orders = list(self.cfg["orders"])
        self.subsets = list(range(int(self.cfg["subsets"])))
        self.losses = [loss for loss in MODEL_LOSSES if loss in self.info.results["chosen_lambda"]]
        if not self.info.layout.plant_dirs("train"):
            raise ValueError(f"{self.run}: no training plants (the choices need them)")

    # -- running jobs ---------------------------------------------------------------------------
    def evaluate(self, setups: Sequence[TrackerSetup], split: str, detector: str = "paper") -> list[list[dict]]:
        """Per setup, the metrics of every (order, subset) in ``orders x subsets`` order."""
        if any(s.visibility != "off" for s in setups):
            for p in range(len(self.info.layout.plant_dirs(split))):
                ensure_depth_cache(self.run, split, p)
        for s in setups:
            if s.features is not None and s.features not in HAND_MADE and s.appearance_weight > 0:
                for p in range(len(self.info.layout.plant_dirs(split))):
                    ensure_embedded(self.run, split, p, detector, s.features)
        keys = [(o, s) for o in self.orders for s in self.subsets]
        jobs = [Job(str(self.run), split, detector, st, o, s) for st in setups for o, s in keys]
        res = self._map(jobs)
        return [res[i * len(keys):(i + 1) * len(keys)] for i in range(len(setups))]

    def _map(self, jobs: list[Job]) -> list[dict]:
        if self.workers <= 1 or len(jobs) < MIN_PARALLEL_JOBS:
            return [run_job(j) for j in jobs]
        if self._pool is None:
            # spawn: a fork would copy the parent's Rust thread pools and locks
            self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))
        chunk = max(1, len(jobs) // (4 * self.workers))
        return list(self._pool.map(run_job, jobs, chunksize=chunk))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _by_order(self, per_key: list[dict]) -> dict:
        keys = [(o, s) for o in self.orders for s in self.subsets]
        return {o: [m for (oo, _), m in zip(keys, per_key) if oo == o] for o in self.orders}

    # -- choices on the training plants ------------------------------------------------------------
    def grid_choice(self, base: TrackerSetup,
                    variants: Sequence[tuple[str, str, dict]] = (("off", "off", {}),)) -> dict:
        """Process noise x gate (x world-model variants: ``(label, visibility, evidence
        options)``) for ``base`` on the training plants."""
        cells = [(var, q, g) for var in variants for q in self.q_grid for g in self.gate_grid]
        setups = [base.with_visibility(var[1]).with_options(**var[2], process_noise=q, position_gate=g)
                  for var, q, g in cells]
        res = self.evaluate(setups, "train")
        best, means = choose_cell(cells, [[m["HOTA"] for m in r] for r in res])
        var, q, g = cells[best]
        # the same grid chosen for each order alone: the processing order is known before a
        # run starts, so a tracker may be tuned for it (on training plants, like the rest)
        by_order = {}
        for o, per_cell in zip(self.orders, zip(*[self._hota_list_by_order(r) for r in res])):
            i, m = choose_cell(cells, per_cell)
            by_order[o] = {"visibility": cells[i][0][0], "process_noise": cells[i][1],
                           "position_gate": cells[i][2], "setup": setups[i], "train_HOTA": m[i]}
        return {"visibility": var[0], "process_noise": q, "position_gate": g, "setup": setups[best],
                "train_HOTA": means[best], "by_order": by_order,
                "grid": [{"visibility": c[0][0], "process_noise": c[1], "position_gate": c[2], "train_HOTA": mean,
                          "train_HOTA_by_order": self._hota_by_order(r)}
                         for c, mean, r in zip(cells, means, res)]}

    def _hota_list_by_order(self, per_key: list[dict]) -> list[list[float]]:
        """Per order (in :attr:`orders`), the HOTA of every subset."""
        by = self._by_order(per_key)
        return [[m["HOTA"] for m in by[o]] for o in self.orders]

    def _hota_by_order(self, per_key: list[dict]) -> dict:
        return {o: float(np.mean([m["HOTA"] for m in ms])) for o, ms in self._by_order(per_key).items()}

    def histogram_gate(self, detector: str = "gt", kind: str = HISTOGRAM) -> Optional[float]:
        """tau of a hand-made feature (``kind``, the colour histogram by default):
        :func:`feature_gate` over the training plants' clouds labelled by tomato: ground-truth
        masks (``"gt"``, the recipe of the networks' gate) or the paper detector's detections of
        true tomatoes as tracked (``"paper"``: the clouds the gate will meet, mask errors and
        all)."""
        n = len(self.info.layout.plant_dirs("train"))
        if detector == "gt":
            dets = [load_detections(self.info.layout.detections_path(d, "gt"))
                    for d in self.info.layout.plant_dirs("train")]
        else:
            dets = [plant_inputs(self.run, "train", p, detector).dets for p in range(n)]
        clouds, labels, _ = training_set(enumerate(dets))
        if not clouds:
            raise ValueError(f"{self.run}: no {detector} detections of tomatoes on the training plants")
        return feature_gate(HAND_MADE[kind](clouds), labels)

    def lambda_choice(self, features: str, gate: Optional[float], detector: str = "paper") -> dict:
        """lambda from the run's grid for ``features`` on the training plants."""
        lambdas = [float(x) for x in self.cfg["lambdas"]]
        setups = [TrackerSetup(features, lam, gate) for lam in lambdas]
        res = self.evaluate(setups, "train", detector)
        best, means = choose_cell(lambdas, [[m["HOTA"] for m in r] for r in res])
        return {"lambda": lambdas[best], "train_HOTA": means[best],
                "sweep": [{"lambda": lam, "train_HOTA": m, "train_HOTA_by_order": self._hota_by_order(r)}
                          for lam, m, r in zip(lambdas, means, res)]}

    def select(self) -> dict:
        """Every choice, on the training plants only."""
        t0 = time.perf_counter()
        out: dict[str, Any] = {}
        tuned = self.grid_choice(TrackerSetup())
        out["3D-SORT tuned"] = tuned
        self.log(f"3D-SORT tuned on training plants: Q = {tuned['process_noise']:g}, "
                 f"gate = {tuned['position_gate']:g} ({time.perf_counter() - t0:.0f} s)")
        feats: dict[str, TrackerSetup] = {}
        for name, detector, kind in ((HISTOGRAM_NAME, "gt", HISTOGRAM),
                                     (HISTOGRAM_DETECTOR_GATE_NAME, "paper", HISTOGRAM),
                                     (COLOUR_SHAPE_NAME, "gt", COLOUR_SHAPE)):
            tau = self.histogram_gate(detector, kind)
            hist = self.lambda_choice(kind, tau)
            hist["feature_gate"] = tau
            out[name] = hist
            feats[name] = TrackerSetup(kind, hist["lambda"], tau)
            self.log(f"{name}: gate {tau:.4f}, lambda {hist['lambda']:g}")
        # the feature configurations and their training HOTA (the networks at the run's choice)
        for loss in self.losses:
            feats[model_name(loss)] = TrackerSetup(loss, float(self.info.results["chosen_lambda"][loss]),
                                                   self.info.results["feature_gates"].get(loss))
        names = list(feats)
        res = self.evaluate([feats[n] for n in names], "train")
        best, means = choose_cell(names, [[m["HOTA"] for m in r] for r in res])
        out["best_features"] = {"features": names[best], "setup": feats[names[best]],
                                "train_HOTA": dict(zip(names, means)),
                                "train_HOTA_by_order": {n: self._hota_by_order(r) for n, r in zip(names, res)}}
        self.log(f"best features on training plants: {names[best]}")
        # the evidence constants against the training plants' rates: refitted there if they
        # do not fit (the fitted variant then joins the visibility rows and the combination)
        ev = self.evidence_rates("train")
        out["evidence_train"] = ev
        variants = [(v, v, {}) for v in VISIBILITY_MODES]
        if not ev["fits"] and ev["implied_increments"] is None:
            self.log("evidence constants do not fit the training plants, and cannot be refitted: real "
                     "objects are matched no more often than spurious ones there")
        elif not ev["fits"]:
            out["fitted_evidence"] = ev["implied_increments"]
            variants.append((FITTED_OCCLUSION, "occlusion", ev["implied_increments"]))
            self.log(f"evidence constants do not fit the training plants: refitted {ev['implied_increments']}")
        combo = self.grid_choice(feats[names[best]], variants)
        out["combination"] = combo
        self.log(f"combination: {names[best]}, visibility {combo['visibility']}, Q = "
                 f"{combo['process_noise']:g}, gate = {combo['position_gate']:g}")
        for o, c in combo["by_order"].items():
            self.log(f"combination for {o} order alone: visibility {c['visibility']}, Q = "
                     f"{c['process_noise']:g}, gate = {c['position_gate']:g}")
        out["features"] = feats
        return out

    # -- evidence constants' fit ----------------------------------------------------------------
    def evidence_rates(self, split: str) -> dict:
        """The rates the evidence constants assume, measured on ``split``.

        ``detector_recall``: over every frame and ground-truth tomato expected visible from the
        frame's camera and depth (a world model of the true centres and radii), the share with
        a tracked detection of that tomato (frustum and occlusion tests). ``match_rate``: the
        paper's 3D-SORT with the occlusion test measuring but never deactivating
        (``existence_miss=0``: the ids are the paper's), over the run's subsets and orders:
        of the object-steps expected visible, the share matched, for objects that are real
        tomatoes (most of their detections are) and for spurious ones.
        """
        recall: dict = {m: {"expected": 0, "detected": 0, "in_gt": 0} for m in ("frustum", "occlusion")}
        counts = {o: {"real": [0, 0, 0, 0], "spurious": [0, 0, 0, 0]} for o in self.orders}
        deact = {o: {"real": [0, 0, 0, 0], "spurious": [0, 0, 0, 0]} for o in self.orders}
        for p in range(len(self.info.layout.plant_dirs(split))):
            ensure_depth_cache(self.run, split, p)
            plant = plant_inputs(self.run, split, p, "paper")
            cams = plant_cameras(self.run, split, p)
            objs = (plant.reader.gt_objects() or {}).get("objects", [])
            detected = set(zip(plant.dets["frame"].tolist(), plant.dets["gt_id"].tolist()))
            listed = {(int(f), int(i)) for f, i in plant.gt_rows[:, :2]}
            if objs:
                centres = np.array([o["centre"] for o in objs], float)
                radii = np.array([o.get("radius", 0.03) for o in objs], float)
                ids = [int(o["id"]) for o in objs]
                for mode in recall:
                    t = Tracker(visibility=mode)
                    t.step(centres, np.tile(np.eye(3) * 1e-6, (len(ids), 1, 1)), radii=radii)
                    for n in range(1, plant.num_frames + 1):
                        for i in np.flatnonzero(t.expected_visible(cams(n))):
                            recall[mode]["expected"] += 1
                            recall[mode]["detected"] += (n, ids[i]) in detected
                            recall[mode]["in_gt"] += (n, ids[i]) in listed
            for order in self.orders:
                for s in self.subsets:
                    proc = frame_order(plant.num_frames, order, self.info.seed, subset=s,
                                       fraction=self.cfg["subset_fraction"], plant=p)
                    for target, kw in ((counts, {"existence_miss": 0.0}), (deact, {})):
                        for kind, c in _evidence_run(plant.dets, proc, cams, **kw).items():
                            target[order][kind] = [a + b for a, b in zip(target[order][kind], c)]
        opts = Tracker(visibility="occlusion").visibility_options
        a, b = assumed_match_rates(opts["existence_hit"], opts["existence_miss"])

        def share(x: int, n: int) -> float:
            return x / n if n else float("nan")

        out = {"detector_recall": {m: {"expected_visible": r["expected"], "detected": share(r["detected"], r["expected"]),
                                       "in_gt": share(r["in_gt"], r["expected"])} for m, r in recall.items()},
               "match_rate": {o: {k: {"expected_visible": c[0], "matched": share(c[1], c[0])}
                                  for k, c in kinds.items()} for o, kinds in counts.items()},
               "deactivated": {o: {k: {"objects": c[2], "inactive": share(c[3], c[2])}
                                   for k, c in kinds.items()} for o, kinds in deact.items()},
               "assumed": {"real": a, "spurious": b}}
        pooled = {k: share(sum(c[k][1] for c in counts.values()), sum(c[k][0] for c in counts.values()))
                  for k in ("real", "spurious")}
        out["pooled"] = pooled
        out["fits"] = bool(abs(pooled["real"] - a) <= RATE_TOLERANCE and abs(pooled["spurious"] - b) <= RATE_TOLERANCE)
        # increments only exist where being matched is evidence of being real
        discriminates = np.isfinite(pooled["real"]) and np.isfinite(pooled["spurious"]) and \
            pooled["real"] > pooled["spurious"]
        out["implied_increments"] = fitted_increments(pooled["real"], pooled["spurious"]) if discriminates else None
        return out

    # -- lambda per detector -------------------------------------------------------------------
    def lambda_per_detector(self) -> dict:
        """Per network: lambda chosen on the training plants with ground-truth masks, against
        the paper detector's lambda, on the test plants' ground-truth-mask detections."""
        out = {}
        for loss in self.losses:
            tau = self.info.results["feature_gates"].get(loss)
            lam_paper = float(self.info.results["chosen_lambda"][loss])
            choice = self.lambda_choice(loss, tau, detector="gt")
            setups = [TrackerSetup(loss, lam_paper, tau), TrackerSetup(loss, choice["lambda"], tau)]
            res = self.evaluate(setups + [TrackerSetup()], "test", detector="gt")
            entry = {"lambda_paper": lam_paper, "lambda_gt": choice["lambda"], "train_sweep": choice["sweep"],
                     "test": {}}
            for name, r in zip(("lambda_paper", "lambda_gt", "3D-SORT"), res):
                entry["test"][name] = {o: _summary(v) for o, v in self._by_order(r).items()}
            for o in self.orders:
                a = entry["test"]["lambda_gt"][o]["HOTA_subsets"]
                b = entry["test"]["lambda_paper"][o]["HOTA_subsets"]
                entry["test"]["lambda_gt"][o]["HOTA_p_vs_lambda_paper"] = paired_ttest(a, b)
            out[model_name(loss)] = entry
        return out

    # -- everything ------------------------------------------------------------------------------
    def measure(self, per_detector: bool = True) -> dict:
        t0 = time.perf_counter()
        try:
            sel = self.select()
            best = sel["best_features"]["features"]
            best_setup = sel["features"][best]
            best_name = best
            configs: list[tuple[str, TrackerSetup]] = [
                (BASELINE, TrackerSetup()),
                ("3D-SORT tuned", sel["3D-SORT tuned"]["setup"]),
                *sel["features"].items(),
                ("3D-SORT + frustum", TrackerSetup(visibility="frustum")),
                ("3D-SORT + occlusion", TrackerSetup(visibility="occlusion")),
                (f"{best_name} + frustum", best_setup.with_visibility("frustum")),
                (f"{best_name} + occlusion", best_setup.with_visibility("occlusion")),
            ]
            if "fitted_evidence" in sel:
                fitted = sel["fitted_evidence"]
                configs += [(f"3D-SORT + {FITTED_OCCLUSION}", TrackerSetup(visibility="occlusion").with_options(**fitted)),
                            (f"{best_name} + {FITTED_OCCLUSION}",
                             best_setup.with_visibility("occlusion").with_options(**fitted))]
            configs.append(("combination", sel["combination"]["setup"]))
            per_order = sel["combination"]["by_order"]
            # one configuration per order's choice; each contributes the rows of its own order
            order_setups = [(o, per_order[o]["setup"]) for o in self.orders]
            res = self.evaluate([s for _, s in configs] + [s for _, s in order_setups], "test")
            rows = []
            for (name, setup), r in zip(configs, res):
                for o, per in self._by_order(r).items():
                    rows.append({"configuration": name, "order": o, "setup": setup.describe(), **_summary(per)})
            for (o, setup), r in zip(order_setups, res[len(configs):]):
                rows.append({"configuration": PER_ORDER, "order": o, "setup": setup.describe(),
                             **_summary(self._by_order(r)[o])})
            _stars(rows, BASELINE, "3D-SORT")
            if any(r["configuration"] == REFERENCE for r in rows):
                _stars(rows, REFERENCE, "reference")
            self.log(f"test plants tracked ({time.perf_counter() - t0:.0f} s)")
            out = {"run": str(self.run), "seed": self.info.seed, "orders": self.orders,
                   "subsets": len(self.subsets), "threshold": self.cfg["main_threshold"],
                   "q_grid": list(self.q_grid), "gate_grid": list(self.gate_grid),
                   "selection": _jsonable_selection(sel), "rows": rows,
                   "reproduces_run": self.reproduces_run(rows),
                   "evidence": {"test": self.evidence_rates("test"), "train": sel["evidence_train"]}}
            self.log(f"evidence rates measured ({time.perf_counter() - t0:.0f} s)")
            if per_detector and self.losses:
                out["lambda_per_detector"] = self.lambda_per_detector()
                self.log(f"lambda per detector ({time.perf_counter() - t0:.0f} s)")
            out["goal"] = goal_check(rows, self.orders)
            out["goal_per_order"] = goal_check(rows, self.orders, PER_ORDER)
            return out
        finally:
            self.close()

    def reproduces_run(self, rows: list[dict]) -> dict:
        """Largest |HOTA difference| per subset between our 3D-SORT / MinkSORT rows and the
        run's own main table (the same subsets and orders must give the same numbers)."""
        thr = self.cfg["main_threshold"]
        out = {}
        for r in rows:
            theirs = sorted((x for x in self.info.results["runs"] if x["model"] == r["configuration"]
                             and x["order"] == r["order"] and x["threshold"] == thr), key=lambda x: x["subset"])
            if theirs and len(theirs) == len(r["HOTA_subsets"]):
                d = max(abs(a - x["metrics"]["HOTA"]) for a, x in zip(r["HOTA_subsets"], theirs))
                out[f"{r['configuration']} / {r['order']}"] = d
        return out


def _features_name(features: str) -> str:
    return {HISTOGRAM: HISTOGRAM_NAME, COLOUR_SHAPE: COLOUR_SHAPE_NAME}.get(features) or model_name(features)


def _evidence_run(dets: dict, order: Sequence[int], cameras: Callable[[int], Camera], **tracker_kw: Any) -> dict:
    """The paper's 3D-SORT with the occlusion test (``tracker_kw`` for its evidence) over
    ``order``: per kind of object (real: most of its detections are of a tomato; spurious)
    ``[expected-visible object-steps, matched ones, objects, objects inactive at the end]``."""
    t = Tracker(visibility="occlusion", **tracker_kw)
    frames = np.asarray(dets["frame"])
    by_frame: dict = {}
    for i, f in enumerate(frames):
        by_frame.setdefault(int(f), []).append(i)
    log = []
    owner: dict = {}
    for f in order:
        idx = np.asarray(by_frame.get(int(f), []), np.int64)
        cam = cameras(int(f))
        # the test the step applies, on the world model the step starts from
        seen = t.objects()["id"][t.expected_visible(cam)] if len(t) else np.zeros(0, np.int64)
        ids = t.step(dets["mean"][idx].reshape(-1, 3), dets["cov"][idx].reshape(-1, 3, 3),
                     dets["box"][idx].reshape(-1, 4), None, dets["score"][idx], camera=cam,
                     radii=dets["radius"][idx])
        got = {int(i) for i in ids}
        log.extend((int(o), int(o) in got) for o in seen)
        for j, o in zip(idx, ids):
            owner.setdefault(int(o), []).append(int(dets["gt_id"][j]) > 0)
    real = {o: float(np.mean(v)) > 0.5 for o, v in owner.items()}
    out = {"real": [0, 0, 0, 0], "spurious": [0, 0, 0, 0]}
    for o, matched in log:
        c = out["real" if real.get(o, False) else "spurious"]
        c[0] += 1
        c[1] += matched
    objs = t.objects() if len(t) else {"id": [], "active": []}
    for o, active in zip(objs["id"], objs["active"]):
        c = out["real" if real.get(int(o), False) else "spurious"]
        c[2] += 1
        c[3] += not bool(active)
    return out


def _stars(rows: list[dict], reference: str, tag: str) -> None:
    """Paired t-tests over the subsets of HOTA, AssA and IDSW against ``reference`` per order."""
    for r in rows:
        ref = next((x for x in rows if x["configuration"] == reference and x["order"] == r["order"]), None)
        for m in ("HOTA", "AssA", "IDSW"):
            if ref is None or r["configuration"] == reference:
                p, diff = float("nan"), 0.0
            else:
                p = paired_ttest(r[m + "_subsets"], ref[m + "_subsets"])
                diff = r[m] - ref[m]
            r[f"{m}_vs_{tag}"] = diff
            r[f"{m}_p_vs_{tag}"] = p
            r[f"{m}_stars_vs_{tag}"] = significance_stars(p)


def goal_check(rows: list[dict], orders: Sequence[str], config: str = "combination") -> dict:
    """The issue's goal for ``config``: random-order HOTA >= MinkSORT (CE+centre) + 5 with
    p < 0.01, and sequential HOTA not significantly below it (p >= 0.05 or not lower)."""
    out: dict = {"configuration": config, "reference": REFERENCE}
    for o in orders:
        r = next((x for x in rows if x["configuration"] == config and x["order"] == o), None)
        if r is None or "HOTA_vs_reference" not in r:
            return {**out, "evaluated": False}
        out[o] = {"HOTA_diff": r["HOTA_vs_reference"], "p": r["HOTA_p_vs_reference"]}
    rnd, seq = out.get("random"), out.get("sequential")
    out["evaluated"] = True
    out["random_beats_by_5"] = bool(rnd and rnd["HOTA_diff"] >= 5 and _p(rnd["p"]) < 0.01)
    out["sequential_loses"] = bool(seq and seq["HOTA_diff"] < 0 and _p(seq["p"]) < 0.05)
    return out


def _p(p: float) -> float:
    return p if np.isfinite(p) else 1.0


def _jsonable_selection(sel: dict) -> dict:
    def clean(v: Any) -> Any:
        if isinstance(v, TrackerSetup):
            return v.describe()
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v
    return clean(sel)


# ---- outputs -------------------------------------------------------------------------------------

def _f(v: float, m: str) -> str:
    return f"{v:.1f}" if m == "IDSW" else f"{v:.2f}"


def _signed(v: Optional[float], stars: str) -> str:
    return f"{v:+.2f}{stars}" if v is not None and np.isfinite(v) else ""


def _param_text(setup: dict) -> str:
    parts = []
    if setup.get("features"):
        parts.append(f"{_features_name(setup['features'])} features, lambda {setup['lambda']:g}, "
                     f"tau {setup['feature_gate']:.3g}" if setup.get("feature_gate") is not None
                     else f"{_features_name(setup['features'])}, lambda {setup['lambda']:g}")
    if setup.get("visibility", "off") != "off":
        parts.append(f"visibility {setup['visibility']}")
    if "existence_hit" in setup:
        parts.append(f"evidence hit {setup['existence_hit']:+.2f} / miss {setup['existence_miss']:+.2f}")
    if "process_noise" in setup:
        parts.append(f"Q {setup['process_noise']:g}, gate {setup['position_gate']:g}")
    return "; ".join(parts) or "paper defaults"


def markdown(res: dict) -> str:
    """The tables of a :meth:`Baselines.measure` result."""
    lines = [f"# Baselines and visibility on `{res['run']}`", "",
             f"Test plants, detector threshold {res['threshold']:g}, mean over {res['subsets']} subsets "
             "(as the run's own main table). Every choice on the training plants. Stars: paired "
             "two-sided t-test over the subsets (* p < 0.05, ** p < 0.01, *** p < 0.001) of HOTA "
             f"against 3D-SORT and against {REFERENCE}.", ""]
    names = list(dict.fromkeys(r["configuration"] for r in res["rows"]))
    for o in res["orders"]:
        lines += [f"## {o} order", "",
                  f"| configuration | HOTA | vs 3D-SORT | vs {REFERENCE} | AssA | IDSW | DetRe | DetPr |",
                  "|---|---|---|---|---|---|---|---|"]
        for n in names:
            r = next(x for x in res["rows"] if x["configuration"] == n and x["order"] == o)
            lines.append(
                f"| {n} | {_f(r['HOTA'], 'HOTA')} | "
                f"{_signed(r['HOTA_vs_3D-SORT'], r['HOTA_stars_vs_3D-SORT']) if n != BASELINE else ''} | "
                f"{_signed(r.get('HOTA_vs_reference', float('nan')), r.get('HOTA_stars_vs_reference', '')) if n != REFERENCE else ''} | "
                f"{_f(r['AssA'], 'AssA')} | {_f(r['IDSW'], 'IDSW')} | {_f(r['DetRe'], 'DetRe')} | "
                f"{_f(r['DetPr'], 'DetPr')} |")
        lines.append("")
    lines += ["## Configurations (chosen on the training plants)", "", "| configuration | parameters |", "|---|---|"]
    for n in names:
        per = [x for x in res["rows"] if x["configuration"] == n]
        texts = list(dict.fromkeys(_param_text(x["setup"]) for x in per))
        text = texts[0] if len(texts) == 1 else "; ".join(
            f"{x['order']}: {_param_text(x['setup'])}" for x in per)
        lines.append(f"| {n} | {text} |")
    sel = res["selection"]
    lines += ["", f"Best features on the training plants: **{sel['best_features']['features']}** "
              "(training HOTA at the chosen lambda: " + ", ".join(
                  f"{k} {v:.2f}" for k, v in sel["best_features"]["train_HOTA"].items()) + ").", ""]
    for g in (res.get("goal", {}), res.get("goal_per_order", {})):
        if not g.get("evaluated"):
            continue
        lines += [f"**Goal** ({g['configuration']} vs {REFERENCE}): random order {g['random']['HOTA_diff']:+.2f} HOTA "
                  f"(p = {g['random']['p']:.3g}): {'met' if g['random_beats_by_5'] else 'not met'} "
                  "(>= 5 with p < 0.01); sequential "
                  f"{g['sequential']['HOTA_diff']:+.2f} (p = {g['sequential']['p']:.3g}): "
                  f"{'loses' if g['sequential_loses'] else 'does not lose'}.", ""]
    ev = res["evidence"]
    lines += ["## Evidence constants: do the assumed match rates fit this bench?", "",
              f"Assumed: a real object expected visible is matched with p = {ev['test']['assumed']['real']:.2f}, "
              f"a spurious one with p = {ev['test']['assumed']['spurious']:.2f}.", "",
              "| plants | detector recall, frustum | detector recall, occlusion | "
              + " | ".join(f"real matched ({o}) | spurious matched ({o})" for o in res["orders"])
              + " | fits |", "|" + "---|" * (3 + 2 * len(res["orders"]) + 1)]
    for split in ("test", "train"):
        e = ev[split]
        lines.append(f"| {split} | {e['detector_recall']['frustum']['detected']:.3f} | "
                     f"{e['detector_recall']['occlusion']['detected']:.3f} | "
                     + " | ".join(f"{e['match_rate'][o]['real']['matched']:.3f} | "
                                  f"{e['match_rate'][o]['spurious']['matched']:.3f}" for o in res["orders"])
                     + f" | {'yes' if e['fits'] else 'no'} |")
    fitted = res["selection"].get("fitted_evidence")
    if fitted:
        lines += ["", f"The defaults do not fit the training plants: refitted there to hit "
                  f"{fitted['existence_hit']:+.3f}, miss {fitted['existence_miss']:+.3f} (defaults "
                  f"{math.log(7 / 2):+.3f}, {math.log(3 / 8):+.3f}); rows `... + {FITTED_OCCLUSION}`."]
    lines += ["", "With the default evidence (3D-SORT + occlusion), objects inactive at the end of a run:", "",
              "| plants | " + " | ".join(f"real ({o}) | spurious ({o})" for o in res["orders"]) + " |",
              "|" + "---|" * (1 + 2 * len(res["orders"]))]
    for split in ("test", "train"):
        d = ev[split]["deactivated"]
        lines.append(f"| {split} | " + " | ".join(
            f"{d[o]['real']['inactive']:.3f} of {d[o]['real']['objects']} | "
            f"{d[o]['spurious']['inactive']:.3f} of {d[o]['spurious']['objects']}" for o in res["orders"]) + " |")
    lines += ["", "(detector recall: share of (frame, true tomato) pairs expected visible from the true "
              "centres and the frame's depth that have a detection; matched: share of expected-visible "
              "object-steps of the paper's 3D-SORT that were matched, objects split into real and "
              f"spurious by their detections; fits: both pooled rates within {RATE_TOLERANCE} of the "
              "assumed.)", ""]
    if "lambda_per_detector" in res:
        lines += ["## Lambda per detector (ground-truth masks on the test plants)", "",
                  "| model | lambda (paper det.) | lambda (gt masks, training plants) | "
                  + " | ".join(f"HOTA {o} at paper's / own lambda" for o in res["orders"]) + " |",
                  "|" + "---|" * (3 + len(res["orders"]))]
        for name, e in res["lambda_per_detector"].items():
            cells = []
            for o in res["orders"]:
                a, b = e["test"]["lambda_paper"][o], e["test"]["lambda_gt"][o]
                cells.append(f"{a['HOTA']:.2f} / {b['HOTA']:.2f}{significance_stars(b['HOTA_p_vs_lambda_paper'])}")
            lines.append(f"| {name} | {e['lambda_paper']:g} | {e['lambda_gt']:g} | " + " | ".join(cells) + " |")
        lines.append("")
    rep = res.get("reproduces_run", {})
    if rep:
        lines += [f"Check: our 3D-SORT / MinkSORT rows against the run's own table: largest per-subset HOTA "
                  f"difference {max(rep.values()):.2g}.", ""]
    return "\n".join(lines)


def plot_idsw(res: dict, path: Path) -> Path:
    """IDSW per configuration (rows) and order (bars), mean and std over the subsets."""
    from .report import _plt, _save

    plt = _plt()
    names = list(dict.fromkeys(r["configuration"] for r in res["rows"]))
    orders = res["orders"]
    fig, ax = plt.subplots(figsize=(7.5, 0.3 * len(names) * len(orders) + 1.4))
    h = 0.8 / len(orders)
    y = np.arange(len(names))
    for k, o in enumerate(orders):
        rs = [next(x for x in res["rows"] if x["configuration"] == n and x["order"] == o) for n in names]
        ax.barh(y + k * h, [r["IDSW"] for r in rs], h, xerr=[r["IDSW_std"] for r in rs], label=f"{o} order",
                capsize=2)
    ax.set_yticks(y + h * (len(orders) - 1) / 2)
    ax.set_yticklabels(names, fontsize=8)
    ax.invert_yaxis()
    ax.set(xlabel="ID switches (mean over subsets, test plants)", title=f"IDSW per configuration: {Path(res['run']).name}")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, Path(path))


def write_outputs(run: "str | os.PathLike", res: dict) -> Path:
    """``RUN/baselines/``: the figure, the tables, then the JSON (last: its presence marks the
    outputs complete); each atomically."""
    out = Path(run) / "baselines"
    out.mkdir(parents=True, exist_ok=True)
    plot_idsw(res, out / "idsw.png")
    atomic_write_text(out / "baselines.md", markdown(res))
    atomic_write_json(out / "baselines.json", jsonable(res))
    return out


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a finished experiment folder")
    # one process by default: on paper-realistic two spawned workers took as long as one
    # (59.7 s vs 59.9 s wall, 2 loaded cores; docs/results.md), the serial parts (choices with
    # few jobs, the evidence runs, caches) dominating
    ap.add_argument("--workers", type=int, default=1, help="tracking processes (default 1)")
    ap.add_argument("--no-per-detector", action="store_true", help="skip the lambda-per-detector check")
    args = ap.parse_args(argv)
    run = Path(args.run)
    (run / "baselines").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # one writer at a time in RUN/baselines (its cache and outputs)
    with output_lock(run / "baselines", "experiments.baselines", is_file=False):
        res = Baselines(run, workers=args.workers).measure(per_detector=not args.no_per_detector)
        out = write_outputs(run, res)
    print(markdown(res))
    print(f"written to {out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
