"""The held-out prediction of a finished calibration search (``minksort calibrate --predict``,
docs/calibration.md): every chosen bench, frozen, once on the prediction protocol in both
orders; intervals bootstrapped over the test plants; the comparison with the held-out values,
which the search never reads."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..io.atomic import atomic_write_text
from .calibrate import (
    METRICS,
    Targets,
    candidate_config,
    json_default,
    load_spec,
    load_targets,
    predicted_benches,
    run_candidate,
)

__all__ = ["bootstrap_over_plants", "run_prediction", "prediction_markdown"]


# -- the bootstrap --------------------------------------------------------------------------------
def bootstrap_over_plants(run: Path, draws: int, seed: int, threshold: float = 0.5,
                          progress: bool = False) -> dict:
    """Per tracker of a finished run (its main configurations and each network at lambda = 1)
    and order: the metrics over the run's test plants, and ``draws`` bootstrap draws of the test
    plants (with replacement; the same draws for every tracker and order), each evaluated
    combined over the drawn plants on every subset of the run, then averaged over the subsets.
    Every plant is tracked once per tracker, order and subset (in its own processing order) and
    only the evaluation is repeated per draw. Returns ``{label: {order: {"point": {metric: v},
    "draws": {metric: [...]}}}}``."""
    from ..progress import progress_bar
    from .choices import resolve_tracker
    from .context import RunContext
    from .evaluate import Cell, cell_sequences, combined_scalars

    ctx = RunContext.open(run, progress=progress)
    res = ctx.results()
    setups = {}
    for t in ctx.cfg.named_trackers():
        setup, _ = resolve_tracker(ctx, t, res["chosen_lambda"], res["feature_gates"])
        setups[t.label] = setup
        if t.network is not None:
            setups[f"{t.label}, lambda = 1"] = dataclasses.replace(setup, appearance_weight=1.0)
    test = tuple(ctx.plant_dirs("test"))
    rng = np.random.default_rng([seed, 8128])
    picks = [list(range(len(test)))] + [list(rng.integers(0, len(test), len(test))) for _ in range(draws)]
    subsets = list(range(ctx.cfg.subsets))
    out: dict = {}
    jobs = [(lab, order) for lab in setups for order in ctx.cfg.orders]
    for lab, order in progress_bar(jobs, desc="bootstrap", enabled=progress):
        cell = Cell(setups[lab], test, "paper", threshold=threshold)
        ctx.prepare(cell.setup, [Path(p) for p in test], "paper")
        per_subset = [cell_sequences(ctx, cell, order, s)[:2] for s in subsets]
        means = []
        for pick in picks:
            vals = [combined_scalars([pairs[i] for i in pick], [lengths[i] for i in pick])
                    for pairs, lengths in per_subset]
            means.append({m: float(np.mean([v[m] for v in vals])) for m in METRICS})
        out.setdefault(lab, {})[order] = {"point": means[0], "draws": {m: [d[m] for d in means[1:]] for m in METRICS}}
    return out


def _interval(values: Sequence[float]) -> list:
    return [float(np.percentile(values, 2.5)), float(np.percentile(values, 97.5))] if len(values) else [math.nan] * 2


def run_prediction(path: "str | Path", out: "str | Path", engine: Any = "local", workers: int = 0,
                   progress: bool = True, log: Callable[[str], None] = print, draws: int = 200,
                   ray_address: Optional[str] = None, search_record: "str | Path | None" = None) -> dict:
    """Every chosen bench of a finished search, frozen, on the prediction protocol at the
    prediction seed (both orders), in ``out/predict/<bench>/``; then the bootstrap over plants and
    the held-out comparison: ``out/prediction.{json,md}``.

    The search is ``out/calibration.json``, or ``search_record`` (a search record such as the
    checked-in ``calibration/bench-v1.result.json``), so that the prediction can be rerun from
    the committed choice without repeating the search."""
    from .engines import make_engine

    spec = load_spec(path)
    out = Path(out)
    source = Path(search_record) if search_record is not None else out / "calibration.json"
    if not source.exists():
        raise ValueError(f"{source}: no finished search record; run minksort calibrate without --predict "
                         "first, or pass --search-record")
    try:
        record = json.loads(source.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source}: not a search record ({exc})") from None
    if not isinstance(record, dict) or not isinstance(record.get("sets"), dict):
        raise ValueError(f"{source}: not a search record (no 'sets' table)")
    if record.get("spec") != spec.path.name:
        raise ValueError(f"{source}: is the search of {record.get('spec')!r}, not of {spec.path.name!r}")
    missing = [s.name for s in spec.sets if s.name not in record["sets"]]
    if missing:
        raise ValueError(f"{out}: the search has not finished set(s) {missing}")
    if spec.held_out_path is None:
        raise ValueError(f"{spec.path}: names no held_out file")
    held = load_targets(spec.held_out_path, orders=("random",))
    benches = []
    for mset in spec.sets:
        benches += [(mset.name, label, knobs)
                    for label, knobs in predicted_benches(mset, record["sets"][mset.name]["chosen"]["knobs"])]
    owned = isinstance(engine, str)
    eng = make_engine(engine, workers, ray_address) if owned else engine
    donors: list = []
    pred: dict = {"spec": spec.path.name, "predict_preset": spec.predict_preset, "predict_seed": spec.predict_seed,
                  "search": {s: record["sets"][s]["chosen"]["candidate"] for s in record["sets"]},
                  "draws": draws, "held_out": held.name, "benches": {}}
    try:
        for set_name, label, knobs in benches:
            cfg = candidate_config(spec, knobs, "predict", f"{spec.path}: {label}", label)
            where = out / "predict" / label
            log(f"== predict {label}")
            run_candidate(cfg, where, spec.predict_seed, donors, eng, workers, progress, log)
            boot = bootstrap_over_plants(where, draws, spec.predict_seed, progress=progress)
            pred["benches"][label] = {"set": set_name, "knobs": knobs, "trackers": _summarise_boot(boot)}
            atomic_write_text(out / "prediction.json", json.dumps(pred, indent=1, default=json_default))
    finally:
        if owned:
            eng.close()
    pred["comparisons"] = sum(len(b["trackers"]) for b in pred["benches"].values())
    atomic_write_text(out / "prediction.json", json.dumps(pred, indent=1, default=json_default))
    atomic_write_text(out / "prediction.md", prediction_markdown(pred, held))
    return pred


def _summarise_boot(boot: dict) -> dict:
    out = {}
    for lab, orders in boot.items():
        e: dict = {}
        for order, v in orders.items():
            e[order] = {m: {"value": v["point"][m], "ci95": _interval(v["draws"][m])} for m in METRICS}
        if "sequential" in orders and "random" in orders:
            d = np.asarray(orders["sequential"]["draws"]["HOTA"]) - np.asarray(orders["random"]["draws"]["HOTA"])
            e["drop"] = {"value": orders["sequential"]["point"]["HOTA"] - orders["random"]["point"]["HOTA"],
                         "ci95": _interval(d)}
        out[lab] = e
    return out


def prediction_markdown(pred: dict, held: Targets) -> str:
    paper = {t["model"]: t["metrics"] for t in held.trackers}
    tol = float(held.statement.get("hota_tolerance", 4.0))
    n = pred.get("comparisons") or sum(len(b["trackers"]) for b in pred["benches"].values())
    lines = [f"# Held-out prediction: random order on the frozen benches (`{pred['predict_preset']}` at seed "
             f"{pred['predict_seed']}, 95 % intervals from {pred['draws']} bootstrap draws of the test plants)", "",
             f"{n} held-out comparisons: a test quoted from this table is read at 0.05 / {n} "
             f"(Bonferroni) = {0.05 / max(n, 1):.4f}.", "",
             "| bench | tracker | seq HOTA | random HOTA [95 %] | paper random | within "
             f"{tol:g} | drop [95 %] | random AssA | random IDSW |", "|---|---|---|---|---|---|---|---|---|"]
    for label, b in pred["benches"].items():
        for lab, e in b["trackers"].items():
            seq, rnd = e.get("sequential"), e.get("random")
            if rnd is None:
                continue
            p = paper.get(lab)
            hv, (lo, hi) = rnd["HOTA"]["value"], rnd["HOTA"]["ci95"]
            within = "" if p is None else ("yes" if abs(hv - p["HOTA"]) <= tol else "no")
            drop = e.get("drop")
            lines.append(f"| {label} | {lab} | {seq['HOTA']['value']:.2f} | {hv:.2f} [{lo:.1f}, {hi:.1f}] | "
                         f"{'' if p is None else format(p['HOTA'], 'g')} | {within} | "
                         + ("" if drop is None else f"{drop['value']:.2f} [{drop['ci95'][0]:.1f}, {drop['ci95'][1]:.1f}]")
                         + f" | {rnd['AssA']['value']:.2f} | {rnd['IDSW']['value']:.1f} |")
    stmt = held.statement.get("lambda_one_orders_alike")
    if stmt:
        lines += ["", f"Paper (Fig. 6): {stmt}. The `lambda = 1` rows' drop is the bench's answer."]
    return "\n".join(lines) + "\n"
