"""``minksort experiment``: the paper's protocol on synthetic plants, resumable."""

from __future__ import annotations

from pathlib import Path

from ..experiments.config import EXPERIMENT_PRESETS, get_preset


def add_input_cache_arguments(p) -> None:
    """``--input-cache`` and ``--input-cache-max-gb`` (shared with ``minksort sweep``)."""
    p.add_argument("--input-cache", metavar="DIR", default=None,
                   help="a folder of finished runs' plants, networks and detections by the configuration "
                        "that determines them: the run takes what matches and adds its own when finished "
                        "(default $MINKSORT_INPUT_CACHE; unset: none). minksort cache list/trim/clear")
    p.add_argument("--input-cache-max-gb", type=float, default=None, metavar="GB",
                   help="with --input-cache: after adding, remove the least recently used entries "
                        "beyond this size")


def input_cache_of(args):
    """The :class:`~minksort.experiments.shared_inputs.InputCache` the arguments name, or None."""
    import os

    from ..experiments.shared_inputs import INPUT_CACHE_ENV, InputCache

    root = args.input_cache or os.environ.get(INPUT_CACHE_ENV) or None
    if args.input_cache_max_gb is not None and args.input_cache_max_gb < 0:
        raise ValueError(f"--input-cache-max-gb must be >= 0, got {args.input_cache_max_gb:g}")
    if root is None:
        if args.input_cache_max_gb is not None:
            raise ValueError("--input-cache-max-gb needs --input-cache (or $MINKSORT_INPUT_CACHE)")
        return None
    limit = None if args.input_cache_max_gb is None else int(args.input_cache_max_gb * 1e9)
    return InputCache(root, max_bytes=limit)


def add_engine_arguments(p) -> None:
    """``--engine`` and ``--ray-address`` (shared with ``minksort sweep``)."""
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="where the stages' jobs run: this machine's processes (default) or Ray tasks "
                        "(pip install 'minksort[ray]'; docs/distributed.md); same results either way, "
                        "and a run started on one resumes on the other")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="with --engine ray: 'auto' or HOST:PORT joins a running cluster (ray start "
                        "--head); default: start a local Ray with --workers CPUs (0: every core)")


def register_cli(subparsers) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="run the paper's experiments on synthetic plants (resumable)",
        description="The paper's protocol on simulated plants: generate, detect, train, embed, "
                    "lambda sweeps, tracking in sequential and random order, report.",
    )
    p.add_argument("--preset", default="paper", choices=sorted(EXPERIMENT_PRESETS))
    p.add_argument("--out", required=True, help="output folder (resumed if it exists)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0,
                   help="parallel processes for the track+eval runs (default 0: one per core; "
                        "results do not depend on it)")
    p.add_argument("--epochs", type=int, default=None, help="override the preset's epochs")
    p.add_argument("--patience", type=int, default=None,
                   help="early stopping of the networks: epochs without a better validation loss "
                        "(default: the preset's, 0 = off)")
    p.add_argument("--baselines", action="store_true",
                   help="after the main tables, the fair baselines and visibility configurations "
                        "(tuned 3D-SORT, colour histogram, frustum/occlusion, their combination; "
                        "chosen on the training plants) in OUT/baselines/; a finished run resumes "
                        "with it")
    p.add_argument("--trackers", default=None, metavar="NAME,...",
                   help="the tracker configurations of the tables, comma-separated (default: the "
                        "preset's, 3D-SORT and MinkSORT per network): 3d-sort, 3d-sort-tuned, "
                        "colour-histogram, colour-shape-histogram, minksort-<loss>, each optionally "
                        "+frustum or +occlusion, then +tentative, +soft-gate or +public-code "
                        "(minksort.trackers)")
    add_engine_arguments(p)
    add_input_cache_arguments(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from ..experiments import report
    from ..experiments.engines import RayMissing
    from ..experiments.runner import Experiment

    overrides: dict = {} if args.epochs is None else {"epochs": args.epochs}
    if args.patience is not None:
        overrides["patience"] = args.patience
    if args.baselines:
        overrides["baselines"] = True
    if args.trackers is not None:
        names = tuple(n.strip() for n in args.trackers.split(",") if n.strip())
        if not names:
            raise ValueError("--trackers: name at least one tracker configuration")
        overrides["trackers"] = names
    cfg = get_preset(args.preset, **overrides)
    cfg.check()  # an unknown tracker name, a bad option: an error before the run folder is touched
    cache = input_cache_of(args)
    try:
        exp = Experiment(cfg, args.out, seed=args.seed, workers=args.workers,
                         progress=not args.no_progress, engine=args.engine, ray_address=args.ray_address,
                         input_cache=cache)
    except RayMissing as exc:  # the ray extra is missing: one clear line, as for bad input
        raise ValueError(str(exc)) from None
    results = exp.run()
    print(report.main_table_markdown(results, cfg))
    print(f"\nwrote {Path(args.out) / 'results.md'} and results.json "
          f"({results['seconds']:.0f} s)")
    return 0
