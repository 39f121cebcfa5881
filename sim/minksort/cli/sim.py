"""``minksort sim generate``, ``sim preview``, ``sim export-mesh`` and ``sim export-scene``."""

from __future__ import annotations

import argparse
import json
import os
import sys

__all__ = ["register_cli", "parse_views", "parse_override"]


def parse_views(text: str) -> tuple[int, int]:
    """'10x10' -> (10, 10) (heights x angles)."""
    try:
        h, a = text.lower().split("x")
        h, a = int(h), int(a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--views must look like HxV (e.g. 10x10), got {text!r}") from None
    if h < 1 or a < 1:
        raise argparse.ArgumentTypeError(f"--views needs at least 1x1, got {text!r}")
    return h, a


def parse_override(text: str) -> tuple[str, object]:
    """'plant.leaf_density=1.5' -> ('plant.leaf_density', 1.5); the value is TOML/JSON-like."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--set needs KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    raw = raw.strip()
    low = raw.lower()
    if low in ("true", "false"):
        return key.strip(), low == "true"
    try:
        return key.strip(), json.loads(raw)
    except json.JSONDecodeError:
        return key.strip(), raw


def _cmd_generate(args) -> int:
    from ..sim.generate import generate_dataset  # MuJoCo only where a command renders

    overrides = dict(args.set or [])
    summaries = generate_dataset(
        args.out, preset=args.preset, plants=args.plants, seed=args.seed, views=args.views,
        width=args.width, height=args.height, min_pixels=args.min_pixels, resume=args.resume,
        overwrite=args.overwrite, clean_depth=args.clean_depth, overrides=overrides,
        plant_model=args.plant_model, progress=not args.no_progress,
        workers=args.workers or (os.cpu_count() or 1),
    )
    print(f"{'plant':<12} {'tomatoes':>8} {'seen':>5} {'views':>9} {'gt rows':>8} {'mean vis':>8} {'s/view':>7}")
    for s in summaries:
        spv = "kept" if s.get("skipped") else (f"{s['seconds_per_view']:.3f}" if s["seconds_per_view"] else "-")
        print(f"{os.path.basename(s['dir']):<12} {s['tomatoes']:>8} {s['tomatoes_seen']:>5} "
              f"{s['views_reached']:>4}/{s['views_total']:<4} {s['gt_rows']:>8} {s['mean_visible_fraction']:>8.3f} {spv:>7}")
        if s["unreachable"]:
            print(f"  unreachable viewpoints (skipped): {s['unreachable']}")
    return 0


def _cmd_preview(args) -> int:
    from ..sim.preview import preview

    info = preview(args.out, preset=args.preset, seed=args.seed, plant=args.plant, views=args.views,
                   width=args.width, height=args.height, overrides=dict(args.set or []))
    print(f"wrote {info['path']}: {info['tomatoes']} tomatoes, {info['reached']}/{info['viewpoints']} viewpoints reachable"
          + (f", unreachable {info['unreachable']}" if info["unreachable"] else ""))
    return 0


def _cmd_export_mesh(args) -> int:
    from ..sim.export import export_mesh

    info = export_mesh(args.out, preset=args.preset, seed=args.seed, plant=args.plant, arm_view=args.arm_view,
                       all_plants=args.all_plants, views=args.views, overrides=dict(args.set or []))
    print(f"wrote {info['path']}: {info['meshes']} meshes ({info['fruits']} fruits), {info['triangles']} triangles")
    return 0


def _cmd_export_scene(args) -> int:
    from ..sim.export import export_scene

    info = export_scene(args.out, preset=args.preset, seed=args.seed, plant=args.plant, views=args.views,
                        overrides=dict(args.set or []))
    print(f"wrote {info['path']}: {info['bodies']} bodies, {info['cameras']} camera(s), {info['fruits']} fruits, "
          f"{info['meshes']} meshes, {info['textures']} textures, {info['keyframes']} viewpoint keyframes; "
          f"open it with: python -m mujoco.viewer --mjcf {info['path']}")
    return 0


def register_cli(subparsers) -> None:
    """Add ``sim`` with ``generate`` and ``preview``."""
    sim = subparsers.add_parser("sim", help="MuJoCo simulation test bench: generate datasets, preview and export scenes",
                                description="MuJoCo simulation test bench.")
    sub = sim.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")

    def common(p):
        p.add_argument("--preset", default="default", help="scene preset name (shipped: minksort/sim/presets/NAME.toml) or a TOML path")
        p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bytes)")
        p.add_argument("--views", type=parse_views, default=None, metavar="HxV",
                       help="viewpoint heights x angles (default: the preset's, 10x10)")
        p.add_argument("--set", type=parse_override, action="append", metavar="KEY=VALUE",
                       help="override a preset key, e.g. --set plant.leaf_density=2 (repeatable)")

    g = sub.add_parser("generate", help="generate a synthetic dataset (one sequence per plant)")
    common(g)
    g.add_argument("--plants", type=int, default=1, help="number of plants (sequences)")
    g.add_argument("--out", required=True, help="output folder (OUT/plant-0000, ...)")
    g.add_argument("--width", type=int, default=None, help="image width (default: preset, 640)")
    g.add_argument("--height", type=int, default=None, help="image height (default: preset, 480)")
    g.add_argument("--min-pixels", type=int, default=50, help="fewest visible pixels for a GT row")
    mode = g.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue an interrupted run")
    mode.add_argument("--overwrite", action="store_true", help="replace a different dataset in OUT")
    g.add_argument("--clean-depth", action="store_true", help="no depth-sensor noise")
    g.add_argument("--plant-model", default="procedural", choices=["procedural", "helios"])
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--workers", type=int, default=0,
                   help="plants rendered at once, one process each (default 0: one per core; "
                        "the files do not depend on it)")
    g.set_defaults(func=_cmd_generate)

    p = sub.add_parser("preview", help="render an overview picture of arm, plant and path")
    common(p)
    p.add_argument("--plant", type=int, default=0, help="plant index")
    p.add_argument("--out", default="sim-preview.png", help="output PNG")
    p.add_argument("--width", type=int, default=960)
    p.add_argument("--height", type=int, default=720)
    p.set_defaults(func=_cmd_preview)

    m = sub.add_parser("export-mesh", help="the procedural plant (optionally with the arm) as a GLB file")
    common(m)
    m.add_argument("--plant", type=int, default=0, help="plant index")
    m.add_argument("--out", required=True, metavar="PLANT.glb")
    m.add_argument("--arm-view", type=int, default=None, metavar="V",
                   help="include the arm, standing at viewpoint V (its index on the path)")
    m.add_argument("--all-plants", action="store_true", help="the row's other plants too")
    m.set_defaults(func=_cmd_export_mesh)

    e = sub.add_parser("export-scene", help="the MuJoCo scene as MJCF with its mesh and texture files")
    common(e)
    e.add_argument("--plant", type=int, default=0, help="plant index")
    e.add_argument("--out", required=True, metavar="DIR", help="folder: DIR/scene.xml, DIR/assets/")
    e.set_defaults(func=_cmd_export_scene)

    def no_sub(args):
        sim.print_help(sys.stderr)
        return 2

    sim.set_defaults(func=no_sub)
