"""On-disk dataset format v1: one folder per sequence (see docs/dataset-format.md).

One module for the format's reader, writer and validation (~760 lines): every check of a file
the reader makes is the writer's promise, so the two are kept side by side.

::

    sequence.json      format, num_frames, intrinsics, depth_scale, source, complete
    frames/NNNNNN/     rgb.png (8-bit RGB), depth.png (uint16, metres = value * depth_scale,
                       0 = no return), instances.png (uint16 instance id, 0 = background)
    poses.json         {"frames": [{"frame", "T_world_camera", "T_world_camera_true", "joints"}]}
    gt.txt             MOTChallenge GT: frame,id,left,top,width,height,1,1,1,x,y,z
    gt_objects.json    {"objects": [...], "visibility": [...]}

Why it is written the way it is:

* A frame is built in a hidden temporary folder and renamed into place, so a folder
  ``frames/NNNNNN`` exists only when all its images are complete.
* ``sequence.json`` is written first with ``"complete": false`` (so a resumed run can check it
  is continuing the same dataset) and rewritten with ``"complete": true`` as the very last step
  of :meth:`SequenceWriter.finish`. Until then each frame's pose lives in a hidden journal file
  inside its frame folder; ``finish`` gathers them into ``poses.json`` and removes them.
* Power loss (docs/reliability.md, "Power loss"): frames are written without fsync (one
  fsync per file made a tiny dataset's generation 1.16-1.27x slower and the writer alone
  1.24-3.3x); each frame's journal records the size and CRC-32 of its files.
  :meth:`SequenceWriter.finish` makes everything durable before it vouches for it: every
  frame file and frame folder fsynced (concurrently: one journal commit serves many), then
  ``frames/``, then poses.json, gt.txt, gt_objects.json (atomic: fsynced, their folder
  fsynced), then the ``"complete": true`` header (and its folder). A frame kept from an
  earlier, interrupted run is checked against its journal first (:meth:`has_frame`), so a
  frame damaged by a crash of the machine is written again, never marked complete.
* PNGs are written by a small fixed encoder (:func:`encode_png`: no timestamps, fixed zlib
  level), so the same arrays give the same bytes; they are read with Pillow.

Example::

    >>> import numpy as np, tempfile, os
    >>> from minksort.io.dataset import SequenceWriter, SequenceReader
    >>> d = os.path.join(tempfile.mkdtemp(), "seq")
    >>> K = {"fx": 10.0, "fy": 10.0, "cx": 2.0, "cy": 1.5, "width": 4, "height": 3}
    >>> w = SequenceWriter(d, K, source={"generator": "doctest"})
    >>> w.write_frame(1, np.zeros((3, 4, 3), np.uint8), np.full((3, 4), 1.5, np.float32),
    ...               None, np.eye(4))
    >>> w.finish(None, None)
    >>> r = SequenceReader(d)
    >>> r.num_frames, r.is_complete(), float(r.frame(1)["depth"][0, 0])
    (1, True, 1.5)
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import zlib
from typing import Any, Iterator

import numpy as np

from .atomic import (
    atomic_write_bytes,
    atomic_write_json,
    fsync_dir,
    fsync_new_dirs,
    fsync_paths,
    json_bytes,
    make_dirs,
    named_os_error,
)
from .mot import format_mot_rows, parse_gt_text
from .png import read_png, write_png

__all__ = [
    "FORMAT",
    "SequenceReader",
    "SequenceWriter",
    "sequence_dirs",
    "read_json",
    "check_intrinsics",
    "check_pose",
    "INTRINSIC_KEYS",
]

FORMAT = "minksort-sequence/1"
SEQUENCE_FILE = "sequence.json"
POSES_FILE = "poses.json"
GT_FILE = "gt.txt"
GT_OBJECTS_FILE = "gt_objects.json"
FRAMES_DIR = "frames"
JOURNAL_FILE = ".journal.json"  # per-frame pose etc. while the sequence is incomplete
OLD_JOURNAL_END = "(written by a minksort older than the frames' sizes and checksums, not damaged)"
OLD_JOURNAL = "{journal}: records no file sizes and checksums " + OLD_JOURNAL_END
INTRINSIC_KEYS = ("fx", "fy", "cx", "cy", "width", "height")

# Stated limits: far beyond any depth camera or recording, they keep a corrupt header from
# asking for an allocation the files cannot justify (a 10^12-frame order, a 10^9-pixel frame).
MAX_IMAGE_SIDE = 16384
MAX_FRAMES = 10_000_000
MAX_JSON_BYTES = 2 << 30  # poses.json takes ~1.5 KiB per frame: 10^6 frames fit
MAX_JOINTS = 64


def read_json(path: str) -> Any:
    """A dataset JSON file, refused (OSError/ValueError naming it) when missing, unreadable,
    larger than ``MAX_JSON_BYTES`` or not JSON; the other readers of the package use it too."""
    try:
        with open(path, "rb") as f:
            text = f.read(MAX_JSON_BYTES + 1)
    except FileNotFoundError:
        raise OSError(f"{path}: file missing") from None
    except OSError as exc:
        raise OSError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if len(text) > MAX_JSON_BYTES:
        raise ValueError(f"{path}: larger than the {MAX_JSON_BYTES >> 20} MiB a dataset JSON file may be")
    try:
        return json.loads(text)
    # ValueError: bad JSON, bad UTF-8, an integer beyond Python's digit limit; RecursionError:
    # nesting deeper than the parser's stack
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: invalid JSON ({str(exc)[:200]})") from None


def _number(v: Any) -> float | None:
    """``v`` as a finite float, None if it is not a finite number (bools are not numbers)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    try:
        f = float(v)
    except OverflowError:  # an integer beyond float range
        return None
    return f if math.isfinite(f) else None


def _positive_int(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and v >= 1


def _frame_dir(seq_dir: str, n: int) -> str:
    return os.path.join(seq_dir, FRAMES_DIR, f"{n:06d}")


# --------------------------------------------------------------------------- validation


def check_intrinsics(intr: Any, where: str) -> dict:
    """``intr`` as the dataset's intrinsics dict (``INTRINSIC_KEYS``, finite, positive focal
    lengths and size), else ValueError naming ``where``."""
    if not isinstance(intr, dict):
        raise ValueError(f"{where}: intrinsics must be an object with keys {INTRINSIC_KEYS}")
    out = {}
    for k in INTRINSIC_KEYS:
        if k not in intr:
            raise ValueError(f"{where}: intrinsics.{k} missing")
        v = intr[k]
        if _number(v) is None:
            raise ValueError(f"{where}: intrinsics.{k} must be a finite number, got {str(v)[:40]}")
        out[k] = float(v)
    for k in ("width", "height"):
        if out[k] != int(out[k]) or not 1 <= out[k] <= MAX_IMAGE_SIDE:
            raise ValueError(f"{where}: intrinsics.{k} must be an integer in 1..{MAX_IMAGE_SIDE}, got {intr[k]!r}")
        out[k] = int(out[k])
    for k in ("fx", "fy"):
        if out[k] <= 0:
            raise ValueError(f"{where}: intrinsics.{k} must be > 0, got {intr[k]!r}")
    return out


def check_pose(T: Any, what: str) -> np.ndarray:
    """``T`` as a finite rigid 4x4 transform, else ValueError naming ``what``."""
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{what}: not a 4x4 numeric matrix") from None
    if M.shape != (4, 4):
        raise ValueError(f"{what}: expected shape (4, 4), got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{what}: contains NaN or inf")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{what}: last row must be [0, 0, 0, 1]")
    R = M[:3, :3]
    # a huge finite entry overflows R^T R to inf: not a rotation, and no warning to print
    with np.errstate(over="ignore", invalid="ignore"):
        proper = np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
    if not proper:
        raise ValueError(f"{what}: rotation part is not a proper rotation")
    return M


def _normalise(obj: Any) -> Any:
    """JSON round trip, so that comparisons see what a file would hold."""
    return json.loads(json.dumps(obj, sort_keys=True))


def _diff_keys(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            p = f"{prefix}.{k}" if prefix else str(k)
            if k not in old or k not in new:
                out.append(p)
            else:
                out += _diff_keys(old[k], new[k], p)
        return out
    return [] if old == new else [prefix or "(value)"]


# --------------------------------------------------------------------------- reader


class SequenceReader:
    """Read one sequence folder of format v1.

    Attributes: ``num_frames``, ``intrinsics`` (dict fx fy cx cy width height), ``depth_scale``,
    ``source`` (dict). Raises ``OSError`` (missing/unreadable file) or ``ValueError`` (malformed
    content), always naming the file.

    An incomplete sequence (``"complete": false``, written by an interrupted generator) can be
    read too: it exposes the frames that were finished, contiguous from frame 1.
    """

    def __init__(self, seq_dir: str | os.PathLike):
        self.seq_dir = os.fspath(seq_dir)
        self._seq_path = os.path.join(self.seq_dir, SEQUENCE_FILE)
        if not os.path.isdir(self.seq_dir):
            raise OSError(f"{self.seq_dir}: not a folder")
        meta = read_json(self._seq_path)
        if not isinstance(meta, dict):
            raise ValueError(f"{self._seq_path}: expected a JSON object")
        if meta.get("format") != FORMAT:
            raise ValueError(f"{self._seq_path}: format must be {FORMAT!r}, got {meta.get('format')!r}")
        self.intrinsics = check_intrinsics(meta.get("intrinsics"), self._seq_path)
        ds = meta.get("depth_scale", 0.001)
        if _number(ds) is None or not ds > 0:
            raise ValueError(f"{self._seq_path}: depth_scale must be a positive number, got {str(ds)[:40]}")
        self.depth_scale = float(ds)
        src = meta.get("source", {})
        if not isinstance(src, dict):
            raise ValueError(f"{self._seq_path}: source must be an object")
        self.source = src
        # hand-written / recorded sequences need not carry the flag: absent means complete
        self._marked_complete = bool(meta.get("complete", True))
        nf = meta.get("num_frames")
        if self._marked_complete:
            if isinstance(nf, bool) or not isinstance(nf, int) or not 0 <= nf <= MAX_FRAMES:
                raise ValueError(f"{self._seq_path}: num_frames must be an integer in 0..{MAX_FRAMES}, "
                                 f"got {str(nf)[:40]}")
            self.num_frames = nf
            self._poses = self._load_poses()
        else:
            n = 0
            while n < MAX_FRAMES and os.path.isdir(_frame_dir(self.seq_dir, n + 1)):
                n += 1
            self.num_frames = n
            # each frame's pose is read from its journal when the frame is asked for: a frame
            # damaged by a crash of the machine (an empty or lost journal) must not make the
            # others unreadable (a resumed generator reads its intact frames, writes that one again)
            self._poses = {}

    # -- poses
    def _pose_entry(self, n: int) -> dict:
        p = self._poses.get(n)
        if p is None:  # an incomplete sequence: from the frame's journal
            path = os.path.join(_frame_dir(self.seq_dir, n), JOURNAL_FILE)
            p = self._poses[n] = self._check_pose_entry(read_json(path), path, n)
        return p

    def _check_pose_entry(self, e: Any, path: str, n: int) -> dict:
        if not isinstance(e, dict) or "T_world_camera" not in e:
            raise ValueError(f"{path}: frame {n}: entry needs T_world_camera")
        out = {"T_world_camera": check_pose(e["T_world_camera"], f"{path}: frame {n}: T_world_camera")}
        t = e.get("T_world_camera_true")
        out["T_world_camera_true"] = (
            None if t is None else check_pose(t, f"{path}: frame {n}: T_world_camera_true")
        )
        j = e.get("joints")
        if j is not None:
            if (not isinstance(j, list) or len(j) > MAX_JOINTS
                    or any(_number(v) is None for v in j)):
                raise ValueError(f"{path}: frame {n}: joints must be a list of at most {MAX_JOINTS} finite numbers")
            j = np.asarray(j, dtype=np.float64)
        out["joints"] = j
        return out

    def _load_poses(self) -> dict:
        path = os.path.join(self.seq_dir, POSES_FILE)
        data = read_json(path)
        if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
            raise ValueError(f"{path}: expected {{\"frames\": [...]}}")
        if len(data["frames"]) != self.num_frames:
            raise ValueError(f"{path}: {len(data['frames'])} poses for the {self.num_frames} frames of {SEQUENCE_FILE}")
        poses = {}
        for e in data["frames"]:
            n = e.get("frame") if isinstance(e, dict) else None
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= self.num_frames:
                raise ValueError(f"{path}: frame number {n!r} outside 1..{self.num_frames}")
            if n in poses:
                raise ValueError(f"{path}: frame {n} listed twice")
            poses[n] = self._check_pose_entry(e, path, n)
        missing = [n for n in range(1, self.num_frames + 1) if n not in poses]
        if missing:
            raise ValueError(f"{path}: no pose for frame(s) {missing[:5]}")
        return poses

    # -- frames
    def frame(self, n: int) -> dict:
        """Frame ``n`` (1-based) as numpy arrays; see the module docstring for the keys."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= self.num_frames:
            raise ValueError(f"{self.seq_dir}: frame {n!r} outside 1..{self.num_frames}")
        n = int(n)
        d = _frame_dir(self.seq_dir, n)
        H, W = self.intrinsics["height"], self.intrinsics["width"]
        # the size is checked from the PNG header, before any pixel is decoded
        rgb = read_png(os.path.join(d, "rgb.png"), "rgb", size=(W, H))
        depth_raw = read_png(os.path.join(d, "depth.png"), "u16", size=(W, H))
        inst_path = os.path.join(d, "instances.png")
        inst = read_png(inst_path, "u16", size=(W, H)) if os.path.exists(inst_path) else None
        for name, arr in (("rgb.png", rgb), ("depth.png", depth_raw), ("instances.png", inst)):
            if arr is not None and arr.shape[:2] != (H, W):
                raise ValueError(
                    f"{os.path.join(d, name)}: size {arr.shape[1]}x{arr.shape[0]} differs from "
                    f"intrinsics {W}x{H}"
                )
        # in float64 first, so each value is the float32 nearest to value * depth_scale
        depth = (depth_raw * self.depth_scale).astype(np.float32)
        p = self._pose_entry(n)
        return {
            "frame": n,
            "rgb": rgb,
            "depth": depth,
            "instances": inst,
            "T_world_camera": p["T_world_camera"].copy(),
            "T_world_camera_true": None if p["T_world_camera_true"] is None else p["T_world_camera_true"].copy(),
            "joints": None if p["joints"] is None else p["joints"].copy(),
        }

    def pose(self, n: int) -> np.ndarray:
        """Frame ``n``'s ``T_world_camera`` (4, 4), without reading its images."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= self.num_frames:
            raise ValueError(f"{self.seq_dir}: frame {n!r} outside 1..{self.num_frames}")
        return self._pose_entry(int(n))["T_world_camera"].copy()

    def depth(self, n: int) -> np.ndarray:
        """Frame ``n``'s z-depth (H, W) float32 metres (0 = no return), reading only depth.png
        (the same values as ``frame(n)["depth"]``)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= self.num_frames:
            raise ValueError(f"{self.seq_dir}: frame {n!r} outside 1..{self.num_frames}")
        path = os.path.join(_frame_dir(self.seq_dir, int(n)), "depth.png")
        raw = read_png(path, "u16")
        H, W = self.intrinsics["height"], self.intrinsics["width"]
        if raw.shape[:2] != (H, W):
            raise ValueError(f"{path}: size {raw.shape[1]}x{raw.shape[0]} differs from intrinsics {W}x{H}")
        return (raw * self.depth_scale).astype(np.float32)

    def data_header(self) -> dict:
        """The data of sequence.json: format, intrinsics, depth scale and frame count (not its
        ``source``, the record of how the sequence was made)."""
        return {"format": FORMAT, "intrinsics": dict(self.intrinsics), "depth_scale": float(self.depth_scale),
                "num_frames": int(self.num_frames)}

    def data_files(self) -> list[str]:
        """The files whose bytes are the sequence's data beside :meth:`data_header`: what a
        tracker or an evaluation can read (poses.json, gt.txt and gt_objects.json where present,
        every frame's rgb.png and depth.png). A digest of these and the header seals the data
        and does not move when the generator's recorded config merely gains a key."""
        files = [os.path.join(self.seq_dir, f) for f in (POSES_FILE, GT_FILE, GT_OBJECTS_FILE)]
        files = [f for f in files if os.path.exists(f)]
        for n in range(1, self.num_frames + 1):
            d = _frame_dir(self.seq_dir, n)
            files += [os.path.join(d, "rgb.png"), os.path.join(d, "depth.png")]
        return files

    def frames(self) -> Iterator[dict]:
        """Frame dicts in file order (1, 2, ...)."""
        for n in range(1, self.num_frames + 1):
            yield self.frame(n)

    # -- ground truth
    def gt_rows(self) -> np.ndarray | None:
        """(M,12) float array of gt.txt, or None when the sequence has no gt.txt."""
        path = os.path.join(self.seq_dir, GT_FILE)
        if not os.path.exists(path):
            return None
        try:
            with open(path, "rb") as f:
                text = f.read().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
        rows = parse_gt_text(text, path)
        late = np.flatnonzero(rows[:, 0] > self.num_frames)
        if late.size:
            raise ValueError(f"{path}: row {int(late[0]) + 1} has frame {rows[late[0], 0]:g}, the sequence has "
                             f"{self.num_frames} frames")
        return rows

    def gt_objects(self) -> dict | None:
        """The dict of gt_objects.json, or None when absent."""
        path = os.path.join(self.seq_dir, GT_OBJECTS_FILE)
        if not os.path.exists(path):
            return None
        data = read_json(path)
        if (not isinstance(data, dict) or not isinstance(data.get("objects", []), list)
                or not isinstance(data.get("visibility", []), list)):
            raise ValueError(f"{path}: expected {{\"objects\": [...], \"visibility\": [...]}}")
        # the fields the package reads (other keys are kept as they are)
        for i, o in enumerate(data.get("objects", [])):
            c = o.get("centre") if isinstance(o, dict) else None
            if (not isinstance(o, dict) or not _positive_int(o.get("id"))
                    or not (isinstance(c, list) and len(c) == 3 and all(_number(v) is not None for v in c))
                    or ("radius" in o and (_number(o["radius"]) is None or not o["radius"] > 0))):
                raise ValueError(f"{path}: objects[{i}] needs an integer id >= 1, a centre of 3 finite numbers "
                                 f"and a positive radius")
        for i, v in enumerate(data.get("visibility", [])):
            if (not isinstance(v, dict) or not _positive_int(v.get("frame")) or v["frame"] > self.num_frames
                    or not _positive_int(v.get("id")) or _number(v.get("visible_fraction")) is None
                    or not 0 <= v["visible_fraction"] <= 1):
                raise ValueError(f"{path}: visibility[{i}] needs frame in 1..{self.num_frames}, an integer id "
                                 f">= 1 and visible_fraction in [0, 1]")
        return data

    def is_complete(self) -> bool:
        """True when the sequence is marked complete and every frame's images are present."""
        if not self._marked_complete:
            return False
        for n in range(1, self.num_frames + 1):
            d = _frame_dir(self.seq_dir, n)
            if not (os.path.isfile(os.path.join(d, "rgb.png")) and os.path.isfile(os.path.join(d, "depth.png"))):
                return False
        return True

    def __len__(self) -> int:
        return self.num_frames

    def __repr__(self) -> str:
        return f"SequenceReader({self.seq_dir!r}, num_frames={self.num_frames})"


# --------------------------------------------------------------------------- writer

# files and folders a writer owns inside a sequence folder (``overwrite`` removes only these)
_OWNED = (SEQUENCE_FILE, POSES_FILE, GT_FILE, GT_OBJECTS_FILE, FRAMES_DIR, "contact-sheet.png", "summary.json")


class SequenceWriter:
    """Write one sequence folder of format v1, atomically and resumably.

    * Empty or absent folder: a new sequence is started.
    * Folder holding a sequence with the same intrinsics, depth_scale and source: with
      ``resume=True`` the finished frames are kept (:meth:`has_frame`), otherwise refused.
    * Folder holding a different sequence (or other files): refused with a ``ValueError`` naming
      what differs, unless ``overwrite=True`` (which removes only the files of the format).

    ``write_frame`` writes one frame atomically; ``finish`` writes poses.json, gt.txt and
    gt_objects.json and then marks the sequence complete.
    """

    def __init__(
        self,
        seq_dir: str | os.PathLike,
        intrinsics: dict,
        depth_scale: float = 0.001,
        source: dict | None = None,
        resume: bool = False,
        overwrite: bool = False,
    ):
        self.seq_dir = os.fspath(seq_dir)
        self.intrinsics = check_intrinsics(intrinsics, "SequenceWriter")
        if isinstance(depth_scale, bool) or not (float(depth_scale) > 0 and math.isfinite(float(depth_scale))):
            raise ValueError(f"SequenceWriter: depth_scale must be a positive number, got {depth_scale!r}")
        self.depth_scale = float(depth_scale)
        if source is None:
            source = {}
        if not isinstance(source, dict):
            raise ValueError("SequenceWriter: source must be a dict")
        try:
            self.source = _normalise(source)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"SequenceWriter: source is not JSON-able ({exc})") from None
        if resume and overwrite:
            raise ValueError("SequenceWriter: resume and overwrite exclude each other")
        self._seq_path = os.path.join(self.seq_dir, SEQUENCE_FILE)
        self.complete = False
        # frames this writer wrote, and frames of an earlier run checked against their journal
        self._written: set = set()
        self._verified: set = set()
        self._prepare(resume, overwrite)

    def _header(self, num_frames: int, complete: bool) -> dict:
        return {
            "format": FORMAT,
            "num_frames": num_frames,
            "intrinsics": self.intrinsics,
            "depth_scale": self.depth_scale,
            "source": self.source,
            "complete": complete,
        }

    def _prepare(self, resume: bool, overwrite: bool) -> None:
        d = self.seq_dir
        if os.path.exists(d) and not os.path.isdir(d):
            raise OSError(f"{d}: exists and is not a folder")
        # hidden names are not content: the temporaries of an interrupted write (a killed or
        # out-of-space run) and a lock; an empty frames/ is what such a run made first
        entries = [e for e in os.listdir(d) if not e.startswith(".")] if os.path.isdir(d) else []
        if entries == [FRAMES_DIR] and not os.listdir(os.path.join(d, FRAMES_DIR)):
            entries = []
        if entries and overwrite:
            self._remove_owned()
        elif entries:
            if SEQUENCE_FILE not in entries:
                raise ValueError(
                    f"{d}: folder is not empty and holds no {SEQUENCE_FILE}; refusing to write a "
                    f"dataset into it (use overwrite)"
                )
            try:
                old = read_json(self._seq_path)
            except (OSError, ValueError) as exc:
                raise ValueError(f"{exc}; refusing to write into it (use overwrite)") from None
            mine = _normalise(self._header(0, False))
            old = old if isinstance(old, dict) else {}
            diffs = []
            for key in ("format", "intrinsics", "depth_scale", "source"):
                diffs += _diff_keys(old.get(key), mine[key], key)
            if diffs:
                raise ValueError(
                    f"{d}: holds a different dataset (differs in {', '.join(diffs[:6])}); "
                    f"use overwrite to replace it"
                )
            if not resume:
                raise ValueError(f"{d}: already holds this dataset; use resume to continue or overwrite to redo it")
            self.complete = bool(old.get("complete", True))
            self._clean_temporaries()
            return
        created = make_dirs(d)
        self._clean_temporaries()
        atomic_write_json(self._seq_path, self._header(0, False))
        # the sequence folder's own name (its parent's entry), once, and the names of the
        # folders makedirs created above it
        fsync_dir(os.path.dirname(os.path.abspath(d)))
        fsync_new_dirs(created)

    def _remove_owned(self) -> None:
        for name in _OWNED:
            p = os.path.join(self.seq_dir, name)
            if os.path.isdir(p):
                shutil.rmtree(p)
            elif os.path.exists(p):
                os.unlink(p)
        self._clean_temporaries()
        atomic_write_json(self._seq_path, self._header(0, False))

    def _clean_temporaries(self) -> None:
        fd = os.path.join(self.seq_dir, FRAMES_DIR)
        os.makedirs(fd, exist_ok=True)
        for e in os.listdir(fd):
            if e.startswith(".tmp-"):
                shutil.rmtree(os.path.join(fd, e), ignore_errors=True)
        # atomic writes' temporaries of the files written here (".poses.json.XXXX.tmp")
        mine = tuple(f".{name}." for name in _OWNED)
        for e in os.listdir(self.seq_dir):
            if e.startswith(".tmp-") or (e.startswith(mine) and e.endswith(".tmp")):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(os.path.join(self.seq_dir, e))

    # -- frames
    def has_frame(self, n: int) -> bool:
        """True when frame ``n`` was finished (by this writer or by an earlier, resumed run).

        A frame of an earlier run counts only if its files still have the sizes and CRC-32s
        its journal recorded (a crash of the machine can leave a renamed frame folder with
        empty or partial files, since frames are fsynced only by :meth:`finish`); otherwise it
        is to be written again."""
        n = int(n)
        d = _frame_dir(self.seq_dir, n)
        if not os.path.isdir(d):
            return False
        if self.complete or n in self._written or n in self._verified:
            return True
        if self._frame_damage(n) is not None:
            return False
        self._verified.add(n)
        return True

    def _frame_damage(self, n: int) -> str | None:
        """What is wrong with frame ``n`` of an earlier run against its journal, or None."""
        d = _frame_dir(self.seq_dir, n)
        jp = os.path.join(d, JOURNAL_FILE)
        try:
            files = read_json(jp).get("files")
        except (OSError, ValueError, AttributeError):
            return f"{jp}: missing or unreadable"
        if files is None:
            # a readable journal without the field was written before journals recorded sizes
            # and checksums: a journal is written once, whole, so a crash leaves an empty or
            # unreadable one, never a readable one that lacks a field
            return OLD_JOURNAL.format(journal=jp)
        if not isinstance(files, dict) or "rgb.png" not in files:
            return f"{jp}: records no file sizes and checksums"
        for name, rec in files.items():
            path = os.path.join(d, os.path.basename(str(name)))
            try:
                with open(path, "rb") as f:
                    data = f.read()
            except OSError:
                return f"{path}: missing or unreadable"
            if not (isinstance(rec, list) and rec == [len(data), zlib.crc32(data)]):
                return (f"{path}: {len(data)} bytes, CRC-32 {zlib.crc32(data)}; its journal recorded "
                        f"{str(rec)[:40]}")
        return None

    def frame_meta(self, n: int) -> Any:
        """The ``meta`` stored with frame ``n`` by ``write_frame`` (for resuming), or None."""
        p = os.path.join(_frame_dir(self.seq_dir, int(n)), JOURNAL_FILE)
        if not os.path.isfile(p):
            return None
        return read_json(p).get("meta")

    def write_frame(
        self,
        n: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        instances: np.ndarray | None,
        T_reported: Any,
        T_true: Any = None,
        joints: Any = None,
        meta: Any = None,
    ) -> None:
        """Write frame ``n`` (1-based) atomically.

        ``depth_m`` is metric z-depth (float, 0 or NaN = no return; values beyond the uint16
        range are stored as 0 = no return). ``instances`` is an integer (H,W) array of ids
        0..65535 or None. ``meta``: optional JSON-able data kept with the frame until
        ``finish`` (a generator uses it to resume without re-rendering).
        """
        if self.complete:
            raise ValueError(f"{self.seq_dir}: sequence is already complete")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"write_frame: frame number must be an integer >= 1, got {n!r}")
        n = int(n)
        H, W = self.intrinsics["height"], self.intrinsics["width"]
        rgb = np.asarray(rgb)
        if rgb.shape != (H, W, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"write_frame {n}: rgb must be uint8 ({H}, {W}, 3), got {rgb.dtype} {rgb.shape}")
        depth = np.asarray(depth_m, dtype=np.float64)
        if depth.shape != (H, W):
            raise ValueError(f"write_frame {n}: depth must be ({H}, {W}), got {depth.shape}")
        if np.any(depth < 0):
            raise ValueError(f"write_frame {n}: depth has negative values")
        if np.any(np.isinf(depth)):
            raise ValueError(f"write_frame {n}: depth has inf values (use 0 for no return)")
        raw = np.rint(np.nan_to_num(depth, nan=0.0) / self.depth_scale)
        raw[raw > 65535] = 0  # beyond the encodable range: no return
        raw = raw.astype(np.uint16)
        inst = None
        if instances is not None:
            inst = np.asarray(instances)
            if inst.shape != (H, W) or not np.issubdtype(inst.dtype, np.integer):
                raise ValueError(f"write_frame {n}: instances must be integer ({H}, {W}), got {inst.dtype} {inst.shape}")
            if inst.size and (inst.min() < 0 or inst.max() > 65535):
                raise ValueError(f"write_frame {n}: instance ids must be in 0..65535")
        journal = {
            "frame": n,
            "T_world_camera": check_pose(T_reported, f"write_frame {n}: T_reported").tolist(),
            "T_world_camera_true": None
            if T_true is None
            else check_pose(T_true, f"write_frame {n}: T_true").tolist(),
            "joints": None if joints is None else [float(j) for j in np.asarray(joints, dtype=np.float64).ravel()],
            "meta": meta,
        }
        try:
            journal_bytes = json_bytes(journal)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"write_frame {n}: meta is not JSON-able ({exc})") from None

        frames_dir = os.path.join(self.seq_dir, FRAMES_DIR)
        os.makedirs(frames_dir, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=f".tmp-{n:06d}-", dir=frames_dir)
        try:
            # no fsync here (see the module docstring): finish makes the frames durable;
            # the journal, written last, records what its files must hold
            files = {"rgb.png": write_png(os.path.join(tmp, "rgb.png"), rgb),
                     "depth.png": write_png(os.path.join(tmp, "depth.png"), raw)}
            if inst is not None:
                files["instances.png"] = write_png(os.path.join(tmp, "instances.png"), inst.astype(np.uint16))
            journal_bytes = json_bytes({**journal, "files": {k: [len(v), zlib.crc32(v)] for k, v in files.items()}})
            journal_path = os.path.join(tmp, JOURNAL_FILE)
            try:
                with open(journal_path, "wb") as f:
                    f.write(journal_bytes)
            except OSError as exc:
                raise named_os_error(exc, journal_path) from None
            target = _frame_dir(self.seq_dir, n)
            if os.path.isdir(target):  # rewriting a frame: the old one goes first
                shutil.rmtree(target)
            os.rename(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._written.add(n)
        self._verified.discard(n)

    def finish(self, gt_rows: Any, gt_objects: dict | None) -> None:
        """Gather poses, write gt.txt / gt_objects.json (None: not written), mark complete.

        Frames must be 1..N without gaps. Marking complete is the last write.
        """
        if self.complete:
            raise ValueError(f"{self.seq_dir}: sequence is already complete")
        frames_dir = os.path.join(self.seq_dir, FRAMES_DIR)
        numbers = sorted(int(e) for e in os.listdir(frames_dir) if e.isdigit())
        if numbers != list(range(1, len(numbers) + 1)):
            missing = sorted(set(range(1, (numbers[-1] if numbers else 0) + 1)) - set(numbers))
            raise ValueError(f"{self.seq_dir}: frames must be 1..N without gaps; missing {missing[:10]}")
        # frames of an earlier run checked against their journals first (a crash of the
        # machine may have damaged them)
        for n in numbers:
            if n not in self._written and n not in self._verified:
                damage = self._frame_damage(n)
                if damage is not None and damage.endswith(OLD_JOURNAL_END):
                    raise ValueError(f"{damage}; frame {n} cannot be checked: write it again (resume) before "
                                     "finishing")
                if damage is not None:
                    raise ValueError(f"{damage}: frame {n} was damaged after it was written (a crash "
                                     f"of the machine?); write it again (resume) before finishing")
        entries = []
        for n in numbers:
            p = os.path.join(_frame_dir(self.seq_dir, n), JOURNAL_FILE)
            j = read_json(p)
            e = {"frame": n, "T_world_camera": j["T_world_camera"]}
            if j.get("T_world_camera_true") is not None:
                e["T_world_camera_true"] = j["T_world_camera_true"]
            if j.get("joints") is not None:
                e["joints"] = j["joints"]
            entries.append(e)
        gt_bytes = None
        if gt_rows is not None:
            gt_bytes = format_mot_rows(gt_rows, gt=True)
            a = np.asarray(gt_rows, dtype=np.float64).reshape(-1, 12)
            if a.size and a[:, 0].max() > len(numbers):
                raise ValueError(f"gt rows: frame {int(a[:, 0].max())} beyond the {len(numbers)} frames written")
        if gt_objects is not None and not isinstance(gt_objects, dict):
            raise ValueError("finish: gt_objects must be a dict or None")
        # durable before anything vouches for it: every frame file and folder, then frames/
        # (the frames' names), then the files below, the complete header last
        durable = []
        for n in numbers:
            d = _frame_dir(self.seq_dir, n)
            durable += [os.path.join(d, e) for e in sorted(os.listdir(d)) if not e.startswith(".")]
            durable.append(d)
        fsync_paths(durable)
        fsync_dir(frames_dir)
        atomic_write_json(os.path.join(self.seq_dir, POSES_FILE), {"frames": entries})
        if gt_bytes is not None:
            atomic_write_bytes(os.path.join(self.seq_dir, GT_FILE), gt_bytes)
        if gt_objects is not None:
            try:
                atomic_write_json(os.path.join(self.seq_dir, GT_OBJECTS_FILE), _normalise(gt_objects))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"finish: gt_objects is not JSON-able ({exc})") from None
        atomic_write_json(self._seq_path, self._header(len(numbers), True))
        self.complete = True
        # the journal is redundant now; removing it is cosmetic (a leftover is harmless)
        for n in numbers:
            try:
                os.unlink(os.path.join(_frame_dir(self.seq_dir, n), JOURNAL_FILE))
            except OSError:
                pass


def sequence_dirs(path: str) -> list:
    """``[path]`` if it is a sequence folder, else its sequence subfolders (sorted), e.g. the
    ``plant-0000/, plant-0001/, ...`` of a generated dataset; ``OSError`` if neither."""
    if os.path.isfile(os.path.join(path, "sequence.json")):
        return [path]
    if os.path.isdir(path):
        subs = sorted(os.path.join(path, e) for e in os.listdir(path)
                      if os.path.isfile(os.path.join(path, e, "sequence.json")))
        if subs:
            return subs
    raise OSError(f"{path}: neither a sequence folder (sequence.json) nor a folder of sequences")
