"""Synthetic dataset generation: preset + seed -> one format-v1 sequence per plant.

(~650 lines: the plant's run, its frames' ground truth and its resumable writing are one
pipeline over one PlantRun; rendering, the sensor, motion and the scene are modules of their own.)

For each plant: generate the plant (and its row neighbours), build the scene, place the
viewpoints, solve the IK for every viewpoint in serpentine order (unreachable ones are
reported and skipped), then per reached viewpoint apply the realism knobs, render, compute the
ground truth and write the frame. Output: ``OUT/plant-0000/``, ... plus a contact sheet and a
summary per plant.

Realism knobs (each seeded, each with an off switch in the preset's ``[realism]`` table):

* hand-eye calibration error: the true camera sits at ``nominal @ offset`` on the flange, a
  fixed offset per run (default sigma 2 mm per axis, 0.3 deg per axis);
* joint encoder noise: the arm stands at ``reported + N(0, 0.02 deg)`` per joint per view;
  poses.json holds the reported pose (nominal camera at reported joints) and the true one;
* plant sway: per view each truss moves rigidly by N(0, 3 mm) (1 mm vertically), each fruit by
  a further N(0, 1 mm), each leaf turns about its base by N(0, 1 deg); gt.txt holds each
  frame's true centres, gt_objects.json the rest positions;
* lighting: per view the sun direction turns by up to 15 deg and its intensity and the
  ambient light change by up to +-25 %;
* depth-sensor errors (:mod:`.sensor`: the preset's ``[sensor] model``, ``ideal`` or ``l515``),
  off with ``clean_depth=True`` (no sensor errors at all) or ``realism.depth_noise = false``;
* errors that change along the path (:mod:`.motion`, docs/plant-motion.md; both off by
  default): ``realism.plant_motion``, the plant pushed by the arm's links as it moves from view
  to view, simulated over the whole path once per plant (its state carries over from one view to
  the next; the sway above comes on top), and ``realism.hand_eye_drift``, the camera's offset on
  the flange random-walking per viewpoint on top of the fixed hand-eye error.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ..io import dataset as ds
from ..io.atomic import atomic_write_bytes, atomic_write_json
from ..io.lock import output_lock
from ..progress import progress_bar
from ..seeds import plant_seed, stream
from .arm import ArmIK
from .config import load_preset, resolve_config, sensor_of
from .exposure import apply_exposure, exposure_gain
from .plants import generate_plant, plant_extent
from .scene import build_scene
from .sensor import apply_sensor

__all__ = [
    "GENERATOR",
    "generate_dataset",
    "generate_plant_job",
    "PlantJob",
    "PlantRun",
    "frame_ground_truth",
]

GENERATOR = "minksort-sim/1"
#: encode/write frame n on a worker thread while frame n+1 renders (see generate_dataset)
WRITE_IN_BACKGROUND = True

def _rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    """A random rotation matrix: rotation vector ~ N(0, sigma_rad^2 I)."""
    return Rotation.from_rotvec(rng.normal(0.0, sigma_rad, 3)).as_matrix()


def _turn_quat(rotvec: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of ``quat_wxyz`` turned by ``rotvec`` in the world frame."""
    w, x, y, z = quat_wxyz  # scipy orders quaternions (x, y, z, w)
    qx, qy, qz, qw = (Rotation.from_rotvec(rotvec) * Rotation.from_quat([x, y, z, w])).as_quat()
    return np.array([qw, qx, qy, qz])


class PlantRun:
    """Everything about one plant that does not depend on a view: plant(s), scene, viewpoints,
    IK. Shared by :func:`generate_dataset` and ``sim preview``."""

    def __init__(self, cfg: dict, seed: int, index: int, width: int, height: int, plant_model: str = "procedural",
                 run_seed: int | None = None):
        self.cfg = cfg
        self.index = index
        self.seed = plant_seed(seed, index)
        self.run_seed = seed if run_seed is None else run_seed
        from .render import intrinsics_for

        self.intrinsics = intrinsics_for(width, height, cfg["camera"]["hfov_deg"])
        row = cfg["row"]
        # the row behind (the far line of a twin row, x further from the robot): row.behind plants
        # at behind_distance, staggered by half a spacing (checkerboard), after the neighbours
        behind = [((row["plant_x"] + row["behind_distance"],
                    row["plant_y"] + (j // 2 + 0.5) * row["spacing"] * (1 if j % 2 == 0 else -1)),
                   int(stream(self.seed, "behind", j).integers(2**31))) for j in range(int(row["behind"]))]
        if plant_model == "procedural":
            main = generate_plant(cfg["plant"], self.seed, origin=(row["plant_x"], row["plant_y"]), plant_index=0,
                                  fruit=cfg["fruit"])
            plants = [main]
            for k in range(int(row["neighbours"])):
                side = (k // 2 + 1) * (1 if k % 2 == 0 else -1)
                nb = generate_plant(cfg["plant"], int(stream(self.seed, "neighbour", k).integers(2**31)),
                                    origin=(row["plant_x"], row["plant_y"] + side * row["spacing"]),
                                    id_offset=sum(len(p["fruits"]) for p in plants), plant_index=k + 1,
                                    fruit=cfg["fruit"])
                plants.append(nb)
            for xy, s_j in behind:
                plants.append(generate_plant(cfg["plant"], s_j, origin=xy, id_offset=sum(len(p["fruits"]) for p in plants),
                                             plant_index=len(plants), fruit=cfg["fruit"]))
        elif plant_model == "helios":
            from .helios import generate_helios_plant

            plants = []
            for k in range(1 + int(row["neighbours"])):
                side = 0 if k == 0 else ((k - 1) // 2 + 1) * (1 if (k - 1) % 2 == 0 else -1)
                s_k = self.seed if k == 0 else int(stream(self.seed, "neighbour", k - 1).integers(2**31))
                plants.append(generate_helios_plant(cfg["plant"], cfg["helios"], s_k,
                                                    origin=(row["plant_x"], row["plant_y"] + side * row["spacing"]),
                                                    id_offset=sum(len(p["fruits"]) for p in plants), plant_index=k,
                                                    fruit=cfg["fruit"]))
            for xy, s_j in behind:
                plants.append(generate_helios_plant(cfg["plant"], cfg["helios"], s_j, origin=xy,
                                                    id_offset=sum(len(p["fruits"]) for p in plants),
                                                    plant_index=len(plants), fruit=cfg["fruit"]))
        else:
            raise ValueError(f"plant_model must be 'procedural' or 'helios', got {plant_model!r}")
        self.plants = plants
        rz = cfg["realism"]
        g = stream(self.run_seed, "handeye")
        self.hand_eye = np.eye(4)
        if rz["hand_eye"]:
            self.hand_eye[:3, :3] = _rotation(g, math.radians(rz["hand_eye_rotation_deg"]))
            self.hand_eye[:3, 3] = g.normal(0.0, rz["hand_eye_translation"], 3)
        self.scene = build_scene(plants, cfg["scene"], cfg["arm"], width, height, self.intrinsics["fy"],
                                 hand_eye_true=self.hand_eye, texture_seed=self.seed,
                                 dynamic_plant=bool(rz["plant_motion"]))
        from .viewpoints import semicylinder_viewpoints, viewpoint_heights

        v = cfg["views"]
        ext = plant_extent(plants[0])
        m = v["height_margin"]
        lo, hi = ext["z_min"] + m, ext["z_max"] - m
        if lo > hi:
            lo = hi = 0.5 * (ext["z_min"] + ext["z_max"])
        self.viewpoints = semicylinder_viewpoints(plants[0]["origin"], viewpoint_heights(lo, hi, int(v["heights"])),
                                                  v["radius"], int(v["angles"]), v["arc_deg"])
        ik = cfg["ik"]
        self.ik = ArmIK(self.scene.model, damping=ik["damping"], max_iterations=int(ik["max_iterations"]),
                        tol_position=ik["tol_position"], tol_rotation=math.radians(ik["tol_rotation_deg"]),
                        seed=self.seed)
        self.reached: list[tuple[dict, np.ndarray]] = []
        self.unreachable: list[dict] = []
        q = None
        for vp in self.viewpoints:
            r = self.ik.solve(np.asarray(vp["T_world_camera"]), q, restarts=int(ik["restarts"]))
            if r.reached:
                q = r.q
                self.reached.append((vp, r.q.copy()))
            else:
                self.unreachable.append({"viewpoint": vp["index"], "height_index": vp["height_index"],
                                         "angle_index": vp["angle_index"],
                                         "position_error": round(r.position_error, 6),
                                         "rotation_error_deg": round(math.degrees(r.rotation_error), 4)})

    def main_fruit_ids(self) -> list[int]:
        return [f["id"] for f in self.plants[0]["fruits"]]

    def true_joints(self, view_index: int, q_reported: np.ndarray) -> np.ndarray:
        """Where the arm really stands at a view: the reported joints plus encoder noise."""
        q_true = np.array(q_reported, dtype=np.float64)
        if self.cfg["realism"]["joint_noise"]:
            g_joint = stream(self.seed, "view", view_index, "joints")
            q_true = q_true + g_joint.normal(0.0, math.radians(self.cfg["realism"]["joint_noise_deg"]), 6)
        return q_true

    def plant_motion(self) -> dict:
        """The robot-induced plant motion along the whole path (:mod:`.motion`), simulated once
        and cached: {"states": {viewpoint index: (mocap_pos, mocap_quat)}, "stats": {...}}.
        The state of a view depends on the views before it, so the whole reached path is
        simulated in recording order, whichever view is asked for first (resume, preview)."""
        if getattr(self, "_plant_motion", None) is None:
            from .motion import approach_poses, build_plant_dynamics, simulate_path

            sc = self.scene
            t0 = time.perf_counter()
            dyn = build_plant_dynamics(self.plants, sc.mocap_names, self.cfg["arm"], self.cfg["motion"],
                                       sc.rest_pos, sc.rest_quat)
            path = [self.true_joints(vp["index"], q) for vp, q in self.reached]
            q_start, approached = (path[0] if path else np.zeros(6)), False
            if path:
                # the arm comes in to the first viewpoint from approach_distance away (else starts there)
                for T in approach_poses(self.reached[0][0]["T_world_camera"], self.cfg["motion"]["approach_distance"]):
                    r = self.ik.solve(T, self.reached[0][1], restarts=0)
                    if r.reached:
                        q_start, approached = r.q, True
                        break
            poses, stats = simulate_path(dyn, q_start, path, sc.rest_pos, sc.rest_quat)
            stats["approach_reached"] = approached
            stats["seconds"] = round(time.perf_counter() - t0, 4)
            states = {vp["index"]: st for (vp, _), st in zip(self.reached, poses)}
            self._plant_motion = {"states": states, "stats": stats, "dynamics": dyn}
        return self._plant_motion

    def plant_motion_summary(self) -> dict:
        """How much the plant moved at the capture instants (for summary.json): the main plant's
        fruit displacement from rest (mm), the frames with an arm-plant contact on the way to them,
        and the physics' cost."""
        pm = self.plant_motion()
        sc, st = self.scene, pm["stats"]
        main = np.array([k for k, f in enumerate(sc.fruits) if f["plant"] == 0], dtype=np.int64)
        disp = np.array([np.linalg.norm(pm["states"][vp["index"]][0][sc.fruit_mocap[main]] - sc.rest_pos[sc.fruit_mocap[main]],
                                        axis=1) for vp, _ in self.reached]).reshape(len(self.reached), -1)
        per_frame = disp.max(axis=1) if disp.size else np.zeros(len(self.reached))
        return {
            "frames_with_contact": int(sum(c > 0 for c in st["contact_steps_per_frame"])),
            "fruit_displacement_mm_mean": round(float(disp.mean()) * 1000, 3) if disp.size else 0.0,
            "fruit_displacement_mm_max": round(float(disp.max()) * 1000, 3) if disp.size else 0.0,
            "frames_fruit_moved_over_5mm": int((per_frame > 0.005).sum()),
            "approach_reached": st["approach_reached"],
            "simulated_seconds": st["simulated_seconds"],
            "physics_seconds": st["physics_seconds"],
            "seconds": st["seconds"],
        }

    def hand_eye_drift(self) -> np.ndarray:
        """(n_viewpoints, 4, 4) drift of the camera on the flange per viewpoint index
        (:func:`.motion.hand_eye_drift`), seeded by the run (the robot's, not the plant's) and
        the plant's sequence number."""
        if getattr(self, "_hand_eye_drift", None) is None:
            from .motion import hand_eye_drift

            rz = self.cfg["realism"]
            self._hand_eye_drift = hand_eye_drift(len(self.viewpoints), rz["hand_eye_drift_translation"],
                                                  math.radians(rz["hand_eye_drift_rotation_deg"]),
                                                  stream(self.run_seed, "handeye-drift", self.index))
        return self._hand_eye_drift

    def _set_camera_drift(self, view_index: int) -> None:
        """Camera on the flange at ``nominal @ hand_eye @ drift[view]`` for this view."""
        import mujoco

        from .arm import CV_TO_MJ

        sc = self.scene
        m, cam = sc.model, sc.camera_id
        if getattr(self, "_camera_rest", None) is None:  # the camera as built: nominal @ hand_eye
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, m.cam_quat[cam].copy())
            self._camera_rest = (m.cam_pos[cam].copy(), R.reshape(3, 3) @ CV_TO_MJ)
        p0, R0 = self._camera_rest
        D = self.hand_eye_drift()[view_index] if 0 <= view_index < len(self.viewpoints) else np.eye(4)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(R0 @ D[:3, :3] @ CV_TO_MJ).ravel())
        m.cam_pos[cam] = p0 + R0 @ D[:3, 3]
        m.cam_quat[cam] = q

    def apply_view_state(self, view_index: int, q_reported: np.ndarray) -> dict:
        """Set joints, plant motion, sway, camera drift and lights for a view; returns the
        true/reported poses and the fruits' true centres."""
        from .render import camera_pose_opencv, update_kinematics

        sc, rz = self.scene, self.cfg["realism"]
        m, d = sc.model, sc.data
        g_sway = stream(self.seed, "view", view_index, "sway")
        g_light = stream(self.seed, "view", view_index, "light")
        q_true = self.true_joints(view_index, q_reported)
        d.qpos[self.ik.qadr] = q_true
        base_quat = sc.rest_quat
        if rz["plant_motion"]:
            # the plant where the arm's path has left it (a view off the path: at rest)
            base_pos, base_quat = self.plant_motion()["states"].get(view_index, (sc.rest_pos, sc.rest_quat))
            d.mocap_pos[:] = base_pos
            d.mocap_quat[:] = base_quat
        else:
            d.mocap_pos[:] = sc.rest_pos
            d.mocap_quat[:] = sc.rest_quat
        if rz["hand_eye_drift"]:
            self._set_camera_drift(view_index)
        if rz["sway"] and len(sc.fruit_mocap):
            ntruss = int(sc.fruit_truss.max()) + 1
            t_off = g_sway.normal(0.0, rz["truss_sway"], (ntruss, 3)) * [1.0, 1.0, 1.0 / 3.0]
            f_off = g_sway.normal(0.0, rz["fruit_sway"], (len(sc.fruit_mocap), 3))
            d.mocap_pos[sc.fruit_mocap] += t_off[sc.fruit_truss] + f_off
        if rz["sway"] and len(sc.leaf_mocap):
            for li in sc.leaf_mocap:
                w = g_sway.normal(0.0, math.radians(rz["leaf_sway_deg"]), 3)
                d.mocap_quat[li] = _turn_quat(w, base_quat[li])
        s = self.cfg["scene"]
        base_dir = np.asarray(s["sun_dir"], dtype=np.float64)
        base_dir = base_dir / np.linalg.norm(base_dir)
        if rz["lighting"]:
            R = _rotation(g_light, math.radians(rz["light_dir_deg"]) / math.sqrt(3))
            m.light_dir[sc.sun_light] = R @ base_dir
            k = 1.0 + g_light.uniform(-rz["light_intensity"], rz["light_intensity"])
            m.light_diffuse[sc.sun_light] = [s["sun_diffuse"] * k] * 3
            k2 = 1.0 + g_light.uniform(-rz["light_intensity"], rz["light_intensity"])
            m.vis.headlight.ambient[:] = [s["headlight_ambient"] * k2] * 3
        else:
            m.light_dir[sc.sun_light] = base_dir
            m.light_diffuse[sc.sun_light] = [s["sun_diffuse"]] * 3
            m.vis.headlight.ambient[:] = [s["headlight_ambient"]] * 3
        update_kinematics(m, d)
        T_true = camera_pose_opencv(m, d, sc.camera_id)
        return {
            "T_true": T_true,
            "T_reported": self.ik.site_pose(q_reported),
            "q_true": q_true,
            "fruit_centres": d.mocap_pos[sc.fruit_mocap].copy(),
            # the colour stream's auto-exposure for this view (1 when off): the optical axis is
            # the camera frame's z axis (OpenCV convention)
            "exposure_gain": exposure_gain(T_true[:3, 2], m.light_dir[sc.sun_light], rz["exposure_ev"]),
        }


def frame_ground_truth(frame: int, instances: np.ndarray, unoccluded: np.ndarray, centres: dict,
                       min_pixels: int) -> tuple[list, list]:
    """GT rows (frame,id,box,1,1,1,x,y,z) and visibility entries for one frame.

    Boxes are the tight boxes of the instance masks; only fruits with >= min_pixels visible.
    """
    flat = instances.ravel()
    counts = np.bincount(flat, minlength=len(unoccluded))
    rows, vis = [], []
    W = instances.shape[1]
    ids = [i for i in np.nonzero(counts)[0] if i != 0 and counts[i] >= min_pixels]
    if ids:
        # sort only the fruit pixels (a fraction of the image) by id, then slice per id
        pix = np.flatnonzero(flat)
        pid = flat[pix]
        order = np.argsort(pid, kind="stable")
        pix, pid = pix[order], pid[order]
        for fid in ids:
            lo, hi = np.searchsorted(pid, [fid, fid + 1])
            p = pix[lo:hi]
            ys, xs = p // W, p % W
            x0, y0 = int(xs.min()), int(ys.min())
            w, h = int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1
            c = centres[int(fid)]
            rows.append([frame, int(fid), x0, y0, w, h, 1, 1, 1, float(c[0]), float(c[1]), float(c[2])])
            full = max(int(unoccluded[fid]), int(counts[fid]))
            vis.append({"frame": frame, "id": int(fid), "visible_pixels": int(counts[fid]),
                        "unoccluded_pixels": full, "visible_fraction": round(int(counts[fid]) / full, 6)})
    return rows, vis


def _contact_sheet(seq_dir: str, reader_frames: list[tuple[np.ndarray, list]], columns: int, path: str) -> None:
    from PIL import Image, ImageDraw

    if not reader_frames:
        return
    th_w = 160
    H, W = reader_frames[0][0].shape[:2]
    th_h = max(1, int(round(H * th_w / W)))
    s = th_w / W
    rows = (len(reader_frames) + columns - 1) // columns
    sheet = Image.new("RGB", (columns * th_w, rows * th_h), (30, 30, 30))
    for i, (rgb, boxes) in enumerate(reader_frames):
        im = Image.fromarray(rgb).resize((th_w, th_h), Image.Resampling.BILINEAR)
        dr = ImageDraw.Draw(im)
        for b in boxes:
            dr.rectangle([b[2] * s, b[3] * s, (b[2] + b[4]) * s, (b[3] + b[5]) * s], outline=(255, 255, 0))
        sheet.paste(im, ((i % columns) * th_w, (i // columns) * th_h))
    import io

    buf = io.BytesIO()
    sheet.save(buf, format="PNG", compress_level=6)
    atomic_write_bytes(path, buf.getvalue())


@dataclass(frozen=True)
class PlantJob:
    """One plant of :func:`generate_dataset`: everything its sequence depends on (picklable:
    it goes to worker processes and Ray tasks as it is)."""

    #: the resolved scene config (:func:`~.config.resolve_config`)
    cfg: dict
    preset_name: str
    out_dir: str
    #: the plant's index: ``out_dir/plant-{index:04d}``
    index: int
    seed: int
    width: int
    height: int
    plant_model: str = "procedural"
    min_pixels: int = 50
    clean_depth: bool = False
    resume: bool = False
    overwrite: bool = False


def _generate_plant(job: PlantJob, progress: bool, gl: "_GL") -> dict:
    """One plant of :func:`generate_dataset` into ``out_dir/plant-{i:04d}``; its summary dict."""
    cfg, preset_name, out_dir, i, seed = job.cfg, job.preset_name, job.out_dir, job.index, job.seed
    W, H, plant_model, min_pixels = job.width, job.height, job.plant_model, job.min_pixels
    clean_depth, resume, overwrite = job.clean_depth, job.resume, job.overwrite
    seq_dir = os.path.join(out_dir, f"plant-{i:04d}")
    t0 = time.perf_counter()
    run = PlantRun(cfg, seed, i, W, H, plant_model)
    frames_vp = [
        {"frame": n + 1, "viewpoint": vp["index"], "height_index": vp["height_index"],
         "angle_index": vp["angle_index"]}
        for n, (vp, _) in enumerate(run.reached)
    ]
    source = {
        "generator": GENERATOR,
        "preset": preset_name,
        "config": cfg,
        "seed": int(seed),
        "plant_index": i,
        "plant_seed": run.seed,
        "plant_model": plant_model,
        "views": [int(cfg["views"]["heights"]), int(cfg["views"]["angles"])],
        "min_pixels": min_pixels,
        "clean_depth": bool(clean_depth),
        "order": "serpentine",
        "frames": frames_vp,
        "unreachable": run.unreachable,
        "hand_eye_offset": run.hand_eye.round(9).tolist(),
        "main_plant_fruit_ids": run.main_fruit_ids(),
    }
    writer = ds.SequenceWriter(seq_dir, run.intrinsics, 0.001, source=source, resume=resume, overwrite=overwrite)
    summary_path = os.path.join(seq_dir, "summary.json")
    if writer.complete:
        try:
            with open(summary_path) as f:
                import json

                s = json.load(f)
            s["skipped"] = True
            return s
        except (OSError, ValueError):
            pass  # no readable summary: recompute it from the sequence below
    from .render import WristRenderer  # (render sets MUJOCO_GL=egl if unset)


    all_rows, all_vis, sheet = [], [], []
    rendered = 0
    bar = progress_bar(total=len(run.reached), desc=f"plant-{i:04d}", unit="view", leave=True,
                       enabled=progress and not writer.complete)
    renderer = None
    reader = None  # opened lazily when frames of an earlier run are reused
    # frame n is encoded and written on a worker thread while frame n+1 renders (zlib and
    # the renderer release the GIL); at most one write is pending, and it is always
    # waited for, so an interruption leaves only whole frames behind
    pool = ThreadPoolExecutor(max_workers=1) if WRITE_IN_BACKGROUND else None
    pending = None
    try:
        for n, (vp, q) in enumerate(run.reached, start=1):
            meta = writer.frame_meta(n) if writer.has_frame(n) else None
            if writer.complete or meta is not None:
                if reader is None:
                    reader = ds.SequenceReader(seq_dir)
                    old_rows = reader.gt_rows() if writer.complete else None
                    old_vis = (reader.gt_objects() or {}).get("visibility", []) if writer.complete else None
                if writer.complete:
                    rows = [x.tolist() for x in (old_rows if old_rows is not None else []) if int(x[0]) == n]
                    vis = [v for v in old_vis if v["frame"] == n]
                else:
                    rows, vis = meta["gt"], meta["visibility"]
                rgb = reader.frame(n)["rgb"]
            else:
                if renderer is None:
                    renderer = WristRenderer(run.scene, W, H, gl_context=gl.get(W, H))
                st = run.apply_view_state(vp["index"], q)
                out = renderer.render(run.scene.data)
                centres = {f["id"]: st["fruit_centres"][k] for k, f in enumerate(run.scene.fruits)}
                rows, vis = frame_ground_truth(n, out["instances"], out["unoccluded"], centres, min_pixels)
                depth = out["depth"]
                if not clean_depth and cfg["realism"]["depth_noise"]:
                    model, params = sensor_of(cfg)
                    depth = apply_sensor(depth, model, params, stream(run.seed, "view", vp["index"], "depth"),
                                         material=out["material"], intrinsics=run.intrinsics)
                rgb = apply_exposure(out["rgb"], st["exposure_gain"])
                job = (n, rgb, depth, out["instances"], st["T_reported"], st["T_true"], q,
                       {"gt": rows, "visibility": vis})
                if pending is not None:
                    pending.result()
                    pending = None
                if pool is None:
                    writer.write_frame(*job)
                else:
                    pending = pool.submit(writer.write_frame, *job)
                rendered += 1
            all_rows += rows
            all_vis += vis
            sheet.append((rgb, rows))
            bar.update(1)
        if pending is not None:
            pending.result()
            pending = None
    finally:
        if pending is not None:  # interrupted: let the frame being written complete
            try:
                pending.result()
            except BaseException:  # the original error is the one to report
                pass
        if pool is not None:
            pool.shutdown(wait=True)
        bar.close()
        if renderer is not None:
            renderer.close()
    objects = []
    for f in run.scene.fruits:
        objects.append({"id": f["id"], "centre": [round(c, 6) for c in f["centre"]], "radius": round(f["radius"], 6),
                        "ripeness": round(f["ripeness"], 6), "plant": f["plant"], "truss": f["truss"],
                        "oblateness": round(f["oblateness"], 6), "lobes": f["lobes"], "calyx": f["calyx"]})
    elapsed = time.perf_counter() - t0
    _contact_sheet(seq_dir, sheet, max(1, int(cfg["views"]["angles"])), os.path.join(seq_dir, "contact-sheet.png"))
    seen = {v["id"] for v in all_vis}
    summary = {
        "plant": i,
        "dir": seq_dir,
        "tomatoes": len(run.main_fruit_ids()),
        "tomatoes_all_plants": len(run.scene.fruits),
        "tomatoes_seen": len(seen),
        "views_total": len(run.viewpoints),
        "views_reached": len(run.reached),
        "unreachable": [u["viewpoint"] for u in run.unreachable],
        "gt_rows": len(all_rows),
        "mean_visible_fraction": round(float(np.mean([v["visible_fraction"] for v in all_vis])), 4) if all_vis else 0.0,
        "views_rendered": rendered,
        "seconds": round(elapsed, 3),
        "seconds_per_view": round(elapsed / max(1, rendered), 4) if rendered else None,
        "skipped": False,
    }
    if cfg["realism"]["plant_motion"] and getattr(run, "_plant_motion", None) is not None:
        summary["plant_motion"] = run.plant_motion_summary()
    # timing is not part of the dataset: it lives in summary.json, outside the format
    atomic_write_json(summary_path, summary)
    # complete last: a sequence marked complete has its contact sheet and summary too (a run
    # killed in between would otherwise be skipped as finished without them)
    if not writer.complete:
        gt = np.asarray(all_rows, dtype=np.float64).reshape(-1, 12)
        writer.finish(gt, {"objects": objects, "visibility": all_vis})
    return summary


def generate_dataset(out_dir, preset: str = "default", plants: int = 1, seed: int = 0, views=None,
                     width: int | None = None, height: int | None = None, min_pixels: int = 50,
                     resume: bool = False, overwrite: bool = False, clean_depth: bool = False,
                     overrides: dict | None = None, plant_model: str = "procedural",
                     progress: bool = True, workers: int = 1,
                     run_plants: "Callable[[list[PlantJob]], list[dict]] | None" = None) -> list[dict]:
    """Generate ``plants`` sequences into ``out_dir`` (see the module docstring).

    ``views`` (heights, angles) and ``width``/``height`` default to the preset's values
    (10 x 10 and 640 x 480 for ``default``). Returns one summary dict per plant: plant, dir,
    tomatoes, views_total, views_reached, unreachable, gt_rows, mean_visible_fraction,
    seconds, seconds_per_view, skipped (True when an already complete sequence was kept).

    ``workers`` > 1 renders that many plants at once, each in its own process (MuJoCo's EGL
    renderer and the sensor model are single-threaded per plant); every plant's files depend
    only on (preset, overrides, seed, plant index), so the bytes do not depend on ``workers``.

    ``run_plants`` runs the plants elsewhere (the experiment's Ray engine): given the plant jobs
    (:class:`PlantJob`), it returns :func:`generate_plant_job` of each, in order. The folder's
    lock stays with this process, which waits for them.
    """
    ov = dict(overrides or {})
    if views is not None:
        try:
            h, a = (int(views[0]), int(views[1]))
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"views must be (heights, angles), got {views!r}") from None
        ov["views.heights"], ov["views.angles"] = h, a
    if width is not None:
        ov["camera.width"] = width
    if height is not None:
        ov["camera.height"] = height
    cfg = resolve_config(preset, ov)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(plants, bool) or not isinstance(plants, int) or plants < 1:
        raise ValueError(f"plants must be a positive integer, got {plants!r}")
    if isinstance(min_pixels, bool) or not isinstance(min_pixels, int) or min_pixels < 1:
        raise ValueError(f"min_pixels must be a positive integer, got {min_pixels!r}")
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    W, H = int(cfg["camera"]["width"]), int(cfg["camera"]["height"])
    preset_name = load_preset(preset)[0]
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    jobs = [PlantJob(cfg, preset_name, out_dir, i, int(seed), W, H, plant_model, min_pixels, bool(clean_depth),
                     bool(resume), bool(overwrite)) for i in range(plants)]
    # one generator per folder: a second one would rewrite frames this one is resuming
    with output_lock(out_dir, is_file=False):
        if run_plants is not None:
            return list(run_plants(jobs))
        if workers > 1 and plants > 1:
            return _generate_in_processes(jobs, min(workers, plants), progress)
        summaries = []
        gl = _GL()
        try:
            for job in jobs:
                summaries.append(_generate_plant(job, progress=progress, gl=gl))
        finally:
            gl.free()
        return summaries


class _GL:
    """One MuJoCo GL context for every plant a process renders, made on first use."""

    def __init__(self):
        self.context = None

    def get(self, W: int, H: int):
        if self.context is None:
            import mujoco  # (render sets MUJOCO_GL=egl if unset)

            self.context = mujoco.GLContext(max(W, 640), max(H, 480))
        return self.context

    def free(self) -> None:
        if self.context is not None:
            self.context.free()
            self.context = None


def generate_plant_job(job: PlantJob) -> dict:
    """One plant job of :func:`generate_dataset` in this process, with a GL context of its own;
    its summary. The caller holds the folder's lock (``generate_dataset`` does)."""
    gl = _GL()
    try:
        return _generate_plant(job, progress=False, gl=gl)
    finally:
        gl.free()


def _generate_in_processes(jobs: list[PlantJob], workers: int, progress: bool) -> list[dict]:
    from ..workers import process_pool

    # spawned (a fresh interpreter per worker, never a fork of a process that holds a GL
    # context or a running Rust thread pool), dying with this process
    with process_pool(workers) as pool:
        futures = [pool.submit(generate_plant_job, job) for job in jobs]
        bar = progress_bar(total=len(jobs), desc="generate", unit="plant", enabled=progress)
        try:
            from concurrent.futures import as_completed

            for _ in as_completed(futures):
                bar.update(1)
        finally:
            bar.close()
        # in plant order; the first failure (if any) is raised here, after every plant ran
        return [f.result() for f in futures]
