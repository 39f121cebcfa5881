"""The tables of docs/calibration.md, from the calibration's records (the search's
``calibration.json`` and the prediction's ``prediction.json``; the checked-in copies by default).

    .venv/bin/python docs/tables/calibration.py search        # the search, one row per set
    .venv/bin/python docs/tables/calibration.py fit           # the chosen benches' fit at 0.5
    .venv/bin/python docs/tables/calibration.py prediction    # the held-out prediction

``--record FILE`` / ``--prediction FILE`` read another run's (DIR/calibration.json,
DIR/prediction.json). tests/test_doc_tables.py checks that docs/calibration.md holds exactly
what this prints for the checked-in records.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

CAL = Path(__file__).resolve().parents[2] / "sim" / "minksort" / "experiments" / "calibration"
RECORD = CAL / "bench-v1.result.json"
PREDICTION = CAL / "bench-v1.prediction.json"
HELD_OUT = {"3D-SORT": 24.79, "MinkSORT (CE)": 29.6, "MinkSORT (CE+centre)": 32.51, "MinkSORT (CE+triplet)": 31.16}


def _chosen(s: dict) -> dict:
    return next(c for c in s["candidates"] if c["name"] == s["chosen"]["candidate"])


def _v(x) -> str:
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def search_table(rec: dict) -> str:
    lines = ["| set | candidates (eligible) | chosen | its new values | loss | fitted targets met |",
             "|---|---|---|---|---|---|"]
    prev: dict = {}
    for name, s in rec["sets"].items():
        c = _chosen(s)
        new = {k: v for k, v in c["knobs"].items() if prev.get(k) != v}
        fit = [f for f in c["fits"] if f["fit"]]
        n_el = sum(x["eligible"] for x in s["candidates"])
        lines.append(f"| {name} | {len(s['candidates'])} ({n_el}) | {c['name']} | "
                     + (", ".join(f"`{k}` {_v(v)}" for k, v in new.items()) or "(the set it extends)")
                     + f" | {c['loss']:.2f} | {sum(f['met'] for f in fit)} of {len(fit)} |")
        prev = c["knobs"]
    return "\n".join(lines)


def fit_table(rec: dict) -> str:
    names = list(rec["sets"])
    chosen = {n: {(f["target"], f["metric"]): f for f in _chosen(rec["sets"][n])["fits"]} for n in names}
    keys = [k for k, f in chosen[names[0]].items() if f["fit"] and ("@ 0.5" in k[0] or "(" in k[0] and "@" not in k[0])]
    lines = ["| target | metric | " + " | ".join(names) + " | paper |", "|---|---|" + "---|" * (len(names) + 1)]
    for k in keys:
        vals = []
        for n in names:
            f = chosen[n][k]
            mark = "" if f["met"] else " *"
            vals.append(f"{f['bench']:.3g}{mark}" if f["metric"] in ("views_per_tomato", "boxes_per_image")
                        else f"{f['bench']:.2f}{mark}")
        lines.append(f"| {k[0]} | {k[1]} | " + " | ".join(vals) + f" | {chosen[names[0]][k]['paper']:g} |")
    return "\n".join(lines)


def prediction_table(pred: dict) -> str:
    lines = ["| bench | tracker | seq HOTA | random HOTA [95 %] | paper random | within 4 | drop [95 %] | random AssA | random IDSW |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, b in pred["benches"].items():
        for lab, e in b["trackers"].items():
            s, r, d = e["sequential"], e["random"], e.get("drop")
            paper = HELD_OUT.get(lab)
            hv, (lo, hi) = r["HOTA"]["value"], r["HOTA"]["ci95"]
            within = "" if paper is None else ("yes" if abs(hv - paper) <= 4.0 else "no")
            lines.append(f"| {label} | {lab} | {s['HOTA']['value']:.2f} | {hv:.2f} [{lo:.1f}, {hi:.1f}] | "
                         f"{'' if paper is None else format(paper, 'g')} | {within} | "
                         + ("" if d is None or not math.isfinite(d["value"]) else
                            f"{d['value']:.2f} [{d['ci95'][0]:.1f}, {d['ci95'][1]:.1f}]")
                         + f" | {r['AssA']['value']:.2f} | {r['IDSW']['value']:.1f} |")
    return "\n".join(lines)


def render(which: str, record: Path = RECORD, prediction: Path = PREDICTION) -> str:
    if which == "prediction":
        return prediction_table(json.loads(Path(prediction).read_text()))
    rec = json.loads(Path(record).read_text())
    return search_table(rec) if which == "search" else fit_table(rec)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("which", choices=("search", "fit", "prediction"))
    ap.add_argument("--record", type=Path, default=RECORD)
    ap.add_argument("--prediction", type=Path, default=PREDICTION)
    a = ap.parse_args()
    print(render(a.which, a.record, a.prediction))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
