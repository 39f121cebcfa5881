"""Detections -> tracks: 3D-SORT / MinkSORT over one sequence's detections, GT renumbering.

A sequence processed in some order (:mod:`.orders`) is evaluated as a video in processing
order, so both the tracker output and the ground truth are renumbered 1..K in the order the
frames were processed (:func:`track_sequence`, :func:`renumber_gt`).
"""

from __future__ import annotations

import os
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence, Union

import numpy as np

from ..features import FeatureNet
from ..io.dataset import SequenceReader
from ..tracking import Camera, Tracker

__all__ = ["track_sequence", "tracker_steps", "renumber_gt", "embed_detections", "sequence_cameras"]

#: Per-frame cameras: frame number (the sequence's own, 1-based) -> :class:`~minksort.Camera`.
Cameras = Union[Callable[[int], Camera], Mapping[int, Camera]]


def renumber_gt(gt_rows: Any, frame_order: Sequence[int]) -> np.ndarray:
    """Ground-truth rows of the processed frames with frames renumbered 1..K in processing
    order (rows sorted by new frame, then id). Frames not in ``frame_order`` are dropped."""
    g = np.asarray(gt_rows, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] < 6:
        raise ValueError(f"gt rows must be (M, >=6), got shape {g.shape}")
    pos = {int(f): k + 1 for k, f in enumerate(frame_order)}
    if len(pos) != len(frame_order):
        raise ValueError("frame_order has duplicates")
    new = np.array([pos.get(int(f), 0) for f in g[:, 0]], dtype=np.int64)
    keep = new > 0
    out = g[keep].copy()
    out[:, 0] = new[keep]
    idx = np.lexsort((out[:, 1], out[:, 0]))
    return out[idx]


def embed_detections(dets: dict, model: str) -> tuple:
    """Features of every detection's cloud with a trained feature network (centred on the
    detection mean) -> ``((M, D) float32, feature_gate)``."""
    net = FeatureNet.load(model)
    feats = net.embed(list(dets["clouds"]), centres=np.asarray(dets["mean"], dtype=np.float64))
    return np.asarray(feats), float(net.feature_gate)


def sequence_cameras(sequence: Union[str, os.PathLike, SequenceReader],
                     depth: bool = True) -> Callable[[int], Camera]:
    """The cameras of a dataset sequence (a :class:`SequenceReader` or its folder), for
    :func:`track_sequence`'s ``cameras``: frame ``n`` -> ``Camera(intrinsics, T_world_camera
    of poses.json, depth.png of the frame if depth)``, read when asked for."""
    reader = sequence if isinstance(sequence, SequenceReader) else SequenceReader(sequence)

    def camera(n: int) -> Camera:
        return Camera(reader.intrinsics, reader.pose(n), reader.depth(n) if depth else None)

    return camera


def tracker_steps(
    dets: dict,
    frame_order: Sequence[int],
    appearance_weight: float = 0.0,
    features: Optional[Any] = None,
    feature_gate: Optional[float] = None,
    times: Optional[Sequence[float]] = None,
    visibility: str = "off",
    cameras: Optional[Cameras] = None,
    **tracker_kwargs: Any,
) -> Iterator[tuple]:
    """The tracker run over the detections, frame by frame in ``frame_order``: yields
    ``(k, frame, det_index, ids, tracker)`` after each step (``k`` 1-based in processing
    order, ``det_index`` the indices of the frame's detections, ``ids`` the track id each got;
    ``tracker`` is live: read what you need before the next step). Arguments as
    :func:`track_sequence`, which is this loop turned into rows; the viewer's replay keeps the
    world model of each step from it.
    """
    frames = np.asarray(dets["frame"], dtype=np.int64)
    m = len(frames)
    if features is not None:
        features = np.asarray(features)
        if features.ndim != 2 or len(features) != m:
            raise ValueError(f"features must be (M, D) with M = {m} detections, got {features.shape}")
    elif appearance_weight > 0:
        raise ValueError("appearance_weight > 0 needs features")
    if visibility != "off" and cameras is None:
        raise ValueError(f"visibility={visibility!r} needs cameras (e.g. sequence_cameras(dataset))")
    if visibility == "off" and cameras is not None:
        raise ValueError("cameras given but visibility is 'off', which would ignore them")
    tracker = Tracker(appearance_weight=appearance_weight, feature_gate=feature_gate,
                      visibility=visibility, **tracker_kwargs)
    if times is None and tracker.process_noise_clock == "recording_time":
        times = [float(f) for f in frame_order]
    if times is not None and len(times) != len(frame_order):
        raise ValueError(f"times must have one entry per frame of frame_order ({len(frame_order)}), "
                         f"got {len(times)}")
    by_frame: dict = {}
    for i, f in enumerate(frames):
        by_frame.setdefault(int(f), []).append(i)
    means = np.asarray(dets["mean"], dtype=np.float64)
    covs = np.asarray(dets["cov"], dtype=np.float64)
    boxes = np.asarray(dets["box"], dtype=np.float64)
    scores = np.asarray(dets["score"], dtype=np.float64)
    radii = None
    if cameras is not None and dets.get("radius") is not None:
        radii = np.asarray(dets["radius"], dtype=np.float64)
        if radii.shape != (m,):
            raise ValueError(f"dets['radius'] must be ({m},), got {radii.shape}")
    for k, f in enumerate(frame_order, start=1):
        idx = np.asarray(by_frame.get(int(f), []), dtype=np.int64)
        camera = None
        if cameras is not None:
            camera = cameras(int(f)) if callable(cameras) else cameras[int(f)]
        ids = tracker.step(
            means[idx].reshape(-1, 3), covs[idx].reshape(-1, 3, 3), boxes[idx].reshape(-1, 4),
            None if features is None else features[idx], scores[idx],
            time=None if times is None else float(times[k - 1]),
            camera=camera, radii=None if radii is None else radii[idx],
        )
        yield k, int(f), idx, np.asarray(ids, dtype=np.int64), tracker


def track_sequence(
    dets: dict,
    frame_order: Sequence[int],
    appearance_weight: float = 0.0,
    features: Optional[Any] = None,
    feature_gate: Optional[float] = None,
    times: Optional[Sequence[float]] = None,
    visibility: str = "off",
    cameras: Optional[Cameras] = None,
    **tracker_kwargs: Any,
) -> np.ndarray:
    """Runs the tracker over the detections, frame by frame in ``frame_order``.

    ``features``: optional (M, D) array aligned with the detections (required when
    ``appearance_weight > 0``). Returns (M', 13) tracker rows
    ``frame,id,left,top,width,height,conf,-1,-1,-1,x,y,z`` with frames RENUMBERED 1..K in
    processing order; one row per processed detection, with the detection's box and score and
    the world position of the object it was assigned to after the update.

    ``times``: the recording time of each processed frame, aligned with ``frame_order``; with
    ``process_noise_clock="recording_time"`` it defaults to the frames' ORIGINAL numbers
    (``frame_order`` itself), with the step clock it must stay None.

    ``visibility``: ``"off"`` (the default: the paper's tracker, results unchanged),
    ``"frustum"`` or ``"occlusion"`` (the visibility-aware world model, see
    :class:`~minksort.Tracker`); the latter two need ``cameras``, frame number (the sequence's
    own) -> :class:`~minksort.Camera`, a callable or a mapping (e.g. :func:`sequence_cameras`),
    and pass the detections' fitted ``radius`` (when the dict has it) as ``radii``.
    """
    boxes = np.asarray(dets["box"], dtype=np.float64)
    scores = np.asarray(dets["score"], dtype=np.float64)
    rows = []
    for k, _, idx, ids, tracker in tracker_steps(dets, frame_order, appearance_weight, features, feature_gate,
                                                 times, visibility, cameras, **tracker_kwargs):
        if len(idx) == 0:
            continue
        objs = tracker.objects()
        where = {int(i): j for j, i in enumerate(objs["id"])}
        pos = np.asarray(objs["mean"])[[where[int(i)] for i in ids]]
        r = np.empty((len(idx), 13))
        r[:, 0] = k
        r[:, 1] = ids
        r[:, 2:6] = boxes[idx]
        r[:, 6] = scores[idx]
        r[:, 7:10] = -1
        r[:, 10:13] = pos
        rows.append(r)
    return np.concatenate(rows) if rows else np.zeros((0, 13))
