"""The paper's experiments on synthetic plants, from one command.

``minksort experiment --preset paper|quick|occlusion|tiny --out DIR`` re-creates the protocol of
Rapado-Rincon et al. (2023) on simulated plants whose ground truth is exact. The run is the list
of stages :data:`.stages.PROTOCOL` (one module each, table in :mod:`.stages`), each handed the
run's :class:`~.context.RunContext` (configuration, seed, layout, engine, input cache) and the
:class:`~.stages.RunState` the stages before it filled in:

1. inputs      training and test plants (dataset format v1) under ``DIR/data/{train,test}``,
               their detections (the ``paper`` simulated detector, scores kept; ground-truth
               masks), one feature network per loss
2. embed       every detection's cloud with every network; each network's feature gate
3. sweep       appearance weight lambda per network on the *training* plants (selection), and
               the same sweep on the test plants (the paper's Figure 6)
4. tables      the run's tracker configurations (``--trackers``; the paper's by default) x
               orders x detector thresholds x subsets on the test plants; then ground-truth
               masks at reduced recall, leaf occlusion, feature diagnostics, the drawn tracks
5. report      ``DIR/results.md``, ``DIR/results.json``, ``DIR/figures/``

Every stage writes its outputs atomically and is skipped when they already exist, so an
interrupted run resumes where it stopped; ``DIR/stages.json`` records what each stage did. The
parallel units run on the run's one engine (:mod:`.engines`): this machine's processes, or Ray
tasks; either way the outputs are the same files, so a run resumes on either engine. Studies of
a finished run (``minksort analyse``, :mod:`minksort.studies`) are not part of it, but for the
optional ``baselines`` study (``--baselines``), run after results.json is written.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..io.atomic import atomic_write_text, remove_temporaries
from ..io.dataset import SequenceReader
from ..io.lock import output_lock
from . import report
from .config import ExperimentConfig
from .context import Cancelled, RunContext
from .engines import Engine, make_engine
from .shared_inputs import InputCache
from .stages import PROTOCOL, RunState, jsonable
from .stages.occlusion import mean_visible_fraction
from .stats import summarise

__all__ = ["Experiment", "mean_visible_fraction", "Cancelled"]


class Experiment:
    """One run of the protocol in ``out``; ``run()`` does every stage, resuming finished ones.

    ``workers``: 0 = one process per core (the jobs are independent, so results do not depend
    on it). ``engine``: a name (``local``, ``ray``: the run's own, closed when it ends) or an
    :class:`~.engines.Engine` of the caller's (a sweep shares one over its cells).
    ``input_cache``: an :class:`~.shared_inputs.InputCache` the run takes its plants, networks
    and detections from where it holds them, and gives its own to once finished."""

    def __init__(self, cfg: ExperimentConfig, out: "str | os.PathLike", seed: int = 0,
                 workers: int = 0, progress: bool = True, log: Callable[[str], None] = print,
                 engine: "str | Engine" = "local", ray_address: "str | None" = None,
                 input_cache: "InputCache | None" = None):
        self.cfg = cfg
        # plants, networks and detections of earlier runs with the same determining configuration
        self.input_cache = input_cache
        self.seed = int(seed)
        self.workers = int(workers) if int(workers) > 0 else (os.cpu_count() or 1)
        self._owns_engine = isinstance(engine, str)
        self.engine = make_engine(engine, workers, ray_address) if isinstance(engine, str) else engine
        self.out = Path(out)
        self.log = log
        self.ctx = RunContext(cfg, self.out, self.seed, engine=self.engine, log=log, progress=progress,
                              workers=self.workers)

    @property
    def layout(self):
        return self.ctx.layout

    @property
    def stages(self):
        return self.ctx.stages

    def check_config(self) -> None:
        """Refuse to resume a folder made with a different configuration or seed."""
        path = self.layout.config_path()
        mine = {"config": self.cfg.to_json(), "seed": self.seed}
        if path.exists():
            theirs = json.loads(path.read_text())
            # an option added to ExperimentConfig since that run counts as its default value
            defaults = json.loads(json.dumps(ExperimentConfig(name=self.cfg.name).to_json()))
            theirs["config"] = {**defaults, **theirs.get("config", {})}
            # the baselines study comes after every stage the folder holds and changes none of
            # them: a finished run may be resumed with it (or without it)
            ours = json.loads(json.dumps(mine))
            for c in (theirs["config"], ours["config"]):
                c.pop("baselines", None)
            if theirs != ours:
                raise ValueError(f"{self.out} holds an experiment with another configuration or seed "
                                 f"(see {path}); use a new --out folder")
        else:
            atomic_write_text(path, json.dumps(mine, indent=1))

    def close(self) -> None:
        """Stop the run's engine, if it is the run's own (``run`` does this when it ends)."""
        if self._owns_engine:
            self.engine.close()

    def run(self) -> dict:
        """Every stage; returns the results dict (also written to results.json)."""
        # the options (tracker names, ...) are checked before anything is written or computed
        self.cfg.check()
        self.out.mkdir(parents=True, exist_ok=True)
        # one run per folder: a second would compute the same stages from files this one rewrites
        with output_lock(self.out, is_file=False):
            # the lock is ours: temporaries in the folder are a killed run's, never a live one's
            remove_temporaries(self.out)
            self.ctx.cancel.clear()
            try:
                if self.input_cache is not None:
                    used = self.input_cache.fetch(self.out, self.cfg, self.seed)
                    if used:
                        self.log(f"[input cache] {', '.join(used)} from {self.input_cache.root}")
                results = self._run()
                if self.input_cache is not None:
                    self.input_cache.store(self.out, self.cfg, self.seed)
                if self.cfg.baselines:
                    from ..studies import run_study

                    run_study("baselines", self.ctx)
                return results
            finally:
                self.close()

    def _run(self) -> dict:
        t_start = time.perf_counter()
        self.check_config()
        state = RunState(results={"config": self.cfg.to_json(), "seed": self.seed})
        for stage in PROTOCOL:
            self.ctx.check_cancelled()
            stage.run(self.ctx, state)
        results = state.results
        results["test_mean_visible_fraction"] = float(np.mean(
            [mean_visible_fraction(SequenceReader(d)) for d in self.ctx.plant_dirs("test")]))
        results["summary"] = summarise(results, self.cfg)
        results["seconds"] = round(time.perf_counter() - t_start, 1)
        # results.json marks the run complete: the report it describes is written first
        report.write_report(self.out, results)
        atomic_write_text(self.layout.results_path(), json.dumps(jsonable(results), indent=1))
        return results
