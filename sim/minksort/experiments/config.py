"""What an experiment run depends on (:class:`ExperimentConfig`) and the named experiment
presets (:data:`EXPERIMENT_PRESETS`: paper, paper-ideal, quick, occlusion, pose-error, ablation,
regression, tiny).

An experiment preset names a *scene* preset (``sim_preset``, a TOML file of
:mod:`minksort.sim.config`) for its plants; the simulated detector has presets of its own
(:data:`minksort.sim.detector.DETECTOR_PRESETS`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

from ..pipeline.orders import SUBSET_FRACTION
from ..trackers import NamedTracker, default_trackers, parse_tracker

__all__ = ["ExperimentConfig", "EXPERIMENT_PRESETS", "CALIBRATED_DETECTOR", "get_preset"]


#: where an experiment's detection covariance comes from (ExperimentConfig.detection_covariance)
DETECTION_COVARIANCES = ("stored", "training")


@dataclass
class ExperimentConfig:
    """Everything an experiment run depends on. Presets below; every field is overridable."""

    name: str
    sim_preset: str = "default"
    train_plants: int = 2
    test_plants: int = 5
    views: tuple[int, int] = (10, 10)
    width: int = 640
    height: int = 480
    min_pixels: int = 50
    subsets: int = 5
    subset_fraction: float = SUBSET_FRACTION
    orders: tuple[str, ...] = ("sequential", "random")
    losses: tuple[str, ...] = ("ce", "ce+center", "ce+triplet")
    # the paper samples lambda in (0, 1]; 1 = features only (position still gates)
    lambdas: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)
    thresholds: tuple[float, ...] = (0.1, 0.5, 0.9)
    main_threshold: float = 0.5
    gt_recalls: tuple[float, ...] = (1.0, 0.8, 0.6)
    epochs: int = 40
    # early stopping of the feature networks: training ends once the validation loss has not
    # improved for this many epochs, keeping the best epoch's weights (0 = off: every epoch,
    # as the paper trains; FeatureNet.fit's `patience`)
    patience: int = 0
    net_options: dict = field(default_factory=dict)
    # occlusion stress test: leaf-density levels (empty = no occlusion sweep)
    leaf_densities: tuple[float, ...] = ()
    leaf_density_key: str = "plant.leaf_density"
    # scene-preset keys applied to every generated plant (e.g. larger pose errors)
    sim_overrides: dict = field(default_factory=dict)
    # keys of the `paper` simulated detector's preset (DETECTOR_PRESETS["paper"]) to change
    detector_overrides: dict = field(default_factory=dict)
    # keyword arguments of perception.localise.detect_sequence for every detector, e.g.
    # {"covariance": "view"}, {"radius_range": [0.02, 0.036]}, {"cloud_filters": False}
    detect_options: dict = field(default_factory=dict)
    # the detection covariance R of every detection: "stored" (the package's file, estimated
    # once on the clean default scene) or "training" (estimated by the run on its own
    # training plants with its own detector, DIR/models/detection_covariance.json)
    detection_covariance: str = "stored"
    # keyword arguments of minksort.Tracker for every tracking run
    tracker_options: dict = field(default_factory=dict)
    visibility_bins: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0001)
    # test-bench extras
    test_sweep: bool = True  # report the lambda sweep on test plants (Figure 6)
    gt_experiment: bool = True
    # after the main tables: the fair baselines and the visibility-aware configurations on the
    # run's test plants, every choice on its training plants (experiments/baselines.py), in
    # DIR/baselines/. Only adds a stage after results.json: a finished run resumes with it.
    baselines: bool = False
    # the tracker configurations of the main tables, by name (minksort.trackers); None: 3D-SORT
    # and MinkSORT with each network of `losses`, the paper's table
    trackers: Optional[tuple[str, ...]] = None

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "ExperimentConfig":
        """The inverse of :meth:`to_json` (lists back to tuples); options missing from ``d`` (a
        run made before they existed) take their defaults, unknown ones are an error."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ValueError(f"unknown experiment option(s) {unknown}")
        kw = {}
        for k, v in d.items():
            if isinstance(v, list) and "tuple" in str(fields[k].type):
                v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
            kw[k] = v
        return cls(**kw)

    def detection_floor(self) -> float:
        """The score below which the `paper` detector's detections are not kept in the run's
        detection files (the lowest of :attr:`thresholds`; each threshold is applied later)."""
        return float(min(self.thresholds)) if self.thresholds else 0.5

    def tracker_names(self) -> tuple[str, ...]:
        """The main tables' tracker configurations (:attr:`trackers`, or the paper's table)."""
        return tuple(self.trackers) if self.trackers is not None else default_trackers(self.losses)

    def occlusion_tracker_names(self) -> tuple[str, ...]:
        """The occlusion stage's configurations: with :attr:`trackers` given, all of them; by
        default 3D-SORT and MinkSORT with the first network (the paper's Table 4 pair, which keeps
        the stage to two trackers per density)."""
        if self.trackers is not None:
            return tuple(self.trackers)
        return default_trackers(tuple(self.losses[:1]))

    def check(self) -> None:
        """ValueError naming an option whose value cannot be run (before anything is computed)."""
        if isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 0:
            raise ValueError(f"patience must be an integer >= 0 (0 = no early stopping), got {self.patience!r}")
        if self.detection_covariance not in DETECTION_COVARIANCES:
            raise ValueError(f"detection_covariance must be one of {DETECTION_COVARIANCES}, "
                             f"got {self.detection_covariance!r}")
        self.named_trackers()

    def named_trackers(self) -> list[NamedTracker]:
        """:meth:`tracker_names` parsed; ValueError for an unknown name or a network not trained."""
        out = [parse_tracker(n) for n in self.tracker_names()]
        for t in out:
            if t.network is not None and t.network not in self.losses:
                raise ValueError(f"tracker {t.name!r} needs the network of {t.network!r}, which this "
                                 f"experiment does not train (losses: {list(self.losses)})")
        if len({t.label for t in out}) != len(out):
            raise ValueError(f"trackers {list(self.tracker_names())} name one configuration twice")
        return out


#: The simulated detector of the calibrated bench (the pre-registered calibration's primary set B,
#: docs/calibration.md; record experiments/calibration/bench-v1.result.json): the `paper`
#: detector preset's score offset refitted on the calibrated scene, and its errors correlated
#: over 1.56 views. Every experiment preset on `realistic` takes it, with the run's own R.
CALIBRATED_DETECTOR = {"bias": 2.578, "correlation_views": 1.562}

EXPERIMENT_PRESETS: dict[str, ExperimentConfig] = {
    # The paper's protocol: 2 training + 5 test plants, 10 x 10 viewpoints at the L515 colour
    # stream's 640 x 360, on the calibrated `realistic` bench (fitted to the paper's sequential
    # statistics on selection plants; random order held out: docs/calibration.md).
    "paper": ExperimentConfig(name="paper", sim_preset="realistic", height=360,
                              detector_overrides=dict(CALIBRATED_DETECTOR), detection_covariance="training"),
    # `paper` as it was when the calibration's search ran (before it took the calibrated
    # detector and R): the base of the pre-registered prediction (calibration/bench-v1.toml),
    # whose frozen benches must start from the values the search saw.
    "paper-v0": ExperimentConfig(name="paper-v0", sim_preset="realistic-v0"),
    # The same protocol on the clean bench (ideal depth, 2 mm hand-eye error, per-view sway):
    # what the bench gave before it was made realistic, kept for comparison.
    "paper-ideal": ExperimentConfig(name="paper-ideal", sim_preset="default"),
    # `make demo`: the same protocol, small: fewer plants, lower resolution, few epochs, CE only.
    "quick": ExperimentConfig(
        name="quick",
        sim_preset="realistic",
        detector_overrides=dict(CALIBRATED_DETECTOR),
        detection_covariance="training",
        train_plants=2,
        test_plants=3,
        views=(8, 10),
        width=320,
        height=180,
        min_pixels=30,
        subsets=5,
        losses=("ce",),
        lambdas=(0.3, 0.6, 0.9, 1.0),
        thresholds=(0.5,),
        gt_recalls=(1.0, 0.6),
        epochs=15,
        test_sweep=False,
    ),
    # Stress test: leaf density x order, 3D-SORT vs MinkSORT (CE), split by visibility.
    "occlusion": ExperimentConfig(
        name="occlusion",
        train_plants=2,
        test_plants=3,
        views=(8, 8),
        width=480,
        height=360,
        subsets=3,
        losses=("ce",),
        lambdas=(0.2, 0.5, 0.8),
        thresholds=(0.5,),
        gt_experiment=False,
        test_sweep=False,
        epochs=20,
        # every level is the scanned plant in its twin row (two neighbours beside, two plants
        # of the row behind: the `row` scene preset); leaf density from none over the default
        # and a crop's leaf area (LAI ~2.6) to the top level, mean visible fraction ~0.78, 0.72,
        # 0.55, 0.35 (docs/occlusion.md)
        leaf_densities=(0.0, 1.0, 4.0, 12.0),
        leaf_density_key="plant.leaf_density",
        sim_overrides={"row.neighbours": 2, "row.behind": 2},
    ),
    # Stress test: the paper's protocol (CE only) with 5 x the default camera pose errors
    # (hand-eye calibration offset and joint-encoder noise): viewpoint-dependent position
    # errors, the suspected cause of the paper's random-order collapse.
    "pose-error": ExperimentConfig(
        name="pose-error",
        losses=("ce",),
        thresholds=(0.5,),
        gt_recalls=(1.0,),
        test_sweep=False,
        sim_overrides={"realism.hand_eye_translation": 0.01,
                       "realism.hand_eye_rotation_deg": 1.5,
                       "realism.joint_noise_deg": 0.1},
    ),
    # The error-source study (sweeps/error-sources.toml): the paper's path (10 x 10 views at
    # 640 x 480, where the detector is calibrated) and five subsets, three test plants and the
    # demo's epochs, so that a 3D-SORT-only cell takes one to two minutes; 3D-SORT and MinkSORT
    # (CE) at the paper's detector threshold.
    "ablation": ExperimentConfig(
        name="ablation",
        train_plants=2,
        test_plants=3,
        losses=("ce",),
        lambdas=(0.3, 0.6, 0.9),
        thresholds=(0.5,),
        gt_experiment=False,
        test_sweep=False,
        epochs=15,
    ),
    # The regression benchmark (tests/regression/experiment_regression.json): small, seeded,
    # with enough frames that HOTA / AssA / IDSW move when association changes.
    "regression": ExperimentConfig(
        name="regression",
        sim_preset="tiny",
        train_plants=1,
        test_plants=2,
        views=(3, 5),
        width=200,
        height=150,
        min_pixels=20,
        subsets=3,
        losses=("ce",),
        lambdas=(0.3, 0.6),
        thresholds=(0.5,),
        gt_recalls=(1.0,),
        epochs=4,
        test_sweep=False,
    ),
    # CI: the whole protocol end to end on a tiny scene in well under a minute.
    "tiny": ExperimentConfig(
        name="tiny",
        sim_preset="tiny",
        train_plants=1,
        test_plants=1,
        views=(2, 3),
        width=160,
        height=120,
        min_pixels=20,
        subsets=2,
        losses=("ce",),
        lambdas=(0.5,),
        thresholds=(0.5,),
        gt_recalls=(1.0, 0.6),
        epochs=1,
        net_options={},
        test_sweep=True,
    ),
}


def get_preset(name: str, **overrides: Any) -> ExperimentConfig:
    """A copy of preset ``name`` with ``overrides`` applied; unknown names/keys -> ValueError."""
    if name not in EXPERIMENT_PRESETS:
        raise ValueError(f"unknown experiment preset {name!r} (choose from {sorted(EXPERIMENT_PRESETS)})")
    cfg = dataclasses.replace(EXPERIMENT_PRESETS[name])
    known = {f.name for f in dataclasses.fields(ExperimentConfig)}
    for key, value in overrides.items():
        if key not in known:
            raise ValueError(f"unknown experiment option {key!r}")
        setattr(cfg, key, value)
    return cfg
