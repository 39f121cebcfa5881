"""``minksort sweep``: one experiment per cell of a sweep file, and the table of their order effects."""

from __future__ import annotations

from pathlib import Path

from .experiment import add_engine_arguments, add_input_cache_arguments, input_cache_of


def register_cli(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run an experiment per cell of a sweep file (TOML) and tabulate the order effect",
        description="Runs the base experiment preset once per [[cell]] of SPEC, or per combination of its "
                    "[grid] of knobs (scene, sensor, detector, tracker options, seeds), into OUT/cells/<cell>/, "
                    "then writes OUT/sweep.csv (a row per cell x model x order), OUT/sweep.json and OUT/sweep.md "
                    "(sequential and random HOTA, the drop with a paired t-test, AssA, IDSW, DetRe, DetPr per "
                    "cell and model; a figure per swept knob). SPEC is checked whole before any cell runs. "
                    "Resumable cell by cell, on either engine.")
    p.add_argument("spec", metavar="SPEC.toml", help="sweep file (e.g. minksort/experiments/sweeps/*.toml)")
    p.add_argument("--out", required=True)
    p.add_argument("--only", action="append", metavar="CELL", help="run only this cell (repeatable)")
    p.add_argument("--workers", type=int, default=0, help="processes for track+eval (0: one per core)")
    p.add_argument("--no-share", action="store_true",
                   help="every cell renders, trains and detects itself (default: a cell takes the plants, "
                        "networks and detections of a finished cell whose configuration determines them alike)")
    add_engine_arguments(p)
    add_input_cache_arguments(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from ..experiments.engines import RayMissing
    from ..experiments.sweep import run_sweep

    cache = input_cache_of(args)
    try:
        rows = run_sweep(args.spec, args.out, workers=args.workers, progress=not args.no_progress,
                         only=args.only, engine=args.engine, ray_address=args.ray_address, share=not args.no_share,
                         input_cache=cache)
    except RayMissing as exc:  # the ray extra is missing: one clear line, as for bad input
        raise ValueError(str(exc)) from None
    print((Path(args.out) / "sweep.md").read_text() if rows else "no cells run")
    return 0
