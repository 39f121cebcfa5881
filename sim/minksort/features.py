"""The MinkSORT appearance network: sparse 3D convolutions over a tomato's XYZRGB cloud.

The network (the paper's Figure 4) is six 3x3x3 sparse convolutions with batch norm and ReLU,
global pooling and two fully connected layers, trained on the CPU in Rust as classification of
the training tomato ids (optionally with a centre or batch-hard triplet loss). At inference the
pooled vector, L2-normalised, is the feature the tracker compares by cosine distance; the
feature gate tau (0.95 quantile of the smallest same-id cosine distances on validation data)
is learned with it and stored in the checkpoint.

Example::

    import minksort
    net = minksort.FeatureNet(seed=0)
    hist = net.fit(clouds, labels, loss="ce", epochs=40)   # clouds: list of (N_i, 6) arrays
    feats = net.embed(clouds)                              # (M, D) float32, unit rows
    net.feature_gate                                       # tau for the tracker
    net.save("model.safetensors"); net = minksort.FeatureNet.load("model.safetensors")

Clouds are world XYZRGB (metres; colours 0-1 or 0-255); pass ``centres`` (the detections'
sphere-fit centres, ``(M, 3)``) to centre them, else each cloud is centred on its centroid.
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from . import _native

__all__ = ["FeatureNet"]

LOSSES = ("ce", "ce+center", "ce+triplet")


def _as_clouds(clouds: Sequence[Any], what: str = "cloud") -> list:
    """C-contiguous float32 ``(N, 6)`` arrays; raises ValueError naming the bad cloud."""
    if isinstance(clouds, np.ndarray) and clouds.ndim == 2:
        raise ValueError(f"{what}s must be a list of (N, 6) arrays, not one array")
    out = []
    for i, c in enumerate(clouds):
        a = np.asarray(c)
        if a.ndim != 2 or a.shape[1] != 6:
            raise ValueError(f"{what} {i} has shape {a.shape}: expected (N, 6) XYZRGB")
        if a.shape[0] == 0:
            raise ValueError(f"{what} {i} is empty (no points)")
        out.append(np.ascontiguousarray(a, dtype=np.float32))
    return out


def _as_centres(centres: Any, n: int, what: str = "centres") -> Optional[np.ndarray]:
    if centres is None:
        return None
    c = np.ascontiguousarray(np.asarray(centres, dtype=np.float32))
    if c.shape != (n, 3):
        raise ValueError(f"{what} has shape {c.shape}: expected ({n}, 3)")
    return c


def _as_labels(labels: Any, n: int, what: str = "labels") -> list:
    lab = np.asarray(labels)
    if lab.ndim != 1 or lab.shape[0] != n:
        raise ValueError(f"{what} has shape {lab.shape}: expected ({n},) for {n} clouds")
    if lab.size and not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"{what} must be integer ids, got dtype {lab.dtype}")
    return [int(v) for v in lab]


class FeatureNet:
    """Sparse-convolutional appearance network (Rust, CPU).

    Args:
        seed: initialises the weights; training draws (batches, augmentation, validation
            hold-out) use ``train_seed`` of :meth:`fit`, which defaults to this seed.
        widths: output channels of the six convolutions (default 32-32-64-64-128-128; the
            last is the feature dimension).
        strides: stride (1 or 2) per convolution (default 1-2-1-2-1-2).
        hidden: width of the first fully connected layer (default 128).
        pooling: ``"avg"`` (default) or ``"max"`` global pooling.
        voxel_size: input voxel edge in metres (default 0.003).
        coord_scale: positions enter the network as ``(p - centre) / coord_scale``.
    """

    def __init__(
        self,
        seed: int = 0,
        widths: Optional[Sequence[int]] = None,
        strides: Optional[Sequence[int]] = None,
        hidden: Optional[int] = None,
        pooling: Optional[str] = None,
        voxel_size: Optional[float] = None,
        coord_scale: Optional[float] = None,
    ) -> None:
        self._net = _native.FeatureNet(
            seed=int(seed),
            widths=None if widths is None else [int(w) for w in widths],
            strides=None if strides is None else [int(s) for s in strides],
            hidden=hidden,
            pooling=pooling,
            voxel_size=voxel_size,
            coord_scale=coord_scale,
        )

    @classmethod
    def _wrap(cls, native: Any) -> "FeatureNet":
        obj = cls.__new__(cls)
        obj._net = native
        return obj

    def fit(
        self,
        clouds: Sequence[Any],
        labels: Any,
        loss: str = "ce",
        epochs: int = 40,
        val_clouds: Optional[Sequence[Any]] = None,
        val_labels: Any = None,
        centres: Any = None,
        val_centres: Any = None,
        batch_size: int = 32,
        lr: Optional[float] = None,
        weight_decay: Optional[float] = None,
        augment: bool = True,
        val_fraction: Optional[float] = None,
        train_seed: Optional[int] = None,
        callback: Optional[Callable[[dict], Optional[bool]]] = None,
        centre_weight: Optional[float] = None,
        triplet_weight: Optional[float] = None,
        triplet_margin: Optional[float] = None,
    ) -> dict:
        """Trains the network as classification of ``labels`` (any integer ids).

        ``loss`` is ``"ce"``, ``"ce+center"`` or ``"ce+triplet"``. Without validation data a
        seeded share (``val_fraction``, default 0.2) of each id's clouds is held out, so
        :attr:`feature_gate` is always set afterwards. ``callback(stats)`` runs after every
        epoch (``stats``: epoch, lr, train_loss, train_acc, val_loss, val_acc); returning
        ``False`` stops training. The GIL is released while training. ``centre_weight``
        (default 0.5), ``triplet_weight`` (0.1) and ``triplet_margin`` (0.3) tune the extra
        loss terms.

        Returns a dict of per-epoch lists ``epoch, lr, train_loss, train_acc, val_loss,
        val_acc`` (val_* are None without validation clouds of trained ids) plus
        ``gate_source``, ``train_size`` and ``val_size``.
        """
        if loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
        cl = _as_clouds(clouds)
        lab = _as_labels(labels, len(cl))
        vc = _as_clouds(val_clouds, "validation cloud") if val_clouds is not None else None
        if (val_clouds is None) != (val_labels is None):
            raise ValueError("val_clouds and val_labels must be given together")
        vl = _as_labels(val_labels, len(vc), "val_labels") if vc is not None else None
        return self._net.fit(
            cl,
            lab,
            loss=loss,
            epochs=int(epochs),
            val_clouds=vc,
            val_labels=vl,
            centres=_as_centres(centres, len(cl)),
            val_centres=_as_centres(val_centres, len(vc), "val_centres") if vc is not None else None,
            batch_size=int(batch_size),
            lr=lr,
            weight_decay=weight_decay,
            augment=bool(augment),
            val_fraction=val_fraction,
            train_seed=train_seed,
            callback=callback,
            centre_weight=centre_weight,
            triplet_weight=triplet_weight,
            triplet_margin=triplet_margin,
        )

    def embed(self, clouds: Sequence[Any], centres: Any = None) -> np.ndarray:
        """Unit-norm features ``(M, D)`` float32 of ``clouds``, batched and in parallel (GIL
        released). A cloud's feature does not depend on the other clouds of the call."""
        cl = _as_clouds(clouds)
        if not cl:
            return np.zeros((0, self.feature_dim), dtype=np.float32)
        return self._net.embed(cl, _as_centres(centres, len(cl)))

    @property
    def feature_gate(self) -> Optional[float]:
        """tau: the tracker's cosine-distance gate (None before training)."""
        return self._net.feature_gate

    @property
    def feature_dim(self) -> int:
        return self._net.feature_dim

    @property
    def classes(self) -> list:
        """Training ids, ascending (class index i is id ``classes[i]``)."""
        return self._net.classes

    @property
    def architecture(self) -> dict:
        return json.loads(self._net.architecture_json)

    @property
    def training(self) -> Optional[dict]:
        """Training config and curves (also stored in the checkpoint), or None."""
        t = self._net.training_json
        return None if t is None else json.loads(t)

    def to_bytes(self) -> bytes:
        """The checkpoint bytes :meth:`save` writes."""
        return bytes(self._net.parameters_bytes())

    def save(self, path: "str | os.PathLike") -> None:
        """Writes a safetensors checkpoint (atomically)."""
        self._net.save(os.fspath(path))

    @classmethod
    def load(cls, path: "str | os.PathLike", architecture: Optional[dict] = None) -> "FeatureNet":
        """Reads a checkpoint; a corrupt or foreign file raises ValueError, a missing one
        OSError. With ``architecture`` (a dict of some of :attr:`architecture`'s keys, e.g.
        ``{"widths": [...], "voxel_size": 0.003}``), a checkpoint of another architecture is
        a ValueError naming the differing key."""
        net = cls._wrap(_native.FeatureNet.load(os.fspath(path)))
        if architecture is not None:
            have = net.architecture
            for key, want in architecture.items():
                if key not in have:
                    raise ValueError(f"unknown architecture key {key!r} (keys: {', '.join(sorted(have))})")
                got = have[key]
                same = (abs(float(got) - float(want)) <= 1e-6 * max(1.0, abs(float(want)))
                        if isinstance(got, float) else got == want)
                if not same:
                    raise ValueError(f"checkpoint {os.fspath(path)}: architecture {key} is {got!r}, expected {want!r}")
        return net

    def __repr__(self) -> str:
        a = self.architecture
        return (
            f"FeatureNet(widths={a['widths']}, strides={a['strides']}, voxel_size={a['voxel_size']}, "
            f"classes={len(self.classes)}, feature_gate={self.feature_gate})"
        )


# ---- training data from a dataset ----------------------------------------------------------

#: Labels of plant p are ``p * PLANT_ID_STRIDE + gt_id`` so that ids of different plants differ.
PLANT_ID_STRIDE = 1_000_000


def training_set(dataset: "str | os.PathLike", plants: Sequence[int], seed: int = 0,
                 detections_cache: "str | os.PathLike | None" = None) -> tuple:
    """Clouds, labels and centres of the ground-truth detections of ``plants``.

    Uses ``minksort.detector.detect_sequence(DIR/plant-%04d, detector="gt")``; detections
    without a ground-truth id (gt_id 0) are dropped. With ``detections_cache`` the
    detections of each plant are saved there (``plant-%04d.npz``) and reused.
    """
    from . import detector  # the detection module (issue 5)

    clouds, labels, centres = [], [], []
    for p in plants:
        seq = Path(dataset) / f"plant-{p:04d}"
        cache = Path(detections_cache) / f"plant-{p:04d}.npz" if detections_cache else None
        if cache is not None and cache.exists():
            dets = detector.load_detections(cache)
        else:
            if not seq.is_dir():
                raise OSError(f"{seq}: no such sequence folder")
            dets = detector.detect_sequence(str(seq), detector="gt", seed=seed)
            if cache is not None:
                cache.parent.mkdir(parents=True, exist_ok=True)
                detector.save_detections(cache, dets)
        gt = np.asarray(dets["gt_id"], dtype=np.int64)
        means = np.asarray(dets["mean"], dtype=np.float64)
        for i in np.flatnonzero(gt != 0):
            c = np.asarray(dets["clouds"][i])
            if c.shape[0] == 0:
                continue
            clouds.append(c)
            labels.append(int(p) * PLANT_ID_STRIDE + int(gt[i]))
            centres.append(means[i])
    if not clouds:
        raise ValueError(f"no ground-truth detections in plants {list(plants)} of {dataset}")
    return clouds, np.asarray(labels, dtype=np.int64), np.asarray(centres, dtype=np.float32)


def write_curves_csv(hist: dict, path: "str | os.PathLike") -> None:
    """Per-epoch curves as CSV (atomic): epoch, lr, train_loss, train_acc, val_loss, val_acc."""
    path = Path(path)
    cols = ["epoch", "lr", "train_loss", "train_acc", "val_loss", "val_acc"]
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for row in zip(*(hist[c] for c in cols)):
                w.writerow(["" if v is None else (f"{v:.6g}" if isinstance(v, float) else v) for v in row])
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def plot_curves(hist: dict, path: "str | os.PathLike", title: str = "") -> None:
    """The paper's Figure 5: loss and top-1 accuracy per epoch, train and validation (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    ep = hist["epoch"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(ep, hist["train_loss"], label="train")
    if any(v is not None for v in hist["val_loss"]):
        a1.plot(ep, [np.nan if v is None else v for v in hist["val_loss"]], label="validation (CE)")
    a1.set_xlabel("epoch"); a1.set_ylabel("loss"); a1.legend(); a1.grid(alpha=0.3)
    a2.plot(ep, [100 * v for v in hist["train_acc"]], label="train")
    if any(v is not None for v in hist["val_acc"]):
        a2.plot(ep, [np.nan if v is None else 100 * v for v in hist["val_acc"]], label="validation")
    a2.set_xlabel("epoch"); a2.set_ylabel("top-1 accuracy (%)"); a2.set_ylim(0, 100); a2.legend()
    a2.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent or ".")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


# ---- command line ---------------------------------------------------------------------------

def _parse_plants(s: str) -> list:
    try:
        out = [int(v) for v in s.split(",") if v.strip() != ""]
    except ValueError:
        raise ValueError(f"--plants must be comma-separated integers, got {s!r}") from None
    if not out or any(p < 0 for p in out):
        raise ValueError(f"--plants must list plant numbers >= 0, got {s!r}")
    return out


def _train_command(args: Any) -> int:
    from tqdm import tqdm

    plants = _parse_plants(args.plants)
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    clouds, labels, centres = training_set(args.dataset, plants, seed=args.seed,
                                           detections_cache=args.detections_cache)
    kw = {}
    if args.widths:
        kw["widths"] = [int(w) for w in args.widths.split(",")]
    net = FeatureNet(seed=args.seed, voxel_size=args.voxel_size, **kw)
    print(f"training on {len(clouds)} clouds of {len(set(labels.tolist()))} ids "
          f"(plants {plants}), loss {args.loss}, {args.epochs} epochs")
    bar = tqdm(total=args.epochs, unit="epoch", disable=args.no_progress)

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
    net.save(out)
    stem = out.with_suffix("") if out.suffix else out
    csv_path = Path(f"{stem}.curves.csv")
    png_path = Path(f"{stem}.curves.png")
    write_curves_csv(hist, csv_path)
    plot_curves(hist, png_path, title=f"MinkSORT features, loss {args.loss}")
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
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--voxel-size", type=float, default=None, help="metres (default 0.003)")
    p.add_argument("--widths", default=None, help="six comma-separated conv widths")
    p.add_argument("--detections-cache", default=None, help="folder to save/reuse detections")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train_command)
