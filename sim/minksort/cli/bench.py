"""``minksort bench``: any tracker through a frozen suite, results cards, comparisons (docs/bench.md)."""

from __future__ import annotations

import os
from pathlib import Path


def _default_cache() -> str:
    return os.environ.get("MINKSORT_SUITE_CACHE") or str(Path.home() / ".cache" / "minksort" / "suites")


def register_cli(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run a tracker of your own through a frozen suite; results cards",
                              description="Frozen suites of plants, detections, orders and subsets; any tracker "
                                          "(built-in, module:Class, cmd:COMMAND) through them; cards and comparisons.")
    sub = p.add_subparsers(dest="bench_command", metavar="ACTION", required=True)
    ls = sub.add_parser("list", help="the shipped suites and the built-in trackers")
    ls.set_defaults(func=_list)
    run = sub.add_parser("run", help="track a suite with a tracker and write its card (card.json, card.md)")
    run.add_argument("--suite", required=True, help="a shipped suite (minksort bench list) or a suite TOML file")
    run.add_argument("--tracker", required=True, metavar="SPEC",
                     help="3d-sort, 3d-sort+public-code, ..., module:Class, an entry point of minksort.trackers, "
                          "or cmd:COMMAND (JSON lines, protocol minksort-bench/1)")
    run.add_argument("--out", required=True, help="the card's folder")
    run.add_argument("--cache", default=None,
                     help="where the suite's data are generated once and kept (default $MINKSORT_SUITE_CACHE or "
                          "~/.cache/minksort/suites)")
    run.add_argument("--from-run", default=None, metavar="RUN",
                     help="a finished `minksort experiment` folder: a built-in tracker with trained features "
                          "(minksort-ce, ...) or choices on training plants takes that run's networks, lambda, "
                          "gate and choices (recorded in the card)")
    run.add_argument("--features", default=None, metavar="LOSS",
                     help="with --from-run: the run's network whose features a plug-in tracker that asks for "
                          "'features' gets (default: the run's first loss)")
    run.add_argument("--timeout", type=float, default=30.0, help="seconds a cmd: tracker may take per frame")
    run.add_argument("--workers", type=int, default=0,
                     help="processes generating and detecting the suite's data on first use (default 0: one per "
                          "core; the data do not depend on it)")
    run.set_defaults(func=_run)
    cmp = sub.add_parser("compare", help="paired t-tests over the subsets between cards of one suite")
    cmp.add_argument("cards", nargs="+", help="card.json files or their folders; the first is the reference")
    cmp.add_argument("--metric", default="HOTA")
    cmp.set_defaults(func=_compare)
    lb = sub.add_parser("leaderboard", help="one table of comparable cards, best first per condition and order")
    lb.add_argument("cards", nargs="+", help="card.json files or their folders")
    lb.add_argument("--out", required=True, help="the leaderboard's markdown file")
    lb.add_argument("--metric", default="HOTA")
    lb.set_defaults(func=_leaderboard)


def _list(args) -> int:
    from ..bench import load_suite, suite_names
    from ..trackers import default_trackers

    print("suites:")
    for n in suite_names():
        s = load_suite(n)
        print(f"  {n} (v{s.version}): {s.description} [{', '.join(c.name for c in s.conditions)}]")
    print("built-in trackers (without trained features): " + ", ".join(
        ["3d-sort", "3d-sort+tentative", "3d-sort+soft-gate", "3d-sort+public-code"]))
    print("with a finished experiment run's networks and choices (--from-run RUN): " + ", ".join(
        default_trackers(("ce", "ce+center", "ce+triplet"))[1:] + ("3d-sort-tuned", "colour-histogram")))
    return 0


def _run(args) -> int:
    from ..bench import load_suite, run_suite

    card = run_suite(load_suite(args.suite), args.tracker, args.out, args.cache or _default_cache(),
                     timeout=args.timeout, workers=args.workers, from_run=args.from_run,
                     features=args.features)
    print(f"wrote {Path(args.out) / 'card.json'} and card.md ({card['ms_per_frame']:.2f} ms per frame)")
    return 0


def _compare(args) -> int:
    from ..bench import compare_cards, load_card

    rows = compare_cards([load_card(c) for c in args.cards], args.metric)
    m = args.metric
    print(f"| condition | order | tracker | {m} | vs first | p |\n|---|---|---|---|---|---|")
    for r in rows:
        p = "" if r["p"] != r["p"] else f"{r['p']:.3g}"
        print(f"| {r['condition']} | {r['order']} | {r['tracker']} | {r[m]:.2f} | {r['diff']:+.2f} | {p} |")
    return 0


def _leaderboard(args) -> int:
    from ..bench import leaderboard_markdown, load_card
    from ..io.atomic import atomic_write_text

    md = leaderboard_markdown([load_card(c) for c in args.cards], args.metric)
    atomic_write_text(args.out, md)
    print(md)
    return 0
