"""Calibrating the bench on the paper's sequential statistics, and the held-out prediction.

``minksort calibrate SPEC --out DIR`` (docs/calibration.md) searches each *mechanism set* of
a calibration file (``experiments/calibration/bench-v1.toml``) within its parameters' ranges,
on selection plants only, against the paper's sequential-order and detection statistics (the
targets file); ``--predict`` then runs every chosen bench, frozen, once on the prediction
protocol, both orders, and holds its random-order results against the held-out values
(:mod:`.prediction`).

The search is a Latin hypercube per set (scipy's ``qmc``), the sets nested: a set that
``extends`` another starts from that set's chosen values, and its candidates include that
point. Each candidate is one experiment (:class:`~.runner.Experiment`) in
``DIR/search/<set>/<candidate>/``; candidates whose plants, networks or detections are
determined by the same configuration share those files (hard links, :func:`.shared_inputs.share_inputs`), so
a candidate that changes only a detector or tracker knob re-renders and re-trains nothing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..io.atomic import atomic_write_text
from ..io.dataset import SequenceReader
from ..io.toml import load_toml
from .config import ExperimentConfig, get_preset
from .layout import RunLayout
from .shared_inputs import share_inputs
from .sweep import check_config, knob_changes, merge_changes

__all__ = ["Param", "MechanismSet", "Targets", "CalibrationSpec", "load_spec", "load_targets", "design",
           "candidate_config", "candidate_fit", "predicted_benches", "run_candidate", "run_calibration",
           "calibration_markdown", "json_default", "METRICS"]

#: the tracker metrics a targets file may name
METRICS = ("HOTA", "DetRe", "DetPr", "AssA", "MOTA", "IDSW")
_STATISTICS = ("boxes_per_image", "views_per_tomato", "tomatoes_per_plant")
#: the weight of a fitted bench statistic in the loss against a tracker metric's 1
#: (docs/calibration.md, "Loss": three statistics carry a quarter of the 36 metrics' loss)
STATISTIC_WEIGHT = 4.0
#: a candidate is eligible only if every plant reaches this share of its viewpoints
MIN_REACHED = 0.9


# -- the files -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    """One searched parameter: a knob (``sim.KEY``, ``detector.KEY``, ``tracker.KEY``, an
    ExperimentConfig field or ``blend.NAME``) over ``[lo, hi]`` (linear or log) or ``values``."""

    knob: str
    lo: float = 0.0
    hi: float = 0.0
    scale: str = "linear"
    values: tuple = ()

    def at(self, u: float) -> Any:
        """The value at ``u`` in [0, 1) of the design."""
        if self.values:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        # rounded (4 significant digits): a chosen value reads as a preset value, and the
        # rounding is far inside every range's resolution at these sample counts
        if self.scale == "log":
            v = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        else:
            v = self.lo + u * (self.hi - self.lo)
        return float(f"{v:.4g}")


@dataclass
class MechanismSet:
    name: str
    description: str
    samples: int
    params: list
    extends: Optional[str] = None
    #: knobs sequential order cannot tell apart: the chosen set is predicted under each value
    unidentified: dict = field(default_factory=dict)


@dataclass
class Targets:
    """The paper's values a bench is held against (a targets or a held-out file)."""

    name: str
    trackers: list  # {"model", "threshold", "order", "fit", "metrics": {...}}
    statistics: list  # {"name", "split", "value", "fit"}
    tolerance: dict  # metric -> ("abs" | "rel", value)
    idsw_plants: int
    statement: dict = field(default_factory=dict)

    def tol(self, metric: str, paper: float) -> float:
        kind, v = self.tolerance[metric]
        return v * abs(paper) if kind == "rel" else v


@dataclass
class CalibrationSpec:
    path: Path
    name: str
    targets: Targets
    held_out_path: Optional[Path]
    search_preset: str
    search_seed: int
    predict_preset: str
    predict_seed: int
    design_seed: int
    primary: str
    bench: dict
    search: dict
    blends: dict  # name -> (low {key: v}, high {key: v})
    sets: list


def _table(d: Any, where: str) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: must be a table")
    return d


def _unknown(d: dict, known: set, where: str) -> None:
    bad = sorted(set(d) - known)
    if bad:
        raise ValueError(f"{where}: unknown key(s) {bad}")


def _tolerances(raw: dict, where: str) -> dict:
    out = {}
    for k, v in _table(raw, where).items():
        if isinstance(v, dict):
            _unknown(v, {"relative"}, f"{where}.{k}")
            out[k] = ("rel", float(v["relative"]))
        else:
            out[k] = ("abs", float(v))
        if not out[k][1] > 0:
            raise ValueError(f"{where}.{k}: a tolerance must be > 0")
    return out


def load_targets(path: "str | Path", orders: Sequence[str] = ("sequential",)) -> Targets:
    """A targets (or held-out) file; rows of an order outside ``orders`` are refused, so that
    a targets file cannot carry a random-order value into the search."""
    path = Path(path)
    raw = load_toml(path, "targets file")
    _unknown(raw, {"name", "source", "idsw_plants", "tracker", "statistic", "tolerance", "statement"}, str(path))
    trackers = []
    for k, t in enumerate(raw.get("tracker") or []):
        where = f"{path}: tracker {k}"
        _unknown(t, {"model", "threshold", "order", "fit", *METRICS}, where)
        order = t.get("order", "sequential")
        if order not in orders:
            raise ValueError(f"{where}: order {order!r} may not be a target here (allowed: {list(orders)})")
        if "model" not in t or "threshold" not in t:
            raise ValueError(f"{where}: needs 'model' and 'threshold'")
        trackers.append({"model": t["model"], "threshold": float(t["threshold"]), "order": order,
                         "fit": bool(t.get("fit", True)),
                         "metrics": {m: float(t[m]) for m in METRICS if m in t}})
    stats = []
    for k, s in enumerate(raw.get("statistic") or []):
        where = f"{path}: statistic {k}"
        _unknown(s, {"name", "split", "value", "fit"}, where)
        if s.get("name") not in _STATISTICS:
            raise ValueError(f"{where}: name must be one of {list(_STATISTICS)}, got {s.get('name')!r}")
        if s.get("split") not in ("train", "test"):
            raise ValueError(f"{where}: split must be 'train' or 'test'")
        stats.append({"name": s["name"], "split": s["split"], "value": float(s["value"]),
                      "fit": bool(s.get("fit", True))})
    tol = _tolerances(raw.get("tolerance") or {}, f"{path}: tolerance")
    needed = {m for t in trackers for m in t["metrics"]} | {s["name"] for s in stats}
    if raw.get("tolerance") is not None and needed - set(tol):
        raise ValueError(f"{path}: tolerance: no tolerance for {sorted(needed - set(tol))}")
    return Targets(str(raw.get("name", path.stem)), trackers, stats, tol, int(raw.get("idsw_plants", 5)),
                   dict(raw.get("statement") or {}))


def _param(knob: str, raw: Any, where: str) -> Param:
    raw = _table(raw, where)
    _unknown(raw, {"range", "scale", "values"}, where)
    if "values" in raw:
        vals = raw["values"]
        if not isinstance(vals, list) or not vals:
            raise ValueError(f"{where}: values must be a non-empty list")
        return Param(knob, values=tuple(vals))
    rng = raw.get("range")
    if not (isinstance(rng, list) and len(rng) == 2 and all(isinstance(x, (int, float)) for x in rng)
            and rng[0] < rng[1]):
        raise ValueError(f"{where}: range must be [low, high] with low < high, got {rng!r}")
    scale = raw.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise ValueError(f"{where}: scale must be 'linear' or 'log'")
    if scale == "log" and rng[0] <= 0:
        raise ValueError(f"{where}: a log range must be positive")
    return Param(knob, float(rng[0]), float(rng[1]), scale)


def load_spec(path: "str | Path") -> CalibrationSpec:
    """The validated calibration file: every set's every candidate is built and checked (scene,
    detector and tracker ranges) before anything runs."""
    path = Path(path)
    raw = load_toml(path, "calibration file")
    _unknown(raw, {"name", "targets", "held_out", "search_preset", "search_seed", "predict_preset",
                   "predict_seed", "design_seed", "primary", "bench", "search", "blend", "set"}, str(path))
    for key in ("targets", "primary"):
        if key not in raw:
            raise ValueError(f"{path}: missing {key!r}")
    targets = load_targets(path.parent / raw["targets"])
    held = path.parent / raw["held_out"] if raw.get("held_out") else None
    blends = {}
    for name, b in _table(raw.get("blend") or {}, f"{path}: blend").items():
        b = _table(b, f"{path}: blend.{name}")
        _unknown(b, {"low", "high"}, f"{path}: blend.{name}")
        low, high = _table(b.get("low"), f"{path}: blend.{name}.low"), _table(b.get("high"), f"{path}: blend.{name}.high")
        if set(low) != set(high):
            raise ValueError(f"{path}: blend.{name}: low and high must list the same keys")
        blends[name] = (dict(low), dict(high))
    sets: list[MechanismSet] = []
    for k, s in enumerate(raw.get("set") or []):
        where = f"{path}: set {k}"
        _unknown(s, {"name", "description", "samples", "params", "extends", "unidentified"}, where)
        name = s.get("name")
        if not isinstance(name, str) or not name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"{where}: 'name' must be a folder name")
        if any(x.name == name for x in sets):
            raise ValueError(f"{where}: set name {name!r} used twice")
        ext = s.get("extends")
        if ext is not None and not any(x.name == ext for x in sets):
            raise ValueError(f"{where}: extends {ext!r}, which is not a set before it")
        samples = s.get("samples", 8)
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ValueError(f"{where}: samples must be a positive integer")
        params = [_param(kn, v, f"{where}: params.{kn}") for kn, v in _table(s.get("params") or {}, where).items()]
        if not params:
            raise ValueError(f"{where}: no params")
        for p in params:
            if p.knob.startswith("blend.") and p.knob[6:] not in blends:
                raise ValueError(f"{where}: {p.knob}: no [blend.{p.knob[6:]}]")
        unid = {kn: list(v) for kn, v in _table(s.get("unidentified") or {}, where).items()}
        sets.append(MechanismSet(name, str(s.get("description", "")), samples, params, ext, unid))
    if not sets:
        raise ValueError(f"{path}: no [[set]]")
    if raw["primary"] not in [s.name for s in sets]:
        raise ValueError(f"{path}: primary {raw['primary']!r} names no set")
    spec = CalibrationSpec(path, str(raw.get("name", path.stem)), targets, held,
                           str(raw.get("search_preset", "ablation")), int(raw.get("search_seed", 1000)),
                           str(raw.get("predict_preset", "paper")), int(raw.get("predict_seed", 0)),
                           int(raw.get("design_seed", 0)), raw["primary"], dict(raw.get("bench") or {}),
                           dict(raw.get("search") or {}), blends, sets)
    if spec.search_seed == spec.predict_seed:
        raise ValueError(f"{path}: search_seed must differ from predict_seed (the search never sees the "
                         "reported test plants)")
    # every candidate of the design and each extreme of every range, checked now
    for s in sets:
        for p in s.params:
            for u in (0.0, 0.999999):
                candidate_config(spec, {p.knob: p.at(u)}, "search", f"{path}: set {s.name}: {p.knob}")
        for kn, vals in s.unidentified.items():
            for v in vals:
                candidate_config(spec, {kn: v}, "search", f"{path}: set {s.name}: unidentified {kn}")
    return spec


# -- candidates ------------------------------------------------------------------------------------
def design(mset: MechanismSet, seed: int) -> list[dict]:
    """``samples`` knob settings of a Latin hypercube over the set's parameters (seeded)."""
    from scipy.stats import qmc

    u = qmc.LatinHypercube(d=len(mset.params), seed=np.random.default_rng([seed, _stable(mset.name)])).random(mset.samples)
    return [{p.knob: p.at(float(x)) for p, x in zip(mset.params, row)} for row in u]


def _stable(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def _changes(spec: CalibrationSpec, knobs: dict, where: str) -> dict:
    """The ExperimentConfig changes of ``knobs`` (blends expanded to scene keys)."""
    plain, sim = {}, {}
    for knob, v in knobs.items():
        if knob.startswith("blend."):
            low, high = spec.blends[knob[6:]]
            t = float(v)
            if not 0.0 <= t <= 1.0:
                raise ValueError(f"{where}: {knob} must be in [0, 1], got {v!r}")
            for key in low:
                sim[key] = low[key] + t * (high[key] - low[key])
        else:
            plain[knob] = v
    changes, seed = knob_changes(plain, where)
    if seed is not None:
        raise ValueError(f"{where}: the seed is the calibration file's, not a knob")
    if sim:
        changes["sim_overrides"] = {**sim, **changes.get("sim_overrides", {})}
    return changes


def candidate_config(spec: CalibrationSpec, knobs: dict, protocol: str, where: str = "candidate",
                     name: str = "candidate") -> ExperimentConfig:
    """The experiment of one candidate: the protocol's preset (``search`` or ``predict``), the
    bench's fixed changes, the search's protocol changes (search only), then ``knobs``."""
    base = get_preset(spec.search_preset if protocol == "search" else spec.predict_preset)
    cfg = merge_changes(base, spec.bench, f"{where}: bench")
    if protocol == "search":
        cfg = merge_changes(cfg, spec.search, f"{where}: search")
    cfg = merge_changes(cfg, _changes(spec, knobs, where), where)
    cfg.name = f"{spec.name}:{name}"
    check_config(cfg, where)
    return cfg


# -- fit -------------------------------------------------------------------------------------------
def bench_statistics(out: Path, cfg: ExperimentConfig) -> dict:
    """The targets' bench statistics of a run's splits, and the share of viewpoints its plants reached."""
    from ..studies.bench_statistics import dataset_statistics

    layout = RunLayout(out, cfg)
    stats = {split: dataset_statistics(layout.plant_dirs(split)) for split in ("train", "test")}
    planned = cfg.views[0] * cfg.views[1]
    reached = [SequenceReader(d).num_frames / planned for split in ("train", "test") for d in layout.plant_dirs(split)]
    return {"train": stats["train"], "test": stats["test"], "min_reached": float(min(reached))}


def candidate_fit(targets: Targets, results: dict, stats: dict, test_plants: int,
                  order: str = "sequential") -> dict:
    """Each target's bench value, paper value, z and whether it is met; the weighted loss over
    the fitted ones (docs/calibration.md); eligibility (viewpoints reached)."""
    rows = {(r["model"], r["order"], float(r["threshold"])): r for r in results["summary"]["main"]}
    fits, num, den = [], 0.0, 0.0
    for t in targets.trackers:
        r = rows.get((t["model"], t.get("order", order), t["threshold"]))
        for m, paper in t["metrics"].items():
            if r is None:
                bench = float("nan")
            else:
                bench = float(r[m]) * (targets.idsw_plants / test_plants if m == "IDSW" else 1.0)
            tol = targets.tol(m, paper)
            z = (bench - paper) / tol
            fitted = t["fit"] and r is not None
            fits.append({"target": f"{t['model']} @ {t['threshold']:g}", "metric": m, "bench": bench, "paper": paper,
                         "z": z, "met": bool(abs(z) <= 1.0), "fit": fitted})
            if fitted:
                num, den = num + z * z, den + 1.0
    for s in targets.statistics:
        bench = float(stats[s["split"]][s["name"]])
        tol = targets.tol(s["name"], s["value"])
        z = (bench - s["value"]) / tol
        fits.append({"target": f"{s['name']} ({s['split']})", "metric": s["name"], "bench": bench,
                     "paper": s["value"], "z": z, "met": bool(abs(z) <= 1.0), "fit": s["fit"]})
        if s["fit"]:
            num, den = num + STATISTIC_WEIGHT * z * z, den + STATISTIC_WEIGHT
    loss = num / den if den else float("nan")
    return {"loss": loss if math.isfinite(loss) else float("inf"), "fits": fits,
            "eligible": bool(stats["min_reached"] >= MIN_REACHED), "min_reached": stats["min_reached"]}


# -- the search ------------------------------------------------------------------------------------
def run_candidate(cfg: ExperimentConfig, out: Path, seed: int, donors: list, engine, workers: int,
                  progress: bool, log: Callable[[str], None]) -> dict:
    """One experiment of the search or the prediction in ``out``, starting with the inputs a
    finished run of ``donors`` made from the same configuration; appends it to ``donors``."""
    from .runner import Experiment

    shared = share_inputs(out, cfg, seed, donors)
    if shared:
        log(f"   shared: {', '.join(sorted(shared))}")
    results = Experiment(cfg, out, seed=seed, workers=workers, progress=progress, log=log, engine=engine).run()
    donors.append((out, cfg, seed))
    return results


def run_calibration(path: "str | Path", out: "str | Path", engine: Any = "local", workers: int = 0,
                    progress: bool = True, log: Callable[[str], None] = print,
                    ray_address: Optional[str] = None) -> dict:
    """The search of every set (resumable candidate by candidate); writes ``out/calibration.json``,
    ``out/calibration.md`` and ``out/chosen/<set>.json``. Never reads the held-out file."""
    from .engines import make_engine

    spec = load_spec(path)
    out = Path(out)
    owned = isinstance(engine, str)
    eng = make_engine(engine, workers, ray_address) if owned else engine
    out.mkdir(parents=True, exist_ok=True)
    record: dict = {"spec": str(spec.path.name), "name": spec.name, "targets": spec.targets.name,
                    "search_preset": spec.search_preset, "search_seed": spec.search_seed,
                    "design_seed": spec.design_seed, "primary": spec.primary, "sets": {}}
    chosen: dict[str, dict] = {}
    donors: list = []
    try:
        for mset in spec.sets:
            start = dict(chosen[mset.extends]["knobs"]) if mset.extends else {}
            points = design(mset, spec.design_seed)
            candidates = ([dict(start)] if mset.extends else []) + [{**start, **p} for p in points]
            rows = []
            for k, knobs in enumerate(candidates):
                name = f"{mset.name}-{k:02d}"
                cfg = candidate_config(spec, knobs, "search", f"{spec.path}: set {mset.name}", name)
                log(f"== calibrate {name}: " + ", ".join(f"{kn}={_show(v)}" for kn, v in knobs.items()))
                where = out / "search" / mset.name / name
                results = run_candidate(cfg, where, spec.search_seed, donors, eng, workers, progress, log)
                fit = candidate_fit(spec.targets, results, bench_statistics(where, cfg), cfg.test_plants)
                rows.append({"name": name, "knobs": knobs, **fit})
            eligible = [r for r in rows if r["eligible"]]
            if not eligible:
                raise ValueError(f"set {mset.name}: no candidate reaches {MIN_REACHED:.0%} of its viewpoints")
            best = min(eligible, key=lambda r: r["loss"])  # first in design order on a tie
            chosen[mset.name] = {"candidate": best["name"], "knobs": best["knobs"], "loss": best["loss"]}
            record["sets"][mset.name] = {"description": mset.description, "extends": mset.extends,
                                         "params": [dataclasses.asdict(p) for p in mset.params],
                                         "unidentified": mset.unidentified, "candidates": rows,
                                         "chosen": chosen[mset.name]}
            for label, knobs in predicted_benches(mset, best["knobs"]):
                atomic_write_text(out / "chosen" / f"{label}.json", json.dumps(
                    {"set": mset.name, "label": label, "knobs": knobs,
                     "experiment_changes": _changes(spec, knobs, label)}, indent=1, default=json_default))
            _write_record(out, record)
    finally:
        if owned:
            eng.close()
    return record


def predicted_benches(mset: MechanismSet, knobs: dict) -> list[tuple[str, dict]]:
    """(label, knobs) of each bench the prediction runs for a set: the chosen values, once per
    combination of the values sequential order could not choose between."""
    if not mset.unidentified:
        return [(mset.name, dict(knobs))]
    import itertools

    names = list(mset.unidentified)
    out = []
    for combo in itertools.product(*mset.unidentified.values()):
        label = mset.name + "-" + "-".join(str(v) for v in combo)
        out.append((label, {**knobs, **dict(zip(names, combo))}))
    return out


def _show(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def json_default(v: Any) -> Any:
    """``json.dumps``'s ``default`` for the records: NumPy scalars and tuples."""
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, tuple):
        return list(v)
    raise TypeError(type(v))


def _write_record(out: Path, record: dict) -> None:
    atomic_write_text(out / "calibration.json", json.dumps(record, indent=1, default=json_default))
    atomic_write_text(out / "calibration.md", calibration_markdown(record))


def calibration_markdown(record: dict) -> str:
    lines = [f"# Calibration `{record['name']}` (targets `{record['targets']}`, selection plants: "
             f"`{record['search_preset']}` at seed {record['search_seed']}; primary set {record['primary']})", ""]
    for name, s in record["sets"].items():
        lines += [f"## Set {name}: {s['description']}", "",
                  "| candidate | " + " | ".join(p["knob"] for p in s["params"]) + " | reached | loss |",
                  "|---|" + "---|" * (len(s["params"]) + 2)]
        for r in s["candidates"]:
            mark = " **chosen**" if r["name"] == s["chosen"]["candidate"] else ""
            lines.append(f"| {r['name']}{mark} | " + " | ".join(_show(r["knobs"].get(p["knob"])) for p in s["params"])
                         + f" | {r['min_reached']:.2f}{'' if r['eligible'] else ' (not eligible)'} | {r['loss']:.2f} |")
        best = next(r for r in s["candidates"] if r["name"] == s["chosen"]["candidate"])
        lines += ["", f"Fit of {best['name']} (z = (bench - paper) / tolerance; met: |z| <= 1):", "",
                  "| target | metric | bench | paper | z | met | fitted |", "|---|---|---|---|---|---|---|"]
        for f in best["fits"]:
            if not math.isfinite(f["bench"]):  # a row the search's protocol does not run
                lines.append(f"| {f['target']} | {f['metric']} | n/a | {f['paper']:g} | | | no |")
                continue
            lines.append(f"| {f['target']} | {f['metric']} | {f['bench']:.3f} | {f['paper']:g} | {f['z']:+.2f} | "
                         f"{'yes' if f['met'] else 'no'} | {'yes' if f['fit'] else 'no'} |")
        met = sum(f["met"] for f in best["fits"] if f["fit"])
        lines += ["", f"{met} of {sum(f['fit'] for f in best['fits'])} fitted targets met.", ""]
    return "\n".join(lines)
