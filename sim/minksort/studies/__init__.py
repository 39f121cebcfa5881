"""Studies: questions asked of a finished run, apart from the library and the protocol.

A study reads a run only through its layout and context (:class:`~minksort.experiments.context.
RunContext`: its configuration, seed, plants, detections, features, networks), tracks with
:func:`~minksort.experiments.evaluate.evaluate_trackers` (the protocol's one evaluation, on the
run's engine), chooses on the training plants with :mod:`minksort.experiments.choices`, and
writes only into the run folder (``RUN/<study>/``, :meth:`RunLayout.study_dir`). No study's
outcome is checked here: what a result means is for its reader (docs/results.md).

``minksort analyse NAME RUN`` runs one::

    baselines             fair baselines and the visibility-aware world model (RUN/baselines/)
    public-code           the public code's association rules on the run (RUN/public-code/)
    feature-retrieval     do hand-made features and the networks carry identity (RUN/feature-retrieval/)
    bench-statistics      views per tomato, boxes per image, identity of features... beside the paper's
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["STUDIES", "study_module", "run_study"]

#: study name -> module (each has ``add_arguments(parser)``, ``run(target, args, log) -> Path``)
STUDIES = {
    "baselines": "minksort.studies.baselines",
    "public-code": "minksort.studies.public_code",
    "feature-retrieval": "minksort.studies.feature_retrieval",
    "bench-statistics": "minksort.studies.bench_statistics",
}


def study_module(name: str) -> Any:
    if name not in STUDIES:
        raise ValueError(f"unknown study {name!r} (one of {', '.join(STUDIES)})")
    return importlib.import_module(STUDIES[name])


def run_study(name: str, ctx: Any, log=None, **options: Any) -> Any:
    """Study ``name`` on the run of ``ctx`` (a RunContext), as its stage of ``minksort
    experiment`` runs it: skipped (and recorded so) when its outputs are complete."""
    mod = study_module(name)
    return mod.run_stage(ctx, log=log or ctx.log, **options)
