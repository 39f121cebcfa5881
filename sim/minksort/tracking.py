"""The MinkSORT tracker and the MOTChallenge files it writes.

:class:`Tracker` is the Rust tracker of the ``minksort`` crate (world model of static
objects, static Kalman filter, Mahalanobis and cosine-gallery costs with hard gates, optimal
assignment). :func:`write_mot` and :func:`write_mot_gt` write tracker and ground-truth files in
the project's MOTChallenge layout (see DESIGN.md, "Conventions"), atomically.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from . import _native

__all__ = ["Tracker", "write_mot", "write_mot_gt", "mot_rows", "CHI2_95_3DOF"]

#: The chi-square 0.95 quantile with 3 degrees of freedom: the paper's position gate.
CHI2_95_3DOF = 7.8147


class Tracker(_native.Tracker):
    """The MinkSORT / 3D-SORT tracker: a world model of static objects (tomatoes).

    Parameters
    ----------
    appearance_weight:
        ``lambda`` in ``C = (1 - lambda) C_pos + lambda C_feat``, in ``[0, 1]``. At 0 the
        features play no part (the paper's 3D-SORT baseline).
    position_gate:
        Pairs whose squared Mahalanobis distance exceeds this are never matched
        (chi-square 0.95 quantile, 3 dof).
    feature_gate:
        Pairs whose minimum cosine distance to the object's gallery exceeds this are never
        matched (used only when ``appearance_weight > 0``). ``None``: no feature gate.
    process_noise:
        ``q``: each step adds ``q * I`` to every object's covariance (static Kalman filter).
    covariance:
        ``"track"`` (the paper: Mahalanobis with the object's covariance ``P``) or
        ``"innovation"`` (with ``P + R``).
    gallery_budget:
        Keep only the newest K features per object; ``None`` keeps all (the paper).
    max_age:
        Forget an object after this many consecutive steps without a detection; ``None``
        keeps objects forever (the paper).

    Gates are hard masks: a gated pair is never assigned, whatever ``appearance_weight`` is.
    Among assignments over allowed pairs, the one with the most matches and, among those,
    the least total cost is taken. A pair whose object has no stored feature (or whose
    detection has none) gets ``C_feat = 1`` and is not feature-gated.

    Invalid arguments raise ``ValueError`` naming the field.
    """

    def step(
        self,
        means: Any,
        covs: Any,
        boxes: Optional[Any] = None,
        features: Optional[Any] = None,
        scores: Optional[Any] = None,
    ) -> np.ndarray:
        """Processes one frame of detections and returns the object id of each.

        Parameters
        ----------
        means: (N, 3) float64, world-frame centres in metres.
        covs: (N, 3, 3) float64, symmetric positive-definite covariances of ``means``.
        boxes: optional (N, 4) ``left, top, width, height`` in pixels (kept as each object's
            last box).
        features: optional (N, D) float32 or float64 appearance features (normalised to unit
            length on entry; D is fixed by the first features given).
        scores: optional (N,) detector scores (kept as each object's last score).

        Returns
        -------
        (N,) int64 array: the id of the object each detection was assigned to (new objects
        get new ids, 1, 2, 3, ... in creation order), in input order.

        Each step predicts every object, gates and costs every pair (position first; gallery
        distances only for the pairs the position gate allows), assigns, updates the matched
        objects (Joseph-form Kalman update, gallery, box) and creates new objects from the
        unmatched detections in input order. Zero detections is a valid frame.

        Raises ``ValueError`` (naming the field) for wrong shapes, NaN/inf, non-symmetric or
        non-positive-definite covariances, zero features, or a feature dimension that differs
        from earlier frames; the tracker is then exactly as before the call.
        """
        return super().step(means, covs, boxes, features, scores)

    def objects(self) -> dict:
        """The world model, objects in creation order, as a dict of arrays.

        Keys: ``"id"`` (K,) int64, ``"mean"`` (K, 3), ``"cov"`` (K, 3, 3), ``"box"`` (K, 4)
        (NaN if no box was ever given), ``"hits"`` (K,) int64 detections assigned, and also
        ``"score"`` (K,) last score (NaN if none), ``"time_since_update"`` (K,) int64 steps
        since last detected, ``"gallery_size"`` (K,) int64.
        """
        return super().objects()

    def last_stats(self) -> dict:
        """Counts from the latest step: ``pairs``, ``position_allowed``,
        ``feature_distances`` (gallery distances computed), ``allowed``, ``matched``."""
        return super().last_stats()


TRACKER_COLUMNS = 13
GT_COLUMNS = 12

# Pixel boxes to 1e-4 px, world coordinates to 1 micrometre: far below any tracking effect.
_TRACKER_FMT = ["%d", "%d", "%.4f", "%.4f", "%.4f", "%.4f", "%.6g", "%d", "%d", "%d", "%.6f", "%.6f", "%.6f"]
_GT_FMT = ["%d", "%d", "%.4f", "%.4f", "%.4f", "%.4f", "%d", "%d", "%.6g", "%.6f", "%.6f", "%.6f"]


def _column(d: Mapping, key: str, n: int, where: str, default: Optional[float] = None) -> np.ndarray:
    if key not in d or d[key] is None:
        if default is None:
            raise ValueError(f"{where}: missing key {key!r}")
        return np.full(n, float(default))
    a = np.asarray(d[key], dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{where}: {key!r} has shape {a.shape}, expected ({n},)")
    return a


def _block(d: Mapping, key: str, n: int, width: int, where: str) -> np.ndarray:
    if key not in d or d[key] is None:
        raise ValueError(f"{where}: missing key {key!r}")
    a = np.asarray(d[key], dtype=np.float64)
    if n == 0 and a.size == 0:
        return np.zeros((0, width))
    if a.shape != (n, width):
        raise ValueError(f"{where}: {key!r} has shape {a.shape}, expected ({n}, {width})")
    return a


def mot_rows(frame: int, ids: Any, boxes: Any, means: Any, scores: Optional[Any] = None) -> np.ndarray:
    """One frame's tracker rows, ``(N, 13)`` in the file's column order
    ``frame,id,left,top,width,height,conf,-1,-1,-1,x,y,z`` (conf = score, default 1)."""
    return _frame_rows({"frame": frame, "ids": ids, "boxes": boxes, "means": means, "scores": scores},
                       f"frame {frame}", gt=False)


def _frame_rows(d: Mapping, where: str, gt: bool) -> np.ndarray:
    if not isinstance(d, Mapping):
        raise ValueError(f"{where}: expected a dict with keys frame, ids, boxes, means")
    if "frame" not in d:
        raise ValueError(f"{where}: missing key 'frame'")
    frame = d["frame"]
    ids = np.asarray(d.get("ids"), dtype=np.float64).reshape(-1) if d.get("ids") is not None else None
    if ids is None:
        raise ValueError(f"{where}: missing key 'ids'")
    n = ids.shape[0]
    boxes = _block(d, "boxes", n, 4, where)
    means = _block(d, "means", n, 3, where)
    out = np.empty((n, GT_COLUMNS if gt else TRACKER_COLUMNS))
    out[:, 0] = frame
    out[:, 1] = ids
    out[:, 2:6] = boxes
    if gt:
        out[:, 6] = _column(d, "conf", n, where, default=1.0)
        out[:, 7] = _column(d, "class", n, where, default=1.0)
        out[:, 8] = _column(d, "visibility", n, where, default=1.0)
        out[:, 9:12] = means
    else:
        out[:, 6] = _column(d, "scores", n, where, default=1.0)
        out[:, 7:10] = -1.0
        out[:, 10:13] = means
    return out


def _as_rows(rows: Union[np.ndarray, Sequence[Mapping], Iterable[Mapping]], gt: bool) -> np.ndarray:
    width = GT_COLUMNS if gt else TRACKER_COLUMNS
    if isinstance(rows, np.ndarray) or (isinstance(rows, (list, tuple)) and rows and not isinstance(rows[0], Mapping)):
        a = np.asarray(rows, dtype=np.float64)
        if a.size == 0:
            return np.zeros((0, width))
        if a.ndim != 2 or a.shape[1] != width:
            raise ValueError(f"rows: expected shape (M, {width}), got {a.shape}")
        return a
    blocks = [_frame_rows(d, f"rows[{k}]", gt) for k, d in enumerate(rows)]
    return np.concatenate(blocks, axis=0) if blocks else np.zeros((0, width))


def _check_rows(a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        bad = int(np.argwhere(~np.isfinite(a))[0][0])
        raise ValueError(f"rows: row {bad} (frame {a[bad, 0]:g}, id {a[bad, 1]:g}) contains NaN or inf")
    for col, name in ((0, "frame"), (1, "id")):
        v = a[:, col]
        bad = np.flatnonzero((v < 1) | (v != np.round(v)))
        if bad.size:
            raise ValueError(f"rows: row {int(bad[0])} has {name} {v[bad[0]]:g}; {name}s are integers >= 1")


def _atomic_savetxt(path: Union[str, os.PathLike], a: np.ndarray, fmt: list) -> None:
    path = Path(path)
    # sorted by frame, then id: the same rows always give the same bytes
    order = np.lexsort((a[:, 1], a[:, 0]))
    a = a[order]
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="\n") as f:
            if len(a):
                np.savetxt(f, a, fmt=fmt, delimiter=",")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_mot(path: Union[str, os.PathLike], rows: Any) -> None:
    """Writes a tracker file ``frame,id,left,top,width,height,conf,-1,-1,-1,x,y,z``.

    ``rows`` is either an ``(M, 13)`` array already in that column order, or a list of
    per-frame dicts ``{"frame": int (1-based), "ids": (N,), "boxes": (N, 4),
    "means": (N, 3), "scores": (N,) optional (conf, default 1)}``.

    Rows are written sorted by frame, then id. The file appears complete or not at all
    (written to a temporary file in the same folder, then renamed). Raises ``ValueError``
    for bad rows (wrong shapes, NaN/inf, frames or ids that are not integers >= 1) before
    anything is written, ``OSError`` if the folder cannot be written.
    """
    a = _as_rows(rows, gt=False)
    _check_rows(a)
    _atomic_savetxt(path, a, _TRACKER_FMT)


def write_mot_gt(path: Union[str, os.PathLike], rows: Any) -> None:
    """Writes a ground-truth file ``frame,id,left,top,width,height,conf,class,visibility,x,y,z``.

    ``rows`` is either an ``(M, 12)`` array in that column order, or a list of per-frame
    dicts ``{"frame", "ids", "boxes", "means"}`` with optional ``"conf"`` (default 1; 0 marks
    a row TrackEval ignores), ``"class"`` (default 1) and ``"visibility"`` (default 1).
    Sorted, validated and atomic as :func:`write_mot`.
    """
    a = _as_rows(rows, gt=True)
    _check_rows(a)
    _atomic_savetxt(path, a, _GT_FMT)
