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
    # several networks on the same clouds, each batch two of them draw alike prepared once:
    a, b = minksort.FeatureNet(seed=0), minksort.FeatureNet(seed=0)
    minksort.FeatureNet.fit_many([a, b], ["ce", "ce+center"], clouds, labels, epochs=40)

Clouds are world XYZRGB (metres; colours 0-1 or 0-255); pass ``centres`` (the detections'
sphere-fit centres, ``(M, 3)``) to centre them, else each cloud is centred on its centroid.

The hand-made baselines the network must beat, usable as the tracker's features wherever the
network's are (``track_sequence(dets, order, appearance_weight=lam,
features=colour_histogram(dets["clouds"]), feature_gate=tau)``):

* :func:`colour_histogram`: a 4 x 4 x 4 RGB histogram of each cloud, square-rooted and
  L2-normalised (64-d).
* :func:`shape_histogram`: a D2 shape distribution (Osada et al., "Shape distributions",
  ACM Transactions on Graphics 21(4), 2002): the histogram of distances between point pairs
  of the cloud (all pairs, or a fixed seeded sample of 2048), 16 bins over 0-8 cm, square-
  rooted and L2-normalised (16-d). Pair distances do not change when the cloud is rotated or
  translated, so the feature does not depend on where the camera stood except through which
  part of the surface it saw; metric distances (not divided by the cloud's size) keep the
  tomato's size, which is what tells tomatoes of one truss apart by shape (the fitted radius
  carries the same information and is not added).
* :func:`colour_shape_histogram`: both, concatenated and divided by sqrt(2) (80-d): its cosine
  similarity is the mean of the two features' similarities.
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Optional, Sequence

import numpy as np

from . import _native

__all__ = ["FeatureNet", "colour_histogram", "shape_histogram", "colour_shape_histogram", "feature_gate"]

LOSSES = ("ce", "ce+center", "ce+triplet")

#: Bins per colour channel of :func:`colour_histogram` (4 x 4 x 4 = 64-d features).
HISTOGRAM_BINS = 4
#: Bins of :func:`shape_histogram` (16-d features), over pair distances 0 .. SHAPE_MAX_DISTANCE.
SHAPE_BINS = 16
#: Metres: the simulated tomatoes' largest diameter (2 x 0.036 m) plus slack; longer pair
#: distances (a stray point of a leaf in the mask) fall into the last bin.
SHAPE_MAX_DISTANCE = 0.08
#: Point pairs per cloud of :func:`shape_histogram` (all pairs when a cloud has fewer).
SHAPE_PAIRS = 2048


def _check_patience(patience: Any) -> None:
    if patience is not None and (isinstance(patience, bool) or not isinstance(patience, (int, np.integer))
                                 or patience < 0):
        raise ValueError(f"patience must be an integer >= 0 (0 = no early stopping), got {patience!r}")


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


def colour_histogram(clouds: Sequence[Any], bins: int = HISTOGRAM_BINS) -> np.ndarray:
    """A hand-made appearance feature per cloud: the ``bins^3`` RGB histogram of its points,
    square-rooted and L2-normalised -> ``(M, bins^3)`` float32 unit rows.

    Colours are read as 0-1, or as 0-255 when the cloud's largest colour exceeds 1 (as the
    network reads them); each channel is cut into ``bins`` equal intervals (values outside
    are clamped to the end bins). The square root makes the tracker's cosine similarity of two
    features the Bhattacharyya coefficient of the two normalised histograms (the Hellinger
    kernel), which weighs a few shared colour bins more than a plain dot product would.

    Raises ValueError naming the cloud: not (N, 6), empty, or a non-finite colour.
    """
    if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or not 1 <= bins <= 64:
        raise ValueError(f"bins must be an integer in 1..64, got {bins!r}")
    clouds = _as_clouds(clouds)
    out = np.zeros((len(clouds), bins**3), np.float32)
    for i, c in enumerate(clouds):
        rgb = c[:, 3:6].astype(np.float64)
        if not np.isfinite(rgb).all():
            raise ValueError(f"cloud {i} has a non-finite colour (NaN or inf)")
        scale = 255.0 if rgb.max() > 1.0 else 1.0
        q = np.clip(np.floor(rgb * (bins / scale)), 0, bins - 1).astype(np.int64)
        counts = np.bincount((q[:, 0] * bins + q[:, 1]) * bins + q[:, 2], minlength=bins**3)
        h = np.sqrt(counts / len(q))
        out[i] = h / np.linalg.norm(h)
    return out


def _positive_int(name: str, value: Any, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= hi:
        raise ValueError(f"{name} must be an integer in 1..{hi}, got {value!r}")
    return int(value)


def shape_histogram(clouds: Sequence[Any], bins: int = SHAPE_BINS, max_distance: float = SHAPE_MAX_DISTANCE,
                    pairs: int = SHAPE_PAIRS, seed: int = 0) -> np.ndarray:
    """A hand-made shape feature per cloud: the D2 shape distribution (Osada et al. 2002), the
    histogram of the distances between point pairs, square-rooted and L2-normalised ->
    ``(M, bins)`` float32 unit rows.

    The pairs are every pair of distinct points when a cloud has at most ``pairs`` of them,
    else ``pairs`` pairs of distinct points drawn with ``numpy.random.default_rng([seed, N])``
    (N: the cloud's point count): deterministic, and independent of the other clouds of the
    call. Distances (metres, from the positions in float64) are cut into ``bins`` equal
    intervals over ``[0, max_distance]``, longer ones into the last. Rotating or translating a
    cloud changes no distance (up to rounding), so neither changes the feature; the square
    root makes the cosine similarity of two features the Bhattacharyya coefficient of the
    histograms, as :func:`colour_histogram`'s.

    A cloud of one point (a detector's sliver) puts everything into the first bin. Raises
    ValueError naming the cloud: not (N, 6), empty, or a non-finite position; and for bins,
    max_distance, pairs or seed out of range.
    """
    bins = _positive_int("bins", bins, 1024)
    pairs = _positive_int("pairs", pairs, 1 << 24)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if isinstance(max_distance, bool) or not np.isfinite(max_distance) or not max_distance > 0:
        raise ValueError(f"max_distance must be finite and > 0 (metres), got {max_distance!r}")
    clouds = _as_clouds(clouds)
    out = np.zeros((len(clouds), bins), np.float32)
    for i, c in enumerate(clouds):
        xyz = c[:, :3].astype(np.float64)
        if not np.isfinite(xyz).all():
            raise ValueError(f"cloud {i} has a non-finite position (NaN or inf)")
        n = len(xyz)
        if n == 1:
            out[i, 0] = 1.0  # a single point: its only distance is to itself, 0
            continue
        if n * (n - 1) // 2 <= pairs:
            a, b = np.triu_indices(n, 1)
        else:
            rng = np.random.default_rng([int(seed), n])
            a = rng.integers(0, n, pairs)
            b = rng.integers(0, n - 1, pairs)
            b = b + (b >= a)  # uniform over the other n - 1 points
        d = np.linalg.norm(xyz[a] - xyz[b], axis=1)
        q = np.minimum((d * (bins / float(max_distance))).astype(np.int64), bins - 1)
        h = np.sqrt(np.bincount(q, minlength=bins) / len(d))
        out[i] = h / np.linalg.norm(h)
    return out


def colour_shape_histogram(clouds: Sequence[Any]) -> np.ndarray:
    """:func:`colour_histogram` and :func:`shape_histogram` (their defaults) side by side,
    divided by sqrt(2) -> ``(M, 64 + 16)`` float32 unit rows whose cosine similarity is the
    mean of the two features' similarities. Raises ValueError as the two do."""
    clouds = _as_clouds(clouds)
    if not clouds:
        return np.zeros((0, HISTOGRAM_BINS**3 + SHAPE_BINS), np.float32)
    both = np.hstack([colour_histogram(clouds), shape_histogram(clouds)]).astype(np.float64)
    return (both / np.sqrt(2.0)).astype(np.float32)


def feature_gate(features: Any, labels: Any) -> Optional[float]:
    """The paper's feature gate tau for any features (e.g. :func:`colour_histogram` of
    validation clouds): the 0.95 quantile, over every occurrence of an id that occurs more than
    once, of its smallest cosine distance to another occurrence of the same id, as
    :meth:`FeatureNet.fit` computes it. Rows are L2-normalised first (as the tracker does).
    None when no id occurs twice."""
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2:
        raise ValueError(f"features must be (M, D), got shape {f.shape}")
    norms = np.linalg.norm(f, axis=1, keepdims=True)
    if f.size and not (np.isfinite(norms).all() and (norms > 0).all()):
        raise ValueError("features: every row must be finite and non-zero")
    unit = np.ascontiguousarray((f / np.where(norms > 0, norms, 1.0)).astype(np.float32))
    return _native.feature_gate(unit, np.ascontiguousarray(_as_labels(labels, len(f)), dtype=np.int64))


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
        epochs: int = _native.TRAIN_DEFAULTS["epochs"],
        val_clouds: Optional[Sequence[Any]] = None,
        val_labels: Any = None,
        centres: Any = None,
        val_centres: Any = None,
        batch_size: int = _native.TRAIN_DEFAULTS["batch_size"],
        lr: Optional[float] = None,
        weight_decay: Optional[float] = None,
        augment: bool = True,
        val_fraction: Optional[float] = None,
        train_seed: Optional[int] = None,
        callback: Optional[Callable[[dict], Optional[bool]]] = None,
        centre_weight: Optional[float] = None,
        triplet_weight: Optional[float] = None,
        triplet_margin: Optional[float] = None,
        patience: Optional[int] = None,
    ) -> dict:
        """Trains the network as classification of ``labels`` (any integer ids).

        ``loss`` is ``"ce"``, ``"ce+center"`` or ``"ce+triplet"``. Without validation data a
        seeded share (``val_fraction``, default ``TRAIN_DEFAULTS["val_fraction"]``) of each id's clouds is held out, so
        :attr:`feature_gate` is always set afterwards. ``callback(stats)`` runs after every
        epoch (``stats``: epoch, lr, train_loss, train_acc, val_loss, val_acc); returning
        ``False`` stops training. The GIL is released while training. ``centre_weight``,
        ``triplet_weight`` and ``triplet_margin`` tune the extra loss terms (defaults:
        ``minksort._native.TRAIN_DEFAULTS``, defined once, in Rust).

        ``patience`` (early stopping; default 0 = off): training ends once the validation loss has
        not improved for that many epochs, and the network keeps the weights of its best epoch
        (``best_epoch`` in the result); it needs validation clouds of trained ids.

        Returns a dict of per-epoch lists ``epoch, lr, train_loss, train_acc, val_loss,
        val_acc`` (val_* are None without validation clouds of trained ids) plus
        ``gate_source``, ``train_size`` and ``val_size``.
        """
        # fit_many with one network: the one training entry (a fit and a fit_many of the same
        # network and options leave it alike, to the byte)
        each = None if callback is None else (lambda _k, stats: callback(stats))
        return FeatureNet.fit_many([self], [loss], clouds, labels, epochs=epochs, val_clouds=val_clouds,
                                   val_labels=val_labels, centres=centres, val_centres=val_centres,
                                   batch_size=batch_size, lr=lr, weight_decay=weight_decay, augment=augment,
                                   val_fraction=val_fraction, train_seed=train_seed, callback=each,
                                   centre_weight=centre_weight, triplet_weight=triplet_weight,
                                   triplet_margin=triplet_margin, patience=patience)[0]

    @staticmethod
    def fit_many(
        nets: Sequence["FeatureNet"],
        losses: Sequence[str],
        clouds: Sequence[Any],
        labels: Any,
        epochs: int = _native.TRAIN_DEFAULTS["epochs"],
        val_clouds: Optional[Sequence[Any]] = None,
        val_labels: Any = None,
        centres: Any = None,
        val_centres: Any = None,
        batch_size: int = _native.TRAIN_DEFAULTS["batch_size"],
        lr: Optional[float] = None,
        weight_decay: Optional[float] = None,
        augment: bool = True,
        val_fraction: Optional[float] = None,
        train_seed: Optional[int] = None,
        callback: Optional[Callable[[int, dict], Optional[bool]]] = None,
        centre_weight: Optional[float] = None,
        triplet_weight: Optional[float] = None,
        triplet_margin: Optional[float] = None,
        patience: Optional[int] = None,
    ) -> list[dict]:
        """Trains ``nets[k]`` with ``losses[k]`` on the same clouds and options: each network
        ends as its own :meth:`fit` would leave it, bit for bit, but the networks' epochs run
        in step and a batch that several draw alike (the CE and CE+centre losses do; the
        triplet loss's P x K batches do not) is augmented and voxelised once for all of them.
        ``callback(k, stats)`` runs after each epoch of network ``k`` (``False`` stops that
        one). Returns one history dict per network, as :meth:`fit`'s. On an error no network
        changes."""
        nets, losses = list(nets), list(losses)
        if len(nets) != len(losses):
            raise ValueError(f"{len(nets)} networks but {len(losses)} losses")
        for loss in losses:
            if loss not in LOSSES:
                raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
        if len({id(n) for n in nets}) != len(nets):
            raise ValueError("fit_many got the same network twice")
        _check_patience(patience)
        data = FeatureNet._fit_data(clouds, labels, val_clouds, val_labels, centres, val_centres)
        return _native.FeatureNet.fit_many(
            [n._net for n in nets], losses, **data, epochs=int(epochs), batch_size=int(batch_size), lr=lr,
            weight_decay=weight_decay, augment=bool(augment), val_fraction=val_fraction, train_seed=train_seed,
            callback=callback, centre_weight=centre_weight, triplet_weight=triplet_weight,
            triplet_margin=triplet_margin, patience=patience)

    @staticmethod
    def _fit_data(clouds, labels, val_clouds, val_labels, centres, val_centres) -> dict:
        """The data arguments of the native ``fit`` / ``fit_many``, checked and converted."""
        cl = _as_clouds(clouds)
        lab = _as_labels(labels, len(cl))
        vc = _as_clouds(val_clouds, "validation cloud") if val_clouds is not None else None
        if (val_clouds is None) != (val_labels is None):
            raise ValueError("val_clouds and val_labels must be given together")
        vl = _as_labels(val_labels, len(vc), "val_labels") if vc is not None else None
        return {"clouds": cl, "labels": lab, "val_clouds": vc, "val_labels": vl,
                "centres": _as_centres(centres, len(cl)),
                "val_centres": _as_centres(val_centres, len(vc), "val_centres") if vc is not None else None}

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
