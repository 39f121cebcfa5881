"""Baselines that are fair to the paper, and the visibility-aware world model, measured on a
finished experiment run::

    minksort analyse baselines RUN          (or minksort experiment ... --baselines)

``RUN`` is a finished ``minksort experiment`` folder. Its test plants are tracked with exactly
the run's subsets and orders (:func:`~minksort.experiments.evaluate.evaluate_trackers`, the
protocol's own evaluation), with these configurations:

* ``3D-SORT``: the paper's baseline (no features, gate chi2(0.95, 3); Q = 1e-3 per step, a
  value the paper does not state: the authors' later MOT-DETR code's).
* ``3D-SORT tuned``: process noise x position gate chosen on the run's TRAINING plants
  (:data:`~minksort.experiments.choices.Q_GRID` x :data:`~minksort.experiments.choices.GATE_GRID`,
  criterion mean HOTA over both orders and the subsets).
* ``colour histogram``: :func:`minksort.colour_histogram` of each detection's cloud in the
  MinkSORT gallery; its gate by :func:`minksort.features.feature_gate` on the training plants'
  ground-truth-mask clouds by tomato (``(detector gate)``: on the paper detector's clouds), its
  lambda from the run's grid on the training plants.
* ``colour + shape histogram``: :func:`minksort.colour_shape_histogram`, gate and lambda as the
  colour histogram's.
* ``MinkSORT (CE)``, ``MinkSORT (CE+centre)``: as the run (its chosen lambda and gate).
* ``3D-SORT + frustum`` / ``+ occlusion`` and ``<best features> + frustum`` / ``+ occlusion``:
  the visibility-aware world model with its default evidence constants; the best features
  are the feature configuration with the highest training-plant HOTA.
* ``... + occlusion (fitted evidence)`` (3D-SORT and the best features), only when the evidence
  constants do not fit the training plants' match rates (below): increments refitted to them.
* ``combination``: the best features with visibility (off / frustum / occlusion / fitted, when
  there is one), process noise and gate chosen jointly on the training plants.
* ``combination, chosen per order``: the same grid, its cell chosen on the training plants for
  each processing order alone (the order is known before a run starts).

Nothing is chosen on test plants. Stars: two-sided paired t-tests over the subsets
(:func:`~minksort.experiments.stats.paired_ttest`) against 3D-SORT and against MinkSORT
(CE+centre), per order.

Two checks ride along. *Evidence*: the visibility constants assume that an object expected
visible is matched with probability ~0.7 when it is a real tomato and ~0.2 when it is a
spurious one (``existence_hit = ln(0.7/0.2)``, ``existence_miss = ln(0.3/0.8)``); the rates are
measured on the test plants (and the training plants, where a refit would be made) and the
verdict says whether the defaults fit (both pooled rates within :data:`RATE_TOLERANCE`).
*Lambda per detector*: lambda chosen on the training plants with ground-truth masks as
detections, against the paper detector's lambda, on the test plants' ground-truth-mask
detections.

Outputs (atomic): ``RUN/baselines/baselines.md`` (tables), ``baselines.json`` (every number,
per subset; written last: its presence marks the outputs complete) and ``idsw.png``; derived
inputs (depth stacks, features of detections the run did not embed) in the run's cache.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..experiments.choices import (
    GATE_GRID,
    Q_GRID,
    cell_of,
    choose_cell,
    evaluate_setups,
    grid_choice,
    hand_made_gate,
    hota_by_order,
    lambda_choice,
)
from ..experiments.context import RunContext
from ..experiments.evaluate import selected_detections
from ..experiments.record import jsonable
from ..experiments.stats import paired_ttest, significance_stars
from ..io.atomic import atomic_write_json, atomic_write_text
from ..io.detections import select_detections
from ..io.lock import output_lock
from ..pipeline.orders import frame_order
from ..trackers import BASELINE_LABEL, COLOUR_SHAPE, HISTOGRAM, TrackerSetup, network_label
from ..tracking import CHI2_95_3DOF, Camera, Tracker

__all__ = ["Baselines", "NAME", "REFERENCE", "PER_ORDER", "FITTED_OCCLUSION", "assumed_match_rates",
           "fitted_increments", "markdown", "write_outputs", "run_stage", "add_arguments", "run",
           "CHI2_95_3DOF", "COLOUR_SHAPE", "HISTOGRAM", "choose_cell"]

NAME = "baselines"
BASELINE = BASELINE_LABEL
#: the run's networks in the table
MODEL_LOSSES = ("ce", "ce+center")
#: the colour histogram's configurations: its gate from ground-truth-mask clouds (the
#: networks' recipe) or from the paper detector's clouds
HISTOGRAM_NAME = "colour histogram"
HISTOGRAM_DETECTOR_GATE_NAME = "colour histogram (detector gate)"
COLOUR_SHAPE_NAME = "colour + shape histogram"
#: the second reference of the stars
REFERENCE = network_label("ce+center")
VISIBILITY_MODES = ("off", "frustum", "occlusion")
#: the occlusion test with evidence increments refitted to the training plants' match rates
FITTED_OCCLUSION = "occlusion (fitted evidence)"
#: the combination's grid chosen for each processing order alone
PER_ORDER = "combination, chosen per order"
METRICS = ("HOTA", "AssA", "IDSW", "DetRe", "DetPr", "MOTA")
#: a measured rate this close to the assumed one counts as fitting
RATE_TOLERANCE = 0.1


def assumed_match_rates(hit: float, miss: float) -> tuple[float, float]:
    """The match rates (real object, spurious object) that evidence increments ``hit`` =
    ln(a / b) and ``miss`` = ln((1 - a) / (1 - b)) assume: (a, b)."""
    eh, em = math.exp(hit), math.exp(miss)
    b = (1.0 - em) / (eh - em)
    return b * eh, b


def fitted_increments(real: float, spurious: float) -> dict:
    """Evidence increments that measured match rates imply (log-odds, as the defaults')."""
    real = min(max(real, 1e-3), 1 - 1e-3)
    spurious = min(max(spurious, 1e-3), 1 - 1e-3)
    hit = math.log(real / spurious)
    cap = Tracker(visibility="occlusion").visibility_options["existence_max"]
    # a new object starts as one matched step would leave it (as the defaults), below the cap
    return {"existence_hit": hit, "existence_miss": math.log((1 - real) / (1 - spurious)),
            "existence_initial": min(hit, cap)}


def _summary(per_subset: list[dict]) -> dict:
    out = {}
    for m in METRICS:
        vals = [float(r[m]) for r in per_subset]
        out[m] = float(np.mean(vals))
        out[m + "_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        out[m + "_subsets"] = vals
    return out


class Baselines:
    """Every configuration on the test plants of the run of ``ctx``, chosen on its training plants."""

    def __init__(self, ctx: RunContext, log: Callable[[str], None] = print,
                 q_grid: Sequence[float] = Q_GRID, gate_grid: Sequence[float] = GATE_GRID):
        self.ctx = ctx
        self.log = log
        self.q_grid, self.gate_grid = tuple(q_grid), tuple(gate_grid)
        self.results = ctx.results()
        self.orders = list(ctx.cfg.orders)
        self.subsets = list(range(int(ctx.cfg.subsets)))
        self.losses = [loss for loss in MODEL_LOSSES if loss in self.results["chosen_lambda"]]
        if not ctx.plant_dirs("train"):
            raise ValueError(f"{ctx.out}: no training plants (the choices need them)")

    def evaluate(self, setups: Sequence[TrackerSetup], split: str, detector: str = "paper") -> list[list[dict]]:
        """Per setup, the metrics of every (order, subset) in ``orders x subsets`` order."""
        return evaluate_setups(self.ctx, setups, split, detector, desc=f"{NAME} ({split})")

    def _by_order(self, per_key: list[dict]) -> dict:
        keys = [(o, s) for o in self.orders for s in self.subsets]
        return {o: [m for (oo, _), m in zip(keys, per_key) if oo == o] for o in self.orders}

    def grid_choice(self, base: TrackerSetup, variants: Sequence[tuple[str, str, dict]] = (("off", "off", {}),)) -> dict:
        return grid_choice(self.ctx, base, variants, self.q_grid, self.gate_grid)

    def select(self) -> dict:
        """Every choice, on the training plants only."""
        t0 = time.perf_counter()
        out: dict[str, Any] = {}
        tuned = self.grid_choice(TrackerSetup())
        out["3D-SORT tuned"] = tuned
        self.log(f"3D-SORT tuned on training plants: Q = {tuned['process_noise']:g}, "
                 f"gate = {tuned['position_gate']:g} ({time.perf_counter() - t0:.0f} s)")
        feats: dict[str, TrackerSetup] = {}
        for name, detector, kind in ((HISTOGRAM_NAME, "gt", HISTOGRAM),
                                     (HISTOGRAM_DETECTOR_GATE_NAME, "paper", HISTOGRAM),
                                     (COLOUR_SHAPE_NAME, "gt", COLOUR_SHAPE)):
            tau = hand_made_gate(self.ctx, kind, detector)
            hist = lambda_choice(self.ctx, TrackerSetup(kind, 0.0, tau))
            hist["feature_gate"] = tau
            out[name] = hist
            feats[name] = TrackerSetup(kind, hist["lambda"], tau)
            self.log(f"{name}: gate {tau:.4f}, lambda {hist['lambda']:g}")
        # the feature configurations and their training HOTA (the networks at the run's choice)
        for loss in self.losses:
            feats[network_label(loss)] = TrackerSetup(loss, float(self.results["chosen_lambda"][loss]),
                                                      self.results["feature_gates"].get(loss))
        names = list(feats)
        res = self.evaluate([feats[n] for n in names], "train")
        best, means = choose_cell(names, [[m["HOTA"] for m in r] for r in res])
        out["best_features"] = {"features": names[best], "setup": feats[names[best]],
                                "train_HOTA": dict(zip(names, means)),
                                "train_HOTA_by_order": {n: hota_by_order(self.ctx, r) for n, r in zip(names, res)}}
        self.log(f"best features on training plants: {names[best]}")
        # the evidence constants against the training plants' rates: refitted there if they
        # do not fit (the fitted variant then joins the visibility rows and the combination)
        ev = self.evidence_rates("train")
        out["evidence_train"] = ev
        variants = [(v, v, {}) for v in VISIBILITY_MODES]
        if not ev["fits"] and ev["implied_increments"] is None:
            self.log("evidence constants do not fit the training plants, and cannot be refitted: real "
                     "objects are matched no more often than spurious ones there")
        elif not ev["fits"]:
            out["fitted_evidence"] = ev["implied_increments"]
            variants.append((FITTED_OCCLUSION, "occlusion", ev["implied_increments"]))
            self.log(f"evidence constants do not fit the training plants: refitted {ev['implied_increments']}")
        combo = self.grid_choice(feats[names[best]], variants)
        out["combination"] = combo
        self.log(f"combination: {names[best]}, visibility {combo['visibility']}, Q = "
                 f"{combo['process_noise']:g}, gate = {combo['position_gate']:g}")
        for o, c in combo["by_order"].items():
            self.log(f"combination for {o} order alone: visibility {c['visibility']}, Q = "
                     f"{c['process_noise']:g}, gate = {c['position_gate']:g}")
        out["features"] = feats
        return out

    def evidence_rates(self, split: str) -> dict:
        """The rates the evidence constants assume, measured on ``split``.

        ``detector_recall``: over every frame and ground-truth tomato expected visible from the
        frame's camera and depth (a world model of the true centres and radii), the share with
        a tracked detection of that tomato (frustum and occlusion tests). ``match_rate``: the
        paper's 3D-SORT with the occlusion test measuring but never deactivating
        (``existence_miss=0``: the ids are the paper's), over the run's subsets and orders:
        of the object-steps expected visible, the share matched, for objects that are real
        tomatoes (most of their detections are) and for spurious ones.
        """
        recall: dict = {m: {"expected": 0, "detected": 0, "in_gt": 0} for m in ("frustum", "occlusion")}
        counts = {o: {"real": [0, 0, 0, 0], "spurious": [0, 0, 0, 0]} for o in self.orders}
        deact = {o: {"real": [0, 0, 0, 0], "spurious": [0, 0, 0, 0]} for o in self.orders}
        ctx = self.ctx
        cell = cell_of(ctx, TrackerSetup(), split)
        for p, d in enumerate(Path(x) for x in cell.plants):
            ctx.ensure_depth_cache(d)
            plant, keep = selected_detections(ctx, cell, p)
            dets = select_detections(plant.detections, keep)
            cams = ctx.cameras(d)
            objs = (plant.reader.gt_objects() or {}).get("objects", [])
            detected = set(zip(dets["frame"].tolist(), dets["gt_id"].tolist()))
            listed = {(int(f), int(i)) for f, i in plant.gt_rows[:, :2]}
            if objs:
                centres = np.array([o["centre"] for o in objs], float)
                radii = np.array([o.get("radius", 0.03) for o in objs], float)
                ids = [int(o["id"]) for o in objs]
                for mode in recall:
                    t = Tracker(visibility=mode)
                    t.step(centres, np.tile(np.eye(3) * 1e-6, (len(ids), 1, 1)), radii=radii)
                    for n in range(1, plant.num_frames + 1):
                        for i in np.flatnonzero(t.expected_visible(cams(n))):
                            recall[mode]["expected"] += 1
                            recall[mode]["detected"] += (n, ids[i]) in detected
                            recall[mode]["in_gt"] += (n, ids[i]) in listed
            for order in self.orders:
                for s in self.subsets:
                    proc = frame_order(plant.num_frames, order, ctx.seed, subset=s,
                                       fraction=ctx.cfg.subset_fraction, plant=p)
                    for target, kw in ((counts, {"existence_miss": 0.0}), (deact, {})):
                        for kind, c in _evidence_run(dets, proc, cams, **kw).items():
                            target[order][kind] = [a + b for a, b in zip(target[order][kind], c)]
        opts = Tracker(visibility="occlusion").visibility_options
        a, b = assumed_match_rates(opts["existence_hit"], opts["existence_miss"])

        def share(x: int, n: int) -> float:
            return x / n if n else float("nan")

        out = {"detector_recall": {m: {"expected_visible": r["expected"], "detected": share(r["detected"], r["expected"]),
                                       "in_gt": share(r["in_gt"], r["expected"])} for m, r in recall.items()},
               "match_rate": {o: {k: {"expected_visible": c[0], "matched": share(c[1], c[0])}
                                  for k, c in kinds.items()} for o, kinds in counts.items()},
               "deactivated": {o: {k: {"objects": c[2], "inactive": share(c[3], c[2])}
                                   for k, c in kinds.items()} for o, kinds in deact.items()},
               "assumed": {"real": a, "spurious": b}}
        pooled = {k: share(sum(c[k][1] for c in counts.values()), sum(c[k][0] for c in counts.values()))
                  for k in ("real", "spurious")}
        out["pooled"] = pooled
        out["fits"] = bool(abs(pooled["real"] - a) <= RATE_TOLERANCE and abs(pooled["spurious"] - b) <= RATE_TOLERANCE)
        # increments only exist where being matched is evidence of being real
        discriminates = np.isfinite(pooled["real"]) and np.isfinite(pooled["spurious"]) and \
            pooled["real"] > pooled["spurious"]
        out["implied_increments"] = fitted_increments(pooled["real"], pooled["spurious"]) if discriminates else None
        return out

    def lambda_per_detector(self) -> dict:
        """Per network: lambda chosen on the training plants with ground-truth masks, against
        the paper detector's lambda, on the test plants' ground-truth-mask detections."""
        out = {}
        for loss in self.losses:
            tau = self.results["feature_gates"].get(loss)
            lam_paper = float(self.results["chosen_lambda"][loss])
            choice = lambda_choice(self.ctx, TrackerSetup(loss, 0.0, tau), detector="gt")
            setups = [TrackerSetup(loss, lam_paper, tau), TrackerSetup(loss, choice["lambda"], tau)]
            res = self.evaluate(setups + [TrackerSetup()], "test", detector="gt")
            entry = {"lambda_paper": lam_paper, "lambda_gt": choice["lambda"], "train_sweep": choice["sweep"],
                     "test": {}}
            for name, r in zip(("lambda_paper", "lambda_gt", "3D-SORT"), res):
                entry["test"][name] = {o: _summary(v) for o, v in self._by_order(r).items()}
            for o in self.orders:
                a = entry["test"]["lambda_gt"][o]["HOTA_subsets"]
                b = entry["test"]["lambda_paper"][o]["HOTA_subsets"]
                entry["test"]["lambda_gt"][o]["HOTA_p_vs_lambda_paper"] = paired_ttest(a, b)
            out[network_label(loss)] = entry
        return out

    def measure(self, per_detector: bool = True) -> dict:
        t0 = time.perf_counter()
        sel = self.select()
        best = sel["best_features"]["features"]
        best_setup = sel["features"][best]
        configs: list[tuple[str, TrackerSetup]] = [
            (BASELINE, TrackerSetup()),
            ("3D-SORT tuned", sel["3D-SORT tuned"]["setup"]),
            *sel["features"].items(),
            ("3D-SORT + frustum", TrackerSetup(visibility="frustum")),
            ("3D-SORT + occlusion", TrackerSetup(visibility="occlusion")),
            (f"{best} + frustum", best_setup.with_visibility("frustum")),
            (f"{best} + occlusion", best_setup.with_visibility("occlusion")),
        ]
        if "fitted_evidence" in sel:
            fitted = sel["fitted_evidence"]
            configs += [(f"3D-SORT + {FITTED_OCCLUSION}", TrackerSetup(visibility="occlusion").with_options(**fitted)),
                        (f"{best} + {FITTED_OCCLUSION}", best_setup.with_visibility("occlusion").with_options(**fitted))]
        configs.append(("combination", sel["combination"]["setup"]))
        per_order = sel["combination"]["by_order"]
        # one configuration per order's choice; each contributes the rows of its own order
        order_setups = [(o, per_order[o]["setup"]) for o in self.orders]
        res = self.evaluate([s for _, s in configs] + [s for _, s in order_setups], "test")
        rows = []
        for (name, setup), r in zip(configs, res):
            for o, per in self._by_order(r).items():
                rows.append({"configuration": name, "order": o, "setup": setup.describe(), **_summary(per)})
        for (o, setup), r in zip(order_setups, res[len(configs):]):
            rows.append({"configuration": PER_ORDER, "order": o, "setup": setup.describe(),
                         **_summary(self._by_order(r)[o])})
        _stars(rows, BASELINE, "3D-SORT")
        if any(r["configuration"] == REFERENCE for r in rows):
            _stars(rows, REFERENCE, "reference")
        self.log(f"test plants tracked ({time.perf_counter() - t0:.0f} s)")
        out = {"run": self.ctx.out.name, "seed": self.ctx.seed, "orders": self.orders,
               "subsets": len(self.subsets), "threshold": self.ctx.cfg.main_threshold,
               "q_grid": list(self.q_grid), "gate_grid": list(self.gate_grid),
               "selection": _jsonable_selection(sel), "rows": rows,
               "reproduces_run": self.reproduces_run(rows),
               "evidence": {"test": self.evidence_rates("test"), "train": sel["evidence_train"]}}
        self.log(f"evidence rates measured ({time.perf_counter() - t0:.0f} s)")
        if per_detector and self.losses:
            out["lambda_per_detector"] = self.lambda_per_detector()
            self.log(f"lambda per detector ({time.perf_counter() - t0:.0f} s)")
        return out

    def reproduces_run(self, rows: list[dict]) -> dict:
        """Largest |HOTA difference| per subset between our 3D-SORT / MinkSORT rows and the
        run's own main table (the same subsets and orders must give the same numbers)."""
        thr = self.ctx.cfg.main_threshold
        out = {}
        for r in rows:
            theirs = sorted((x for x in self.results["runs"] if x["model"] == r["configuration"]
                             and x["order"] == r["order"] and x["threshold"] == thr), key=lambda x: x["subset"])
            if theirs and len(theirs) == len(r["HOTA_subsets"]):
                d = max(abs(a - x["metrics"]["HOTA"]) for a, x in zip(r["HOTA_subsets"], theirs))
                out[f"{r['configuration']} / {r['order']}"] = d
        return out


def _features_name(features: str) -> str:
    return {HISTOGRAM: HISTOGRAM_NAME, COLOUR_SHAPE: COLOUR_SHAPE_NAME}.get(features) or network_label(features)


def _evidence_run(dets: dict, order: Sequence[int], cameras: Callable[[int], Camera], **tracker_kw: Any) -> dict:
    """The paper's 3D-SORT with the occlusion test (``tracker_kw`` for its evidence) over
    ``order``: per kind of object (real: most of its detections are of a tomato; spurious)
    ``[expected-visible object-steps, matched ones, objects, objects inactive at the end]``."""
    t = Tracker(visibility="occlusion", **tracker_kw)
    frames = np.asarray(dets["frame"])
    by_frame: dict = {}
    for i, f in enumerate(frames):
        by_frame.setdefault(int(f), []).append(i)
    log = []
    owner: dict = {}
    for f in order:
        idx = np.asarray(by_frame.get(int(f), []), np.int64)
        cam = cameras(int(f))
        # the test the step applies, on the world model the step starts from
        seen = t.objects()["id"][t.expected_visible(cam)] if len(t) else np.zeros(0, np.int64)
        ids = t.step(dets["mean"][idx].reshape(-1, 3), dets["cov"][idx].reshape(-1, 3, 3),
                     dets["box"][idx].reshape(-1, 4), None, dets["score"][idx], camera=cam,
                     radii=dets["radius"][idx])
        got = {int(i) for i in ids}
        log.extend((int(o), int(o) in got) for o in seen)
        for j, o in zip(idx, ids):
            owner.setdefault(int(o), []).append(int(dets["gt_id"][j]) > 0)
    real = {o: float(np.mean(v)) > 0.5 for o, v in owner.items()}
    out = {"real": [0, 0, 0, 0], "spurious": [0, 0, 0, 0]}
    for o, matched in log:
        c = out["real" if real.get(o, False) else "spurious"]
        c[0] += 1
        c[1] += matched
    objs = t.objects() if len(t) else {"id": [], "active": []}
    for o, active in zip(objs["id"], objs["active"]):
        c = out["real" if real.get(int(o), False) else "spurious"]
        c[2] += 1
        c[3] += not bool(active)
    return out


def _stars(rows: list[dict], reference: str, tag: str) -> None:
    """Paired t-tests over the subsets of HOTA, AssA and IDSW against ``reference`` per order."""
    for r in rows:
        ref = next((x for x in rows if x["configuration"] == reference and x["order"] == r["order"]), None)
        for m in ("HOTA", "AssA", "IDSW"):
            if ref is None or r["configuration"] == reference:
                p, diff = float("nan"), 0.0
            else:
                p = paired_ttest(r[m + "_subsets"], ref[m + "_subsets"])
                diff = r[m] - ref[m]
            r[f"{m}_vs_{tag}"] = diff
            r[f"{m}_p_vs_{tag}"] = p
            r[f"{m}_stars_vs_{tag}"] = significance_stars(p)


def _jsonable_selection(sel: dict) -> dict:
    def clean(v: Any) -> Any:
        if isinstance(v, TrackerSetup):
            return v.describe()
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v
    return clean(sel)


# ---- outputs -------------------------------------------------------------------------------------

def _f(v: float, m: str) -> str:
    return f"{v:.1f}" if m == "IDSW" else f"{v:.2f}"


def _signed(v: Optional[float], stars: str) -> str:
    return f"{v:+.2f}{stars}" if v is not None and np.isfinite(v) else ""


def _param_text(setup: dict) -> str:
    parts = []
    if setup.get("features"):
        parts.append(f"{_features_name(setup['features'])} features, lambda {setup['lambda']:g}, "
                     f"tau {setup['feature_gate']:.3g}" if setup.get("feature_gate") is not None
                     else f"{_features_name(setup['features'])}, lambda {setup['lambda']:g}")
    if setup.get("visibility", "off") != "off":
        parts.append(f"visibility {setup['visibility']}")
    if "existence_hit" in setup:
        parts.append(f"evidence hit {setup['existence_hit']:+.2f} / miss {setup['existence_miss']:+.2f}")
    if "process_noise" in setup:
        parts.append(f"Q {setup['process_noise']:g}, gate {setup['position_gate']:g}")
    return "; ".join(parts) or "paper defaults"


def markdown(res: dict) -> str:
    """The tables of a :meth:`Baselines.measure` result."""
    lines = [f"# Baselines and visibility on `{res['run']}`", "",
             f"Test plants, detector threshold {res['threshold']:g}, mean over {res['subsets']} subsets "
             "(as the run's own main table). Every choice on the training plants. Stars: paired "
             "two-sided t-test over the subsets (* p < 0.05, ** p < 0.01, *** p < 0.001) of HOTA "
             f"against 3D-SORT and against {REFERENCE}.", ""]
    names = list(dict.fromkeys(r["configuration"] for r in res["rows"]))
    for o in res["orders"]:
        lines += [f"## {o} order", "",
                  f"| configuration | HOTA | vs 3D-SORT | vs {REFERENCE} | AssA | IDSW | DetRe | DetPr |",
                  "|---|---|---|---|---|---|---|---|"]
        for n in names:
            r = next(x for x in res["rows"] if x["configuration"] == n and x["order"] == o)
            lines.append(
                f"| {n} | {_f(r['HOTA'], 'HOTA')} | "
                f"{_signed(r['HOTA_vs_3D-SORT'], r['HOTA_stars_vs_3D-SORT']) if n != BASELINE else ''} | "
                f"{_signed(r.get('HOTA_vs_reference', float('nan')), r.get('HOTA_stars_vs_reference', '')) if n != REFERENCE else ''} | "
                f"{_f(r['AssA'], 'AssA')} | {_f(r['IDSW'], 'IDSW')} | {_f(r['DetRe'], 'DetRe')} | "
                f"{_f(r['DetPr'], 'DetPr')} |")
        lines.append("")
    lines += ["## Configurations (chosen on the training plants)", "", "| configuration | parameters |", "|---|---|"]
    for n in names:
        per = [x for x in res["rows"] if x["configuration"] == n]
        texts = list(dict.fromkeys(_param_text(x["setup"]) for x in per))
        text = texts[0] if len(texts) == 1 else "; ".join(
            f"{x['order']}: {_param_text(x['setup'])}" for x in per)
        lines.append(f"| {n} | {text} |")
    sel = res["selection"]
    lines += ["", f"Best features on the training plants: **{sel['best_features']['features']}** "
              "(training HOTA at the chosen lambda: " + ", ".join(
                  f"{k} {v:.2f}" for k, v in sel["best_features"]["train_HOTA"].items()) + ").", ""]
    ev = res["evidence"]
    lines += ["## Evidence constants: do the assumed match rates fit this bench?", "",
              f"Assumed: a real object expected visible is matched with p = {ev['test']['assumed']['real']:.2f}, "
              f"a spurious one with p = {ev['test']['assumed']['spurious']:.2f}.", "",
              "| plants | detector recall, frustum | detector recall, occlusion | "
              + " | ".join(f"real matched ({o}) | spurious matched ({o})" for o in res["orders"])
              + " | fits |", "|" + "---|" * (3 + 2 * len(res["orders"]) + 1)]
    for split in ("test", "train"):
        e = ev[split]
        lines.append(f"| {split} | {e['detector_recall']['frustum']['detected']:.3f} | "
                     f"{e['detector_recall']['occlusion']['detected']:.3f} | "
                     + " | ".join(f"{e['match_rate'][o]['real']['matched']:.3f} | "
                                  f"{e['match_rate'][o]['spurious']['matched']:.3f}" for o in res["orders"])
                     + f" | {'yes' if e['fits'] else 'no'} |")
    fitted = res["selection"].get("fitted_evidence")
    if fitted:
        lines += ["", f"The defaults do not fit the training plants: refitted there to hit "
                  f"{fitted['existence_hit']:+.3f}, miss {fitted['existence_miss']:+.3f} (defaults "
                  f"{math.log(7 / 2):+.3f}, {math.log(3 / 8):+.3f}); rows `... + {FITTED_OCCLUSION}`."]
    lines += ["", "With the default evidence (3D-SORT + occlusion), objects inactive at the end of a run:", "",
              "| plants | " + " | ".join(f"real ({o}) | spurious ({o})" for o in res["orders"]) + " |",
              "|" + "---|" * (1 + 2 * len(res["orders"]))]
    for split in ("test", "train"):
        d = ev[split]["deactivated"]
        lines.append(f"| {split} | " + " | ".join(
            f"{d[o]['real']['inactive']:.3f} of {d[o]['real']['objects']} | "
            f"{d[o]['spurious']['inactive']:.3f} of {d[o]['spurious']['objects']}" for o in res["orders"]) + " |")
    lines += ["", "(detector recall: share of (frame, true tomato) pairs expected visible from the true "
              "centres and the frame's depth that have a detection; matched: share of expected-visible "
              "object-steps of the paper's 3D-SORT that were matched, objects split into real and "
              f"spurious by their detections; fits: both pooled rates within {RATE_TOLERANCE} of the "
              "assumed.)", ""]
    if "lambda_per_detector" in res:
        lines += ["## Lambda per detector (ground-truth masks on the test plants)", "",
                  "| model | lambda (paper det.) | lambda (gt masks, training plants) | "
                  + " | ".join(f"HOTA {o} at paper's / own lambda" for o in res["orders"]) + " |",
                  "|" + "---|" * (3 + len(res["orders"]))]
        for name, e in res["lambda_per_detector"].items():
            cells = []
            for o in res["orders"]:
                a, b = e["test"]["lambda_paper"][o], e["test"]["lambda_gt"][o]
                cells.append(f"{a['HOTA']:.2f} / {b['HOTA']:.2f}{significance_stars(b['HOTA_p_vs_lambda_paper'])}")
            lines.append(f"| {name} | {e['lambda_paper']:g} | {e['lambda_gt']:g} | " + " | ".join(cells) + " |")
        lines.append("")
    rep = res.get("reproduces_run", {})
    if rep:
        lines += [f"Check: our 3D-SORT / MinkSORT rows against the run's own table: largest per-subset HOTA "
                  f"difference {max(rep.values()):.2g}.", ""]
    return "\n".join(lines)


def plot_idsw(res: dict, path: Path) -> Path:
    """IDSW per configuration (rows) and order (bars), mean and std over the subsets."""
    from ..experiments.report import pyplot, save_figure

    plt = pyplot()
    names = list(dict.fromkeys(r["configuration"] for r in res["rows"]))
    orders = res["orders"]
    fig, ax = plt.subplots(figsize=(7.5, 0.3 * len(names) * len(orders) + 1.4))
    h = 0.8 / len(orders)
    y = np.arange(len(names))
    for k, o in enumerate(orders):
        rs = [next(x for x in res["rows"] if x["configuration"] == n and x["order"] == o) for n in names]
        ax.barh(y + k * h, [r["IDSW"] for r in rs], h, xerr=[r["IDSW_std"] for r in rs], label=f"{o} order",
                capsize=2)
    ax.set_yticks(y + h * (len(orders) - 1) / 2)
    ax.set_yticklabels(names, fontsize=8)
    ax.invert_yaxis()
    ax.set(xlabel="ID switches (mean over subsets, test plants)", title=f"IDSW per configuration: {Path(res['run']).name}")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(plt, fig, Path(path))


def write_outputs(ctx: RunContext, res: dict) -> Path:
    """``RUN/baselines/``: the figure, the tables, then the JSON (last: its presence marks the
    outputs complete); each atomically."""
    out = ctx.layout.study_dir(NAME)
    out.mkdir(parents=True, exist_ok=True)
    plot_idsw(res, out / "idsw.png")
    atomic_write_text(out / "baselines.md", markdown(res))
    atomic_write_json(out / "baselines.json", jsonable(res))
    return out


def measure_and_write(ctx: RunContext, log: Callable[[str], None] = print, per_detector: bool = True) -> dict:
    """:meth:`Baselines.measure` and :func:`write_outputs`, one writer at a time in RUN/baselines."""
    out = ctx.layout.study_dir(NAME)
    out.mkdir(parents=True, exist_ok=True)
    with output_lock(out, "studies.baselines", is_file=False):
        res = Baselines(ctx, log=log).measure(per_detector=per_detector)
        write_outputs(ctx, res)
    return res


def run_stage(ctx: RunContext, log: Callable[[str], None] = print) -> None:
    """The optional stage of ``minksort experiment --baselines``: skipped when present."""
    done = (ctx.layout.study_dir(NAME) / "baselines.json").exists()

    def go() -> None:
        measure_and_write(ctx, log)
        log(f"[baselines] written to {ctx.layout.study_dir(NAME)} (baselines.md, baselines.json, idsw.png)")

    ctx.stages.run(NAME, done, go, detail="present" if done else "")


def add_arguments(p) -> None:
    p.add_argument("--no-per-detector", action="store_true", help="skip the lambda-per-detector check")


def run(ctx: RunContext, args, log: Callable[[str], None] = print) -> Path:
    res = measure_and_write(ctx, log, per_detector=not args.no_per_detector)
    print(markdown(res))
    return ctx.layout.study_dir(NAME)
