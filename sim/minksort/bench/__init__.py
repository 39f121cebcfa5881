"""Frozen suites and results cards: any tracker through the same plants, detections, orders,
subsets and metrics (``minksort bench``; docs/bench.md).

A *suite* (``scenes/suites/NAME.toml``, :func:`load_suite`) fixes conditions (a scene preset and
its overrides), the test plants' seed and count, the path, the detector and its threshold, the
orders and the subsets. Its data are generated on first use into a cache folder, one
experiment-style run folder per condition (the experiment's own generate and detect stages, so
a suite's plants and detections are those of ``minksort experiment`` with the same settings),
and shared by every tracker run on it. The suite's *fingerprint* hashes its definition, every
test plant's data (sequence header, poses, GT, each frame's RGB-D: what a tracker can be given
and the evaluation reads) and every detections file (:data:`FINGERPRINT_SCHEME`).

A *card* (:func:`run_suite`: ``card.json``, schema :data:`CARD_SCHEMA`, and ``card.md``) holds,
per condition and order, the TrackEval-combined metrics over the test plants of every subset,
their mean and 95 % interval, the tracker's time per frame, the suite's name, version and
fingerprint and the protocol version; two cards are ``comparable`` when those match.
:func:`compare_cards` gives paired t-tests over the subsets per condition and order.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .. import __version__
from ..evaluation import evaluate_sequences
from ..experiments.evaluate import gt_range, gt_visibility, metrics_by_bins, views_since_seen, visibility_bin_labels
from ..io.atomic import atomic_write_json, atomic_write_text, file_digest
from ..io.dataset import SequenceReader
from ..io.detections import select_detections
from ..io.toml import load_toml
from ..pipeline.frames import track_frames
from ..pipeline.orders import SUBSET_FRACTION, frame_order
from ..pipeline.tracking import renumber_gt
from ..sim.config import resolve_config
from ..sim.detector import SimulatedDetector
from ..trackers.plugins import PROTOCOL, SequenceInfo, load_tracker
from ..tracking import Camera

__all__ = ["Suite", "Condition", "SUITE_DIR", "CARD_SCHEMA", "CARD_METRICS", "suite_names", "load_suite",
           "prepare_suite", "run_suite", "load_card", "comparable", "compare_cards", "card_markdown",
           "leaderboard_markdown"]

#: the shipped suites (package data; scenes/suites/ at the repository root)
SUITE_DIR = resources.files("minksort.sim") / "presets" / "suites"
CARD_SCHEMA = "minksort-card/1"
#: how a suite's fingerprint is made (in every card's suite block, so cards of another scheme are
#: not comparable): 2 = the definition, each test plant's data (sequence header, poses, GT, every
#: frame's RGB-D) and its detection files; 1 (cards without the key) hashed sequence.json whole,
#: with the generator's config, and gt.txt and the detection files only
FINGERPRINT_SCHEME = 2
#: what a card holds per condition, order and subset
CARD_METRICS = ("HOTA", "DetA", "DetRe", "DetPr", "AssA", "MOTA", "IDSW", "IDF1")
#: a suite's detection tracks: detector -> the suffix of its card conditions. ``paper``: the
#: simulated Mask R-CNN-like detector at the suite's threshold; ``gt``: ground-truth masks (every
#: tomato the GT lists, fitted as the detector's masks are), what a tracker does with perfect masks
DETECTION_TRACKS = {"paper": "", "gt": "+gt-masks"}
#: ground-truth visible-fraction bins of the card's HOTA breakdown (the experiment's bins)
VISIBILITY_BINS = (0.0, 0.25, 0.5, 0.75, 1.0001)
#: processing steps since the object was last in the ground truth (0: first sight): what random
#: order changes (sequential order on a path is mostly 1)
VIEWS_SINCE_SEEN_BINS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, math.inf)
#: camera-to-fruit distance (m) bins: the paths' radii lie between 0.3 and 0.4 m
RANGE_BINS = (0.0, 0.25, 0.35, 0.5, math.inf)
#: the card's breakdowns by a per-GT-row quantity: key -> (metric, bin edges, axis label, bin
#: names; None: "lo-hi"). The visible-fraction bins are named as the experiment's occlusion stage names them
BREAKDOWNS = {"hota_by_visibility": ("HOTA", VISIBILITY_BINS, "GT visible fraction",
                                     visibility_bin_labels(VISIBILITY_BINS)),
              "assa_by_views_since_seen": ("AssA", VIEWS_SINCE_SEEN_BINS, "steps since last seen (0: first sight)",
                                           None),
              "hota_by_range": ("HOTA", RANGE_BINS, "camera-to-fruit distance (m)", None)}


@dataclass(frozen=True)
class Condition:
    """One bench of a suite: a scene preset and the keys it changes, and the keys of the
    `paper` simulated detector's preset it changes (``detector``, e.g. the calibrated bench's)."""

    name: str
    scene: str
    overrides: tuple = ()
    detector: tuple = ()

    def leaf_density(self) -> float:
        """The scene's ``plant.leaf_density`` (preset and overrides)."""
        return float(resolve_config(self.scene, dict(self.overrides))["plant"]["leaf_density"])


@dataclass(frozen=True)
class Suite:
    name: str
    version: int
    conditions: tuple
    seed: int = 0
    plants: int = 5
    views: tuple = (10, 10)
    width: int = 640
    height: int = 480
    min_pixels: int = 50
    orders: tuple = ("sequential", "random")
    subsets: int = 5
    subset_fraction: float = SUBSET_FRACTION
    threshold: float = 0.5
    #: the score down to which the detection files keep the simulated detector's detections (None:
    #: the threshold). An experiment keeps them down to its lowest threshold, and a frame's sphere
    #: fits are seeded by their place among the kept masks, so a suite that is to hold an
    #: experiment's very detections keeps them down to the experiment's floor
    detection_floor: "float | None" = None
    #: detection tracks (:data:`DETECTION_TRACKS`): each condition is tracked on each
    detections: tuple = ("paper",)
    #: the detections' covariance R: "stored" (the package's file) or "training" (estimated, as an
    #: experiment does, on ``train_plants`` plants of the training seed, never on test plants)
    detection_covariance: str = "stored"
    #: plants of the training seed per condition, made only to estimate R (no tracker sees them)
    train_plants: int = 0
    description: str = ""
    #: the definition as read (what the fingerprint hashes)
    definition: dict = field(default_factory=dict, compare=False)

    def floor(self) -> float:
        """The detection files' score floor (:attr:`detection_floor`, else the threshold)."""
        return self.threshold if self.detection_floor is None else float(self.detection_floor)

    def experiment_config(self, cond: Condition):
        """The experiment configuration whose test plants and detections are this condition's data."""
        from ..experiments.config import ExperimentConfig

        return ExperimentConfig(name=f"suite-{self.name}-{cond.name}", sim_preset=cond.scene,
                                train_plants=self.train_plants, test_plants=self.plants, views=tuple(self.views),
                                width=self.width, height=self.height, min_pixels=self.min_pixels,
                                subsets=self.subsets, subset_fraction=self.subset_fraction, orders=tuple(self.orders),
                                losses=(), thresholds=tuple(sorted({self.threshold, self.floor()})),
                                main_threshold=self.threshold,
                                gt_experiment=False, test_sweep=False, sim_overrides=dict(cond.overrides),
                                detector_overrides=dict(cond.detector),
                                detection_covariance=self.detection_covariance)


def suite_names() -> list[str]:
    return sorted(p.name[:-5] for p in SUITE_DIR.iterdir() if p.name.endswith(".toml"))


def load_suite(name_or_path: str) -> Suite:
    """A shipped suite by name, or a suite file; ValueError naming what is wrong."""
    if name_or_path.endswith(".toml") or os.sep in name_or_path:
        path = name_or_path
    else:
        res = SUITE_DIR / f"{name_or_path}.toml"
        if not res.is_file():
            raise ValueError(f"unknown suite {name_or_path!r} (shipped: {', '.join(suite_names())})")
        path = str(res)
    d = load_toml(path, "suite file")
    known = {"name", "version", "description", "seed", "plants", "views", "width", "height", "min_pixels", "orders",
             "subsets", "subset_fraction", "threshold", "detection_floor", "detections", "detection_covariance",
             "train_plants", "condition"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {unknown}")
    try:
        for c in d["condition"]:
            extra = sorted(set(c) - {"name", "scene", "overrides", "detector"})
            if extra:
                raise ValueError(f"condition {c.get('name')!r} has unknown key(s) {extra}")
        conds = tuple(Condition(str(c["name"]), str(c["scene"]), tuple(sorted(dict(c.get("overrides", {})).items())),
                                tuple(sorted(dict(c.get("detector", {})).items())))
                      for c in d["condition"])
        suite = Suite(name=str(d["name"]), version=int(d["version"]), conditions=conds, seed=int(d.get("seed", 0)),
                      plants=int(d.get("plants", 5)), views=tuple(int(v) for v in d.get("views", (10, 10))),
                      width=int(d.get("width", 640)), height=int(d.get("height", 480)),
                      min_pixels=int(d.get("min_pixels", 50)), orders=tuple(d.get("orders", ("sequential", "random"))),
                      subsets=int(d.get("subsets", 5)), subset_fraction=float(d.get("subset_fraction", SUBSET_FRACTION)),
                      threshold=float(d.get("threshold", 0.5)),
                      detection_floor=None if d.get("detection_floor") is None else float(d["detection_floor"]),
                      detections=tuple(str(x) for x in d.get("detections", ("paper",))),
                      detection_covariance=str(d.get("detection_covariance", "stored")),
                      train_plants=int(d.get("train_plants", 0)),
                      description=str(d.get("description", "")),
                      definition=json.loads(json.dumps(d, sort_keys=True)))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a suite ({type(exc).__name__}: {exc})") from None
    if not conds or len({c.name for c in conds}) != len(conds):
        raise ValueError(f"{path}: a suite needs conditions with distinct names")
    if not 0.0 <= suite.floor() <= suite.threshold <= 1.0:
        raise ValueError(f"{path}: need 0 <= detection_floor <= threshold <= 1, got {suite.floor()} and "
                         f"{suite.threshold}")
    if suite.detection_covariance == "training" and suite.train_plants < 1:
        raise ValueError(f"{path}: detection_covariance = \"training\" estimates R on training plants: "
                         "set train_plants >= 1")
    for c in conds:
        try:  # every condition's options checked now, not when its data are made
            cfg = suite.experiment_config(c)
            cfg.check()
            SimulatedDetector("paper", **cfg.detector_overrides)
            resolve_config(c.scene, dict(c.overrides))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: condition {c.name!r}: {exc}") from None
    unknown = [x for x in suite.detections if x not in DETECTION_TRACKS]
    if not suite.detections or unknown or len(set(suite.detections)) != len(suite.detections):
        raise ValueError(f"{path}: detections must name distinct tracks of {sorted(DETECTION_TRACKS)}, "
                         f"got {list(suite.detections)}")
    return suite


def _contexts(suite: Suite, cache: Path) -> list:
    from ..experiments.context import RunContext

    return [(c, RunContext(suite.experiment_config(c), cache / f"{suite.name}-v{suite.version}" / c.name, suite.seed,
                           engine=None, log=lambda _: None, progress=False)) for c in suite.conditions]


def prepare_suite(suite: Suite, cache: "str | os.PathLike", workers: int = 1,
                  log: Callable[[str], None] = print) -> str:
    """Generate and detect the suite's data into ``cache`` (kept: a second call only checks
    it), ``workers`` plants at a time (the files do not depend on it); returns the suite's
    fingerprint."""
    from ..experiments.engines import make_engine
    from ..experiments.stages import inputs

    cache = Path(cache)
    digest = hashlib.sha256(json.dumps(suite.definition, sort_keys=True).encode())
    _claim_cache(suite, cache)
    for cond, ctx in _contexts(suite, cache):
        ctx.out.mkdir(parents=True, exist_ok=True)
        ctx.engine = make_engine("local", workers)
        try:
            # training plants only where R is estimated on them (the experiment's covariance stage)
            splits = (["train"] if suite.train_plants else []) + ["test"]
            inputs.prepare(ctx, splits, [], list(suite.detections))
        finally:
            ctx.engine.close()
        for d in ctx.plant_dirs("test"):
            # what a tracker can be given and the evaluation reads: the sequence's data (header,
            # poses, GT, every frame's RGB-D) and the detection files; not sequence.json's record
            # of how the plant was made, so a new scene key that is off moves nothing
            reader = SequenceReader(d)
            digest.update(f"{cond.name}/{Path(d).name}/header:"
                          f"{json.dumps(reader.data_header(), sort_keys=True)}".encode())
            files = [Path(f) for f in reader.data_files()] + [ctx.layout.detections_path(d, det)
                                                              for det in suite.detections]
            for f in files:
                digest.update(f"{cond.name}/{Path(d).name}/{f.relative_to(d) if f.is_relative_to(d) else f.name}:"
                              f"{file_digest(f)}".encode())
        log(f"[suite {suite.name}] condition {cond.name}: {len(ctx.plant_dirs('test'))} plants ready")
    return digest.hexdigest()


def _claim_cache(suite: Suite, cache: Path) -> None:
    """The suite's cache folder holds the data of one definition: a folder made for another
    definition under the same name and version is an error (its files would be taken as this
    suite's), not silently reused."""
    root = cache / f"{suite.name}-v{suite.version}"
    mark = root / "suite.json"
    mine = json.dumps(suite.definition, sort_keys=True, indent=1)
    if mark.is_file():
        if mark.read_text() != mine:
            raise ValueError(f"{root} holds the data of another definition of suite {suite.name} v{suite.version} "
                             f"(see {mark}): a changed suite needs a new version, or remove that folder")
        return
    # a new folder, or one of data made before suites marked their folders (taken as they are:
    # the fingerprint hashes every file, so cards still say whether they are comparable)
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_text(mark, mine)


def _interval(vals: Sequence[float]) -> list:
    """The 95 % t interval of the mean over the subsets (equal ends with one subset)."""
    from scipy import stats

    v = np.asarray(vals, float)
    m = float(v.mean())
    if len(v) < 2:
        return [m, m]
    h = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return [m - h, m + h]


def _bin_entry(metric: str, per_subset: list) -> dict:
    vals = [float(v[metric]) if v["gt_rows"] else None for v in per_subset]
    have = [x for x in vals if x is not None]
    return {metric: vals, "gt_rows": [v["gt_rows"] for v in per_subset],
            "mean": float(np.mean(have)) if have else None}


def _track_condition(session, suite: Suite, ctx, det: str, label: str, clock: dict,
                     featurize: "Callable | None" = None) -> tuple[dict, dict]:
    """One condition on one detection track: per order the card's metrics over the subsets and
    the breakdowns; ``clock`` adds up the tracker's time and frames. ``featurize``: a plant's
    detections -> their (M, D) features (None: the tracker gets none)."""
    per_order: dict = {}
    by_bins: dict = {k: {} for k in BREAKDOWNS}
    # each plant's detections embedded once, the rows above the threshold taken for every order
    # and subset
    features: dict = {}
    for order in suite.orders:
        subsets: list = []
        bin_subsets: dict = {k: [] for k in BREAKDOWNS}
        for s in range(suite.subsets):
            pairs, lengths = [], []
            values: dict = {k: [] for k in BREAKDOWNS}
            for p, d in enumerate(ctx.plant_dirs("test")):
                inp = ctx.plant_inputs(d, det)
                # ground-truth masks are every GT tomato: no threshold
                keep = inp.detections["score"] >= (suite.threshold if det == "paper" else -np.inf)
                dets = select_detections(inp.detections, keep)
                feats = None
                if featurize is not None:
                    if d not in features:
                        features[d] = featurize(inp.detections)
                    feats = None if features[d] is None else features[d][keep]
                proc = frame_order(inp.num_frames, order, suite.seed, subset=s, fraction=suite.subset_fraction,
                                   plant=p)
                reader = inp.reader

                def camera(n: int, reader=reader):
                    return Camera(reader.intrinsics, reader.pose(n))

                def rgbd(n: int, reader=reader) -> tuple:
                    f = reader.frame(n)  # (its instance masks, the ground truth, stay here)
                    return f["rgb"], f["depth"]

                info = SequenceInfo(f"{label}/{Path(d).name}/{order}/{s}", len(proc), dict(reader.intrinsics))
                t0 = time.perf_counter()
                rows = track_frames(session.sequence(info), dets, proc, features=feats, cameras=camera,
                                    clouds="clouds" in session.wants,
                                    images=rgbd if "crops" in session.wants else None)
                clock["seconds"] += time.perf_counter() - t0
                clock["frames"] += len(proc)
                gt = renumber_gt(inp.gt_rows, proc)
                pairs.append((gt.reshape(-1, 12) if gt.size else np.zeros((0, 12)),
                              rows.reshape(-1, 13) if rows.size else np.zeros((0, 13))))
                lengths.append(len(proc))
                values["hota_by_visibility"].append(gt_visibility(inp.visibility, gt, proc))
                values["assa_by_views_since_seen"].append(views_since_seen(pairs[-1][0]))
                values["hota_by_range"].append(gt_range(pairs[-1][0], proc, reader.pose))
            m = evaluate_sequences(pairs, seq_lengths=lengths)["COMBINED"]
            subsets.append({k: float(m[k]) for k in CARD_METRICS})
            for key, (_, edges, _, labels) in BREAKDOWNS.items():
                by_key = metrics_by_bins(pairs, lengths, values[key], edges, labels)
                rows_in = np.concatenate(values[key]) if values[key] else np.zeros(0)
                for (b, got), lo, hi in zip(by_key.items(), edges[:-1], edges[1:]):
                    got["gt_rows"] = int(np.sum((rows_in >= lo) & (rows_in < hi)))
                bin_subsets[key].append(by_key)
        per_order[order] = {k: {"subsets": [x[k] for x in subsets],
                                "mean": float(np.mean([x[k] for x in subsets])),
                                "interval95": _interval([x[k] for x in subsets])} for k in CARD_METRICS}
        for key, (metric, *_) in BREAKDOWNS.items():
            got = bin_subsets[key]
            # a subset without GT rows in a bin has no value there (null), not 0
            by_bins[key][order] = {b: _bin_entry(metric, [v[b] for v in got]) for b in got[0]}
    return per_order, by_bins


def run_suite(suite: Suite, spec: str, out: "str | os.PathLike", cache: "str | os.PathLike",
              timeout: float = 30.0, log: Callable[[str], None] = print, workers: int = 1,
              from_run: "str | os.PathLike | None" = None, features: "str | None" = None) -> dict:
    """Track the suite with the tracker ``spec`` (:func:`minksort.trackers.plugins.load_tracker`)
    and write its card into ``out`` (card.json last: its presence marks the card complete).

    ``from_run`` (a finished experiment folder, :mod:`.from_run`): a built-in configuration as
    that run resolved it, or, for a plug-in that asks for ``features``, the features of the run's
    network of loss ``features`` (default its first)."""
    from ..trackers import parse_tracker
    from .from_run import check_plants_apart, run_features, tracker_from_run

    # a run that cannot give the tracker or its features is refused before the data are made
    run_session = given = None
    if from_run is not None:
        try:
            parse_tracker(spec)
            builtin = True
        except ValueError:
            builtin = False
        if builtin:
            if features is not None:
                raise ValueError(f"--features names the network whose features a plug-in tracker asks for; "
                                 f"the built-in {spec!r} takes its own from the run")
            run_session = tracker_from_run(spec, from_run)
        else:
            given = run_features(from_run, features)
    elif features is not None:
        raise ValueError("--features LOSS needs --from-run RUN (the run whose network of that loss computes them)")
    fingerprint = prepare_suite(suite, cache, workers=workers, log=log)
    for source in (run_session, given):
        if source is not None:
            for _, ctx in _contexts(suite, Path(cache)):
                check_plants_apart(source, ctx.plant_dirs("test"))
    out = Path(out)
    conditions: dict = {}
    breakdowns: dict = {k: {} for k in BREAKDOWNS}
    clock = {"seconds": 0.0, "frames": 0}
    with run_session or load_tracker(spec, timeout=timeout) as session:
        declared = getattr(session, "announced", getattr(session, "name", spec))
        if run_session is not None:
            featurize = run_session.features
        elif "features" in session.wants:
            if given is None:
                raise ValueError(f"tracker {spec} asks for features: name the run whose network computes them "
                                 "with --from-run RUN (and --features LOSS)")
            featurize = given.features
        else:
            featurize = None
        for cond, ctx in _contexts(suite, Path(cache)):
            for det in suite.detections:
                label = cond.name + DETECTION_TRACKS[det]
                per_order, by_bins = _track_condition(session, suite, ctx, det, label, clock, featurize)
                conditions[label] = per_order
                for key in BREAKDOWNS:
                    breakdowns[key][label] = by_bins[key]
                log(f"[{spec}] {label}: " + ", ".join(f"{o} HOTA {v['HOTA']['mean']:.2f}" for o, v in per_order.items()))
    card = {"schema": CARD_SCHEMA, "suite": {"name": suite.name, "version": suite.version, "fingerprint": fingerprint,
                                             "fingerprint_scheme": FINGERPRINT_SCHEME},
            "protocol": PROTOCOL, "minksort": __version__,
            "tracker": {"spec": spec, "name": declared,
                        **({"from_run": run_session.provenance} if run_session is not None else {}),
                        **({"features_from": given.provenance} if featurize is not None and given is not None
                           else {})},
            "orders": list(suite.orders), "subsets": suite.subsets, "threshold": suite.threshold,
            "conditions": conditions, **breakdowns,
            "leaf_density": {c.name + DETECTION_TRACKS[det]: c.leaf_density() for c in suite.conditions
                             for det in suite.detections},
            "ms_per_frame": 1000.0 * clock["seconds"] / max(clock["frames"], 1), "frames": clock["frames"]}
    out.mkdir(parents=True, exist_ok=True)
    plot_card(card, out)
    atomic_write_text(out / "card.md", card_markdown(card))
    atomic_write_json(out / "card.json", card)
    return card


def load_card(path: "str | os.PathLike") -> dict:
    p = Path(path)
    if p.is_dir():
        p = p / "card.json"
    try:
        card = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: not a readable card ({exc})") from None
    if not isinstance(card, dict) or card.get("schema") != CARD_SCHEMA:
        raise ValueError(f"{p}: not a {CARD_SCHEMA} card")
    return card


def comparable(a: dict, b: dict) -> bool:
    """Same suite (name, version, fingerprint) and the same protocol."""
    return a["suite"] == b["suite"] and a["protocol"] == b["protocol"]


def compare_cards(cards: Sequence[dict], metric: str = "HOTA") -> list[dict]:
    """Per condition and order, each card's mean and its difference to the first card with the
    paired t-test's p over the subsets; ValueError when the cards are not comparable."""
    from ..experiments.stats import paired_ttest

    if len(cards) < 2:
        raise ValueError("compare needs two cards or more")
    for c in cards[1:]:
        if not comparable(cards[0], c):
            raise ValueError(f"cards of {cards[0]['tracker']['spec']} and {c['tracker']['spec']} are not comparable "
                             "(another suite, version, fingerprint or protocol)")
    ref = cards[0]
    rows = []
    for cond, per_order in ref["conditions"].items():
        for order, metrics in per_order.items():
            base = metrics[metric]["subsets"]
            for c in cards:
                vals = c["conditions"][cond][order][metric]["subsets"]
                rows.append({"condition": cond, "order": order, "tracker": c["tracker"]["spec"],
                             metric: float(np.mean(vals)), "diff": float(np.mean(vals) - np.mean(base)),
                             "p": float("nan") if c is ref else paired_ttest(vals, base)})
    return rows


def leaderboard_markdown(cards: Sequence[dict], metric: str = "HOTA") -> str:
    """One table of comparable cards: per condition and order the mean ``metric`` of each tracker,
    best first; the trackers' time per frame below. ValueError when the cards are not comparable."""
    if not cards:
        raise ValueError("a leaderboard needs at least one card")
    for c in cards[1:]:
        if not comparable(cards[0], c):
            raise ValueError(f"cards of {cards[0]['tracker']['spec']} and {c['tracker']['spec']} are not comparable")
    s = cards[0]["suite"]
    lines = [f"# Leaderboard: suite `{s['name']}` v{s['version']} (fingerprint `{s['fingerprint'][:16]}`), {metric}", ""]
    for cond in cards[0]["conditions"]:
        for order in cards[0]["orders"]:
            lines += [f"## {cond}, {order} order", "", f"| rank | tracker | {metric} | 95 % interval |", "|---|---|---|---|"]
            ranked = sorted(cards, key=lambda c: -c["conditions"][cond][order][metric]["mean"])
            for k, c in enumerate(ranked, start=1):
                m = c["conditions"][cond][order][metric]
                lines.append(f"| {k} | {c['tracker']['spec']} | {m['mean']:.2f} | "
                             f"[{m['interval95'][0]:.2f}, {m['interval95'][1]:.2f}] |")
            lines.append("")
    lines += ["| tracker | ms per frame |", "|---|---|"]
    lines += [f"| {c['tracker']['spec']} | {c['ms_per_frame']:.2f} |" for c in cards]
    return "\n".join(lines) + "\n"


def plot_card(card: dict, out: Path) -> list[Path]:
    """The card's figures: HOTA per condition and order with the 95 % intervals
    (``hota.png``), and one per breakdown of :data:`BREAKDOWNS` (``<key>.png``: HOTA by
    ground-truth visible fraction and by range, AssA by steps since the object was last seen)."""
    from ..experiments.report import pyplot, save_figure

    plt = pyplot()
    conds, orders = list(card["conditions"]), card["orders"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(conds), 3.2))
    w = 0.8 / len(orders)
    for k, o in enumerate(orders):
        m = [card["conditions"][c][o]["HOTA"] for c in conds]
        mean = np.array([x["mean"] for x in m])
        err = np.array([[x["mean"] - x["interval95"][0], x["interval95"][1] - x["mean"]] for x in m]).T
        ax.bar(np.arange(len(conds)) + k * w, mean, w, yerr=err, capsize=3, label=f"{o} order")
    ax.set_xticks(np.arange(len(conds)) + w * (len(orders) - 1) / 2)
    ax.set_xticklabels(conds, fontsize=8)
    ax.set(ylabel="HOTA", title=f"{card['tracker']['spec']} on {card['suite']['name']} v{card['suite']['version']}")
    ax.legend(fontsize=8)
    paths = [save_figure(plt, fig, out / "hota.png")]
    for key, (metric, _, xlabel, _) in BREAKDOWNS.items():
        if key not in card:  # a card written before the breakdown existed
            continue
        fig, axes = plt.subplots(1, len(conds), figsize=(3.2 * len(conds), 3.0), squeeze=False)
        for ax, c in zip(axes[0], conds):
            for o in orders:
                bins = card[key][c][o]
                ax.plot(list(bins), [np.nan if b["mean"] is None else b["mean"] for b in bins.values()], marker="o",
                        label=f"{o} order")
            ax.set(title=c, xlabel=xlabel, ylabel=metric)
            ax.tick_params(axis="x", labelsize=7)
        axes[0][0].legend(fontsize=8)
        paths.append(save_figure(plt, fig, out / f"{key}.png"))
    if card.get("leaf_density"):
        fig, ax = plt.subplots(figsize=(4.2, 3.2))
        dens = [card["leaf_density"][c] for c in conds]
        for o in orders:
            ax.plot(dens, [card["conditions"][c][o]["HOTA"]["mean"] for c in conds], "o", label=f"{o} order")
        for c, x in zip(conds, dens):
            ax.annotate(c, (x, card["conditions"][c][orders[0]]["HOTA"]["mean"]), fontsize=6)
        ax.set(xlabel="leaf density (plant.leaf_density)", ylabel="HOTA", title="HOTA by the condition's leaf density")
        ax.legend(fontsize=8)
        paths.append(save_figure(plt, fig, out / "hota_by_leaf_density.png"))
    return paths


def _bin_cell(b: dict) -> str:
    value = "-" if b["mean"] is None else f"{b['mean']:.2f}"
    return f"{value} ({b['gt_rows'][0]})" if "gt_rows" in b else value


def card_markdown(card: dict) -> str:
    lines = [f"# {card['tracker']['spec']} on suite `{card['suite']['name']}` v{card['suite']['version']}", "",
             f"Fingerprint `{card['suite']['fingerprint'][:16]}`, protocol {card['protocol']}, minksort "
             f"{card['minksort']}; {card['subsets']} subsets, detector threshold {card['threshold']:g}; "
             f"{card['ms_per_frame']:.2f} ms per frame over {card['frames']} frames. Means over the subsets "
             "[95 % interval].", "",
             "| condition | order | " + " | ".join(CARD_METRICS) + " |", "|---|---|" + "---|" * len(CARD_METRICS)]
    for cond, per_order in card["conditions"].items():
        for order, m in per_order.items():
            cells = [f"{m[k]['mean']:.2f} [{m[k]['interval95'][0]:.1f}, {m[k]['interval95'][1]:.1f}]"
                     for k in CARD_METRICS]
            lines.append(f"| {cond} | {order} | " + " | ".join(cells) + " |")
    titles = {"hota_by_visibility": "HOTA by ground-truth visible fraction",
              "assa_by_views_since_seen": "AssA by processing steps since the object was last in the ground truth "
                                          "(0: first sight; what random order changes)",
              "hota_by_range": "HOTA by camera-to-fruit distance (m)"}
    present = [k for k in BREAKDOWNS if card.get(k)]
    for key in present:
        first = next(iter(card[key].values()))
        bins = list(next(iter(first.values())))
        lines += ["", f"{titles[key]}; a GT row outside the bin is ignored; in parentheses the "
                      "GT rows in the bin (first subset); - where no subset has any:", "",
                  "| condition | order | " + " | ".join(bins) + " |", "|---|---|" + "---|" * len(bins)]
        for cond, per_order in card[key].items():
            for order, b in per_order.items():
                lines.append(f"| {cond} | {order} | " + " | ".join(_bin_cell(b[k]) for k in bins) + " |")
    if card.get("leaf_density"):
        lines += ["", "HOTA by the condition's leaf density (`plant.leaf_density` of its scene):", "",
                  "| leaf density | condition | " + " | ".join(card["orders"]) + " |",
                  "|---|---|" + "---|" * len(card["orders"])]
        for cond in sorted(card["conditions"], key=lambda c: (card["leaf_density"][c], c)):
            lines.append(f"| {card['leaf_density'][cond]:g} | {cond} | " + " | ".join(
                f"{card['conditions'][cond][o]['HOTA']['mean']:.2f}" for o in card["orders"]) + " |")
    lines += ["", "![HOTA per condition and order](hota.png)"]
    lines += [x for k in present for x in ("", f"![{BREAKDOWNS[k][0]} by {BREAKDOWNS[k][2]}]({k}.png)")]
    if card.get("leaf_density"):
        lines += ["", "![HOTA by leaf density](hota_by_leaf_density.png)"]
    return "\n".join(lines) + "\n"
