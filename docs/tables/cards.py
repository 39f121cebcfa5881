"""One compact table of several results cards of a suite: HOTA (or another card metric), mean over
the subsets, one column per condition and order, one row per card, with its time per frame.
What docs/bench.md and docs/results.md show of a suite's cards (``minksort bench leaderboard``
ranks them per condition and order instead).

    .venv/bin/python docs/tables/cards.py cards/3d-sort cards/minksort-ce+center ... [--metric HOTA]
        [--conditions calibrated,calibrated+gt-masks] [--label NAME ...]
"""

from __future__ import annotations

import argparse

from minksort.bench import comparable, load_card


def table(cards: list, metric: str = "HOTA", conditions: "list | None" = None, labels: "list | None" = None) -> str:
    if not cards:
        raise ValueError("no cards")
    for c in cards[1:]:
        if not comparable(cards[0], c):
            raise ValueError(f"{c['tracker']['spec']}: not comparable with {cards[0]['tracker']['spec']} "
                             "(another suite, fingerprint or protocol)")
    conds = conditions or list(cards[0]["conditions"])
    orders = cards[0]["orders"]
    head = ["tracker"] + [f"{c} {'seq' if o == 'sequential' else o}" for c in conds for o in orders] + ["ms per frame"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k, card in enumerate(cards):
        name = labels[k] if labels else card["tracker"]["name"]
        vals = [f"{card['conditions'][c][o][metric]['mean']:.2f}" for c in conds for o in orders]
        lines.append("| " + " | ".join([name] + vals + [f"{card['ms_per_frame']:.2f}"]) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cards", nargs="+", help="card.json files or their folders")
    ap.add_argument("--metric", default="HOTA")
    ap.add_argument("--conditions", default=None, help="comma-separated card conditions (default: every one)")
    ap.add_argument("--label", action="append", default=None, help="a row label per card, in order")
    a = ap.parse_args()
    cards = [load_card(c) for c in a.cards]
    if a.label is not None and len(a.label) != len(cards):
        raise SystemExit("--label: one per card")
    print(table(cards, a.metric, a.conditions.split(",") if a.conditions else None, a.label))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
