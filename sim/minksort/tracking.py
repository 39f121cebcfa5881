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


#: The MinkSORT / 3D-SORT tracker (Rust, ``minksort._native.Tracker``; see its docstring).
#: Used directly rather than wrapped: a Python method layer would add a measurable share of
#: a step's time.
Tracker = _native.Tracker


TRACKER_COLUMNS = 13
GT_COLUMNS = 12

# Pixel boxes to 1e-4 px, world coordinates to 1 micrometre: far below any tracking effect.
_TRACKER_FMT = ["%d", "%d", "%.4f", "%.4f", "%.4f", "%.4f", "%.6g", "%d", "%d", "%d", "%.6f", "%.6f", "%.6f"]
_GT_FMT = ["%d", "%d", "%.4f", "%.4f", "%.4f", "%.4f", "%.6g", "%d", "%.6g", "%.6f", "%.6f", "%.6f"]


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
