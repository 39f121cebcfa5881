"""The simulated detector: a seeded stand-in for an instance-segmentation network (the paper's
Mask R-CNN), driven by the simulator's ground-truth instance masks.

:class:`SimulatedDetector` gives a confidence per fruit that falls with occlusion and size,
misses of small or heavily occluded fruit, masks from a 28 x 28 RoI head with boundary errors of
0-3 px that eat into occluders in front, neighbouring fruit and what lies behind
(:mod:`.mask_model`), false positives that recur at fixed world places of the sequence's scene
(stem nodes, tomatoes of the neighbouring row) as well as one-off blobs on leaves, stems and
background, merged neighbours and split fruit, and optionally errors that persist across
neighbouring views. Seeded per (seed, frame, effect); the recurring sites per seed. Its presets
are TOML files beside this module (``detector_presets/NAME.toml``, :data:`DETECTOR_PRESETS`);
``paper`` was calibrated against the paper's Table 2 on the ``realistic-v0`` scene preset
(docs/results.md, section "Simulated detector"); on the calibrated ``realistic`` bench its score
offset and the errors' correlation across views are refitted
(:data:`minksort.experiments.config.CALIBRATED_DETECTOR`, docs/calibration.md). The detectors of real data (a folder, COCO)
are in :mod:`minksort.perception.detectors`.
"""

from __future__ import annotations

import math
from importlib import resources
from typing import Any, Iterable, Optional

import numpy as np

from ..io.toml import load_toml
from ..perception.mask import Mask, majority_id
from ..seeds import Detector, frame_rng, stream
from .mask_model import boundary_error, front_of, pad_crop, roi_resample

__all__ = ["DETECTOR_PRESETS", "PRESET_DIR", "SimulatedDetector", "SPILL_MODES", "PERSISTENT_DRAWS",
           "HEDGE_HALF_DEPTH", "normal_cdf"]

#: The shipped detector presets (TOML; a Traversable: works from a source tree and a wheel).
PRESET_DIR = resources.files("minksort.sim") / "detector_presets"


def _load_presets() -> dict:
    out = {}
    for p in sorted(PRESET_DIR.iterdir(), key=lambda p: p.name):
        if p.name.endswith(".toml"):
            out[p.name[:-5]] = load_toml(str(p), "detector preset")
    return out


#: Simulated-detector presets by name (``detector_presets/NAME.toml``), every parameter each.
DETECTOR_PRESETS: dict = _load_presets()

#: Values ``spill`` may take (see the presets).
SPILL_MODES = ("all", "nonfruit", "behind")

#: half the depth of the next row's hedge (sim/scene.py): its face is this much nearer than its centre
HEDGE_HALF_DEPTH = 0.2

#: the draws of a fruit that persist across views (``correlation_views`` > 0), one field each
PERSISTENT_DRAWS = ("score", "miss", "merge", "boundary_kind", "boundary_magnitude", "boundary_phase")




def normal_cdf(z: float) -> float:
    """The standard normal CDF: a standard normal value as a uniform one."""
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


class SimulatedDetector:
    """A seeded stand-in for an instance-segmentation network, driven by ground-truth masks.

    ``SimulatedDetector(preset="paper", seed=0, **overrides)``; ``overrides`` are keys of
    :data:`DETECTOR_PRESETS` (unknown keys raise ``ValueError``). :meth:`masks` gives, for one frame,
    a list of ``(mask, score, gt_id)``. The same (seed, frame) always gives the same output
    whatever other frames are processed and in which order (every draw comes from a stream
    keyed by the seed and the frame number, :mod:`minksort.seeds`; the recurring false-positive
    sites from a stream keyed by the seed alone), and a detection's score does not depend on
    any threshold, so thresholding at 0.1 / 0.5 / 0.9 gives nested detection sets.

    What a frame gets, in order:

    1. every ground-truth instance with ``min_pixels`` visible pixels, unless missed
       (``miss_rate``), with a score from its size and visible fraction;
    2. touching neighbours merged (``merge_prob``), large fruit split in two (``split_prob``);
    3. each mask's boundary moved by a signed offset of up to ``boundary_max`` px (lopsided by
       ``boundary_lopsided``), growing onto whatever ``spill`` allows: an occluding leaf in
       front, a neighbouring fruit, what lies behind;
    4. each mask through a ``roi_size`` x ``roi_size`` mask head (:func:`.masks.roi_resample`);
       masks and boxes are crops of the image, so cut at its border;
    5. one-off blobs on leaves, stems and background (``fp_rate`` per frame, new each view);
    6. recurring false positives: fixed world points of the sequence (:meth:`sites`) that give
       a tomato-sized mask in every view where they project into the image and are not hidden.
    """

    def __init__(self, preset: str = "paper", seed: int = 0, **overrides: Any):
        if preset not in DETECTOR_PRESETS:
            raise ValueError(f"unknown detector preset {preset!r}; known: {sorted(DETECTOR_PRESETS)}")
        params = dict(DETECTOR_PRESETS[preset])
        for k, v in overrides.items():
            if k not in params:
                raise ValueError(f"unknown detector parameter {k!r}; known: {sorted(params)}")
            params[k] = type(params[k])(v)
        if params["spill"] not in SPILL_MODES:
            raise ValueError(f"spill must be one of {SPILL_MODES}, got {params['spill']!r}")
        for k in ("roi_size", "boundary_max", "site_count", "site_row_count", "correlation_views"):
            if params[k] < 0:
                raise ValueError(f"{k} must be >= 0, got {params[k]}")
        if params["site_radius_min"] > params["site_radius_max"] or params["site_z_min"] > params["site_z_max"]:
            raise ValueError("site_radius_min/site_z_min must not exceed site_radius_max/site_z_max")
        self.preset, self.seed, self.params = preset, int(seed), params
        self.name = preset
        self._sites: Optional[dict] = None
        self._grid: dict = {}
        self._fields: dict = {}
        # parameters given explicitly: the scene never replaces them (set_scene)
        self._explicit = set(overrides)

    def set_scene(self, scene: Optional[dict]) -> None:
        """Place the recurring false-positive sites in the sequence's own scene (its resolved
        scene config, sequence.json ``source.config``): the plant axis at ``row.plant_x/y``,
        the sites' heights over ``plant.truss_zone``, tomato-sized by ``plant.radius_min/max``,
        the next row's face at ``scene.background_distance`` less the hedge's half depth
        (0.2 m). The preset's values are those of the default scene; a value given explicitly
        to the detector is kept. Without a scene (real data) the preset's values stay."""
        if not scene:
            return
        try:
            derived = {"site_axis_x": float(scene["row"]["plant_x"]), "site_axis_y": float(scene["row"]["plant_y"]),
                       "site_z_min": float(scene["plant"]["truss_zone"][0]),
                       "site_z_max": float(scene["plant"]["truss_zone"][1]),
                       "site_radius_min": float(scene["plant"]["radius_min"]),
                       "site_radius_max": float(scene["plant"]["radius_max"]),
                       # rounded: 1.6 - 0.2 is the preset's 1.4 (not 1.4000000000000001)
                       "site_row_distance": round(float(scene["scene"]["background_distance"]) - HEDGE_HALF_DEPTH, 12)}
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise ValueError(f"the scene config has no {exc} to place the false-positive sites in") from None
        for k, v in derived.items():
            if k not in self._explicit:
                self.params[k] = v
        self._sites = None

    def set_view_grid(self, frames: Iterable[dict]) -> None:
        """Where each frame's viewpoint sits on the path's grid: ``frames`` as sequence.json's
        ``source.frames`` (``frame``, ``height_index``, ``angle_index``). The persistent error
        fields (``correlation_views`` > 0) live on this grid."""
        self._grid = {int(f["frame"]): (int(f["height_index"]), int(f["angle_index"])) for f in frames}
        self._fields = {}

    def _persistent(self, lab: int, n: int) -> Optional[dict]:
        """The persistent draws (standard normal) of fruit ``lab`` in frame ``n``, or None when
        every draw is fresh (``correlation_views`` = 0)."""
        L = self.params["correlation_views"]
        if L <= 0:
            return None
        if n not in self._grid:
            raise ValueError(f"frame {n}: correlation_views > 0 needs the viewpoint grid of the sequence "
                             "(sequence.json source.frames with height_index, angle_index)")
        if lab not in self._fields:
            from scipy import ndimage

            shape = tuple(max(v[i] for v in self._grid.values()) + 1 for i in (0, 1))
            pad = int(math.ceil(4 * L)) + 1
            # Gaussian-smoothed white noise, scaled back to unit variance by the kernel's norm,
            # padded so that the grid's edge views are as variable as the middle ones
            delta = np.zeros((2 * pad + 1, 2 * pad + 1))
            delta[pad, pad] = 1.0
            norm = math.sqrt(float((ndimage.gaussian_filter(delta, L, mode="constant") ** 2).sum()))
            fields = {}
            for kind in PERSISTENT_DRAWS:
                white = stream(self.seed, "error-field", kind, int(lab)).standard_normal(
                    (shape[0] + 2 * pad, shape[1] + 2 * pad))
                smooth = ndimage.gaussian_filter(white, L, mode="constant") / norm
                fields[kind] = smooth[pad:pad + shape[0], pad:pad + shape[1]]
            self._fields[lab] = fields
        h, a = self._grid[n]
        return {k: float(v[h, a]) for k, v in self._fields[lab].items()}

    # -- pieces
    def _instance_logit(self, pixels: int, vis: float, z: float) -> float:
        """The logit of a fruit of ``pixels`` visible pixels and visible fraction ``vis``, with
        score noise ``z`` (standard normal)."""
        p = self.params
        return (p["bias"] + p["size_gain"] * math.log(max(pixels, 1) / p["size_ref"])
                + p["vis_gain"] * (vis - p["vis_ref"]) + p["score_noise"] * z)

    @staticmethod
    def _boundary_draw(rng: np.random.Generator) -> tuple:
        """Three uniforms of one mask's boundary error (kind, magnitude, phase)."""
        return (float(rng.random()), float(rng.random()), float(rng.random()))

    def _offset(self, draw: tuple) -> tuple:
        """(offset px, lopsided amplitude px, phase rad) of one mask from its draw."""
        p = self.params
        u_kind, u_mag, u_phase = draw
        k = 0
        if p["boundary_max"] > 0:
            mag = 1 + min(int(u_mag * p["boundary_max"]), p["boundary_max"] - 1)
            if u_kind < p["boundary_grow"]:
                k = mag
            elif u_kind < p["boundary_grow"] + p["boundary_shrink"]:
                k = -mag
        return float(k), float(p["boundary_lopsided"]), 2.0 * math.pi * u_phase

    def _head(self, m: Mask, frame: dict, own: Iterable[int], draw: Optional[tuple]) -> Mask:
        """Boundary error (``draw``; None = none) then the mask head, in the image."""
        p = self.params
        inst, depth = frame["instances"], frame["depth"]
        if draw is not None:
            k, lop, phase = self._offset(draw)
            if k != 0 or lop != 0:
                reach = int(math.ceil(min(max(k, 0) + abs(lop), p["boundary_max"]))) + 1
                t, l, big = pad_crop(m.top, m.left, m.mask, reach, inst.shape)
                ic = inst[t:t + big.shape[0], l:l + big.shape[1]]
                if p["spill"] == "all":
                    allowed = np.ones_like(big)
                else:
                    allowed = (ic == 0) | np.isin(ic, list(own))
                    if p["spill"] == "behind":
                        dc = depth[t:t + big.shape[0], l:l + big.shape[1]]
                        allowed &= ~front_of(big, dc, p["front_margin"])
                m = Mask(t, l, boundary_error(big, k, allowed, lop, phase, limit=p["boundary_max"])).tight()
        if p["roi_size"] > 0 and m.mask.size:
            m = m.tight()
            m = Mask(m.top, m.left, roi_resample(m.mask, p["roi_size"])).tight()
        return m

    def _false_positive_blobs(self, frame: dict, rng) -> list:
        p = self.params
        inst, depth = frame["instances"], frame["depth"]
        fx = self._intrinsics(frame)["fx"]
        H, W = depth.shape
        out = []
        for _ in range(int(rng.poisson(p["fp_rate"]))):
            for _try in range(20):
                v, u = int(rng.integers(0, H)), int(rng.integers(0, W))
                z = float(depth[v, u])
                if z > 0 and inst[v, u] == 0:
                    break
            else:
                continue
            rad = max(2.0, p["fp_radius"] * fx / z * rng.uniform(0.5, 1.2))
            ecc = rng.uniform(0.6, 1.0)
            ang = rng.uniform(0, math.pi)
            R = int(math.ceil(rad)) + 1
            t, b, l, r = max(v - R, 0), min(v + R + 1, H), max(u - R, 0), min(u + R + 1, W)
            yy, xx = np.mgrid[t:b, l:r]
            dx, dy = xx - u, yy - v
            a = dx * math.cos(ang) + dy * math.sin(ang)
            c = -dx * math.sin(ang) + dy * math.cos(ang)
            disc = (a / rad) ** 2 + (c / (rad * ecc)) ** 2 <= 1.0
            # the blob lies on the surface it was seeded on (a leaf, a stem, the background)
            surface = (inst[t:b, l:r] == 0) & (np.abs(depth[t:b, l:r] - z) < 0.03) & (depth[t:b, l:r] > 0)
            mask = disc & surface
            logit = p["fp_bias"] + p["fp_noise"] * rng.standard_normal()
            if mask.sum() < p["fp_min_pixels"]:
                continue
            m = self._head(Mask(t, l, mask).tight(), frame, (), None)
            out.append((m, float(_sigmoid(logit)), 0))
        return out

    @staticmethod
    def _intrinsics(frame: dict) -> dict:
        """The frame's intrinsics: ``frame['_intrinsics']`` (detect_frame sets it), else the focal
        length ``frame['_fx']`` with the simulator's centred principal point (sim/render)."""
        K = frame.get("_intrinsics")
        if K is not None:
            return {k: float(K[k]) for k in ("fx", "fy", "cx", "cy")}
        if "_fx" not in frame:
            raise ValueError("the simulated detector needs the intrinsics: frame['_intrinsics'] or "
                             "frame['_fx'] (detect_frame / detect_sequence set them)")
        H, W = frame["depth"].shape
        fx = float(frame["_fx"])
        return {"fx": fx, "fy": fx, "cx": (W - 1) / 2.0, "cy": (H - 1) / 2.0}

    def sites(self) -> dict:
        """The recurring false-positive sites of this detector's sequence (cached).

        A deterministic function of the seed and the site parameters alone, never of the frames
        processed: ``site_count`` points drawn uniformly in the cylinder of radius ``site_reach``
        around the plant axis (``site_axis_x``, ``site_axis_y``) between ``site_z_min`` and
        ``site_z_max`` (leaf knots, calyces, stem nodes that look like green fruit), then
        ``site_row_count`` points on the face of the neighbouring row, a vertical plane
        ``site_row_distance`` behind the axis (seen from the robot) within
        ``site_row_halfwidth`` along the row (tomatoes of the next row). Each site has a
        tomato radius in [site_radius_min, site_radius_max] and a persistent score logit
        ~ N(site_bias, site_level_sd). The experiments give every plant its own detector seed
        (``seeds.split_seed``), so every sequence has its own sites. Returns ``centre`` (S, 3),
        ``radius`` (S,), ``level`` (S,), ``kind`` (S,) 0 = plant, 1 = row."""
        if self._sites is None:
            p = self.params
            rng = stream(self.seed, "fp-sites")
            n1, n2 = int(p["site_count"]), int(p["site_row_count"])
            ax = np.array([p["site_axis_x"], p["site_axis_y"]])
            # plant sites: uniform in the cylinder (sqrt for uniform area)
            rr = p["site_reach"] * np.sqrt(rng.random(n1))
            th = rng.uniform(0, 2 * math.pi, n1)
            z1 = rng.uniform(p["site_z_min"], p["site_z_max"], n1)
            c1 = np.column_stack([ax[0] + rr * np.cos(th), ax[1] + rr * np.sin(th), z1])
            # row sites: on the plane behind the axis, perpendicular to robot -> axis
            away = ax / max(float(np.linalg.norm(ax)), 1e-9) if np.linalg.norm(ax) > 1e-9 else np.array([1.0, 0.0])
            side = np.array([-away[1], away[0]])
            s2 = rng.uniform(-p["site_row_halfwidth"], p["site_row_halfwidth"], n2)
            z2 = rng.uniform(p["site_z_min"], p["site_z_max"], n2)
            base = ax + p["site_row_distance"] * away
            c2 = np.column_stack([base[0] + s2 * side[0], base[1] + s2 * side[1], z2])
            radius = rng.uniform(p["site_radius_min"], p["site_radius_max"], n1 + n2)
            level = p["site_bias"] + p["site_level_sd"] * rng.standard_normal(n1 + n2)
            self._sites = {"centre": np.vstack([c1, c2]).reshape(n1 + n2, 3), "radius": radius,
                           "level": level, "kind": np.r_[np.zeros(n1, np.int64), np.ones(n2, np.int64)]}
        return self._sites

    def site_pixels(self, frame: dict) -> list:
        """Per site: None when it is outside the image or hidden in this frame, else
        ``(v, u, z)``: its pixel and camera z-depth. The projection uses the pose the image was
        taken from (``T_world_camera_true`` when the frame has it, else ``T_world_camera``);
        the site is visible when the depth surface at its pixel is a non-fruit surface within
        ``site_tol`` of the site's depth (nearer: hidden by an occluder; farther: nothing there
        in this view, the site floats in front of what is seen)."""
        p = self.params
        S = self.sites()
        T = frame.get("T_world_camera_true")
        if T is None:
            T = frame.get("T_world_camera")
        if T is None:
            raise ValueError(f"frame {frame.get('frame')}: the recurring false-positive sites need the "
                             "frame's pose T_world_camera (or site_count = site_row_count = 0)")
        T = np.asarray(T, np.float64)
        K = self._intrinsics(frame)
        depth, inst = frame["depth"], frame["instances"]
        H, W = depth.shape
        pc = (S["centre"] - T[:3, 3]) @ T[:3, :3]           # world -> camera (R^T (x - t))
        out = []
        for (x, y, z) in pc:
            if z <= 1e-6:
                out.append(None)
                continue
            u = int(round(K["fx"] * x / z + K["cx"]))
            v = int(round(K["fy"] * y / z + K["cy"]))
            if not (0 <= u < W and 0 <= v < H):
                out.append(None)
                continue
            zs = float(depth[v, u])
            if zs <= 0 or inst[v, u] != 0 or abs(zs - z) > p["site_tol"]:
                out.append(None)
                continue
            out.append((v, u, float(z)))
        return out

    def _recurring_false_positives(self, frame: dict) -> list:
        p = self.params
        S = self.sites()
        if len(S["level"]) == 0:
            return []
        rng = stream(self.seed, "siteview", int(frame["frame"]))
        # draw for every site, visible or not, so that a site's draws never depend on the others
        u_fire = rng.random(len(S["level"]))
        noise = rng.standard_normal(len(S["level"]))
        depth, inst = frame["depth"], frame["instances"]
        H, W = depth.shape
        fx = self._intrinsics(frame)["fx"]
        out = []
        for i, px in enumerate(self.site_pixels(frame)):
            if px is None or u_fire[i] >= p["site_fire"]:
                continue
            v, u, z = px
            rad = max(2.0, S["radius"][i] * fx / z)
            R = int(math.ceil(rad)) + 1
            t, b, l, r = max(v - R, 0), min(v + R + 1, H), max(u - R, 0), min(u + R + 1, W)
            yy, xx = np.mgrid[t:b, l:r]
            disc = (xx - u) ** 2 + (yy - v) ** 2 <= rad * rad
            zs = float(depth[v, u])
            dc = depth[t:b, l:r]
            mask = disc & (inst[t:b, l:r] == 0) & (dc > 0) & (np.abs(dc - zs) < p["site_tol"])
            if mask.sum() < p["fp_min_pixels"]:
                continue
            m = self._head(Mask(t, l, mask).tight(), frame, (), None)
            out.append((m, float(_sigmoid(S["level"][i] + p["site_noise"] * noise[i])), 0))
        return out

    def masks(self, frame: dict, visibility: Optional[dict] = None) -> list:
        """``(mask, score, gt_id)`` for one frame; ``visibility`` maps GT id -> visible fraction."""
        from scipy import ndimage

        inst = frame.get("instances")
        if inst is None:
            raise ValueError(f"frame {frame.get('frame')}: the simulated detector needs instances.png")
        p = self.params
        n = int(frame["frame"])
        rng_score = frame_rng(self.seed, n, Detector.SCORE)
        rng_shape = frame_rng(self.seed, n, Detector.SHAPE)
        rng_fp = frame_rng(self.seed, n, Detector.FALSE_POSITIVE)
        rng_bnd = stream(self.seed, "boundary", n)
        visibility = visibility or {}

        # ground-truth instances, in id order
        found = []
        for lab, sl in enumerate(ndimage.find_objects(inst), start=1):
            if sl is None:
                continue
            m = Mask(sl[0].start, sl[1].start, inst[sl] == lab)
            px = m.pixels()
            # draw for every instance (even the missed ones) so streams stay aligned
            z = float(rng_score.standard_normal())
            u_merge, u_split, u_dir = rng_shape.random(), rng_shape.random(), rng_shape.random()
            bnd = (self._boundary_draw(rng_bnd), self._boundary_draw(rng_bnd))  # (whole/first half, second half)
            u_miss = rng_score.random()
            kept = self._persistent(lab, n)
            if kept is not None:
                # the same fruit's errors in neighbouring views: values of its fields there
                # (uniform draws through the normal CDF, so every marginal is unchanged)
                z, u_miss, u_merge = kept["score"], normal_cdf(kept["miss"]), normal_cdf(kept["merge"])
                bnd = ((normal_cdf(kept["boundary_kind"]), normal_cdf(kept["boundary_magnitude"]),
                        normal_cdf(kept["boundary_phase"])), bnd[1])
            logit = self._instance_logit(px, float(visibility.get(lab, 1.0)), z)
            missed = u_miss < p["miss_rate"]
            if px >= p["min_pixels"] and not missed:
                found.append(dict(id=lab, mask=m, logit=logit, px=px, u_merge=u_merge,
                                  u_split=u_split, u_dir=u_dir, bnd=bnd))

        # merges: a fruit touching a neighbour is, with merge_prob, reported together with it
        by_id = {f["id"]: f for f in found}
        merged_into: dict = {}
        out = []
        for f in found:
            if f["id"] in merged_into or f["u_merge"] >= p["merge_prob"]:
                continue
            m = f["mask"]
            t, l, big = pad_crop(m.top, m.left, m.mask, 2, inst.shape)
            ring = ndimage.binary_dilation(big, iterations=2) & ~big
            nb = sorted(set(int(x) for x in np.unique(inst[t:t + big.shape[0], l:l + big.shape[1]][ring])) - {0, f["id"]})
            nb = [x for x in nb if x in by_id and x not in merged_into]
            if not nb:
                continue
            g = by_id[nb[0]]
            merged_into[f["id"]] = merged_into[g["id"]] = f["id"]
            logit = 0.5 * (f["logit"] + g["logit"]) - p["merge_penalty"]
            um = self._head(f["mask"].union(g["mask"]), frame, (f["id"], g["id"]), f["bnd"][0])
            crop = inst[um.top:um.top + um.mask.shape[0], um.left:um.left + um.mask.shape[1]]
            out.append((um, float(_sigmoid(logit)), majority_id(crop, um.mask)))

        for f in found:
            if f["id"] in merged_into:
                continue
            m = f["mask"]
            if f["px"] >= p["split_min_pixels"] and f["u_split"] < p["split_prob"]:
                # split along a random line through the centroid
                yy, xx = np.nonzero(m.mask)
                cy, cx = yy.mean(), xx.mean()
                ang = f["u_dir"] * math.pi
                Y, X = np.mgrid[0:m.mask.shape[0], 0:m.mask.shape[1]]
                side = (X - cx) * math.cos(ang) + (Y - cy) * math.sin(ang) >= 0
                for half, draw in zip((m.mask & side, m.mask & ~side), f["bnd"]):
                    hm = Mask(m.top, m.left, half).tight()
                    if hm.pixels() >= p["min_pixels"]:
                        hm = self._head(hm, frame, (f["id"],), draw)
                        out.append((hm, float(_sigmoid(f["logit"] - p["split_penalty"])), f["id"]))
                continue
            bm = self._head(m, frame, (f["id"],), f["bnd"][0])
            out.append((bm, float(_sigmoid(f["logit"])), f["id"]))

        out.extend(self._false_positive_blobs(frame, rng_fp))
        out.extend(self._recurring_false_positives(frame))
        return [o for o in out if o[1] >= p["score_floor"] and o[0].pixels() > 0]
