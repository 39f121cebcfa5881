"""``minksort view``: a run into rerun (frames, detections, world model, ground truth, errors)."""

from __future__ import annotations

import time


def _cmd_view(args) -> int:
    from ..pipeline.orders import SUBSET_FRACTION
    from ..viewer import require_rerun
    from ..viewer.log import load_run, log_run

    try:
        require_rerun()
    except ImportError as exc:
        raise ValueError(str(exc)) from None
    out = args.out or (None if (args.spawn or args.serve) else "run.rrd")
    run = load_run(args.dataset, detections=args.detections, tracks=args.tracks, world=args.world,
                   order=args.order, seed=args.seed, subset=args.subset,
                   fraction=SUBSET_FRACTION if args.subset_fraction is None else args.subset_fraction,
                   plant=args.plant, threshold=args.threshold, features=args.features,
                   appearance_weight=args.appearance_weight)
    s = log_run(run, out=out, spawn=args.spawn, serve=args.serve, images=not args.no_images,
                plant=not args.no_plant)
    where = s.get("path") or s.get("url") or "the native viewer"
    msg = f"{s['steps']} steps, {s['detections']} detections"
    if s.get("objects_last") is not None:
        msg += f", {s['objects_last']} objects"
    if run.tracker_rows is not None and run.gt_rows is not None:
        msg += f"; {s['id_switches']} ID switches, {s['false_positives']} FP, {s['missed']} missed"
    if s.get("plant_fruits") is not None:
        msg += f"; plant with {s['plant_fruits']} fruits"
    print(f"{msg} -> {where}")
    if args.serve:
        print("serving; Ctrl-C ends it")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return 0


def register_cli(subparsers) -> None:
    from ..pipeline.orders import ORDERS, SUBSET_FRACTION

    p = subparsers.add_parser(
        "view", help="log a run into rerun: frames, detections, world model, ground truth, errors",
        description="Logs one sequence's run on a timeline (step = processing order, frame = dataset "
                    "frame): camera pose and pinhole, RGB, depth, instance masks; detections (boxes, "
                    "centres, covariance ellipsoids) coloured by track id; the world model after each "
                    "step (the tracker replayed over --detections); ground truth; ID switches, false "
                    "positives and misses as `minksort eval` counts them; the plant's meshes for "
                    "synthetic sequences. Needs the extra 'viewer' (pip install 'minksort[viewer]').")
    p.add_argument("--dataset", required=True, metavar="SEQ_DIR")
    p.add_argument("--detections", default=None, metavar="FILE",
                   help="output of `minksort detect`: the tracker is replayed over it (world model per step)")
    p.add_argument("--tracks", default=None, metavar="TRACKS.txt",
                   help="output of `minksort track`: with --detections its ids must be the replay's "
                        "(same options), alone its boxes and centres are drawn")
    p.add_argument("--world", default=None, metavar="WORLD.json",
                   help="a final world model (minksort-world/1 JSON, `track --world-out`), drawn static")
    p.add_argument("--order", choices=ORDERS, default="sequential")
    p.add_argument("--seed", type=int, default=0, help="seed of the random order / subset (as `track`)")
    p.add_argument("--subset", type=int, default=None, metavar="K", help="the experiments' subset K (as `track`)")
    p.add_argument("--subset-fraction", type=float, default=None, metavar="F",
                   help=f"share of the viewpoints in a subset (default {SUBSET_FRACTION})")
    p.add_argument("--plant", type=int, default=None, metavar="P", help="plant index of the subset (as `track`)")
    p.add_argument("--threshold", type=float, default=None, help="further score threshold (as `track`)")
    p.add_argument("--features", default=None, metavar="MODEL", help="FeatureNet checkpoint (as `track`)")
    p.add_argument("--appearance-weight", type=float, default=0.0, metavar="L", help="lambda (as `track`)")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--out", default=None, metavar="RUN.rrd", help="write an .rrd file (default: run.rrd)")
    sink.add_argument("--spawn", action="store_true", help="open rerun's native viewer")
    sink.add_argument("--serve", action="store_true", help="serve the web viewer (prints its URL)")
    p.add_argument("--no-images", action="store_true", help="no RGB / depth / mask images (a small file)")
    p.add_argument("--no-plant", action="store_true", help="no plant meshes")
    p.set_defaults(func=_cmd_view)
