"""The Detections dict of arrays and its file (docs/detections-format.md).

A Detections dict holds, for M detections of one sequence: ``frame`` (M,) int64 1-based,
``box`` (M, 4) left/top/width/height, ``score`` (M,), ``mean`` (M, 3) world centre, ``cov``
(M, 3, 3), ``gt_id`` (M,) int64 (0 = false positive/unknown), ``fit_ok`` (M,) bool,
``radius`` (M,), ``clouds`` (list of M (N_i, 6) float32 world XYZRGB) and ``meta`` (a dict).
This module is the contract's one home: empty, concatenate, select, filter, save, load.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from .atomic import atomic_open

__all__ = [
    "DETECTIONS_FORMAT",
    "ARRAY_KEYS",
    "empty_detections",
    "concat_detections",
    "select_detections",
    "filter_detections",
    "save_detections",
    "load_detections",
]

DETECTIONS_FORMAT = "minksort-detections/1"
ARRAY_KEYS = ("frame", "box", "score", "mean", "cov", "gt_id", "fit_ok", "radius")


def empty_detections() -> dict:
    """A Detections dict with no rows."""
    return {
        "frame": np.zeros(0, np.int64), "box": np.zeros((0, 4)), "score": np.zeros(0),
        "mean": np.zeros((0, 3)), "cov": np.zeros((0, 3, 3)), "gt_id": np.zeros(0, np.int64),
        "fit_ok": np.zeros(0, bool), "radius": np.zeros(0), "clouds": [],
    }


def concat_detections(parts: list) -> dict:
    """One Detections dict of several (in order)."""
    if not parts:
        return empty_detections()
    out = {k: np.concatenate([p[k] for p in parts]) for k in ARRAY_KEYS}
    out["clouds"] = [c for p in parts for c in p["clouds"]]
    return out


def select_detections(dets: dict, keep: Any) -> dict:
    """The detections where ``keep`` is true (arrays and the clouds list alike; other keys,
    such as ``meta``, unchanged)."""
    keep = np.asarray(keep, bool)
    out = {}
    for key, value in dets.items():
        if key == "clouds":
            out[key] = [c for c, k in zip(value, keep) if k]
        elif isinstance(value, np.ndarray) and value.shape[:1] == keep.shape:
            out[key] = value[keep]
        else:
            out[key] = value
    return out


def filter_detections(dets: dict, threshold: float) -> dict:
    """The detections with ``score >= threshold`` (same keys)."""
    keep = np.asarray(dets["score"]) >= threshold
    out = {k: np.asarray(dets[k])[keep] for k in ARRAY_KEYS if k in dets}
    out["clouds"] = [c for c, k in zip(dets["clouds"], keep) if k]
    if "meta" in dets:
        out["meta"] = dict(dets["meta"], threshold=max(float(threshold), float(dets["meta"].get("threshold", 0))))
    return out


def save_detections(path: str, dets: dict) -> None:
    """Writes a Detections dict to ``path`` (.npz, atomic: temp file + rename).

    Arrays as in :func:`detect_sequence`; clouds are concatenated into ``cloud_points``
    ((sum N_i, C) float32) with ``cloud_offsets`` ((M+1,) int64); ``meta`` is JSON text.
    """
    m = len(dets["frame"])
    for k in ARRAY_KEYS[:6]:
        if k not in dets:
            raise ValueError(f"detections lack key {k!r}")
        if len(dets[k]) != m:
            raise ValueError(f"detections[{k!r}] has {len(dets[k])} rows, frame has {m}")
    clouds = list(dets.get("clouds", []))
    if len(clouds) != m:
        raise ValueError(f"detections have {len(clouds)} clouds for {m} rows")
    cols = {np.asarray(c).shape[1] for c in clouds if np.asarray(c).ndim == 2} or {6}
    if len(cols) != 1:
        raise ValueError(f"clouds have mixed column counts {sorted(cols)}")
    ncol = cols.pop()
    offsets = np.zeros(m + 1, np.int64)
    offsets[1:] = np.cumsum([len(c) for c in clouds])
    pts = (np.concatenate([np.asarray(c, np.float32).reshape(-1, ncol) for c in clouds])
           if clouds else np.zeros((0, ncol), np.float32))
    arrays = {
        "frame": np.asarray(dets["frame"], np.int64), "box": np.asarray(dets["box"], np.float64),
        "score": np.asarray(dets["score"], np.float64), "mean": np.asarray(dets["mean"], np.float64),
        "cov": np.asarray(dets["cov"], np.float64), "gt_id": np.asarray(dets["gt_id"], np.int64),
        "fit_ok": np.asarray(dets.get("fit_ok", np.ones(m, bool)), bool),
        "radius": np.asarray(dets.get("radius", np.full(m, np.nan)), np.float64),
        "cloud_points": pts, "cloud_offsets": offsets,
        "meta": np.array(json.dumps(dets.get("meta", {"format": DETECTIONS_FORMAT}))),
    }
    with atomic_open(path, "wb", make_parents=True, suffix=".npz") as f:
        np.savez_compressed(f, **arrays)


#: what each array of the file must be: trailing shape and allowed dtype kinds
#: ("i"/"u" integers, "f" floats, "b" bool); the first axis is the number of detections
_LAYOUT = {
    "frame": ((), "iu"), "box": ((4,), "iuf"), "score": ((), "iuf"), "mean": ((3,), "iuf"),
    "cov": ((3, 3), "iuf"), "gt_id": ((), "iu"), "fit_ok": ((), "b"), "radius": ((), "iuf"),
}
#: stated limit on what one file may hold once decompressed (a few million detections with
#: their clouds): a small file whose zip directory declares more is refused before reading
MAX_UNCOMPRESSED_BYTES = 8 << 30


def _check_sizes(z, path: str) -> None:
    """Every member's declared array fits in its zip entry, and the whole in the limit:
    checked from the headers, before any array is allocated."""
    total = 0
    for info in z.zip.infolist():
        total += info.file_size
        with z.zip.open(info) as f:
            version = np.lib.format.read_magic(f)
            read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                           else np.lib.format.read_array_header_2_0)
            shape, _, dtype = read_header(f)
        need = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if need > info.file_size:
            raise ValueError(f"{path}: {info.filename} declares {need} bytes of data but holds {info.file_size}")
    if total > MAX_UNCOMPRESSED_BYTES:
        raise ValueError(f"{path}: {total} bytes once decompressed, more than the "
                         f"{MAX_UNCOMPRESSED_BYTES >> 30} GiB a detections file may hold")


def load_detections(path: str) -> dict:
    """Reads a file of :func:`save_detections`; ``ValueError`` naming the file if malformed
    (shapes, dtypes, offsets and meta are checked), ``OSError`` if it cannot be read."""
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise OSError(f"{path}: no such detections file") from None
    except Exception as exc:
        raise ValueError(f"{path}: not a detections file: {exc}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not a detections file (a single .npy array, not an .npz archive)")
    with z:
        need = set(ARRAY_KEYS) | {"cloud_points", "cloud_offsets", "meta"}
        missing = sorted(need - set(z.files))
        if missing:
            raise ValueError(f"{path}: not a detections file, missing {missing}")
        # a damaged archive fails in many ways (zip, zlib, npy header, short read): all are
        # this file's fault, all say so
        try:
            _check_sizes(z, path)
            out = {k: z[k] for k in ARRAY_KEYS}
            pts, off, meta_text = z["cloud_points"], z["cloud_offsets"], z["meta"]
        except ValueError as exc:
            if str(path) in str(exc):
                raise
            raise ValueError(f"{path}: damaged detections file ({exc})") from None
        except Exception as exc:
            raise ValueError(f"{path}: damaged detections file ({type(exc).__name__}: {exc})") from None
    if meta_text.shape != () or meta_text.dtype.kind != "U":
        raise ValueError(f"{path}: meta must be one JSON string")
    try:
        meta = json.loads(str(meta_text))
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: meta is not JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: meta must be a JSON object")
    m = out["frame"].shape[0] if out["frame"].ndim == 1 else -1
    for k, (trailing, kinds) in _LAYOUT.items():
        a = out[k]
        if a.ndim != 1 + len(trailing) or a.shape[0] != m or a.shape[1:] != trailing:
            raise ValueError(f"{path}: {k} has shape {a.shape}, expected ({'M' if m < 0 else m}"
                             f"{''.join(', ' + str(t) for t in trailing)})")
        if a.dtype.kind not in kinds:
            raise ValueError(f"{path}: {k} has dtype {a.dtype}, expected {'integers' if kinds == 'iu' else 'bool' if kinds == 'b' else 'numbers'}")
    for k in ("box", "score", "mean", "cov"):
        if not np.all(np.isfinite(out[k])):
            raise ValueError(f"{path}: {k} holds NaN or inf")
    if np.any(out["frame"] < 1):
        raise ValueError(f"{path}: frame numbers must be >= 1")
    if np.any(out["box"][:, 2:] < 0):
        raise ValueError(f"{path}: box widths and heights must be >= 0")
    if pts.ndim != 2 or pts.dtype.kind != "f" or (pts.shape[0] and pts.shape[1] < 3):
        raise ValueError(f"{path}: cloud_points must be a float (N, C >= 3) array, got {pts.dtype} {pts.shape}")
    if (off.shape != (m + 1,) or off.dtype.kind not in "iu" or off[0] != 0 or off[-1] != len(pts)
            or np.any(np.diff(off.astype(np.int64)) < 0)):
        raise ValueError(f"{path}: cloud_offsets inconsistent with cloud_points")
    out["clouds"] = [pts[off[i]:off[i + 1]] for i in range(m)]
    out["meta"] = meta
    return out
