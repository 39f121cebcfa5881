"""MOTChallenge text files as this project writes them (docs/dataset-format.md, "Conventions").

Tracker rows ``frame,id,left,top,width,height,conf,-1,-1,-1,x,y,z`` and ground-truth rows
``frame,id,left,top,width,height,conf,class,visibility,x,y,z``: TrackEval reads the first ten
(nine) columns unchanged, the world centre rides along at the end. One formatter serves every
file (datasets' gt.txt, experiments, ``minksort track``): rows sorted by frame then id, boxes
to 1e-4 px, world coordinates to 1 micrometre, far below any tracking effect. Files are read
by the Rust parser (:func:`minksort.read_mot`); :func:`parse_gt_text` is the dataset reader's
lenient GT parser.
"""

from __future__ import annotations

import math
import os
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from .atomic import atomic_write_bytes

__all__ = ["write_mot", "write_mot_gt", "mot_rows", "format_mot_rows", "parse_gt_text",
           "TRACKER_COLUMNS", "GT_COLUMNS"]

TRACKER_COLUMNS = 13
GT_COLUMNS = 12

_TRACKER_FMT = ",".join(["%d", "%d", "%.4f", "%.4f", "%.4f", "%.4f", "%.6g", "%d", "%d", "%d", "%.6f", "%.6f", "%.6f"])
_GT_FMT = ",".join(["%d", "%d", "%.4f", "%.4f", "%.4f", "%.4f", "%.6g", "%d", "%.6g", "%.6f", "%.6f", "%.6f"])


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


def format_mot_rows(rows: Any, gt: bool = False) -> bytes:
    """The file bytes of tracker (``gt=False``, 13 columns) or ground-truth rows (12 columns):
    validated (:func:`write_mot`), sorted by frame then id, so the same rows always give the
    same bytes. Accepts the same ``rows`` as :func:`write_mot` / :func:`write_mot_gt`."""
    a = _as_rows(rows, gt=gt)
    _check_rows(a)
    if len(a) == 0:
        return b""
    a = a[np.lexsort((a[:, 1], a[:, 0]))]
    fmt = _GT_FMT if gt else _TRACKER_FMT
    return ("\n".join(fmt % tuple(r) for r in a.tolist()) + "\n").encode()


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
    atomic_write_bytes(path, format_mot_rows(rows, gt=False))


def write_mot_gt(path: Union[str, os.PathLike], rows: Any) -> None:
    """Writes a ground-truth file ``frame,id,left,top,width,height,conf,class,visibility,x,y,z``.

    ``rows`` is either an ``(M, 12)`` array in that column order, or a list of per-frame
    dicts ``{"frame", "ids", "boxes", "means"}`` with optional ``"conf"`` (default 1; 0 marks
    a row TrackEval ignores), ``"class"`` (default 1) and ``"visibility"`` (default 1).
    Sorted, validated and atomic as :func:`write_mot`.
    """
    atomic_write_bytes(path, format_mot_rows(rows, gt=True))


def parse_gt_text(text: str, path: str = "gt.txt") -> np.ndarray:
    """Parse 12-column (or plain 9-column MOTChallenge) GT text into (M,12); x,y,z NaN if absent."""
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        parts = line.replace(" ", "").split(",")
        if len(parts) not in (9, 12):
            raise ValueError(f"{path}:{lineno}: expected 9 or 12 columns, got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"{path}:{lineno}: non-numeric value") from None
        # the columns every reader uses must be real numbers; frame and id positive integers
        # (as the writer guarantees); a box has no negative extent; x,y,z may be NaN, not inf
        if not all(math.isfinite(v) for v in vals[:9]) or any(math.isinf(v) for v in vals[9:]):
            raise ValueError(f"{path}:{lineno}: NaN or inf value")
        for col, name in ((0, "frame"), (1, "id")):
            if vals[col] < 1 or vals[col] != int(vals[col]) or vals[col] > 2**31:
                raise ValueError(f"{path}:{lineno}: {name} {vals[col]:g} is not an integer in 1..2^31")
        if vals[4] < 0 or vals[5] < 0:
            raise ValueError(f"{path}:{lineno}: negative box width or height")
        if len(vals) == 9:
            vals += [math.nan] * 3
        rows.append(vals)
    return np.asarray(rows, dtype=np.float64).reshape(-1, 12)
