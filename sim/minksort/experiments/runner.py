"""The paper's experiments on synthetic plants, from one command.

``minksort experiment --preset paper|quick|occlusion|tiny --out DIR`` re-creates the protocol of
Rapado-Rincon et al. (2023) on simulated plants whose ground truth is exact:

1. generate   training and test plants (dataset format v1) under ``DIR/data/{train,test}``
2. detect     every plant with the ``paper`` simulated detector (scores kept, thresholds applied
              later) and with ground-truth masks (for the recall experiment)
3. train      one feature network per loss on the training plants' ground-truth detections
4. embed      every detection's cloud with every model
5. sweep      appearance weight lambda per loss on the *training* plants (selection), and the
              same sweep reported on the test plants (the paper's Figure 6)
6. track+eval five seeded subsets of 80 % of the viewpoints x {sequential, random} order x
              models x detector thresholds; metrics TrackEval-combined over the test plants
7. report     ``DIR/results.md``, ``DIR/results.json``, ``DIR/figures/``

Every stage writes its outputs atomically and is skipped when they already exist, so an
interrupted run resumes where it stopped. ``DIR/stages.json`` records what each stage did.
The parallel units (a plant's generation, detection, a network's training, an embedding, the
track+eval jobs) run on an engine (:mod:`.engines`): this machine's processes, or Ray tasks;
either way the outputs are the same files, so a run resumes on either engine.

Statistics are in :mod:`.stats`, paths in :mod:`.layout`, resume bookkeeping in :mod:`.stages`,
tables and figures in :mod:`.report` (which reads only the run folder).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..evaluation import evaluate_sequences
from ..features import FeatureNet
from ..io.atomic import atomic_save_npy, atomic_write_text, file_digest, remove_temporaries
from ..io.dataset import SequenceReader
from ..io.detections import load_detections, save_detections, select_detections
from ..io.lock import output_lock
from ..io.mot import write_mot
from ..perception.detectors import GroundTruthDetector, SimulatedDetector
from ..perception.localise import detect_sequence
from ..perception.training import training_set
from ..pipeline.orders import frame_order
from ..pipeline.tracking import renumber_gt, track_sequence
from ..progress import progress_bar
from ..seeds import TRAIN_SEED_OFFSET, Protocol, protocol_rng, split_seed
from ..sim.generate import generate_dataset, generate_plant_job
from . import report
from .config import ExperimentConfig
from .engines import Engine, make_engine
from .layout import RunLayout
from .paper import model_name
from .stages import Stages, jsonable
from .stats import choose_lambdas, summarise

__all__ = ["Experiment", "mean_visible_fraction"]


class _Cancelled(Exception):
    """A stage of a concurrent chain stopped because the run was interrupted or another failed."""


class Experiment:
    """One run of the protocol in ``out``; ``run()`` does every stage, resuming finished ones."""

    def __init__(self, cfg: ExperimentConfig, out: str | os.PathLike, seed: int = 0,
                 workers: int = 0, progress: bool = True, log: Callable[[str], None] = print,
                 engine: "str | Engine" = "local", ray_address: str | None = None):
        self.cfg = cfg
        self.seed = int(seed)
        # 0 = one process per core: the track+eval jobs are independent, so results do not
        # depend on the number of workers
        self.workers = int(workers) if int(workers) > 0 else (os.cpu_count() or 1)
        # an engine given by name is this run's (closed when it ends); an Engine object is the
        # caller's (a sweep shares one over its cells)
        self._owns_engine = isinstance(engine, str)
        self.engine = make_engine(engine, workers, ray_address) if isinstance(engine, str) else engine
        self.out = Path(out)
        self.progress = progress
        self.log = log
        self.layout = RunLayout(self.out, cfg)
        self.stages = Stages(self.out, log)
        self.train_seed = self.seed + TRAIN_SEED_OFFSET  # training and test plants never share a seed
        self.test_seed = self.seed
        # set when the run is interrupted or a concurrent stage failed (see _concurrently)
        self._cancel = threading.Event()

    # -- paths (see .layout) -------------------------------------------------------------------
    def plant_dirs(self, split: str, density: float | None = None) -> list[Path]:
        return self.layout.plant_dirs(split, density)

    def load_dets(self, plant_dir: Path, detector: str) -> dict:
        return load_detections(self.layout.detections_path(plant_dir, detector))

    def check_config(self) -> None:
        """Refuse to resume a folder made with a different configuration."""
        path = self.out / "config.json"
        mine = {"config": self.cfg.to_json(), "seed": self.seed}
        if path.exists():
            theirs = json.loads(path.read_text())
            # an option added to ExperimentConfig since that run counts as its default value
            defaults = json.loads(json.dumps(ExperimentConfig(name=self.cfg.name).to_json()))
            theirs["config"] = {**defaults, **theirs.get("config", {})}
            # the baselines stage comes after every stage the folder holds and changes none of
            # them: a finished run may be resumed with it (or without it)
            ours = json.loads(json.dumps(mine))
            for c in (theirs["config"], ours["config"]):
                c.pop("baselines", None)
            if theirs != ours:
                raise ValueError(
                    f"{self.out} holds an experiment with another configuration or seed "
                    f"(see {path}); use a new --out folder"
                )
        else:
            atomic_write_text(path, json.dumps(mine, indent=1))

    # -- 1. generate -----------------------------------------------------------------------------
    def generate(self, split: str, density: float | None = None) -> None:
        dirs = self.plant_dirs(split, density)

        def complete() -> bool:
            for d in dirs:
                try:
                    if not SequenceReader(d).is_complete():
                        return False
                except (OSError, ValueError):
                    return False
            return True

        overrides = dict(self.cfg.sim_overrides)
        if density is not None:
            overrides[self.cfg.leaf_density_key] = density
        self.stages.run(
            f"generate:{self.layout.data_root(split, density).name}",
            complete(),
            lambda: generate_dataset(
                self.layout.data_root(split, density), preset=self.cfg.sim_preset,
                plants=len(dirs), seed=self.train_seed if split == "train" else self.test_seed,
                views=self.cfg.views, width=self.cfg.width, height=self.cfg.height,
                min_pixels=self.cfg.min_pixels, resume=True, overrides=overrides or None,
                progress=self.progress, workers=self.workers,
                # on the run's workers (kept for the run: no interpreter started per split),
                # beside the other splits' plants and detections (see prepare_inputs)
                run_plants=(functools.partial(self.engine.map, generate_plant_job, desc="generate",
                                              progress=self.progress)
                            if self.engine.remote or self.engine.parallel(len(dirs), 1) else None),
            ),
            detail=f"{len(dirs)} plants, {self.cfg.views[0]}x{self.cfg.views[1]} views",
        )

    # -- 2. detect -------------------------------------------------------------------------------
    def detect(self, plant_dirs: list[Path], detectors: Iterable[str]) -> None:
        jobs = [(d, det) for d in plant_dirs for det in detectors]
        todo = [(d, det) for d, det in jobs if not self.layout.detections_path(d, det).exists()]

        def run():
            if self.engine.parallel(len(todo), 2):
                # one file per job, written by the worker (atomically); the bytes depend only on
                # the job's seed, not on which process ran it
                args = [(self.cfg, self.out, self.seed, d, det) for d, det in todo]
                self.engine.map(_detect_job, args, desc="detect", progress=self.progress)
            else:
                for d, det in progress_bar(todo, desc="detect", enabled=self.progress):
                    self.detect_one(d, det)

        self.stages.run("detect", not todo, run, detail=f"{len(todo)} of {len(jobs)} files")

    def detect_one(self, d: Path, det: str) -> None:
        """Detections of one plant with one detector, written to their file."""
        threshold = min(self.cfg.thresholds) if self.cfg.thresholds else 0.5
        plant = int(d.name.split("-")[-1])
        # On test plants, ground-truth masks get the same pixel floor as gt.txt, so that
        # a tomato the ground truth leaves out is not scored as a false positive; the
        # training set keeps every masked tomato (exact labels, more views).
        floor = self.cfg.min_pixels if d.parent.name.startswith("test") else 1
        seed = split_seed(self.seed, d.parent.name, plant)
        spec = (GroundTruthDetector(min_pixels=floor) if det == "gt"
                else SimulatedDetector(det, seed=seed, **self.cfg.detector_overrides))
        dets = detect_sequence(d, detector=spec,
                               threshold=threshold if det == "paper" else 0.0,
                               seed=seed, **self.cfg.detect_options)
        save_detections(self.layout.detections_path(d, det), dets)

    def prepare_inputs(self, splits: Sequence[str], densities: Sequence[float],
                       test_detectors: Sequence[str]) -> None:
        """Stages 1-3: every split's plants, then their detections (training plants: ``paper``
        and ``gt``; test plants: ``test_detectors``; each occlusion level: ``paper``), and
        once the training plants' are there, the networks.

        With more than one worker these chains run at once, each waiting on its own jobs in
        the run's one pool of workers, so the test plants are generated and detected while the
        networks train (which alone keeps ~1.8 of 2 cores busy) and no core idles through the
        last plant or detection file of a split. The workers take jobs first come, first
        served, so the training plants' chain runs alone until it reaches the training, the
        longest stage, which would otherwise wait for every test plant. Every job's files
        depend only on its own arguments and a network's weights only on its training set, so
        the outputs are those of one stage after the other."""
        chains = [(split, None, ["paper", "gt"] if split == "train" else list(test_detectors))
                  for split in splits] + [("test", dens, ["paper"]) for dens in densities]
        training_started = threading.Event()
        concurrent = len(chains) > 1 and (self.engine.remote or self.engine.parallel(2, 2))
        if "train" not in splits or not concurrent:
            training_started.set()

        def chain(split: str, dens: float | None, detectors: list[str]) -> None:
            # (set only when the training chain got there: if it failed, the run is cancelled)
            while split != "train" and not training_started.wait(0.2):
                self._check_cancelled()
            self._check_cancelled()
            self.generate(split, dens)
            self._check_cancelled()
            self.detect(self.plant_dirs(split, dens), detectors)
            if split == "train":
                training_started.set()
                self._check_cancelled()
                self.train()

        if concurrent:
            self.engine.start()  # once, before the threads share it
            train_first = sorted(chains, key=lambda c: c[0] != "train")
            self._concurrently([functools.partial(chain, *c) for c in train_first])
        else:
            for c in chains:
                chain(*c)
        if "train" not in splits:
            self.train()  # no training plants (3D-SORT only): records the stage

    def _concurrently(self, fns: Sequence[Callable[[], Any]]) -> None:
        """Run ``fns`` in threads of their own and wait for all; the first failure is raised.

        An interrupt of the waiting thread (Ctrl-C: Python delivers it to the main thread only)
        asks the others to stop at their next check (a training epoch, a stage) and waits for
        them, so no thread goes on writing into the run folder after the run ended."""
        errors: list[BaseException | None] = [None] * len(fns)
        # waited on rather than Thread.join: a join that an interrupt breaks off can report
        # the thread as ended while it still runs
        ended = [threading.Event() for _ in fns]

        def target(k: int) -> None:
            try:
                fns[k]()
            except BaseException as e:  # noqa: BLE001 - handed to the waiting thread below
                errors[k] = e
                self._cancel.set()  # the others stop too: the run fails anyway
            finally:
                ended[k].set()

        for k in range(len(fns)):
            threading.Thread(target=target, args=(k,), daemon=True).start()
        try:
            for e in ended:
                while not e.wait(0.2):
                    pass
        except BaseException:
            self._cancel.set()
            for e in ended:
                e.wait()
            raise
        first = next((e for e in errors if e is not None and not isinstance(e, _Cancelled)), None)
        if first is None:
            first = next((e for e in errors if e is not None), None)
        if first is not None:
            raise first

    def _check_cancelled(self) -> None:
        if self._cancel.is_set():
            raise _Cancelled("the run was interrupted")

    # -- 3. train --------------------------------------------------------------------------------
    def training_set(self) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """Clouds, labels (one per tomato of each training plant) and centres, GT masks."""
        return training_set((p, self.load_dets(d, "gt")) for p, d in enumerate(self.plant_dirs("train")))

    def train(self) -> None:
        todo = [l for l in self.cfg.losses if not self.layout.model_path(l).exists()]

        def run():
            if self.engine.remote:
                # one task per network, each reserving whole cores (its Rust thread pool
                # spans them); each reads the training set from the run folder itself
                self.engine.map(_train_job, [(self.cfg, self.out, self.seed, loss) for loss in todo],
                                desc="train", progress=self.progress, num_cpus=self.engine.train_cpus)
                return
            data = self.training_data()

            def fit(k: int, loss: str) -> None:
                self.train_one(loss, data, position=k)

            # The networks train at once, one thread each (the GIL is released while training):
            # each step's parallel regions share the one Rust thread pool, which fills the
            # cores that a single training leaves idle between them (0.99-1.15x over one
            # after the other on a loaded 2-core machine, benches/bench_train.py: within the
            # noise there). Weights are bit-identical either way: a network's arithmetic does
            # not depend on what else runs.
            if len(todo) == 1:
                fit(0, todo[0])
            else:
                self._concurrently([functools.partial(fit, k, loss) for k, loss in enumerate(todo)])

        self.stages.run("train", not todo, run, detail=", ".join(todo) or "all models present")

    def training_data(self) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """:meth:`training_set`, refused when empty."""
        clouds, labels, centres = self.training_set()
        if len(clouds) == 0:
            raise ValueError("no ground-truth detections on the training plants")
        return clouds, labels, centres

    def train_one(self, loss: str, data: tuple, position: int = 0) -> None:
        """Train the network of ``loss`` on ``data`` (:meth:`training_data`), write its files."""
        clouds, labels, centres = data
        net = FeatureNet(seed=self.seed, **self.cfg.net_options)
        bar = progress_bar(total=self.cfg.epochs, desc=f"train {loss}", unit="epoch",
                           enabled=self.progress, position=position)

        def on_epoch(e: dict) -> None:
            self._check_cancelled()  # raised out of fit: an interrupted network is not saved
            post = {"loss": f"{e['train_loss']:.3f}", "acc": f"{100 * e['train_acc']:.1f}"}
            if e.get("val_acc") is not None:
                post["val_acc"] = f"{100 * e['val_acc']:.1f}"
            bar.set_postfix(post, refresh=False)
            bar.update(1)

        try:
            hist = net.fit(clouds, labels, loss=loss, epochs=self.cfg.epochs,
                           centres=centres, callback=on_epoch)
        finally:
            bar.close()
        path = self.layout.model_path(loss)
        path.parent.mkdir(parents=True, exist_ok=True)
        # history first: the model file's presence is what marks this loss as trained
        atomic_write_text(self.layout.history_path(loss), json.dumps(jsonable(hist), indent=1))
        net.save(str(path))

    # -- 4. embed --------------------------------------------------------------------------------
    def embed(self, plant_dirs: list[Path], detectors: Iterable[str]) -> None:
        jobs = [(d, det, loss) for d in plant_dirs for det in detectors for loss in self.cfg.losses]
        model_hash = {loss: file_digest(self.layout.model_path(loss)) for loss in self.cfg.losses}

        def current(job) -> bool:
            # features are valid only for the model (and detections) they were computed from
            path = self.layout.features_path(*job)
            side = path.with_suffix(".json")
            if not path.exists() or not side.exists():
                return False
            meta = json.loads(side.read_text())
            return (meta.get("model") == model_hash[job[2]]
                    and meta.get("detections") == file_digest(self.layout.detections_path(*job[:2])))

        todo = [j for j in jobs if not current(j)]

        def run():
            if self.engine.remote:
                self.engine.map(_embed_job, [(self.cfg, self.out, self.seed, d, det, loss, model_hash[loss])
                                             for d, det, loss in todo], desc="embed", progress=self.progress)
                return
            nets = {}
            for d, det, loss in progress_bar(todo, desc="embed", enabled=self.progress):
                if loss not in nets:
                    nets[loss] = FeatureNet.load(str(self.layout.model_path(loss)))
                self.embed_one(d, det, loss, nets[loss], model_hash[loss])

        self.stages.run("embed", not todo, run, detail=f"{len(todo)} of {len(jobs)} files")

    def embed_one(self, d: Path, det: str, loss: str, net: FeatureNet, model_hash: str) -> None:
        """Features of one plant's detections by the network of ``loss``, with their provenance."""
        dets = self.load_dets(d, det)
        if len(dets["clouds"]):
            feats = net.embed(dets["clouds"], centres=dets["mean"])
        else:
            feats = np.zeros((0, 1), np.float32)
        path = self.layout.features_path(d, det, loss)
        atomic_save_npy(path, np.asarray(feats, np.float32))
        atomic_write_text(path.with_suffix(".json"), json.dumps(
            {"model": model_hash, "detections": file_digest(self.layout.detections_path(d, det))}))

    def feature_gate(self, loss: str) -> float:
        return float(FeatureNet.load(str(self.layout.model_path(loss))).feature_gate)

    # -- 5/6. track + evaluate -------------------------------------------------------------------
    def plant_inputs(self, plant_dir: Path, detector: str, loss: str | None) -> "PlantInputs":
        """What tracking one plant reads (ground truth, detections, features), loaded once per
        process and reused by every run on that plant (the files do not change within a run:
        the stage fingerprints guarantee it)."""
        det_path = self.layout.detections_path(plant_dir, detector)
        feat_path = None if loss is None else self.layout.features_path(plant_dir, detector, loss)
        return _load_plant_inputs(Path(plant_dir), det_path, feat_path)

    def run_config(self, plant_dirs: list[Path], detector: str, loss: str | None, lam: float,
                   order: str, subset: int, threshold: float | None = None,
                   keep_recall: float = 1.0, gt_ignore_bins: Sequence[float] | None = None,
                   gates: dict | None = None, tracker_options: dict | None = None) -> dict:
        """Track every plant on one subset/order, evaluate TrackEval-combined over the plants.

        In memory: tracker rows and renumbered ground truth go to the evaluator as arrays (the
        same numbers a MOTChallenge file would hold; a file is written only where a user asks
        for one). Returns the combined metrics (and, with ``gt_ignore_bins``, metrics per
        visibility bin).
        """
        gates = gates or {}
        pairs, seq_lengths, vis_by_seq = [], [], []
        for p, d in enumerate(plant_dirs):
            inp = self.plant_inputs(d, detector, loss if (loss is not None and lam > 0) else None)
            dets, feats = inp.detections, inp.features
            keep = np.ones(len(dets["frame"]), bool)
            if threshold is not None:
                keep &= dets["score"] >= threshold
            if keep_recall < 1.0:
                rng = protocol_rng(self.seed, Protocol.RECALL, p, subset, int(round(keep_recall * 1000)))
                keep &= rng.random(len(keep)) < keep_recall
            dets_k = select_detections(dets, keep)
            feats_k = None if feats is None else feats[keep]
            processed = frame_order(inp.num_frames, order, self.seed, subset=subset,
                                    fraction=self.cfg.subset_fraction, plant=p)
            rows = track_sequence(
                dets_k, processed, appearance_weight=lam if feats_k is not None else 0.0,
                features=feats_k, feature_gate=gates.get(loss) if loss else None,
                **(tracker_options or {}),
            )
            gt = renumber_gt(inp.gt_rows, processed)
            pairs.append((gt.reshape(-1, 12) if gt.size else np.zeros((0, 12)),
                          rows.reshape(-1, 13) if rows.size else np.zeros((0, 13))))
            seq_lengths.append(len(processed))
            if gt_ignore_bins is not None:
                vis_by_seq.append(_gt_visibility(inp.visibility, gt, processed))
        result = {"combined": _clean_metrics(
            evaluate_sequences(pairs, seq_lengths=seq_lengths)["COMBINED"])}
        if gt_ignore_bins is not None:
            bins = {}
            for lo, hi in zip(gt_ignore_bins[:-1], gt_ignore_bins[1:]):
                masks = [~((v >= lo) & (v < hi)) for v in vis_by_seq]
                res = evaluate_sequences(pairs, seq_lengths=seq_lengths, gt_ignore=masks)
                bins[f"{lo:.2f}-{min(hi, 1.0):.2f}"] = _clean_metrics(res["COMBINED"])
            result["visibility_bins"] = bins
        return result

    def feature_diagnostics(self, plant_dirs: list[Path], loss: str, gate: float,
                            neighbour_radius: float = 0.1) -> dict:
        """Do the features carry identity on the test plants, and does the gate keep it?

        Over the ``paper`` detections that cover a ground-truth tomato, per plant:
        the share of detections whose nearest other detection in feature space (cosine) is the
        same tomato, overall and among detections closer than ``neighbour_radius`` in 3D (the
        neighbours position alone confuses); and the share of same-tomato nearest distances
        above the feature gate (true matches the gate would forbid).
        """
        hits = near_hits = near_total = total = rejected = 0
        same_min = []
        for d in plant_dirs:
            dets = self.load_dets(d, "paper")
            feats = np.load(self.layout.features_path(d, "paper", loss))
            ok = dets["gt_id"] > 0
            f, ids, pos = feats[ok], dets["gt_id"][ok], dets["mean"][ok]
            if len(f) < 2:
                continue
            dist = 1.0 - f @ f.T
            np.fill_diagonal(dist, np.inf)
            nearest = np.argmin(dist, axis=1)
            hits += int(np.sum(ids[nearest] == ids))
            total += len(f)
            same = ids[:, None] == ids[None, :]
            np.fill_diagonal(same, False)
            has_same = same.any(axis=1)
            dmin_same = np.where(same, dist, np.inf).min(axis=1)[has_same]
            same_min.append(dmin_same)
            rejected += int(np.sum(dmin_same > gate))
            close = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2) < neighbour_radius
            np.fill_diagonal(close, False)
            for i in np.flatnonzero((close & ~same).any(axis=1)):
                cand = np.flatnonzero(close[i])
                near_total += 1
                near_hits += int(ids[cand[np.argmin(dist[i, cand])]] == ids[i])
        sm = np.concatenate(same_min) if same_min else np.zeros(0)
        return {
            "detections": total,
            "nearest_is_same_tomato": hits / total if total else float("nan"),
            "nearest_within_radius_is_same_tomato": (near_hits / near_total if near_total
                                                     else float("nan")),
            "detections_with_other_tomato_within_radius": near_total,
            "neighbour_radius_m": neighbour_radius,
            "same_tomato_min_distance_median": float(np.median(sm)) if sm.size else float("nan"),
            "same_tomato_min_distance_q95": float(np.quantile(sm, 0.95)) if sm.size else float("nan"),
            "feature_gate": gate,
            "true_matches_over_gate": rejected / sm.size if sm.size else float("nan"),
        }

    #: fewer jobs than this run in this process: starting workers (a fresh interpreter each,
    #: then loading the plants) costs more than ~40 jobs of 30-60 ms (benches/bench_protocol.py)
    MIN_PARALLEL_JOBS = 64

    def run_configs(self, jobs: list[dict], desc: str) -> list[dict]:
        """``run_config(**job)`` for every job, in order; on the engine's workers.

        Jobs are independent (each reads its inputs from the run folder), so results do not
        depend on the number of workers or where they run. The worker processes live as long
        as the run (one pool for every stage), and each loads a plant's inputs once and keeps them.
        """
        if not self.engine.parallel(len(jobs), self.MIN_PARALLEL_JOBS):
            return [self.run_config(**job) for job in progress_bar(jobs, desc=desc, enabled=self.progress)]
        # jobs are ~10-50 ms: hand them out in chunks so that the pool's round trips stay small
        chunk = max(1, len(jobs) // (8 * self.engine.slots))
        return self.engine.map(_run_config_job, [(self.cfg, self.out, self.seed, job) for job in jobs],
                               desc=desc, progress=self.progress, chunksize=chunk)

    def close(self) -> None:
        """Stop the run's engine, if it is the run's own (``run`` does this when it ends)."""
        if self._owns_engine:
            self.engine.close()

    def run(self) -> dict:
        """Every stage; returns the results dict (also written to results.json)."""
        self.out.mkdir(parents=True, exist_ok=True)
        # one run per folder: a second would compute the same stages from files this one rewrites
        with output_lock(self.out, is_file=False):
            # the lock is ours: temporaries in the folder are a killed run's, never a live one's
            remove_temporaries(self.out)
            self._cancel.clear()
            try:
                results = self._run()
                if self.cfg.baselines:
                    self.baselines()
                return results
            finally:
                self.close()

    def baselines(self) -> None:
        """The fair baselines and visibility configurations on the finished run
        (:mod:`.baselines`), written to DIR/baselines/ (``baselines.json`` last)."""
        from . import baselines as bl

        done = (self.out / "baselines" / "baselines.json").exists()

        def run() -> None:
            with output_lock(self.out / "baselines", "experiments.baselines", is_file=False):
                res = bl.Baselines(self.out, log=self.log).measure()
                bl.write_outputs(self.out, res)
            g = res["goal"]
            self.log(f"[baselines] combination vs {bl.REFERENCE}: random {g['random']['HOTA_diff']:+.2f} HOTA, "
                     f"sequential {g['sequential']['HOTA_diff']:+.2f} (DIR/baselines/baselines.md)")

        (self.out / "baselines").mkdir(parents=True, exist_ok=True)
        self.stages.run("baselines", done, run, detail="" if not done else "present")

    def _run(self) -> dict:
        cfg = self.cfg
        t_start = time.perf_counter()
        self.out.mkdir(parents=True, exist_ok=True)
        self.check_config()
        # the training plants feed the feature networks only: 3D-SORT alone needs none
        need_train = bool(cfg.losses)
        densities = list(cfg.leaf_densities)
        train_dirs = self.plant_dirs("train") if need_train else []
        test_dirs = self.plant_dirs("test")
        occl_dirs = {dens: self.plant_dirs("test", dens) for dens in densities}
        test_detectors = ["paper"] + (["gt"] if cfg.gt_experiment else [])
        self.prepare_inputs((["train"] if need_train else []) + ["test"], densities, test_detectors)
        self.embed(train_dirs, ["paper"])
        self.embed(test_dirs, test_detectors)
        for ds in occl_dirs.values():
            self.embed(ds, ["paper"])
        gates = {loss: self.feature_gate(loss) for loss in cfg.losses}

        results_path = self.out / "results.json"
        results: dict[str, Any] = {"config": cfg.to_json(), "seed": self.seed,
                                   "feature_gates": gates}
        subsets = range(cfg.subsets)
        thr = cfg.main_threshold

        def sweep(dirs, name):
            combos = [(loss, lam, order, s) for loss in cfg.losses for lam in cfg.lambdas
                      for order in cfg.orders for s in subsets]
            res = self.run_configs(
                [dict(plant_dirs=dirs, detector="paper", loss=loss, lam=lam, order=order,
                      subset=s, threshold=thr, gates=gates, tracker_options=cfg.tracker_options)
                 for loss, lam, order, s in combos],
                name)
            return [{"loss": loss, "lambda": lam, "order": order, "subset": s,
                     "metrics": r["combined"]} for (loss, lam, order, s), r in zip(combos, res)]

        # what every tracking stage below reads; a change re-runs them instead of resuming
        inputs_fp = self.stages.fingerprint({"gates": gates})

        # 5. lambda selection on the training plants (never on test plants)
        results["lambda_sweep_train"] = self.stages.cached(
            "sweep:train", lambda: sweep(train_dirs, "lambda sweep (train)"), inputs_fp)
        chosen = choose_lambdas(results["lambda_sweep_train"], cfg.losses, cfg.lambdas)
        results["chosen_lambda"] = chosen
        if cfg.test_sweep:
            results["lambda_sweep_test"] = self.stages.cached(
                "sweep:test", lambda: sweep(test_dirs, "lambda sweep (test)"), inputs_fp)
        chosen_fp = hashlib.sha256(
            (inputs_fp + json.dumps(chosen, sort_keys=True)).encode()).hexdigest()

        # 6. the main tables: models x orders x thresholds x subsets on the test plants
        models = [None] + list(cfg.losses)

        def lam_of(m):
            return 0.0 if m is None else chosen[m]

        def main_runs():
            combos = [(m, order, t, s) for m in models for order in cfg.orders
                      for t in cfg.thresholds for s in subsets]
            res = self.run_configs(
                [dict(plant_dirs=test_dirs, detector="paper", loss=m, lam=lam_of(m),
                      order=order, subset=s, threshold=t, gates=gates,
                      tracker_options=cfg.tracker_options)
                 for m, order, t, s in combos], "track+eval")
            return [{"model": model_name(m), "loss": m, "lambda": lam_of(m), "order": order,
                     "threshold": t, "subset": s, "metrics": r["combined"]}
                    for (m, order, t, s), r in zip(combos, res)]

        results["runs"] = self.stages.cached("track+eval", main_runs, chosen_fp)

        if cfg.gt_experiment:
            def gt_runs():
                combos = [(m, order, rec, s) for m in models for order in cfg.orders
                          for rec in cfg.gt_recalls for s in subsets]
                res = self.run_configs(
                    [dict(plant_dirs=test_dirs, detector="gt", loss=m, lam=lam_of(m),
                          order=order, subset=s, threshold=None, keep_recall=rec, gates=gates,
                          tracker_options=cfg.tracker_options)
                     for m, order, rec, s in combos], "gt masks")
                return [{"model": model_name(m), "loss": m, "lambda": lam_of(m),
                         "order": order, "recall": rec, "subset": s, "metrics": r["combined"]}
                        for (m, order, rec, s), r in zip(combos, res)]

            results["gt_runs"] = self.stages.cached("gt-masks", gt_runs, chosen_fp)

        if densities:
            def occl_runs():
                occl_models = [None] + list(cfg.losses[:1])
                combos = [(dens, m, order, s) for dens in densities for m in occl_models
                          for order in cfg.orders for s in subsets]
                res = self.run_configs(
                    [dict(plant_dirs=occl_dirs[dens], detector="paper", loss=m, lam=lam_of(m),
                          order=order, subset=s, threshold=thr,
                          gt_ignore_bins=list(cfg.visibility_bins), gates=gates,
                          tracker_options=cfg.tracker_options)
                     for dens, m, order, s in combos], "occlusion")
                vis = {dens: float(np.mean([mean_visible_fraction(SequenceReader(d))
                                            for d in occl_dirs[dens]])) for dens in densities}
                return [{"leaf_density": dens, "mean_visible_fraction": vis[dens],
                         "model": model_name(m), "loss": m, "lambda": lam_of(m), "order": order,
                         "subset": s, "metrics": r["combined"],
                         "visibility_bins": r["visibility_bins"]}
                        for (dens, m, order, s), r in zip(combos, res)]

            results["occlusion_runs"] = self.stages.cached("occlusion", occl_runs, chosen_fp)

        if cfg.losses:
            results["feature_diagnostics"] = self.stages.cached(
                "feature-diagnostics",
                lambda: {loss: self.feature_diagnostics(test_dirs, loss, gates[loss])
                         for loss in cfg.losses}, inputs_fp)

        self.stages.cached("test-frame-tracks", lambda: self.write_test_frame_tracks(results),
                           chosen_fp)
        results["test_mean_visible_fraction"] = float(np.mean([mean_visible_fraction(SequenceReader(d))
                                                               for d in test_dirs]))
        results["summary"] = summarise(results, cfg)
        results["seconds"] = round(time.perf_counter() - t_start, 1)
        # results.json marks the run complete: the report it describes is written first
        report.write_report(self.out, results)
        atomic_write_text(results_path, json.dumps(jsonable(results), indent=1))
        return results

    def write_test_frame_tracks(self, results: dict) -> str:
        """The first test plant tracked in path order by the first MinkSORT model (3D-SORT if
        none), written for the report's drawing of one frame."""
        plant_dir = self.plant_dirs("test")[0]
        dets = self.load_dets(plant_dir, "paper")
        keep = dets["score"] >= self.cfg.main_threshold
        dets = select_detections(dets, keep)
        loss = self.cfg.losses[0] if self.cfg.losses else None
        feats, lam = None, 0.0
        if loss is not None:
            feats = np.load(self.layout.features_path(plant_dir, "paper", loss))[keep]
            lam = results["chosen_lambda"][loss]
        rows = track_sequence(dets, frame_order(SequenceReader(plant_dir).num_frames),
                              appearance_weight=lam, features=feats,
                              feature_gate=results["feature_gates"].get(loss) if loss else None,
                              **self.cfg.tracker_options)
        path = self.layout.test_frame_tracks()
        path.parent.mkdir(parents=True, exist_ok=True)
        write_mot(path, rows)
        return str(path.relative_to(self.out))


def _detect_job(args: tuple) -> None:
    """Worker-process entry of :meth:`Experiment.detect`: ``(cfg, out, seed, plant_dir, detector)``."""
    cfg, out, seed, d, det = args
    Experiment(cfg, out, seed=seed, workers=1, progress=False, log=lambda _: None).detect_one(d, det)


def _train_job(args: tuple) -> None:
    """Remote entry of :meth:`Experiment.train`: ``(cfg, out, seed, loss)``."""
    cfg, out, seed, loss = args
    exp = Experiment(cfg, out, seed=seed, workers=1, progress=False, log=lambda _: None)
    exp.train_one(loss, exp.training_data())


def _embed_job(args: tuple) -> None:
    """Remote entry of :meth:`Experiment.embed`: ``(cfg, out, seed, plant_dir, detector, loss, model_hash)``."""
    cfg, out, seed, d, det, loss, model_hash = args
    exp = Experiment(cfg, out, seed=seed, workers=1, progress=False, log=lambda _: None)
    exp.embed_one(d, det, loss, FeatureNet.load(str(exp.layout.model_path(loss))), model_hash)


def _run_config_job(args: tuple) -> dict:
    """Worker-process entry of :meth:`Experiment.run_configs`: ``(cfg, out, seed, job)``."""
    cfg, out, seed, job = args
    exp = Experiment(cfg, out, seed=seed, workers=1, progress=False, log=lambda _: None)
    return exp.run_config(**job)


def mean_visible_fraction(reader) -> float:
    objs = reader.gt_objects() or {}
    vis = [v["visible_fraction"] for v in objs.get("visibility", [])]
    return float(np.mean(vis)) if vis else float("nan")


def _gt_visibility(lookup: dict, gt_rows_renumbered: np.ndarray, frame_order: list[int]) -> np.ndarray:
    """Visible fraction of each renumbered GT row; ``lookup``: (frame, id) -> visible fraction."""
    out = np.empty(len(gt_rows_renumbered))
    for i, row in enumerate(gt_rows_renumbered):
        orig = frame_order[int(row[0]) - 1]
        out[i] = lookup.get((orig, int(row[1])), 1.0)
    return out


@dataclass
class PlantInputs:
    """One plant's tracking inputs, as loaded from the run folder."""

    num_frames: int
    gt_rows: np.ndarray
    visibility: dict          # (frame, id) -> visible fraction (gt_objects.json)
    detections: dict
    features: np.ndarray | None


def _file_key(path: Path) -> tuple:
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=64)
def _load_cached(seq_key: tuple, det_key: tuple, feat_key: tuple | None) -> PlantInputs:
    reader = SequenceReader(Path(seq_key[0]).parent)
    objs = reader.gt_objects() or {}
    vis = {(int(v["frame"]), int(v["id"])): float(v["visible_fraction"]) for v in objs.get("visibility", [])}
    dets = load_detections(det_key[0])
    feats = None
    if feat_key is not None:
        feats = np.load(feat_key[0])
        if len(feats) != len(dets["frame"]):
            raise ValueError(f"{feat_key[0]} does not match its detections; delete it to re-embed")
    return PlantInputs(reader.num_frames, reader.gt_rows(), vis, dets, feats)


def _load_plant_inputs(plant_dir: Path, det_path: Path, feat_path: Path | None) -> PlantInputs:
    # keyed by path, mtime and size: a file replaced since (a resumed run re-embedding) is reloaded
    return _load_cached(_file_key(plant_dir / "sequence.json"), _file_key(det_path),
                        None if feat_path is None else _file_key(feat_path))


def _clean_metrics(m: dict) -> dict:
    return {k: v for k, v in m.items() if not isinstance(v, (list, tuple, np.ndarray))}
