"""``minksort calibrate``: the bench fitted to the paper's sequential statistics, then the held-out prediction."""

from __future__ import annotations

from pathlib import Path

from .experiment import add_engine_arguments


def register_cli(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="fit the bench to the paper's sequential statistics on selection plants; "
                          "--predict: random order once, frozen, on the test plants",
        description="Searches each mechanism set of SPEC (a calibration file, e.g. "
                    "minksort/experiments/calibration/bench-v1.toml) within its parameters' ranges on "
                    "selection plants, against the sequential-order and detection targets only, into "
                    "DIR/search/; writes DIR/calibration.{json,md} and DIR/chosen/<set>.json. With --predict "
                    "(after the search), runs every chosen bench frozen on the prediction protocol, both "
                    "orders, and writes DIR/prediction.{json,md} with intervals bootstrapped over plants "
                    "beside the held-out values (docs/calibration.md). Resumable candidate by candidate.")
    p.add_argument("spec", metavar="SPEC.toml", help="calibration file")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--predict", action="store_true",
                   help="run the held-out prediction of a finished search in DIR")
    p.add_argument("--search-record", metavar="FILE",
                   help="with --predict: the search record to predict from instead of DIR/calibration.json "
                        "(e.g. the checked-in minksort/experiments/calibration/bench-v1.result.json)")
    p.add_argument("--draws", type=int, default=200, help="bootstrap draws of the test plants (--predict)")
    p.add_argument("--workers", type=int, default=0, help="processes (0: one per core)")
    add_engine_arguments(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from ..experiments.calibrate import run_calibration
    from ..experiments.engines import RayMissing
    from ..experiments.prediction import run_prediction

    if args.search_record and not args.predict:
        raise ValueError("--search-record is only read by --predict")
    if args.draws < 1:
        raise ValueError(f"--draws must be at least 1, got {args.draws}")
    kw = dict(engine=args.engine, workers=args.workers, progress=not args.no_progress, ray_address=args.ray_address)
    try:
        if args.predict:
            run_prediction(args.spec, args.out, draws=args.draws, search_record=args.search_record, **kw)
            print((Path(args.out) / "prediction.md").read_text())
        else:
            run_calibration(args.spec, args.out, **kw)
            print((Path(args.out) / "calibration.md").read_text())
    except RayMissing as exc:
        raise ValueError(str(exc)) from None
    return 0
