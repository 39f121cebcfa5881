"""``minksort cache``: the input cache of finished runs (list, trim, clear)."""

from __future__ import annotations


def register_cli(subparsers) -> None:
    p = subparsers.add_parser(
        "cache", help="list, trim or clear an input cache (minksort experiment/sweep --input-cache)",
        description="An input cache holds finished runs' plants, networks and detections by the part of "
                    "their configuration that determines them (minksort.experiments.shared_inputs.InputCache). "
                    "Sizes count every file of an entry, also where a run folder shares it by hard link.")
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, what in (("list", "every entry, most recently used first"),
                       ("trim", "remove the least recently used entries beyond --max-gb"),
                       ("clear", "remove every entry")):
        q = sub.add_parser(name, help=what, description=what)
        q.add_argument("--cache", metavar="DIR", default=None,
                       help="the cache folder (default $MINKSORT_INPUT_CACHE)")
        if name == "trim":
            q.add_argument("--max-gb", type=float, required=True, metavar="GB")
        q.set_defaults(func=_cli)


def _cli(args) -> int:
    import os
    import time

    from ..experiments.shared_inputs import INPUT_CACHE_ENV, InputCache

    root = args.cache or os.environ.get(INPUT_CACHE_ENV)
    if not root:
        raise ValueError(f"name the cache: --cache DIR or ${INPUT_CACHE_ENV}")
    if not os.path.isdir(root):
        raise ValueError(f"{root}: no such cache folder")
    cache = InputCache(root)
    if args.action == "list":
        entries = cache.entries()
        for e in entries:
            used = time.strftime("%Y-%m-%d %H:%M", time.localtime(e["used"]))
            print(f"{e['level']:10s} {e['key'][:16]}  {e['bytes'] / 1e6:10.1f} MB  last used {used}")
        print(f"{len(entries)} entries, {sum(e['bytes'] for e in entries) / 1e6:.1f} MB in {root}")
        return 0
    if args.action == "trim" and args.max_gb < 0:
        raise ValueError(f"--max-gb must be >= 0, got {args.max_gb:g}")
    removed = cache.trim(int(args.max_gb * 1e9)) if args.action == "trim" else cache.clear()
    print(f"removed {len(removed)} entries ({sum(e['bytes'] for e in removed) / 1e6:.1f} MB) from {root}")
    return 0
