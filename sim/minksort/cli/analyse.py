"""``minksort analyse NAME RUN``: a study of a finished run (:mod:`minksort.studies`)."""

from __future__ import annotations

import argparse
from pathlib import Path

# the studies and their one-line help (each study's module adds its own options)
_STUDIES = {
    "baselines": "fair baselines (tuned 3D-SORT, colour histograms) and the visibility-aware world model, "
                 "chosen on the training plants (RUN/baselines/)",
    "public-code": "the public code's association rules (tentative objects, soft gate) on the run (RUN/public-code/)",
    "feature-retrieval": "nearest-neighbour retrieval of hand-made features and the networks (RUN/feature-retrieval/)",
    "bench-statistics": "how much of each tomato the bench shows and how alike its tomatoes are, beside the "
                        "paper's data (RUN/bench-statistics/)",
}


def register_cli(subparsers) -> None:
    p = subparsers.add_parser(
        "analyse",
        help="a study of a finished experiment run (writes into the run's folder)",
        description="Questions asked of a finished `minksort experiment` folder: each reads the run "
                    "through its layout and writes only into RUN/<study>/.",
    )
    sub = p.add_subparsers(dest="study", metavar="NAME", required=True)
    for name, text in _STUDIES.items():
        q = sub.add_parser(name, help=text, description=text,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        q.add_argument("run", metavar="RUN", help="the finished experiment folder")
        q.add_argument("--workers", type=int, default=0,
                       help="parallel processes for the tracking jobs (default 0: one per core; "
                            "results do not depend on it)")
        q.set_defaults(func=_cli)
        _study_arguments(name, q)


def _study_arguments(name: str, q) -> None:
    # each study's own options (imports the study's module only, not the others)
    from ..studies import study_module

    study_module(name).add_arguments(q)


def _cli(args) -> int:
    from ..studies import study_module

    mod = study_module(args.study)
    target = Path(args.run)
    from ..experiments.context import RunContext
    from ..experiments.engines import make_engine

    engine = make_engine("local", args.workers)
    try:
        ctx = RunContext.open(target, engine=engine, progress=True)
        ctx.results()  # a finished run, or a clear error before anything is computed
        out = mod.run(ctx, args)
    finally:
        engine.close()
    print(f"wrote {out}")
    return 0
