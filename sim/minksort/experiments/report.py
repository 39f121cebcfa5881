"""Tables and figures of an experiment run: ``DIR/results.md`` and ``DIR/figures/*.png``.

The report reads only the run folder (``results.json``, the training histories, the saved
test-frame tracks, the dataset): it never tracks or trains anything itself.

Tables use the paper's columns (HOTA, DetRe, DetPr, AssA, MOTA, IDSW), a configuration's value
is the mean over the viewpoint subsets, and stars mark a paired t-test against 3D-SORT
(* p < 0.05, ** p < 0.01, *** p < 0.001). The paper's own numbers (real greenhouse data) are
printed beside ours for reference; they are not expected to match synthetic plants.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_open, atomic_write_text
from ..io.dataset import SequenceReader
from .config import ExperimentConfig
from .layout import RunLayout
from .paper import BASELINE, PAPER_DETECTOR, PAPER_TABLE, TABLE_METRICS

__all__ = ["main_table_markdown", "write_report", "report_markdown", "digest", "DIGEST_KEYS", "plot_training_curves", "write_curves_csv"]


def _fmt(entry: dict, m: str) -> str:
    v = entry[m]
    text = f"{v:.1f}" if m == "IDSW" else f"{v:.2f}"
    return text + entry.get(m + "_stars", "")


def _table(entries: list[dict], key_cols: list[str], paper: dict | None = None) -> str:
    head = key_cols + TABLE_METRICS
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in entries:
        lines.append("| " + " | ".join([str(e[k]) for k in key_cols] +
                                       [_fmt(e, m) for m in TABLE_METRICS]) + " |")
        if paper is not None:
            ref = paper.get((e.get("order"), e.get("model")))
            if ref is not None:
                lines.append("| " + " | ".join(["*paper*" if i == 0 else f"*{e[k]}*"
                                                for i, k in enumerate(key_cols)]) + " | " +
                             " | ".join(f"*{v:g}*" for v in ref) + " |")
    return "\n".join(lines)


def _model_order(name: str) -> tuple:
    return (name != BASELINE, name)


def main_table_markdown(results: dict, cfg: ExperimentConfig | None = None) -> str:
    """The sequential/random table at the main detector threshold (what ``make demo`` prints)."""
    cfg_json = results["config"]
    thr = cfg_json["main_threshold"]
    rows = [e for e in results["summary"]["main"] if e["threshold"] == thr]
    out = []
    for order in cfg_json["orders"]:
        es = sorted([e for e in rows if e["order"] == order], key=lambda e: _model_order(e["model"]))
        out.append(f"### {order} order (detector threshold {thr})\n")
        out.append(_table(es, ["model"], paper={(order, k[1]): v for k, v in PAPER_TABLE.items()
                                                  if k[0] == order}))
        out.append("")
    return "\n".join(out)


#: what of results.json the report's text reads (:func:`report_markdown`); :func:`digest` keeps these
DIGEST_KEYS = ("config", "seed", "seconds", "chosen_lambda", "feature_gates", "feature_diagnostics",
               "detection_diagnostics", "test_mean_visible_fraction", "summary")


def digest(results: dict) -> dict:
    """The part of a run's results the report's tables are made from: :data:`DIGEST_KEYS`, and of
    each summary entry its keys and means with their stars (not the per-subset values, standard
    deviations and p-values). ``report_markdown(digest(r)) == report_markdown(r)``; a digest is
    small enough to keep beside the docs that quote a run (docs/tables/experiment.py)."""
    def entry(e: dict) -> dict:
        return {k: v for k, v in e.items() if not k.endswith(("_subsets", "_std", "_p"))}

    out = {k: results[k] for k in DIGEST_KEYS if k in results}
    out["summary"] = {k: [entry(e) for e in v] if isinstance(v, list) else v
                      for k, v in results["summary"].items()}
    return out


def write_report(out: "str | Path", results: dict | None = None) -> None:
    """Write DIR/results.md and DIR/figures/ for a finished experiment in ``out``
    (``results`` defaults to DIR/results.json)."""
    out = Path(out)
    if results is None:
        results = json.loads((out / "results.json").read_text())
    layout = RunLayout(out, results["config"])
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    hists = {}
    for loss in results["config"]["losses"]:
        p = layout.history_path(loss)
        if p.exists():
            hists[loss] = json.loads(p.read_text())
    figures = []
    if hists:
        figures.append(plot_training_curves(hists, fig_dir / "fig5_training_curves.png"))
    figures += plot_lambda_sweep(results, fig_dir)
    figures += plot_occlusion(results, fig_dir)
    figures += draw_test_frame(layout, results, fig_dir)
    md = report_markdown(results)
    if figures:
        md += "## Figures\n\n" + "\n".join(f"![{f.stem}](figures/{f.name})" for f in figures) + "\n"
    atomic_write_text(out / "results.md", md)


def report_markdown(results: dict, lambda_sweeps: bool = True) -> str:
    """The report's text (title, settings, tables) of a run's results (or their :func:`digest`);
    :func:`write_report` adds the figures. ``lambda_sweeps=False`` leaves out the per-lambda
    tables (a hundred rows and more; the docs quote the rest)."""
    cfg = results["config"]
    summary = results["summary"]
    md = [f"# MinkSORT on synthetic plants: preset `{cfg['name']}`, seed {results['seed']}\n"]
    md.append(
        f"{cfg['train_plants']} training plants, {cfg['test_plants']} test plants, "
        f"{cfg['views'][0]}x{cfg['views'][1]} viewpoints at {cfg['width']}x{cfg['height']}; "
        f"{cfg['subsets']} subsets of {cfg['subset_fraction']:.0%} of the viewpoints; "
        f"values are means over the subsets of metrics TrackEval-combined over the test plants. "
        f"Stars: paired t-test (scipy.stats.ttest_rel, two-sided) against 3D-SORT over the "
        f"subsets, * p < 0.05, ** p < 0.01, *** p < 0.001. Rows in *italics* are the paper's "
        f"numbers on real greenhouse data, for reference only. Run time {results['seconds']:.0f} s.\n"
    )
    md.append("Appearance weight chosen per loss on the training plants: " +
              ", ".join(f"{k}: {v:g}" for k, v in results["chosen_lambda"].items()) +
              "; feature gates (tau): " +
              ", ".join(f"{k}: {v:.3f}" for k, v in results["feature_gates"].items()) + ".\n")
    if results.get("feature_diagnostics"):
        md.append("Feature diagnostics on the test plants (`paper` detections of real tomatoes): "
                  "share whose nearest neighbour in feature space is the same tomato (all / "
                  "among detections with another tomato within 10 cm), median and 95 % quantile "
                  "of the nearest same-tomato distance, share of those above the gate:\n")
        lines = ["| loss | nearest same (all) | nearest same (10 cm) | median | q95 | tau | "
                 "over gate |", "|---|---|---|---|---|---|---|"]
        keys = ("nearest_is_same_tomato", "nearest_within_radius_is_same_tomato", "same_tomato_min_distance_median",
                "same_tomato_min_distance_q95", "feature_gate", "true_matches_over_gate")
        for loss, d in results["feature_diagnostics"].items():
            # a share or distance over no detection (none above a high threshold) is None: "-"
            lines.append(f"| {loss} | " + " | ".join("-" if d[k] is None else f"{d[k]:.3f}" for k in keys) + " |")
        md.append("\n".join(lines) + "\n")
    dd = results.get("detection_diagnostics")
    if dd:
        corr = dd["neighbour_error_correlation"]
        md.append("Detection errors across the path (test plants, `paper` detections of real tomatoes): "
                  f"correlation of a tomato's centre error between neighbouring views "
                  f"{'n/a' if corr is None else format(corr, '.3f')} ({dd['neighbour_pairs']} pairs); "
                  "median distance between two detections of one tomato by the angle between their "
                  "views: " + ", ".join(f"{b['angle_deg'][0]}-{b['angle_deg'][1]} deg "
                                        f"{1000 * b['median_disagreement_m']:.1f} mm"
                                        for b in dd["disagreement_by_angle"]) + ".\n")
    md.append("## Main table\n")
    md.append(main_table_markdown(results))

    if len(cfg["thresholds"]) > 1:
        md.append("## Detector thresholds (Table 2)\n")
        es = sorted(summary["main"], key=lambda e: (e["order"], e["threshold"],
                                                    _model_order(e["model"])))
        md.append(_table(es, ["order", "threshold", "model"]))
        md.append("\nPaper, 3D-SORT DetRe / DetPr: " +
                  "; ".join(f"{t}: {r:g} / {p:g}" for t, (r, p) in PAPER_DETECTOR.items()) + "\n")

    if "gt_masks" in summary:
        md.append("## Ground-truth masks as detections, recall reduced by random removal\n")
        md.append("`recall` is the share of ground-truth masks kept; the DetRe column is the "
                  "recall achieved, lower because a mask without valid depth (fruit nearer than "
                  "the camera's minimum range, or fully dropped by depth noise) gives no 3D "
                  "detection.\n")
        es = sorted(summary["gt_masks"], key=lambda e: (e["order"], -e["recall"],
                                                        _model_order(e["model"])))
        md.append(_table(es, ["order", "recall", "model"]))
        md.append("")

    if "occlusion" in summary:
        md.append("## Occlusion stress test (leaf density)\n")
        es = sorted(summary["occlusion"], key=lambda e: (e["order"], e["leaf_density"],
                                                         _model_order(e["model"])))
        lines = ["| order | leaf density | mean visible fraction | model | HOTA | AssA | IDSW |",
                 "|---|---|---|---|---|---|---|"]
        for e in es:
            lines.append(f"| {e['order']} | {e['leaf_density']:g} | "
                         f"{e['mean_visible_fraction']:.3f} | {e['model']} | {_fmt(e, 'HOTA')} | "
                         f"{_fmt(e, 'AssA')} | {_fmt(e, 'IDSW')} |")
        md.append("\n".join(lines))
        md.append("\n### Metrics by visible-fraction bin of the ground truth\n")
        md.append("Ground truth outside the bin is ignored with TrackEval's distractor rule "
                  "(tracker boxes matched to it are removed too); unmatched false positives "
                  "count in every bin, so read DetRe and AssA per bin, not DetPr or MOTA.\n")
        lines = ["| order | leaf density | model | bin | " + " | ".join(TABLE_METRICS) + " |",
                 "|" + "---|" * (4 + len(TABLE_METRICS))]
        for e in es:
            for b, ms in e["visibility_bins"].items():
                lines.append(f"| {e['order']} | {e['leaf_density']:g} | {e['model']} | {b} | " +
                             " | ".join(f"{ms[m]:.2f}" for m in TABLE_METRICS) + " |")
        md.append("\n".join(lines))
        md.append("")

    for key, title in (("lambda_sweep_train", "Appearance-weight sweep, training plants "
                        "(selection)"),
                       ("lambda_sweep_test", "Appearance-weight sweep, test plants (Figure 6)")):
        if key in summary and lambda_sweeps:
            md.append(f"## {title}\n")
            lines = ["| model | lambda | order | HOTA | AssA | IDSW |", "|---|---|---|---|---|---|"]
            for e in sorted(summary[key], key=lambda e: (e["model"], e["order"], e["lambda"])):
                lines.append(f"| {e['model']} | {e['lambda']:g} | {e['order']} | "
                             f"{e['HOTA']:.2f} | {e['AssA']:.2f} | {e['IDSW']:.1f} |")
            md.append("\n".join(lines))
            md.append("")

    return "\n".join(md) + "\n"


# --------------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------------


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(plt, fig, path: Path) -> Path:
    """Lay out, write (PNG, 110 dpi, atomically) and close one figure."""
    fig.tight_layout()
    try:
        with atomic_open(path, "wb", suffix=".png") as fh:
            fig.savefig(fh, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path


def plot_training_curves(hists: dict, path: "str | Path", title: str = "") -> Path:
    """The paper's Figure 5: loss and top-1 accuracy per epoch, training and validation, one
    line per entry of ``hists`` (label -> history dict of :meth:`FeatureNet.fit`)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for label, h in hists.items():
        for split, style in (("train", "-"), ("val", "--")):
            for ax, key, scale in ((axes[0], f"{split}_loss", 1.0), (axes[1], f"{split}_acc", 100.0)):
                vals = [np.nan if v is None else scale * v for v in h.get(key) or []]
                if vals and not np.all(np.isnan(vals)):
                    ax.plot(np.arange(1, len(vals) + 1), vals, style, label=f"{label} {split}")
    axes[0].set(xlabel="epoch", ylabel="loss", title="training loss")
    axes[1].set(xlabel="epoch", ylabel="top-1 accuracy (%)", title="ID classification accuracy",
                ylim=(0, 100))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return save_figure(plt, fig, Path(path))


def write_curves_csv(hist: dict, path: "str | Path") -> None:
    """Per-epoch curves as CSV (atomic): epoch, lr, train_loss, train_acc, val_loss, val_acc."""
    import csv

    cols = ["epoch", "lr", "train_loss", "train_acc", "val_loss", "val_acc"]
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in zip(*(hist[c] for c in cols)):
            w.writerow(["" if v is None else (f"{v:.6g}" if isinstance(v, float) else v) for v in row])


def plot_lambda_sweep(results: dict, fig_dir: Path) -> list[Path]:
    """Figure 6: HOTA per appearance weight, bars per loss, one panel per order."""
    key = "lambda_sweep_test" if "lambda_sweep_test" in results["summary"] else "lambda_sweep_train"
    if key not in results["summary"]:
        return []
    entries = results["summary"][key]
    if not entries:
        return []
    orders = results["config"]["orders"]
    base = {e["order"]: e for e in results["summary"]["main"]
            if e["model"] == BASELINE and e["threshold"] == results["config"]["main_threshold"]}
    plt = pyplot()
    fig, axes = plt.subplots(1, len(orders), figsize=(5.5 * len(orders), 3.8), squeeze=False)
    models = sorted({e["model"] for e in entries})
    lambdas = sorted({e["lambda"] for e in entries})
    width = 0.8 / max(1, len(models))
    for ax, order in zip(axes[0], orders):
        for i, m in enumerate(models):
            vals = [next((e["HOTA"] for e in entries if e["model"] == m and e["lambda"] == lam
                          and e["order"] == order), np.nan) for lam in lambdas]
            ax.bar(np.arange(len(lambdas)) + i * width, vals, width, label=m)
        shown = [e["HOTA"] for e in entries if e["order"] == order]
        if order in base and key == "lambda_sweep_test":
            ax.axhline(base[order]["HOTA"], color="k", ls="--", lw=1, label=BASELINE)
            shown.append(base[order]["HOTA"])
        if shown:  # bars start near the data, not at 0, so the differences are visible
            ax.set_ylim(max(0.0, min(shown) - 5.0), min(100.0, max(shown) + 3.0))
        ax.set_xticks(np.arange(len(lambdas)) + width * (len(models) - 1) / 2)
        ax.set_xticklabels([f"{l:g}" for l in lambdas])
        ax.set(xlabel="appearance weight lambda", ylabel="HOTA",
               title=f"{order} order ({'test' if key.endswith('test') else 'training'} plants)")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7)
    return [save_figure(plt, fig, fig_dir / "fig6_lambda_sweep.png")]


def plot_occlusion(results: dict, fig_dir: Path) -> list[Path]:
    if "occlusion" not in results["summary"]:
        return []
    entries = results["summary"]["occlusion"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in sorted({e["model"] for e in entries}, key=_model_order):
        for order, style in (("sequential", "-o"), ("random", "--s")):
            es = sorted([e for e in entries if e["model"] == m and e["order"] == order],
                        key=lambda e: e["mean_visible_fraction"])
            if es:
                ax.plot([e["mean_visible_fraction"] for e in es], [e["HOTA"] for e in es], style,
                        label=f"{m}, {order}")
    ax.set(xlabel="mean visible fraction of the tomatoes", ylabel="HOTA",
           title="HOTA vs occlusion (leaf density sweep)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return [save_figure(plt, fig, fig_dir / "occlusion_hota.png")]


def draw_test_frame(layout: RunLayout, results: dict, fig_dir: Path) -> list[Path]:
    """One test frame with its detections (score) and the ids the saved test-frame tracks
    (the runner's ``test-frame-tracks`` stage) gave them."""
    from PIL import Image, ImageDraw

    from ..evaluation import read_mot

    tracks = layout.test_frame_tracks()
    if not tracks.exists():
        return []
    reader = SequenceReader(layout.plant_dirs("test")[0])
    rows = np.asarray(read_mot(str(tracks), "tracker"))
    frame = max(1, reader.num_frames // 2)
    img = Image.fromarray(reader.frame(frame)["rgb"]).convert("RGB")
    scale = max(1, 640 // img.width)
    img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    for r in rows[rows[:, 0] == frame]:
        l, t, w, h = (r[2:6] * scale).tolist()
        draw.rectangle([l, t, l + w, t + h], outline=(255, 255, 0), width=2)
        draw.text((l + 2, max(0, t - 11)), f"id {int(r[1])} ({r[6]:.2f})", fill=(255, 255, 0))
    path = fig_dir / "test_frame_tracks.png"
    with atomic_open(path, "wb", suffix=".png") as fh:
        img.save(fh, format="PNG")
    return [path]
