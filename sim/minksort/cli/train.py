"""``minksort train``: the feature network on the ground-truth detections of some plants."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .._native import TRAIN_DEFAULTS
from ..experiments.report import plot_training_curves, write_curves_csv
from ..features import LOSSES, FeatureNet
from ..io.atomic import remove_temporaries_of
from ..io.lock import output_lock
from ..perception.training import detect_training_set
from ..progress import progress_bar


def _parse_plants(s: str) -> list:
    try:
        out = [int(v) for v in s.split(",") if v.strip() != ""]
    except ValueError:
        raise ValueError(f"--plants must be comma-separated integers, got {s!r}") from None
    if not out or any(p < 0 for p in out):
        raise ValueError(f"--plants must list plant numbers >= 0, got {s!r}")
    return out


def _train_command(args: Any) -> int:
    plants = _parse_plants(args.plants)
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    # the checkpoint and its curves are one set: two trainings into OUT would mix theirs
    with output_lock(out, is_file=True):
        # ours now: what a killed earlier run left half-written beside them goes
        stem = out.with_suffix("") if out.suffix else out
        remove_temporaries_of(out, f"{stem}.curves.csv", f"{stem}.curves.png")
        return _train(args, plants, out)


def _train(args: Any, plants: list, out: Path) -> int:
    clouds, labels, centres = detect_training_set(args.dataset, plants, seed=args.seed,
                                           detections_cache=args.detections_cache)
    kw = {}
    if args.widths:
        kw["widths"] = [int(w) for w in args.widths.split(",")]
    net = FeatureNet(seed=args.seed, voxel_size=args.voxel_size, **kw)
    print(f"training on {len(clouds)} clouds of {len(set(labels.tolist()))} ids "
          f"(plants {plants}), loss {args.loss}, {args.epochs} epochs")
    bar = progress_bar(total=args.epochs, unit="epoch", desc="train", leave=True, enabled=not args.no_progress)

    def on_epoch(s: dict) -> None:
        post = {"loss": f"{s['train_loss']:.3f}", "acc": f"{100 * s['train_acc']:.1f}"}
        if s["val_acc"] is not None:
            post["val_acc"] = f"{100 * s['val_acc']:.1f}"
        bar.set_postfix(post)
        bar.update(1)

    try:
        hist = net.fit(clouds, labels, loss=args.loss, epochs=args.epochs, centres=centres,
                       batch_size=args.batch_size, train_seed=args.seed, callback=on_epoch)
    finally:
        bar.close()
    stem = out.with_suffix("") if out.suffix else out
    csv_path = Path(f"{stem}.curves.csv")
    png_path = Path(f"{stem}.curves.png")
    write_curves_csv(hist, csv_path)
    plot_training_curves({args.loss: hist}, png_path, title=f"MinkSORT features, loss {args.loss}")
    # the checkpoint last: its presence means the whole set (curves too) was written
    net.save(out)
    va = hist["val_acc"][-1]
    print(f"wrote {out} (feature_gate tau = {net.feature_gate:.4f}, from {hist['gate_source']}; "
          f"train top-1 {100 * hist['train_acc'][-1]:.1f} %"
          + ("" if va is None else f", validation top-1 {100 * va:.1f} %") + ")")
    print(f"curves: {csv_path}, {png_path}")
    return 0


def register_cli(subparsers: Any) -> None:
    """Adds ``minksort train``."""
    p = subparsers.add_parser(
        "train",
        help="train the MinkSORT feature network on ground-truth detections of a dataset",
        description="Train the sparse-convolutional appearance network on the ground-truth "
        "detections of some plants of a dataset; writes a safetensors checkpoint (with the "
        "feature gate tau) and the training curves (MODEL.curves.csv / .png).",
    )
    p.add_argument("--dataset", required=True, help="dataset folder holding plant-NNNN/ sequences")
    p.add_argument("--plants", default="0,1", help="comma-separated plant numbers (default 0,1)")
    p.add_argument("--loss", choices=LOSSES, default="ce")
    p.add_argument("--out", required=True, help="checkpoint path (.safetensors)")
    p.add_argument("--epochs", type=int, default=TRAIN_DEFAULTS["epochs"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=TRAIN_DEFAULTS["batch_size"])
    p.add_argument("--voxel-size", type=float, default=None, help="metres (default 0.003)")
    p.add_argument("--widths", default=None, help="six comma-separated conv widths")
    p.add_argument("--detections-cache", default=None, help="folder to save/reuse detections")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train_command)
