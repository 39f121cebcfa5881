"""Wrist-camera rendering: RGB, metric z-depth, instance ids, unoccluded fruit areas; where
MuJoCo's camera axes become OpenCV's (the depth sensor's errors are :mod:`.sensor`'s).

Three passes per view (shadows off):

1. lit RGB (groups 0-2: greenhouse, plant, fruits);
2. segmentation (flat id colours, no lighting) of the same geoms; its depth buffer is read in
   the same call, so depth and instance ids come from one rasterisation and agree pixel by
   pixel. The depth buffer is linearised to z-depth along the optical axis;
3. segmentation of the fruit bodies alone (group 2): the pixels each fruit would cover if no
   leaf, stem, calyx, pedicel, background or neighbouring organ were in the way. Fruits still
   hide each other in this pass, so for each visible fruit the pixel centres inside the convex
   hull of its projected mesh are counted too, and the larger of the two counts is the
   unoccluded area. Visible fraction = pass-2 pixels / unoccluded pixels. (The hull is exact for
   convex fruits up to pixel sampling; for lobed fruits it is up to ~2% too large, so their
   visible fraction can read up to ~2% low; tested against each fruit rendered alone.
   Fruit meshes from elsewhere (Helios) are far from convex, so for them only the render count
   is used and fruit-on-fruit occlusion is not counted.)

The arm (group 3) is not drawn in the wrist views (its own camera cannot see it); the preview
draws it.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from .scene import GROUP_ARM, GROUP_ENV, GROUP_FRUIT, GROUP_PLANT, Scene  # noqa: E402

__all__ = [
    "WristRenderer",
    "camera_pose_opencv",
    "intrinsics_for",
    "render_overview",
    "update_kinematics",
    "silhouette_pixels",
]

MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def intrinsics_for(width: int, height: int, hfov_deg: float) -> dict:
    """Pinhole intrinsics matching MuJoCo's symmetric frustum (square pixels).

    Pixel centres are at integer coordinates (OpenCV), so the principal point is
    ((W-1)/2, (H-1)/2).
    """
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return {"fx": fx, "fy": fx, "cx": (width - 1) / 2.0, "cy": (height - 1) / 2.0, "width": int(width),
            "height": int(height)}


def update_kinematics(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Body, camera and light poses from qpos and mocap poses (no dynamics needed)."""
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)


def camera_pose_opencv(model: mujoco.MjModel, data: mujoco.MjData, cam_id: int) -> np.ndarray:
    """T_world_camera with OpenCV axes of MuJoCo camera ``cam_id`` (after kinematics)."""
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ MJ_TO_CV
    T[:3, 3] = data.cam_xpos[cam_id]
    return T


#: Slack of the inside-the-hull test (qhull's facet equations: a . x + b <= SLACK inside).
_HULL_SLACK = 1e-9


def _inside_hull(u: np.ndarray, v: np.ndarray, equations: np.ndarray) -> np.ndarray:
    """Whether each pixel centre (u, v) is on the inner side of every hull facet."""
    q = np.column_stack([u.astype(np.float64), v.astype(np.float64)])
    return np.all(q @ equations[:, :2].T + equations[:, 2] <= _HULL_SLACK, axis=1)


def silhouette_pixels(vertices_body: np.ndarray, R_body: np.ndarray, p_body: np.ndarray, T_world_camera: np.ndarray,
                      intrinsics: dict, near: float = 0.02) -> int | None:
    """Pixels (centres, clipped to the image) inside the convex hull of a mesh's projection.

    None when part of the mesh is behind or too near the camera (no meaningful projection).

    Counted row by row: on one image row the pixels inside a convex polygon are one run, and
    so are those passing :func:`_inside_hull`, because each facet's rounded a . x + b grows
    monotonically along the row. The run's ends come from the facets' lines and are then
    settled by :func:`_inside_hull` itself at the ends and just beyond, so the count is that
    of testing every pixel of the bounding box (the former way, 3-4x slower; the tests
    compare both).
    """
    Pw = vertices_body @ R_body.T + p_body
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    Pc = (Pw - t) @ R
    if np.any(Pc[:, 2] <= near):
        return None
    u = intrinsics["fx"] * Pc[:, 0] / Pc[:, 2] + intrinsics["cx"]
    v = intrinsics["fy"] * Pc[:, 1] / Pc[:, 2] + intrinsics["cy"]
    W, H = intrinsics["width"], intrinsics["height"]
    u0, u1 = max(0, int(math.ceil(u.min()))), min(W - 1, int(math.floor(u.max())))
    v0, v1 = max(0, int(math.ceil(v.min()))), min(H - 1, int(math.floor(v.max())))
    if u0 > u1 or v0 > v1:
        return 0
    from scipy.spatial import ConvexHull, QhullError

    try:
        eq = ConvexHull(np.column_stack([u, v])).equations  # rows (a_u, a_v, b), outward normals
    except QhullError:
        return 0
    rows = np.arange(v0, v1 + 1)
    a_u = eq[:, 0]
    c = rows[:, None] * eq[None, :, 1] + eq[None, :, 2]  # per row and facet: a_v v + b
    with np.errstate(divide="ignore", invalid="ignore"):
        on_line = (_HULL_SLACK - c) / a_u  # the u where a facet's inequality turns
    first = np.ceil(np.where(a_u < 0, on_line, -np.inf).max(axis=1))
    last = np.floor(np.where(a_u > 0, on_line, np.inf).min(axis=1))
    shut = ((a_u == 0) & (c > _HULL_SLACK)).any(axis=1)  # a horizontal facet excludes the row
    first = np.where(shut, u1 + 1, np.clip(first, u0, u1 + 1))
    last = np.where(shut, u0 - 1, np.clip(last, u0 - 1, u1))
    return _count_runs(first, last, rows, eq, u0, u1)


def _count_runs(first: np.ndarray, last: np.ndarray, rows: np.ndarray, eq: np.ndarray, u0: int, u1: int) -> int:
    """Pixels passing :func:`_inside_hull` in ``rows`` (columns u0..u1), from estimates of each
    row's run [first, last] that may be off by a pixel or two (the rounding of the facets'
    lines): the ends and their outer neighbours are tested until they agree with
    :func:`_inside_hull` (one or two rounds). Exact because each row's run is an interval."""
    first, last = first.astype(np.int64), last.astype(np.int64)
    for _ in range(8):
        cand = np.stack([first - 1, first, last, last + 1])
        ok = (cand >= u0) & (cand <= u1)
        ins = np.zeros(cand.shape, bool)
        ins[ok] = _inside_hull(cand[ok], np.broadcast_to(rows, cand.shape)[ok], eq)
        run = first <= last
        grow_first, grow_last = ins[0], ins[3]
        cut_first, cut_last = run & ~ins[1], run & ~ins[2]
        if not (grow_first.any() or grow_last.any() or cut_first.any() or cut_last.any()):
            break
        first += cut_first.astype(np.int64) - grow_first
        last += grow_last.astype(np.int64) - cut_last
    else:  # only from estimates far off; count the box pixel by pixel rather than guess
        gu, gv = np.meshgrid(np.arange(u0, u1 + 1), rows)
        return int(_inside_hull(gu.ravel(), gv.ravel(), eq).sum())
    return int(np.maximum(last - first + 1, 0).sum())


class WristRenderer:
    """Offscreen renderer of one scene's wrist camera at a fixed image size.

    ``render()`` -> dict rgb (H,W,3) uint8, depth (H,W) float32 metres (0 = nothing),
    instances (H,W) uint16, material (H,W) uint8 (:class:`~minksort.sim.sensor.Material`, from
    the same segmentation pass), unoccluded (n_ids+1,) int64 pixel counts per instance id from the
    fruits-only pass.
    """

    def __init__(self, scene: Scene, width: int, height: int, gl_context=None):
        self.scene = scene
        self.model = scene.model
        self.width, self.height = int(width), int(height)
        self._own_gl = gl_context is None
        self.gl = gl_context if gl_context is not None else mujoco.GLContext(max(self.width, 640), max(self.height, 480))
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.ctx)
        self.ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self.scn = mujoco.MjvScene(self.model, maxgeom=max(1000, 2 * self.model.ngeom + 100))
        self.rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = scene.camera_id
        self.opt_all = self._option([GROUP_ENV, GROUP_PLANT, GROUP_FRUIT])
        self.opt_fruit = self._option([GROUP_FRUIT])
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._seg = np.empty((self.height, self.width, 3), np.uint8)
        self._dep = np.empty((self.height, self.width), np.float32)
        near = self.model.vis.map.znear * self.model.stat.extent
        far = self.model.vis.map.zfar * self.model.stat.extent
        self.near, self.far = float(near), float(far)
        self.n_ids = int(scene.geom_instance.max()) if len(scene.geom_instance) else 0
        self.intrinsics = intrinsics_for(self.width, self.height, 2 * math.degrees(
            math.atan(math.tan(math.radians(self.model.cam_fovy[scene.camera_id]) / 2) * self.width / self.height)))

    @staticmethod
    def _option(groups) -> mujoco.MjvOption:
        o = mujoco.MjvOption()
        for g in range(len(o.geomgroup)):
            o.geomgroup[g] = 1 if g in groups else 0
        o.sitegroup[:] = 0
        return o

    def _update(self, data, opt) -> None:
        mujoco.mjv_updateScene(self.model, data, opt, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scn)

    def _segment_luts(self) -> tuple[np.ndarray, np.ndarray]:
        """segid+1 -> instance id (0 = not a fruit body) and -> sensor material, for the geoms
        now in the scene."""
        n = self.scn.ngeom
        lut = np.zeros(n + 2, dtype=np.uint16)
        mat = np.zeros(n + 2, dtype=np.uint8)
        gi, gm = self.scene.geom_instance, self.scene.geom_material
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for k in range(n):
            g = self.scn.geoms[k]
            if g.segid >= 0 and g.objtype == geom_type and 0 <= g.objid < len(gi):
                lut[g.segid + 1] = gi[g.objid]
                mat[g.segid + 1] = gm[g.objid]
        return lut, mat

    def _render_segment(self, data, opt, want_depth: bool, want_material: bool = False):
        self._update(data, opt)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        self.scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(self.rect, self.scn, self.ctx)
            mujoco.mjr_readPixels(self._seg, self._dep if want_depth else None, self.rect, self.ctx)
        finally:
            self.scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
            self.scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        lut, mat = self._segment_luts()
        s = self._seg.astype(np.uint32)
        code = s[..., 0] | (s[..., 1] << 8) | (s[..., 2] << 16)
        code = np.minimum(code, len(lut) - 1)[::-1]  # OpenGL rows start at the bottom
        return (lut[code], mat[code]) if want_material else lut[code]

    def render(self, data: mujoco.MjData) -> dict:
        """All passes for the current state of ``data`` (kinematics must be up to date)."""
        self.gl.make_current()
        self._update(data, self.opt_all)
        mujoco.mjr_render(self.rect, self.scn, self.ctx)
        mujoco.mjr_readPixels(self._rgb, None, self.rect, self.ctx)
        rgb = self._rgb[::-1].copy()
        inst, material = self._render_segment(data, self.opt_all, want_depth=True, want_material=True)
        # reverse-Z buffer (1 at the near plane, 0 at the far plane) -> z-depth
        d = self._dep[::-1].astype(np.float64)
        with np.errstate(divide="ignore"):
            z = self.near * self.far / (self.near + d * (self.far - self.near))
        z[(d <= 0.0) | (z >= 0.999 * self.far)] = 0.0  # nothing hit
        fruit_only = self._render_segment(data, self.opt_fruit, want_depth=False)
        unocc = np.bincount(fruit_only.ravel(), minlength=self.n_ids + 1)
        # fruits hide fruits in the fruits-only pass too: where the silhouette of a fruit (the
        # convex hull of its projected mesh) covers more pixels, that count is the unoccluded one
        visible = np.bincount(inst.ravel(), minlength=self.n_ids + 1)
        T = camera_pose_opencv(self.model, data, self.scene.camera_id)
        for k, f in enumerate(self.scene.fruits):
            fid = f["id"]
            if visible[fid] == 0 or fid >= len(unocc) or not self.scene.fruit_convex[k]:
                continue
            n = silhouette_pixels(self.scene.fruit_vertices[k], data.xmat[self.scene.fruit_body[k]].reshape(3, 3),
                                  data.xpos[self.scene.fruit_body[k]], T, self.intrinsics, near=self.near)
            if n is not None and n > unocc[fid]:
                unocc[fid] = n
        return {"rgb": rgb, "depth": z.astype(np.float32), "instances": np.ascontiguousarray(inst),
                "material": np.ascontiguousarray(material), "unoccluded": unocc}

    def close(self) -> None:
        if self.ctx is not None:
            self.gl.make_current()
            self.ctx.free()
            self.ctx = None
        if self._own_gl and self.gl is not None:
            self.gl.free()
            self.gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def render_overview(scene: Scene, data: mujoco.MjData, width: int = 960, height: int = 720,
                    lookat=None, distance: float = 2.4, azimuth: float = 215.0, elevation: float = -22.0,
                    markers: list | None = None, gl_context=None) -> np.ndarray:
    """A free-camera picture of arm, plant and (optionally) viewpoint markers (world points).

    Markers are drawn as small spheres: (position, rgba) pairs.
    """
    model = scene.model
    own = gl_context is None
    gl = gl_context if gl_context is not None else mujoco.GLContext(max(width, 640), max(height, 480))
    gl.make_current()
    ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, ctx)
        scn = mujoco.MjvScene(model, maxgeom=2 * model.ngeom + 100 + len(markers or []))
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = lookat if lookat is not None else [0.4, 0.0, 0.3]
        cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
        opt = mujoco.MjvOption()
        for g in range(len(opt.geomgroup)):
            opt.geomgroup[g] = 1 if g in (GROUP_ENV, GROUP_PLANT, GROUP_FRUIT, GROUP_ARM) else 0
        mujoco.mjv_updateScene(model, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, scn)
        for pos, rgba in markers or []:
            if scn.ngeom >= scn.maxgeom:
                break
            g = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.012, 0, 0]), np.asarray(pos, float),
                                np.eye(3).ravel(), np.asarray(rgba, np.float32))
            scn.ngeom += 1
        w, h = min(width, model.vis.global_.offwidth), min(height, model.vis.global_.offheight)
        rect = mujoco.MjrRect(0, 0, w, h)
        buf = np.empty((h, w, 3), np.uint8)
        mujoco.mjr_render(rect, scn, ctx)
        mujoco.mjr_readPixels(buf, None, rect, ctx)
        return buf[::-1].copy()
    finally:
        ctx.free()
        if own:
            gl.free()
