"""The frame-by-frame tracker interface: what a tracker is given and what it returns.

Every tracker the protocol runs, built-in or a user's, is an object with one method::

    class MyTracker:
        def step(self, frame: Frame) -> Sequence[int]:
            ...  # one integer id per detection of the frame, in the frame's order

that is made afresh for every sequence and fed its frames one at a time in processing order
(:func:`track_frames`). A :class:`Frame` carries the frame's detections (world-frame centres
and covariances, image boxes, scores, fitted radii), optional appearance features, the camera
(intrinsics, reported pose, depth) when the run provides one, and optional XYZRGB clouds. A
tracker that also has ``positions(ids) -> (N, 3)`` reports its own world-model centres in the
output rows; otherwise the detections' centres are written.

:class:`MinkSortFrameTracker` is the one Rust tracker (:class:`minksort.Tracker`) behind this
interface; :func:`minksort.pipeline.tracking.track_sequence` is it over a sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Optional, Protocol, Sequence, Union, runtime_checkable

import numpy as np

from ..tracking import Camera, Tracker

__all__ = ["Frame", "FrameTracker", "MinkSortFrameTracker", "track_frames", "iter_frames", "step_ids", "Cameras",
           "box_crops"]

#: Per-frame cameras: frame number (the sequence's own, 1-based) -> :class:`~minksort.Camera`.
Cameras = Union[Callable[[int], Camera], Mapping[int, Camera]]


@dataclass(frozen=True)
class Frame:
    """One processed frame as a tracker sees it (N detections)."""

    #: 1-based position in processing order
    step: int
    #: the sequence's own frame number (1-based recording order)
    frame: int
    #: (N, 3) world-frame centres (metres)
    means: np.ndarray
    #: (N, 3, 3) their covariances
    covs: np.ndarray
    #: (N, 4) image boxes ``left, top, width, height`` (pixels)
    boxes: np.ndarray
    #: (N,) detector scores
    scores: np.ndarray
    #: (N, D) appearance features, when the configuration has any
    features: Optional[np.ndarray] = None
    #: the frame's camera, when the configuration asks for one
    camera: Optional[Camera] = None
    #: (N,) fitted sphere radii (metres), when known
    radii: Optional[np.ndarray] = None
    #: the frame's recording time (frame number or path length), for recording-time clocks
    time: Optional[float] = None
    #: the detections' (P, 6) XYZRGB clouds, when the caller has them
    clouds: Optional[Sequence[np.ndarray]] = None
    #: each detection's RGB-D crop, when the caller has the images: ``{"rgb": (h, w, 3) uint8,
    #: "depth": (h, w) float32 metres (0 = no depth), "origin": (left, top) pixels}`` (:func:`box_crops`)
    crops: Optional[Sequence[dict]] = None

    def __len__(self) -> int:
        return len(self.means)


@runtime_checkable
class FrameTracker(Protocol):
    """A tracker fed one :class:`Frame` at a time; returns one id per detection."""

    def step(self, frame: Frame) -> Sequence[int]: ...


class MinkSortFrameTracker:
    """:class:`minksort.Tracker` as a :class:`FrameTracker` (``tracker_kwargs``: its options).

    With visibility on, a frame's camera and radii go to the step (with it off, the tracker has
    no use for them and they are not passed); the output rows carry the
    world-model centre each detection was assigned to after the update."""

    #: the Rust tracker's ids are one distinct positive integer per detection by construction
    #: (a one-to-one assignment): step_ids need not check them
    trusted_ids = True

    def __init__(self, **tracker_kwargs: Any):
        self.tracker = Tracker(**tracker_kwargs)
        self._visibility = self.tracker.visibility != "off"
        self._recording_time = self.tracker.process_noise_clock == "recording_time"

    def step(self, frame: Frame) -> np.ndarray:
        # the recording-time clock's time defaults to the frame's own number (recording order)
        time = frame.time if frame.time is not None or not self._recording_time else float(frame.frame)
        return self.tracker.step(
            frame.means, frame.covs, frame.boxes, frame.features, frame.scores, time=time,
            camera=frame.camera if self._visibility else None, radii=frame.radii if self._visibility else None)

    def positions(self, ids: Sequence[int]) -> np.ndarray:
        objs = self.tracker.objects()
        oid, mean = objs["id"], objs["mean"]
        ids = np.asarray(ids, dtype=np.int64)
        # this runs every frame of every protocol job: the world model lists its objects in the
        # order they were made with ids increasing, so when none was ever removed its ids are
        # exactly 1..N and id i is row i - 1; otherwise (tentative objects deleted) a lookup
        if len(oid) and oid[0] == 1 and oid[-1] == len(oid):
            return mean[ids - 1].reshape(-1, 3)
        where = {int(i): k for k, i in enumerate(oid)}
        return mean[[where[int(i)] for i in ids]].reshape(-1, 3)


def box_crops(rgb: np.ndarray, depth: np.ndarray, boxes: np.ndarray) -> list[dict]:
    """Each box's pixels of an RGB-D frame: the smallest whole-pixel rectangle covering the box
    ``left, top, width, height`` (floor of the corner, ceiling of the far edge), clipped to the
    image; ``origin`` is its top-left pixel. A box outside the image gives a 0 x 0 crop."""
    H, W = depth.shape[:2]
    out = []
    for left, top, width, height in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        x0, y0 = min(max(int(np.floor(left)), 0), W), min(max(int(np.floor(top)), 0), H)
        x1, y1 = min(max(int(np.ceil(left + width)), x0), W), min(max(int(np.ceil(top + height)), y0), H)
        out.append({"rgb": rgb[y0:y1, x0:x1], "depth": depth[y0:y1, x0:x1], "origin": (x0, y0)})
    return out


def iter_frames(
    dets: dict,
    frame_order: Sequence[int],
    features: Optional[Any] = None,
    cameras: Optional[Cameras] = None,
    times: Optional[Sequence[float]] = None,
    clouds: bool = False,
    images: Optional[Callable[[int], tuple]] = None,
) -> Iterator[tuple[np.ndarray, Frame]]:
    """The detections as :class:`Frame` objects in ``frame_order``, each with the indices of
    its detections in ``dets``. Arguments as :func:`track_frames`."""
    frames = np.asarray(dets["frame"], dtype=np.int64)
    m = len(frames)
    if features is not None:
        features = np.asarray(features)
        if features.ndim != 2 or len(features) != m:
            raise ValueError(f"features must be (M, D) with M = {m} detections, got {features.shape}")
    if times is not None and len(times) != len(frame_order):
        raise ValueError(f"times must have one entry per frame of frame_order ({len(frame_order)}), "
                         f"got {len(times)}")
    # each frame's detection indices (ascending), from one stable sort instead of a Python loop
    # over the detections (this runs for every plant of every protocol job)
    sort = np.argsort(frames, kind="stable")
    uniq, starts = np.unique(frames[sort], return_index=True)
    ends = np.r_[starts[1:], m]
    by_frame = {int(f): sort[a:b] for f, a, b in zip(uniq, starts, ends)}
    empty = np.zeros(0, dtype=np.int64)
    # shaped once here, so that a frame's rows are plain slices of them
    means = np.asarray(dets["mean"], dtype=np.float64).reshape(m, 3)
    covs = np.asarray(dets["cov"], dtype=np.float64).reshape(m, 3, 3)
    boxes = np.asarray(dets["box"], dtype=np.float64).reshape(m, 4)
    scores = np.asarray(dets["score"], dtype=np.float64).reshape(m)
    radii = None
    if dets.get("radius") is not None:
        radii = np.asarray(dets["radius"], dtype=np.float64)
        if radii.shape != (m,):
            raise ValueError(f"dets['radius'] must be ({m},), got {radii.shape}")
    all_clouds = dets["clouds"] if clouds else None
    for k, f in enumerate(frame_order, start=1):
        idx = by_frame.get(int(f), empty)
        camera = None
        if cameras is not None:
            camera = cameras(int(f)) if callable(cameras) else cameras[int(f)]
        crops = None
        if images is not None:
            rgb, depth = images(int(f))
            crops = box_crops(rgb, depth, boxes[idx])
        yield idx, Frame(
            step=k, frame=int(f), means=means[idx], covs=covs[idx], boxes=boxes[idx], scores=scores[idx],
            features=None if features is None else features[idx], camera=camera,
            radii=None if radii is None else radii[idx],
            time=None if times is None else float(times[k - 1]),
            clouds=None if all_clouds is None else [all_clouds[i] for i in idx], crops=crops)


def step_ids(tracker: FrameTracker, frame: Frame) -> np.ndarray:
    """``tracker.step(frame)`` as int64 ids, checked: one integer per detection and no positive
    id twice, else an error naming the tracker and the frame."""
    ids = np.asarray(tracker.step(frame))
    n = len(frame)
    if getattr(tracker, "trusted_ids", False) and ids.shape == (n,) and ids.dtype == np.int64:
        return ids
    if ids.shape != (n,) or (n and ids.dtype.kind not in "iu"):
        raise ValueError(f"tracker {type(tracker).__name__}: frame {frame.frame} (step {frame.step}) has {n} "
                         f"detections but step returned {ids.shape} {ids.dtype} ids (one integer each)")
    ids = ids.astype(np.int64, copy=False)
    shown = np.sort(ids[ids > 0])
    if shown.size > 1 and bool((shown[1:] == shown[:-1]).any()):
        raise ValueError(f"tracker {type(tracker).__name__}: frame {frame.frame} (step {frame.step}) gives one id "
                         "to two detections (an object is one detection per frame; report the others with id 0)")
    return ids


def track_frames(
    tracker: FrameTracker,
    dets: dict,
    frame_order: Sequence[int],
    features: Optional[Any] = None,
    cameras: Optional[Cameras] = None,
    times: Optional[Sequence[float]] = None,
    clouds: bool = False,
    images: Optional[Callable[[int], tuple]] = None,
) -> np.ndarray:
    """Feeds ``tracker`` the detections frame by frame in ``frame_order``; returns (M', 13)
    tracker rows ``frame,id,left,top,width,height,conf,-1,-1,-1,x,y,z`` with frames RENUMBERED
    1..K in processing order, one row per processed detection (its box and score; ``x,y,z``
    from the tracker's ``positions`` when it has one, else the detection's centre).

    ``features``: optional (M, D) aligned with the detections. ``cameras``: frame number ->
    :class:`~minksort.Camera` (callable or mapping). ``times``: one per processed frame.
    ``clouds``: pass each detection's cloud (``dets["clouds"]``). ``images``: frame number ->
    ``(rgb, depth)`` of that frame, to pass each detection's RGB-D crop (:func:`box_crops`). A tracker that returns the
    wrong number of ids, or non-integer ones, is an error naming the frame; a detection whose id
    is <= 0 is not reported (no row).
    """
    positions = getattr(tracker, "positions", None)
    rows = []
    for idx, frame in iter_frames(dets, frame_order, features, cameras, times, clouds, images):
        ids = step_ids(tracker, frame)
        if len(ids) == 0:
            continue
        boxes, scores, means = frame.boxes, frame.scores, frame.means
        if ids.min() <= 0:  # detections reported with no identity: no row
            shown = ids > 0
            if not shown.any():
                continue
            ids, boxes, scores, means = ids[shown], boxes[shown], scores[shown], means[shown]
        r = np.empty((len(ids), 13))
        r[:, 0] = frame.step
        r[:, 1] = ids
        r[:, 2:6] = boxes
        r[:, 6] = scores
        r[:, 7:10] = -1
        r[:, 10:13] = positions(ids) if positions is not None else means
        rows.append(r)
    return np.concatenate(rows) if rows else np.zeros((0, 13))
