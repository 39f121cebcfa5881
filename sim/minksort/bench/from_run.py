"""Built-in trackers with what a finished experiment run chose for them, on a suite.

``minksort bench run --suite S --tracker minksort-ce --from-run RUN`` tracks the suite with the
run's network of that loss, its appearance weight (the run's lambda sweep on its training
plants) and its feature gate; a configuration the run resolved on its training plants (a tuned
3D-SORT, the hand-made histograms: ``minksort experiment --trackers NAME``) takes the run's
recorded setup. The card names the run, its preset and seed, the setup and the SHA-256 of each
network file, so that two cards of one name from different runs are told apart.

A run whose training plants are among the suite's test plants is refused: the network would
have learnt the very tomatoes it is scored on.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Optional

import numpy as np

from ..features import FeatureNet, colour_histogram, colour_shape_histogram
from ..io.atomic import file_digest
from ..trackers import HISTOGRAM, NamedTracker, TrackerSetup, parse_tracker
from ..trackers.plugins import SequenceInfo, TrackerSession

__all__ = ["RunTrackerSession", "RunFeatures", "tracker_from_run", "run_features", "check_plants_apart"]


class RunFeatures:
    """A finished run's network of one loss, giving the features of a plant's detections: what a
    plug-in tracker that asks for ``features`` gets (``bench run --from-run RUN --features LOSS``)."""

    def __init__(self, net: FeatureNet, provenance: dict, training_plants: tuple = ()):
        self.net, self.provenance, self.training_plants = net, provenance, tuple(training_plants)

    def features(self, dets: dict) -> np.ndarray:
        """(M, D) unit features of every detection of ``dets``."""
        return _embed(self.net, dets)


def _embed(net: FeatureNet, dets: dict) -> np.ndarray:
    """The network's features of every detection's cloud, each centred on its sphere centre as
    the experiment's embed stage does."""
    clouds = list(dets["clouds"])
    if not clouds:
        return np.zeros((0, net.feature_dim), np.float32)
    return net.embed(clouds, centres=np.asarray(dets["mean"], dtype=np.float64))


def _finished(run: Path) -> dict:
    results_path = run / "results.json"
    if not results_path.is_file():
        raise ValueError(f"--from-run {run}: not a finished experiment run (no results.json)")
    return json.loads(results_path.read_text())


def _network(run: Path, results: dict, loss: str):
    """The run's network of ``loss`` and its record for the card."""
    from ..experiments.layout import RunLayout

    path = RunLayout(run, results["config"]).model_path(loss)
    if not path.is_file() or loss not in results.get("chosen_lambda", {}):
        raise ValueError(f"--from-run {run}: the run has no network of loss {loss!r} (it trained "
                         f"{', '.join(results['config'].get('losses', [])) or 'none'})")
    return FeatureNet.load(str(path)), {"file": str(path.relative_to(run)), "sha256": file_digest(path)}


def run_features(run: "str | os.PathLike", loss: "str | None" = None) -> RunFeatures:
    """The features of the finished run ``run``'s network of ``loss`` (default: its first loss)."""
    from ..experiments.layout import RunLayout

    run = Path(run)
    results = _finished(run)
    if loss is None:
        losses = results["config"].get("losses") or []
        if not losses:
            raise ValueError(f"--from-run {run}: the run trained no network, so it has no features to give")
        loss = losses[0]
    net, model = _network(run, results, loss)
    provenance = {"path": str(run.resolve()), "preset": results["config"].get("name"), "seed": results.get("seed"),
                  "loss": loss, "models": {loss: model}}
    return RunFeatures(net, provenance, tuple(RunLayout(run, results["config"]).plant_dirs("train")))


class RunTrackerSession(TrackerSession):
    """A built-in configuration resolved on a finished run: a fresh Rust tracker per sequence,
    and the features of a plant's detections (:meth:`features`)."""

    wants = frozenset()

    def __init__(self, named: NamedTracker, setup: TrackerSetup, net: Optional[FeatureNet], provenance: dict,
                 options: Optional[dict] = None, training_plants: tuple = ()):
        self.named, self.setup, self.net = named, setup, net
        self.name = named.name
        self.provenance = provenance
        #: the run's tracker_options, under which its choices were made
        self.options = dict(options or {})
        #: the run's training plant folders (:func:`check_plants_apart`)
        self.training_plants = tuple(training_plants)

    def sequence(self, info: SequenceInfo):
        return self.setup.build(self.options)

    def features(self, dets: dict) -> Optional[np.ndarray]:
        """(M, D) features of every detection of ``dets`` (None: the configuration has none)."""
        if not self.setup.uses_features:
            return None
        if self.net is not None:
            return _embed(self.net, dets)
        clouds = list(dets["clouds"])
        return colour_histogram(clouds) if self.setup.features == HISTOGRAM else colour_shape_histogram(clouds)


def tracker_from_run(spec: str, run: "str | os.PathLike") -> RunTrackerSession:
    """The session of the built-in configuration ``spec`` as the finished run ``run`` resolved it.

    ValueError naming what is missing: the run is not finished, has no network of that loss, or
    did not resolve a configuration whose choices need its training plants."""
    from ..experiments.layout import RunLayout

    run = Path(run)
    results = _finished(run)
    named = parse_tracker(spec)
    layout = RunLayout(run, results["config"])
    net, models = None, {}
    if named.network is not None:
        net, models[named.network] = _network(run, results, named.network)
    recorded = (results.get("tracker_choices") or {}).get(named.name)
    if recorded is not None:
        setup = TrackerSetup.from_description(recorded["setup"])
    elif named.needs_training_plants:
        raise ValueError(f"--from-run {run}: the run did not resolve {named.name!r} on its training plants "
                         f"(run `minksort experiment --trackers {named.name}` first)")
    elif named.network is not None:
        setup = named.setup(float(results["chosen_lambda"][named.network]), results["feature_gates"].get(named.network))
    else:
        setup = named.setup()
    options = dict(results["config"].get("tracker_options") or {})
    provenance = {"path": str(run.resolve()), "preset": results["config"].get("name"), "seed": results.get("seed"),
                  "setup": setup.describe(), "tracker_options": options, "models": models}
    return RunTrackerSession(named, setup, net, provenance, options, tuple(layout.plant_dirs("train")))


def check_plants_apart(session: "RunTrackerSession | RunFeatures", suite_plants: list) -> None:
    """ValueError when one of the run's training plants is one of the suite's test plants
    (``suite_plants``: their folders): the same sequence.json, the same plant."""
    theirs = {file_digest(Path(d) / "sequence.json"): Path(d).name for d in session.training_plants
              if (Path(d) / "sequence.json").is_file()}
    for d in suite_plants:
        f = Path(d) / "sequence.json"
        if f.is_file() and file_digest(f) in theirs:
            raise ValueError(f"--from-run {session.provenance['path']}: its training plant {theirs[file_digest(f)]} "
                             f"is the suite's test plant {Path(d).name}; a tracker is not scored on the plants "
                             "it learnt")
