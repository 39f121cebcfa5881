"""A run into rerun: :func:`load_run` gathers it (dataset, detections, tracks, the replayed world
model, the CLEAR errors) and :func:`log_run` logs it to an .rrd file, a spawned native viewer or
a web viewer. Entity paths are the ``ENTITY_*`` constants below (docs/viewer.md).

Two timelines: ``step`` (1..K, the order the tracker processed the frames, the tracks file's
frame numbers) and ``frame`` (the dataset's frame number); every per-frame entity is logged on
both, so the timeline can be scrubbed in either order. Per-step entities are logged every step,
empty when there is nothing, so the viewer never shows a stale one.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..io.atomic import TEMP_MARK
from . import require_rerun
from .replay import FrameErrors, Step, clear_errors, replay_tracker, steps_from_tracks, steps_to_rows

__all__ = [
    "Run",
    "load_run",
    "log_run",
    "track_colours",
    "covariance_ellipsoids",
    "recording_id",
    "ENTITIES",
    "ELLIPSOID_SCALE",
]

ENTITY_CAMERA = "world/camera"                       # Transform3D: T_world_camera (reported pose)
ENTITY_IMAGE = "world/camera/image"                  # Pinhole (OpenCV axes)
ENTITY_RGB = "world/camera/image/rgb"                # Image
ENTITY_DEPTH = "world/camera/image/depth"            # DepthImage (the dataset's uint16)
ENTITY_INSTANCES = "world/camera/image/instances"    # SegmentationImage (ground-truth ids)
ENTITY_BOXES = "world/camera/image/detections"       # Boxes2D, coloured and labelled by track id
ENTITY_GT_BOXES = "world/camera/image/gt"            # Boxes2D of the GT rows
ENTITY_PATH = "world/camera_path"                    # LineStrips3D: camera centres in processing order
ENTITY_DET_CENTRES = "world/detections/centres"      # Points3D
ENTITY_DET_COV = "world/detections/covariances"      # Ellipsoids3D
ENTITY_OBJECTS = "world/model/objects"               # Ellipsoids3D: every object after the step
ENTITY_CREATED = "world/model/created"               # Points3D: objects created in this step
ENTITY_MATCHED = "world/model/matched"               # Points3D: older objects that got a detection
ENTITY_UNMATCHED = "world/model/unmatched"           # Points3D: older objects that got none
ENTITY_FINAL = "world/model/final"                   # Ellipsoids3D (static): a --world file
ENTITY_GT = "world/gt/centres"                       # Points3D: this frame's true centres
ENTITY_SWITCHES = "world/errors/id_switches"         # LineStrips3D: previous -> new match
ENTITY_FP = "world/errors/false_positives"           # Points3D: tracker rows matched to no GT
ENTITY_MISSED = "world/errors/missed"                # Points3D: GT rows matched to no track
ENTITY_PLANT = "world/plant"                         # Mesh3D (static): organs, fruit<id>
ENTITY_STATS = "stats"                               # Scalars: objects, cumulative IDSW / FP / FN

ENTITIES = {k: v for k, v in globals().items() if k.startswith("ENTITY_")}

#: HTTP port of the web viewer of ``log_run(serve=True)`` (rerun's default).
WEB_VIEWER_PORT = 9090

#: Ellipsoids are drawn at the chi-square 0.95 quantile (3 dof): for an object's covariance the
#: surface is the paper's position gate (C_pos = 7.8147), for a detection its 95 % region.
ELLIPSOID_SCALE = float(np.sqrt(7.814727903251178))

_CREATED = (60, 220, 90)
_MATCHED = (240, 240, 240)
_UNMATCHED = (150, 150, 150)
_INACTIVE = (110, 110, 110)
_GT = (255, 215, 0)
_SWITCH = (255, 40, 40)
_FP = (255, 0, 255)
_MISSED = (0, 200, 255)


def track_colours(ids: Any) -> np.ndarray:
    """(n, 3) uint8: each id's colour, the one world-model files use (``io.world.id_colour``)."""
    from ..io.world import id_colour

    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    return np.array([id_colour(int(i)) for i in ids], dtype=np.uint8).reshape(-1, 3)


def covariance_ellipsoids(covs: Any, scale: float = ELLIPSOID_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """((n, 3) half sizes, (n, 4) quaternions x, y, z, w) of covariance ellipsoids at ``scale``
    standard deviations along the principal axes."""
    from scipy.spatial.transform import Rotation

    c = np.asarray(covs, dtype=np.float64).reshape(-1, 3, 3)
    if len(c) == 0:
        return np.zeros((0, 3)), np.zeros((0, 4))
    vals, vecs = np.linalg.eigh(0.5 * (c + np.transpose(c, (0, 2, 1))))
    flip = np.linalg.det(vecs) < 0
    vecs[flip, :, 2] *= -1  # a rotation, not a reflection
    return scale * np.sqrt(np.clip(vals, 0.0, None)), Rotation.from_matrix(vecs).as_quat()


@dataclass
class Run:
    """Everything :func:`log_run` draws, as arrays."""

    reader: Any                          # SequenceReader
    frame_order: list                    # dataset frame numbers in processing order
    detections: Optional[dict] = None
    steps: Optional[list] = None         # list[Step], aligned with frame_order
    tracker_rows: Optional[np.ndarray] = None
    gt_rows: Optional[np.ndarray] = None  # renumbered to steps
    errors: dict = field(default_factory=dict)  # step -> FrameErrors
    world: Optional[dict] = None         # a --world file's objects
    replayed: bool = False               # world model from a replay of the tracker


def load_run(dataset: str, detections: Optional[str] = None, tracks: Optional[str] = None,
             world: Optional[str] = None, order: str = "sequential", seed: int = 0, subset: Optional[int] = None,
             fraction: Optional[float] = None, plant: Optional[int] = None, threshold: Optional[float] = None,
             features: Optional[str] = None, appearance_weight: float = 0.0) -> Run:
    """Read a run. With ``detections`` the tracker is replayed over them in the order
    (``order``, ``seed``, ``subset`` as ``minksort track``) and the world model kept after
    every step; with ``tracks`` too, the file's ids must be the replay's (else ValueError: the
    options differ from the ones the tracks were made with). ``tracks`` alone: the file's boxes,
    ids and centres (no covariances, no world model)."""
    from ..evaluation import read_mot
    from ..io.dataset import SequenceReader
    from ..io.detections import filter_detections, load_detections
    from ..io.world import read_world
    from ..pipeline.orders import SUBSET_FRACTION, frame_order
    from ..pipeline.tracking import embed_detections, renumber_gt

    reader = SequenceReader(dataset)
    if plant is None:
        plant = int(reader.source.get("plant_index", 0) or 0) if isinstance(reader.source, dict) else 0
    order_list = frame_order(reader.num_frames, order, seed=seed, subset=subset,
                             fraction=SUBSET_FRACTION if fraction is None else fraction, plant=plant)
    run = Run(reader=reader, frame_order=order_list)
    rows = read_mot(tracks, "tracker") if tracks else None
    if detections:
        dets = load_detections(detections)
        if threshold is not None:
            dets = filter_detections(dets, threshold)
        feats, gate = None, None
        if features:
            feats, gate = embed_detections(dets, features)
        elif appearance_weight > 0:
            raise ValueError("--appearance-weight > 0 needs --features MODEL")
        steps = replay_tracker(dets, order_list, appearance_weight=appearance_weight, features=feats,
                               feature_gate=gate)
        if rows is not None:
            given = steps_from_tracks(rows, dets, order_list, where=tracks)
            wrong = sum(int(np.sum(a.ids != b.ids)) for a, b in zip(steps, given))
            if wrong:
                n = sum(len(s.ids) for s in steps)
                raise ValueError(f"{tracks}: {wrong} of {n} detections have other ids than the tracker replayed "
                                 f"with these options gives: pass the --order/--seed/--subset/--features/"
                                 f"--appearance-weight/--threshold the tracks were made with")
        run.detections, run.steps, run.replayed = dets, steps, True
    elif rows is not None:
        # the file is all there is: its rows stand in for the detections (no covariance)
        pseudo = {"frame": np.zeros(0, np.int64), "box": np.zeros((0, 4)), "score": np.zeros(0),
                  "mean": np.zeros((0, 3)), "cov": np.zeros((0, 3, 3))}
        if len(rows):
            k = rows[:, 0].astype(np.int64)
            if k.max() > len(order_list):
                raise ValueError(f"{tracks}: rows up to frame {k.max()}, the order processes {len(order_list)} frames")
            pseudo = {"frame": np.asarray(order_list, np.int64)[k - 1], "box": rows[:, 2:6], "score": rows[:, 6],
                      "mean": rows[:, 10:13] if rows.shape[1] >= 13 else np.full((len(rows), 3), np.nan),
                      "cov": np.full((len(rows), 3, 3), np.nan)}
        run.detections, run.steps = pseudo, steps_from_tracks(rows, pseudo, order_list, where=tracks)
    if run.steps is not None:
        run.tracker_rows = steps_to_rows(run.steps, run.detections)
    gt = reader.gt_rows()
    if gt is not None:
        run.gt_rows = renumber_gt(gt, order_list)
        if run.tracker_rows is not None:
            run.errors = clear_errors(run.gt_rows, run.tracker_rows)
    if world:
        run.world = read_world(world)
    return run


# --------------------------------------------------------------------------- logging


def _blueprint(rr):
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            # the depth image back-projected by its pinhole would bury the plant in the greenhouse's
            # points: the 3D view leaves it (and the masks) to the 2D views
            rrb.Spatial3DView(origin="world", name="world (robot base frame)",
                              contents=["+ $origin/**", f"- /{ENTITY_DEPTH}", f"- /{ENTITY_INSTANCES}"]),
            rrb.Vertical(
                rrb.Spatial2DView(origin=ENTITY_IMAGE, name="camera",
                                  contents=["$origin/rgb", "$origin/detections", "$origin/gt"]),
                rrb.Spatial2DView(origin=ENTITY_IMAGE, name="depth + instances",
                                  contents=["$origin/depth", "$origin/instances"]),
                rrb.TimeSeriesView(origin=ENTITY_STATS, name="objects and errors"),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="step"),
    )


def _log_plant(rr, rec, reader) -> Optional[int]:
    """The plant's meshes (synthetic sequences), static; the number of fruit meshes, or None
    when the sequence is not one the simulator can rebuild (a warning says why)."""
    from ..sim.export import scene_meshes, sequence_plant_run

    try:
        run = sequence_plant_run(reader.source, reader.intrinsics, where=os.path.join(reader.seq_dir, "sequence.json"))
    except (ValueError, KeyError, TypeError) as exc:
        if isinstance(reader.source, dict) and reader.source.get("generator"):
            warnings.warn(f"no plant meshes: {exc}", stacklevel=3)
        return None
    meshes = scene_meshes(run)
    organs = [m for m in meshes if not m.fruit_id]
    if organs:
        offs = np.cumsum([0] + [len(m.vertices) for m in organs[:-1]])
        V = np.vstack([m.vertices for m in organs])
        F = np.vstack([m.faces + o for m, o in zip(organs, offs)])
        C = np.vstack([np.repeat(np.clip(np.rint(m.rgba * 255), 0, 255).astype(np.uint8)[None], len(m.vertices), 0)
                       for m in organs])
        rec.log(f"{ENTITY_PLANT}/organs", rr.Mesh3D(vertex_positions=V, triangle_indices=F, vertex_colors=C),
                static=True)
    fruits = [m for m in meshes if m.fruit_id]
    for m in fruits:
        rgba = np.clip(np.rint(m.rgba * 255), 0, 255).astype(np.uint8)
        rec.log(f"{ENTITY_PLANT}/fruit{m.fruit_id}",
                rr.Mesh3D(vertex_positions=m.vertices, triangle_indices=m.faces, albedo_factor=rgba), static=True)
    return len(fruits)


def _points(rr, positions, colours=None, labels=None, radii=None):
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return rr.Points3D(p, colors=None if colours is None else np.asarray(colours).reshape(-1, 3),
                       labels=labels, radii=radii)


def _ellipsoids(rr, centres, covs, colours, labels):
    half, quat = covariance_ellipsoids(covs)
    return rr.Ellipsoids3D(centers=np.asarray(centres, dtype=np.float64).reshape(-1, 3), half_sizes=half,
                           quaternions=quat, colors=np.asarray(colours).reshape(-1, 3), labels=labels)


def _object_labels(objs: dict) -> list:
    labels = []
    for j, i in enumerate(objs["id"]):
        text = f"{int(i)}"
        if "existence" in objs:
            text += f" e={float(objs['existence'][j]):.2f}"
        if "active" in objs and not bool(objs["active"][j]):
            text += " (inactive)"
        labels.append(text)
    return labels


def _log_world_model(rr, rec, path: str, objs: dict, static: bool = False) -> None:
    cols = track_colours(objs["id"])
    if "active" in objs:
        cols[~np.asarray(objs["active"], bool)] = _INACTIVE  # no longer taking part in association
    rec.log(path, _ellipsoids(rr, objs["mean"], objs["cov"], cols, _object_labels(objs)), static=static)


def recording_id(run: Run) -> str:
    """``<sequence>-<12 hex digits>``: the same for the same run, different for runs that differ in
    order, tracks or world model. rerun merges recordings of one id into one, so two runs of a
    sequence opened side by side (say sequential and random order) must not share it."""
    import hashlib

    h = hashlib.sha256(np.asarray(run.frame_order, dtype=np.int64).tobytes())
    for a in (run.tracker_rows, None if run.world is None else run.world["mean"]):
        h.update(b"-" if a is None else np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return f"{os.path.basename(os.path.normpath(run.reader.seq_dir))}-{h.hexdigest()[:12]}"


def log_run(run: Run, out: Optional[str] = None, spawn: bool = False, serve: bool = False,
            images: bool = True, plant: bool = True, application_id: str = "minksort") -> dict:
    """Log ``run`` to ``out`` (an .rrd file, written to a temporary name and renamed when
    complete), a spawned native viewer (``spawn``) or a gRPC server with the web viewer
    (``serve``; the URL is in the result). Returns a summary: steps, detections, objects,
    id_switches, false_positives, missed, plant_fruits, path or url."""
    rr = require_rerun()
    if sum([out is not None, bool(spawn), bool(serve)]) != 1:
        raise ValueError("log_run needs exactly one of out, spawn, serve")
    rec = rr.RecordingStream(application_id, recording_id=recording_id(run), send_properties=False)
    rec.set_log_time_enabled(False)  # wall-clock times of logging say nothing about the run
    bp = _blueprint(rr)
    summary: dict = {"steps": len(run.frame_order)}
    tmp = None
    if out is not None:
        out = os.fspath(out)
        folder = os.path.dirname(os.path.abspath(out))
        if not os.path.isdir(folder):
            raise OSError(f"{out}: folder {folder} does not exist")
        # the package's temporary name (io.atomic.TEMP_MARK), so that a killed view's leftover
        # is what remove_temporaries takes
        tmp = os.path.join(folder, f".{os.path.basename(out)}.{TEMP_MARK}{os.getpid()}")
        rec.save(tmp, default_blueprint=bp)
        summary["path"] = out
    elif spawn:
        rec.spawn(default_blueprint=bp)
    else:
        from urllib.parse import quote

        url = rec.serve_grpc(default_blueprint=bp)
        rr.serve_web_viewer(web_port=WEB_VIEWER_PORT, connect_to=url, open_browser=False)
        summary["url"] = f"http://localhost:{WEB_VIEWER_PORT}/?url={quote(url, safe='')}"
    try:
        _log_all(rr, rec, run, images, plant, summary)
        rec.flush()
        if tmp is not None:
            rec.disconnect()
            os.replace(tmp, out)
            tmp = None
    finally:
        if tmp is not None:
            try:
                rec.disconnect()
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
    return summary


def _log_all(rr, rec, run: Run, images: bool, plant: bool, summary: dict) -> None:
    reader = run.reader
    intr = reader.intrinsics
    rec.reset_time()  # a thread's times outlive a recording: start clean
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(ENTITY_IMAGE, rr.Pinhole(focal_length=[intr["fx"], intr["fy"]], principal_point=[intr["cx"], intr["cy"]],
                                     width=intr["width"], height=intr["height"], camera_xyz=rr.ViewCoordinates.RDF,
                                     image_plane_distance=0.05), static=True)
    summary["plant_fruits"] = _log_plant(rr, rec, reader) if plant else None
    if run.world is not None:
        _log_world_model(rr, rec, ENTITY_FINAL, run.world, static=True)
    centres = []  # camera centres in processing order: the path, logged at the end
    dets = run.detections
    gt_radius = {}
    objs_doc = reader.gt_objects() if hasattr(reader, "gt_objects") else None
    for o in (objs_doc or {}).get("objects", []):
        gt_radius[int(o["id"])] = float(o.get("radius", 0.01))
    last_pos: dict = {}
    totals = {"detections": 0, "id_switches": 0, "false_positives": 0, "missed": 0}
    per_step_objects = []
    for k, f in enumerate(run.frame_order, start=1):
        rec.set_time("step", sequence=k)
        rec.set_time("frame", sequence=int(f))
        fr = reader.frame(f)
        T = fr["T_world_camera"]
        centres.append(T[:3, 3])
        rec.log(ENTITY_CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        if images:
            rec.log(ENTITY_RGB, rr.Image(fr["rgb"]))
            depth_mm = np.rint(fr["depth"] / reader.depth_scale).astype(np.uint16)
            rec.log(ENTITY_DEPTH, rr.DepthImage(depth_mm, meter=1.0 / reader.depth_scale))
            if fr["instances"] is not None:
                rec.log(ENTITY_INSTANCES, rr.SegmentationImage(fr["instances"], opacity=0.5))
        step: Optional[Step] = run.steps[k - 1] if run.steps is not None else None
        if step is not None:
            idx = step.det_index
            cols = track_colours(step.ids)
            boxes = np.asarray(dets["box"])[idx].reshape(-1, 4)
            scores = np.asarray(dets["score"])[idx]
            rec.log(ENTITY_BOXES, rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYWH, colors=cols,
                                             labels=[f"{int(i)} {s:.2f}" for i, s in zip(step.ids, scores)]))
            means = np.asarray(dets["mean"])[idx].reshape(-1, 3)
            covs = np.asarray(dets["cov"])[idx].reshape(-1, 3, 3)
            labels = [str(int(i)) for i in step.ids]
            rec.log(ENTITY_DET_CENTRES, _points(rr, means, cols, labels, radii=0.003))
            # a frame without detections has zero-length arrays: (0, 9) keeps the reduction defined
            ok = np.all(np.isfinite(covs.reshape(len(covs), 9)), axis=1) & np.all(np.isfinite(means), axis=1)
            rec.log(ENTITY_DET_COV, _ellipsoids(rr, means[ok], covs[ok], cols[ok], [lb for lb, o in zip(labels, ok) if o]))
            totals["detections"] += len(idx)
            for i, p in zip(step.ids, step.positions):
                last_pos[int(i)] = p
            if step.objects is not None:
                objs = step.objects
                _log_world_model(rr, rec, ENTITY_OBJECTS, objs)
                where = {int(i): j for j, i in enumerate(objs["id"])}
                for ent, ids, colour in ((ENTITY_CREATED, step.created, _CREATED), (ENTITY_MATCHED, step.matched, _MATCHED),
                                         (ENTITY_UNMATCHED, step.unmatched, _UNMATCHED)):
                    pos = np.asarray(objs["mean"])[[where[int(i)] for i in ids]].reshape(-1, 3)
                    rec.log(ent, _points(rr, pos, np.tile(colour, (len(ids), 1)), [str(int(i)) for i in ids], radii=0.006))
                per_step_objects.append(len(objs["id"]))
                rec.log(f"{ENTITY_STATS}/objects", rr.Scalars(float(len(objs["id"]))))
        if run.gt_rows is not None:
            g = run.gt_rows[run.gt_rows[:, 0] == k]
            ids = g[:, 1].astype(np.int64)
            rec.log(ENTITY_GT, _points(rr, g[:, 9:12], np.tile(_GT, (len(g), 1)), [f"gt {int(i)}" for i in ids],
                                       radii=[gt_radius.get(int(i), 0.01) for i in ids]))
            rec.log(ENTITY_GT_BOXES, rr.Boxes2D(array=g[:, 2:6].reshape(-1, 4), array_format=rr.Box2DFormat.XYWH,
                                                colors=np.tile(_GT, (len(g), 1))))
            if run.tracker_rows is not None:
                _log_errors(rr, rec, run, k, g, last_pos, totals)
    if len(centres) > 1:
        rec.log(ENTITY_PATH, rr.LineStrips3D([np.array(centres)], colors=[(200, 200, 200)], radii=0.001),
                static=True)
    summary.update(totals)
    summary["objects_last"] = per_step_objects[-1] if per_step_objects else None


def _log_errors(rr, rec, run: Run, k: int, g: np.ndarray, last_pos: dict, totals: dict) -> None:
    e: Optional[FrameErrors] = run.errors.get(k)
    t = run.tracker_rows[run.tracker_rows[:, 0] == k]
    strips, labels = [], []
    if e is not None:
        for gid, prev, new in e.id_switches:
            strips.append(np.array([last_pos.get(prev, last_pos.get(new)), last_pos[new]], dtype=np.float64))
            labels.append(f"gt {gid}: {prev} -> {new}")
        fp, missed = e.false_positives, e.missed
    else:
        fp, missed = np.zeros(0, np.int64), np.zeros(0, np.int64)
    rec.log(ENTITY_SWITCHES, rr.LineStrips3D(strips, colors=np.tile(_SWITCH, (len(strips), 1)), labels=labels,
                                             radii=0.002))
    rec.log(ENTITY_FP, _points(rr, t[fp, 10:13], np.tile(_FP, (len(fp), 1)), [str(int(i)) for i in t[fp, 1]],
                               radii=0.008))
    rec.log(ENTITY_MISSED, _points(rr, g[missed, 9:12], np.tile(_MISSED, (len(missed), 1)),
                                   [f"gt {int(i)}" for i in g[missed, 1]], radii=0.008))
    totals["id_switches"] += len(strips)
    totals["false_positives"] += len(fp)
    totals["missed"] += len(missed)
    for key in ("id_switches", "false_positives", "missed"):
        rec.log(f"{ENTITY_STATS}/{key}", rr.Scalars(float(totals[key])))
