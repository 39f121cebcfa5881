"""Sweeps: the same protocol over many cells, each a set of changes to a base experiment.

A sweep file (TOML, checked in next to the study it serves, e.g.
``minksort/experiments/sweeps/error-sources.toml``) names a base experiment preset and either a
list of cells or a grid over named knobs::

    base = "ablation"              # an experiment preset (EXPERIMENT_PRESETS)
    seed = 0                       # the cells' seed (a grid may sweep it instead)
    [base_overrides]               # optional: ExperimentConfig fields for every cell
    epochs = 20

    # a list: each [[cell]] says what it changes
    [[cell]]
    name = "ideal"                 # a folder name: letters, digits, '-', '_', '.'
    [[cell]]
    name = "fruit-bias-high"
    source = "fruit bias"          # optional labels for the tables
    level = "high"
    seed = 3                       # optional: this cell's seed
    sim_overrides = { "sensor.model" = "l515", "sensor.bias_fruit" = 0.017 }

    # or a grid: one cell per combination, named after its values
    [grid]
    "sim.sensor.bias_fruit" = [0.0, 0.011, 0.017]   # scene preset key (section.key)
    "detector.roi_size" = [0, 28]                   # key of the `paper` detector's preset
    "tracker.position_gate" = [7.8147, 11.34]       # minksort.Tracker option
    "detect.covariance" = ["constant", "view"]      # detect_sequence option
    "net.hidden" = [32, 64]                         # FeatureNet option
    "epochs" = [5, 15]                              # an ExperimentConfig field
    seed = [0, 1]                                   # the experiment seed

A cell's other keys are ExperimentConfig fields; dict fields (``sim_overrides``,
``detector_overrides``, ``detect_options``, ``tracker_options``, ``net_options``) are merged into
the base's, so a cell says only what it changes. Every cell is checked before anything runs: an
unknown knob or option, a value outside a knob's range (the scene preset's, detector's and
tracker's own checks), an empty grid or an empty list of values is a ValueError naming the file
and the key.

Each cell is a full experiment (reduced by the base's options: ``losses = []``, ``test_sweep``,
``gt_experiment`` ...) in ``OUT/cells/<name>/``, resumable cell by cell as any experiment, on
either engine (:mod:`.engines`). ``OUT/sweep.json`` and ``OUT/sweep.md`` collect per cell and
model the sequential and random HOTA, the drop (sequential minus random HOTA: what random order
costs) with a paired t-test over the shared subsets, AssA, IDSW, DetRe and DetPr;
``OUT/sweep.csv`` has one row per cell x model x order with every swept knob's value in the
cell; ``OUT/sweep-drop.png`` the drop per cell, and ``OUT/figures/knob-<knob>.png`` one figure
per swept knob (HOTA in both orders and the drop against the knob's value, averaged over the
cells that share it).

(~600 lines: the sweep file's format, its checks, the cells' run and the sweep's tables and
figures are one file format end to end, each part a few functions; the figures would go first.)
"""

from __future__ import annotations

import csv
import dataclasses
import inspect
import io
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..io.atomic import atomic_write_text
from ..io.toml import load_toml
from .config import ExperimentConfig, get_preset
from .paper import BASELINE
from .stats import paired_ttest, significance_stars

__all__ = ["Cell", "load_sweep", "sweep_cells", "knob_changes", "merge_changes", "check_config", "cell_configs", "run_sweep", "sweep_rows", "csv_rows",
           "sweep_markdown", "plot_drops", "plot_knob", "swept_knobs", "CELLS_DIR"]

_DICT_FIELDS = ("sim_overrides", "detector_overrides", "detect_options", "tracker_options", "net_options")
_LABELS = ("name", "source", "level")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
#: knob prefix -> the ExperimentConfig dict field it sets
_KNOB_PREFIX = {"sim": "sim_overrides", "detector": "detector_overrides", "detect": "detect_options",
                "tracker": "tracker_options", "net": "net_options"}
#: the cells' experiments live in OUT/cells/<name>/ (OUT/<name>/ in sweeps made before)
CELLS_DIR = "cells"
_ORDERS = ("sequential", "random")
_METRICS = ("HOTA", "AssA", "DetRe", "DetPr", "IDSW", "MOTA")


@dataclass
class Cell:
    """One cell: its folder name, table labels, the knobs it sets, its seed and config."""

    name: str
    labels: dict
    knobs: dict
    seed: int
    cfg: ExperimentConfig
    #: the value of every swept knob in this cell (its own, or the base's), see swept_knobs
    values: dict = field(default_factory=dict)


# -- knobs ---------------------------------------------------------------------------------------
def _knob_target(knob: str, where: str) -> tuple[str, str | None]:
    """(ExperimentConfig field, key inside that dict field or None) of a knob name."""
    known = {f.name for f in dataclasses.fields(ExperimentConfig)} - {"name"}
    head, _, rest = knob.partition(".")
    if head in _KNOB_PREFIX and rest:
        return _KNOB_PREFIX[head], rest
    if knob in known and knob not in _DICT_FIELDS:
        return knob, None
    raise ValueError(f"{where}: unknown knob {knob!r} (an ExperimentConfig field, 'seed', or "
                     f"{', '.join(p + '.KEY' for p in _KNOB_PREFIX)})")


def knob_changes(knobs: dict, where: str) -> tuple[dict, int | None]:
    """``{knob: value}`` -> the cell changes (as a [[cell]] would write them) and the seed of a grid point."""
    changes: dict[str, Any] = {}
    seed = None
    for knob, value in knobs.items():
        if knob == "seed":
            seed = value
            continue
        fld, key = _knob_target(knob, where)
        if key is None:
            changes[fld] = value
        else:
            changes.setdefault(fld, {})[key] = value
    return changes, seed


def _flat_knobs(changes: dict) -> dict:
    """The knobs a [[cell]]'s changes set, named as in a grid (``sim.sensor.model``, ``epochs``)."""
    prefix = {v: k for k, v in _KNOB_PREFIX.items()}
    out = {}
    for key, value in changes.items():
        if key in _DICT_FIELDS and isinstance(value, dict):
            out.update({f"{prefix[key]}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "-".join(_fmt(v) for v in value) if value else "none"
    return str(value)


def _grid_cells(grid: Any, where: str) -> list[dict]:
    """[[cell]]-like dicts (name, changes, seed) of every combination of a [grid] table."""
    if not isinstance(grid, dict) or not grid:
        raise ValueError(f"{where}: [grid] is empty (give each knob a list of values)")
    for knob, values in grid.items():
        if not isinstance(values, list):
            raise ValueError(f"{where}: grid knob {knob!r} must be a list of values, got {values!r}")
        if not values:
            raise ValueError(f"{where}: grid knob {knob!r} has no values (an empty list)")
        if knob != "seed":
            _knob_target(knob, where)
    # a cell's name shows each knob by its last part when that is unambiguous
    last = [k.rsplit(".", 1)[-1] for k in grid]
    shown = [s if last.count(s) == 1 else k for s, k in zip(last, grid)]
    cells = []
    for combo in itertools.product(*grid.values()):
        knobs = dict(zip(grid, combo))
        name = "_".join(f"{s}-{_fmt(v)}" for s, v in zip(shown, combo))
        name = re.sub(r"[^A-Za-z0-9_.-]", "-", name)
        changes, seed = knob_changes(knobs, where)
        cells.append({"name": name, "changes": changes, "seed": seed, "knobs": knobs})
    return cells


# -- loading and validation ----------------------------------------------------------------------
def load_sweep(path: "str | Path") -> dict:
    """The validated sweep: ``{"base", "seed", "base_overrides", "cells" | "grid", "path"}``.

    Every cell is built and checked here (:func:`sweep_cells`), so that a bad file fails
    before any cell runs."""
    path = Path(path)
    spec = load_toml(path, "sweep file")
    unknown = set(spec) - {"base", "seed", "base_overrides", "cell", "grid", "description"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {sorted(unknown)}")
    if "base" not in spec:
        raise ValueError(f"{path}: missing 'base' (an experiment preset)")
    if "cell" in spec and "grid" in spec:
        raise ValueError(f"{path}: give either [[cell]] entries or a [grid], not both")
    out = {"base": spec["base"], "seed": spec.get("seed", 0),
           "base_overrides": dict(spec.get("base_overrides") or {}), "path": str(path)}
    if "grid" in spec:
        out["grid"] = spec["grid"]
        _grid_cells(spec["grid"], f"{path}")
    else:
        cells = spec.get("cell") or []
        if not cells:
            raise ValueError(f"{path}: no [[cell]] entries (or a [grid])")
        names = set()
        for k, c in enumerate(cells):
            name = c.get("name")
            if not isinstance(name, str) or not _NAME.match(name):
                raise ValueError(f"{path}: cell {k}: 'name' must be a folder name (letters, digits, - _ .)")
            if name in names:
                raise ValueError(f"{path}: cell name {name!r} used twice")
            names.add(name)
        out["cells"] = cells
    sweep_cells(out, values=False)  # every cell must make a valid, runnable config
    return out


def merge_changes(base: ExperimentConfig, changes: dict, where: str) -> ExperimentConfig:
    """``base`` with a cell's ``changes`` (dict fields merged key by key); errors name ``where``."""
    known = {f.name for f in dataclasses.fields(ExperimentConfig)}
    cfg = dataclasses.replace(base)
    for key, value in changes.items():
        if key not in known:
            raise ValueError(f"{where}: unknown experiment option {key!r}")
        if key in _DICT_FIELDS:
            if not isinstance(value, dict):
                raise ValueError(f"{where}: {key} must be a table")
            value = {**getattr(cfg, key), **value}
        elif isinstance(getattr(cfg, key), tuple) and isinstance(value, list):
            value = tuple(value)
        setattr(cfg, key, value)
    return cfg


def _check_seed(seed: Any, where: str) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"{where}: seed must be a non-negative integer, got {seed!r}")
    return seed


def _detect_option_names() -> set:
    from ..perception.localise import detections_from_masks

    params = inspect.signature(detections_from_masks).parameters
    return {n for n, p in params.items() if p.kind == p.KEYWORD_ONLY and n != "seed"}


def check_config(cfg: ExperimentConfig, where: str) -> None:
    """What the cell's stages would refuse, refused now: scene keys and their ranges (with the
    run's views, size and leaf densities), detector parameters, detection, tracker and network
    options. Errors name ``where`` and the key."""
    from .. import Tracker
    from ..features import FeatureNet
    from ..sim.config import resolve_config
    from ..sim.detector import SimulatedDetector

    def scene(extra: dict) -> None:
        ov = {**cfg.sim_overrides, "views.heights": cfg.views[0], "views.angles": cfg.views[1],
              "camera.width": cfg.width, "camera.height": cfg.height, **extra}
        try:
            resolve_config(cfg.sim_preset, ov)
        except ValueError as exc:
            raise ValueError(f"{where}: sim_overrides: {exc}") from None

    scene({})
    for dens in cfg.leaf_densities:
        scene({cfg.leaf_density_key: dens})
    try:
        SimulatedDetector("paper", **cfg.detector_overrides)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: detector_overrides: {exc}") from None
    bad = sorted(set(cfg.detect_options) - _detect_option_names())
    if bad:
        raise ValueError(f"{where}: detect_options: unknown option(s) {bad} "
                         f"(known: {sorted(_detect_option_names())})")
    try:
        Tracker(**cfg.tracker_options)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: tracker_options: {exc}") from None
    try:
        FeatureNet(**cfg.net_options)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: net_options: {exc}") from None


def sweep_cells(spec: dict, values: bool = True) -> list[Cell]:
    """Every cell of a sweep (file order, or the grid's combinations), checked; with the value
    of each swept knob in each cell (:func:`swept_knobs`) unless ``values`` is False."""
    where0 = spec.get("path", "sweep")
    base = merge_changes(get_preset(spec["base"]), spec["base_overrides"], f"{where0}: base_overrides")
    default_seed = _check_seed(spec["seed"], f"{where0}: seed")
    if "grid" in spec:
        raw = _grid_cells(spec["grid"], where0)
        # each value alone first, so that an error names the knob and value, not a cell
        for knob, vals in spec["grid"].items():
            for v in vals:
                where = f"{where0}: grid knob {knob!r} = {v!r}"
                changes, seed = knob_changes({knob: v}, where)
                if seed is not None:
                    _check_seed(seed, where)
                check_config(merge_changes(base, changes, where), where)
    else:
        raw = []
        for c in spec["cells"]:
            changes = {k: v for k, v in c.items() if k not in _LABELS and k != "seed"}
            raw.append({"name": c["name"], "changes": changes, "seed": c.get("seed"),
                        "labels": {k: c[k] for k in _LABELS if k in c}, "knobs": _flat_knobs(changes)})
    cells = []
    for r in raw:
        where = f"{where0}: cell {r['name']}"
        cfg = merge_changes(base, r["changes"], where)
        cfg.name = f"{base.name}:{r['name']}"
        check_config(cfg, where)
        seed = default_seed if r["seed"] is None else _check_seed(r["seed"], where)
        knobs = dict(r["knobs"])
        if "seed" in spec.get("grid", {}):
            knobs["seed"] = seed
        cells.append(Cell(r["name"], r.get("labels") or {"name": r["name"]}, knobs, seed, cfg))
    if len({c.name for c in cells}) != len(cells):
        raise ValueError(f"{where0}: grid values give two cells the same name")
    if values:
        knobs = swept_knobs(cells)
        for c in cells:
            scene: dict = {}  # the cell's resolved scene config, made on first need
            c.values = {k: _knob_value(c, k, scene) for k in knobs}
    return cells


def cell_configs(spec: dict) -> list[tuple[dict, ExperimentConfig]]:
    """(labels, config) of every cell, in file order."""
    return [(c.labels, c.cfg) for c in sweep_cells(spec)]


def swept_knobs(cells: list[Cell]) -> list[str]:
    """The knobs any cell sets, in order of first appearance."""
    return list(dict.fromkeys(k for c in cells for k in c.knobs))


def _knob_value(cell: Cell, knob: str, scene: dict) -> Any:
    """The knob's value in the cell: its own setting, else what the base gives it. ``scene``
    caches the cell's resolved scene config (one resolve per cell, not per knob)."""
    if knob in cell.knobs:
        return cell.knobs[knob]
    if knob == "seed":
        return cell.seed
    fld, key = _knob_target(knob, "knob")
    if key is None:
        v = getattr(cell.cfg, fld)
        return list(v) if isinstance(v, tuple) else v
    try:
        if fld == "sim_overrides":
            from ..sim.config import resolve_config

            section, name = key.split(".", 1)
            if not scene:
                scene.update(resolve_config(cell.cfg.sim_preset, cell.cfg.sim_overrides))
            return scene[section][name]
        if fld == "detector_overrides":
            from ..sim.detector import SimulatedDetector

            return SimulatedDetector("paper", **cell.cfg.detector_overrides).params[key]
        if fld == "tracker_options":
            from .. import Tracker

            return getattr(Tracker(**cell.cfg.tracker_options), key)
        if fld == "detect_options":
            from ..perception.localise import detections_from_masks

            d = inspect.signature(detections_from_masks).parameters[key].default
            return list(d) if isinstance(d, tuple) else d
        if fld == "net_options":
            return None  # the network's defaults live in Rust
    except (KeyError, AttributeError, ValueError, TypeError):
        pass
    return None


# -- tables ----------------------------------------------------------------------------------------
def sweep_rows(labels: dict, results: dict) -> list[dict]:
    """Per model of one cell's results: sequential / random means, the drop, its paired t-test."""
    thr = results["config"]["main_threshold"]
    runs = [r for r in results["runs"] if r["threshold"] == thr]
    rows = []
    for model in sorted({r["model"] for r in runs}, key=lambda m: (m != BASELINE, m)):
        by = {o: sorted((r for r in runs if r["model"] == model and r["order"] == o), key=lambda r: r["subset"])
              for o in _ORDERS}
        row = dict(labels, model=model)
        for o, rs in by.items():
            for m in _METRICS:
                row[f"{o}_{m}"] = float(np.mean([r["metrics"][m] for r in rs])) if rs else float("nan")
        seq = [r["metrics"]["HOTA"] for r in by["sequential"]]
        rnd = [r["metrics"]["HOTA"] for r in by["random"]]
        row["drop"] = row["sequential_HOTA"] - row["random_HOTA"]
        p = paired_ttest(rnd, seq) if len(seq) == len(rnd) >= 2 else float("nan")
        row["drop_p"], row["drop_stars"] = p, significance_stars(p)
        row["mean_visible_fraction"] = results.get("test_mean_visible_fraction")
        rows.append(row)
    return rows


def csv_rows(cells: list[Cell], rows: list[dict]) -> tuple[list[str], list[list]]:
    """(header, rows) of sweep.csv: one row per cell x model x order, knobs first."""
    knobs = swept_knobs(cells)
    by_name = {c.name: c for c in cells}
    head = ["cell", "seed"] + knobs + ["model", "order"] + list(_METRICS) + ["drop", "drop_p"]
    out = []
    for r in rows:
        cell = by_name[r["name"]]
        for o in _ORDERS:
            out.append([cell.name, cell.seed] + [_csv_value(cell.values.get(k)) for k in knobs]
                       + [r["model"], o] + [r[f"{o}_{m}"] for m in _METRICS] + [r["drop"], r["drop_p"]])
    return head, out


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def _csv_text(head: list[str], rows: list[list]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for row in rows:
        w.writerow([f"{v:.4f}" if isinstance(v, float) and np.isfinite(v) else
                    ("" if isinstance(v, float) else v) for v in row])
    return buf.getvalue()


def sweep_markdown(rows: list[dict]) -> str:
    head = ["cell", "source", "level", "model", "seq HOTA", "random HOTA", "drop", "seq AssA", "random AssA",
            "seq IDSW", "random IDSW", "DetRe", "DetPr"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["name"], r.get("source", ""), r.get("level", ""), r["model"],
            f"{r['sequential_HOTA']:.2f}", f"{r['random_HOTA']:.2f}", f"{r['drop']:.2f}{r['drop_stars']}",
            f"{r['sequential_AssA']:.2f}", f"{r['random_AssA']:.2f}",
            f"{r['sequential_IDSW']:.1f}", f"{r['random_IDSW']:.1f}",
            f"{r['sequential_DetRe']:.2f}", f"{r['sequential_DetPr']:.2f}"]) + " |")
    return "\n".join(lines) + "\n"


# -- running ---------------------------------------------------------------------------------------
def cell_dir(out: Path, name: str) -> Path:
    """Where a cell's experiment lives: OUT/cells/<name>/, or OUT/<name>/ when an older sweep
    left its experiment there (resumed where it is)."""
    legacy = Path(out) / name
    if (legacy / "config.json").exists() and not (Path(out) / CELLS_DIR / name).exists():
        return legacy
    return Path(out) / CELLS_DIR / name


def run_sweep(path: "str | Path", out: "str | Path", workers: int = 0, progress: bool = True,
              log: Callable[[str], None] = print, only: list[str] | None = None,
              engine: Any = "local", ray_address: str | None = None, share: bool = True,
              input_cache: Any = None) -> list[dict]:
    """Run every cell (or the cells named in ``only``; the others' finished results stay in the
    tables) of the sweep file into ``out``, on ``engine`` (a name of :data:`.engines.ENGINES` or
    an Engine, shared by every cell).

    With ``share``, a cell starts with the plants, networks and detections of a finished cell
    whose configuration determines them alike (:func:`.shared_inputs.share_inputs`, hard links):
    cells that differ only in a detector threshold or a tracker option track and evaluate only.
    ``input_cache`` (an :class:`.shared_inputs.InputCache`) is given to every cell's experiment."""
    from ..progress import progress_bar
    from .engines import make_engine
    from .runner import Experiment
    from .shared_inputs import share_inputs

    spec = load_sweep(path)  # every cell checked before any runs
    cells = sweep_cells(spec)
    if only:
        missing = sorted(set(only) - {c.name for c in cells})
        if missing:
            raise ValueError(f"{path}: --only names no cell: {missing}")
    owned = isinstance(engine, str)
    eng = make_engine(engine, workers, ray_address) if owned else engine  # a missing Ray: before any write
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    # finished cells (of this run or an earlier one) whose inputs a later cell may take
    donors = [(cell_dir(out, c.name), c.cfg, c.seed) for c in cells]
    bar = progress_bar(total=len(cells), desc="sweep", unit="cell", enabled=progress, leave=True,
                       position=0)
    try:
        for cell in cells:
            where = cell_dir(out, cell.name)
            if only and cell.name not in only:
                done = where / "results.json"
                if done.exists():  # a cell run before keeps its row in the tables
                    rows += sweep_rows(cell.labels, json.loads(done.read_text()))
                bar.update(1)
                continue
            bar.set_postfix_str(cell.name)
            log(f"== cell {cell.name}")
            if share:
                shared = share_inputs(where, cell.cfg, cell.seed, [d for d in donors if d[0] != where])
                if shared:
                    log(f"   shared: {', '.join(f'{k} of {Path(v).name}' for k, v in sorted(shared.items()))}")
            exp = Experiment(cell.cfg, where, seed=cell.seed, workers=workers, progress=progress, log=log,
                             engine=eng, input_cache=input_cache)
            rows += sweep_rows(cell.labels, exp.run())
            _write(out, spec, cells, rows)
            bar.update(1)
    finally:
        bar.close()
        if owned:
            eng.close()
    _write(out, spec, cells, rows)
    return rows


# -- figures ---------------------------------------------------------------------------------------
def plot_drops(rows: list[dict], path: Path) -> Path:
    """The random-minus-sequential HOTA drop per cell and model (bars), the paper's 3D-SORT
    drop (18.0) as a line."""
    from .report import pyplot, save_figure

    plt = pyplot()
    models = sorted({r["model"] for r in rows}, key=lambda m: (m != BASELINE, m))
    cells = list(dict.fromkeys(r["name"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(cells) + 2), 4.2))
    width = 0.8 / max(1, len(models))
    for i, m in enumerate(models):
        vals = [next((r["drop"] for r in rows if r["name"] == c and r["model"] == m), np.nan) for c in cells]
        ax.bar(np.arange(len(cells)) + i * width, vals, width, label=m)
    ax.axhline(42.8 - 24.79, color="k", ls="--", lw=1, label="paper, 3D-SORT (real data)")
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_xticks(np.arange(len(cells)) + width * (len(models) - 1) / 2)
    ax.set_xticklabels(cells, rotation=60, ha="right", fontsize=7)
    ax.set(ylabel="HOTA drop, sequential - random", title="Random-order drop per cell")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    return save_figure(plt, fig, path)


def _sort_key(v: Any) -> tuple:
    return (0, float(v), "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0.0, json.dumps(v))


def plot_knob(cells: list[Cell], rows: list[dict], knob: str, path: Path) -> Path:
    """HOTA (sequential solid, random dashed) and the drop against one knob's value, per model;
    each point the mean over the cells with that value."""
    from .report import pyplot, save_figure

    plt = pyplot()
    value_of = {c.name: c.values.get(knob) for c in cells}
    values = sorted({json.dumps(v) for v in value_of.values()}, key=lambda s: _sort_key(json.loads(s)))
    xs = np.arange(len(values))
    models = sorted({r["model"] for r in rows}, key=lambda m: (m != BASELINE, m))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9.0, 3.6))
    for i, m in enumerate(models):
        colour = f"C{i}"

        def mean(col, v):
            got = [r[col] for r in rows if r["model"] == m and json.dumps(value_of[r["name"]]) == v]
            return float(np.mean(got)) if got else np.nan

        ax1.plot(xs, [mean("sequential_HOTA", v) for v in values], "o-", color=colour, label=f"{m}, sequential")
        ax1.plot(xs, [mean("random_HOTA", v) for v in values], "s--", color=colour, label=f"{m}, random")
        ax2.plot(xs, [mean("drop", v) for v in values], "o-", color=colour, label=m)
    labels = [_fmt(json.loads(v)) if json.loads(v) is not None else "(default)" for v in values]
    for ax in (ax1, ax2):
        ax.set_xticks(xs)
        ax.set_xticklabels(labels, rotation=30 if len(values) > 4 else 0, ha="right" if len(values) > 4 else "center",
                           fontsize=8)
        ax.set_xlabel(knob)
        ax.grid(alpha=0.3)
    ax1.set(ylabel="HOTA", title="HOTA per order")
    ax2.axhline(0.0, color="grey", lw=0.5)
    ax2.set(ylabel="HOTA drop, sequential - random", title="Random-order drop")
    ax1.legend(fontsize=6)
    ax2.legend(fontsize=6)
    return save_figure(plt, fig, path)


def knob_figure_name(knob: str) -> str:
    return "knob-" + re.sub(r"[^A-Za-z0-9_.-]", "_", knob) + ".png"


def _write(out: Path, spec: dict, cells: list[Cell], rows: list[dict]) -> None:
    from .stages import jsonable

    atomic_write_text(out / "sweep.json", json.dumps(jsonable({"sweep": spec, "rows": rows}), indent=1))
    atomic_write_text(out / "sweep.csv", _csv_text(*csv_rows(cells, rows)))
    figures = []
    if rows:
        plot_drops(rows, out / "sweep-drop.png")
        done = {r["name"] for r in rows}
        for knob in swept_knobs(cells):
            # a knob with one value among the finished cells has no curve to show yet
            if len({json.dumps(c.values.get(knob)) for c in cells if c.name in done}) < 2:
                continue
            name = knob_figure_name(knob)
            (out / "figures").mkdir(exist_ok=True)
            plot_knob([c for c in cells if c.name in done], rows, knob, out / "figures" / name)
            figures.append((knob, name))
    md = (f"# Sweep `{Path(spec['path']).name}` (base `{spec['base']}`, seed {spec['seed']})\n\n"
          + sweep_markdown(rows)
          + "\ndrop: sequential minus random HOTA (what random order costs), stars: paired t-test over "
            "the subsets; every row per order in sweep.csv.\n")
    for knob, name in figures:
        md += f"\n## {knob}\n\n![{knob}](figures/{name})\n"
    atomic_write_text(out / "sweep.md", md)
