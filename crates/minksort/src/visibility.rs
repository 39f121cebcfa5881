//! Should an object have been seen? The camera of a step and the expected-visibility test.
//!
//! A [`Camera`] is a pinhole camera (OpenCV frame: x right, y down, z forward) with its pose
//! `T_world_camera` (camera -> world) and optionally a z-depth image in metres (0 = no
//! return). An object is *expected visible* in a step when
//! - its centre projects into the image, inside a margin, at a z within the sensor's range
//!   ([`VisibilityMode::Frustum`]), and, with [`VisibilityMode::Occlusion`], also
//! - the measured depth at its centre's pixel (when the camera has a depth image and the pixel
//!   has a return) is not in front of the object's front `z - radius` by more than
//!   `depth_margin`, and
//! - no other active object's sphere is hit by the ray from the camera to its centre more
//!   than `occlusion_margin` before the object's own front. The spheres are the leaves of a
//!   parry3d [`Bvh`], rebuilt every step from the objects in front of the camera (objects
//!   move when they are updated and new ones appear, and a binned build of a few hundred
//!   leaves costs microseconds), and the rays are cast with parry's best-first traversal.
//!
//! Geometry is done relative to the camera centre in f32 (parry3d's precision): metres
//! within a few metres of the camera, far below the margins.

use std::borrow::Cow;

use nalgebra::{Matrix3, Vector3};
use parry3d::bounding_volume::Aabb;
use parry3d::math::Vector as PVector;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::details::ray_toi_with_ball;
use parry3d::query::Ray;

use crate::config::{VisibilityConfig, VisibilityMode};
use crate::error::TrackerError;
use crate::world_model::TrackedObject;

/// Largest accepted image side (pixels): a typo is an error, not a huge allocation.
pub const MAX_IMAGE_SIDE: usize = 1 << 15;

/// Tolerance of the rigid-pose check: `|R^T R - I|` (largest entry) and the last row. The
/// dataset reader's tolerance (poses written with 6-7 significant digits pass).
pub const POSE_TOLERANCE: f64 = 1e-5;

/// Pinhole intrinsics in pixels (the dataset's `fx, fy, cx, cy, width, height`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x (pixels), > 0.
    pub fx: f64,
    /// Focal length along y (pixels), > 0.
    pub fy: f64,
    /// Principal point x (pixels; pixel centres at integers, column 0 at x = 0).
    pub cx: f64,
    /// Principal point y (pixels; row 0 at the top).
    pub cy: f64,
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
}

/// A step's camera: intrinsics, pose and optionally a z-depth image (metres, row-major
/// `height x width`, 0 = no return). Built only through [`Camera::new`], which validates it.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera<'a> {
    intrinsics: Intrinsics,
    /// Rotation camera -> world (the columns are the camera axes in the world).
    rotation: Matrix3<f64>,
    /// Camera centre in the world.
    centre: Vector3<f64>,
    depth: Option<Cow<'a, [f32]>>,
}

impl<'a> Camera<'a> {
    /// A validated camera. Errors (naming the field): non-finite or non-positive focal
    /// lengths, non-finite principal point, an image side of 0 or above
    /// [`MAX_IMAGE_SIDE`]; a pose that is not finite or not rigid (rotation part not
    /// orthonormal with determinant +1, last row not `[0, 0, 0, 1]`, to [`POSE_TOLERANCE`]);
    /// a depth image whose length is not `width * height` or that holds NaN, inf or negative
    /// values.
    pub fn new(
        intrinsics: Intrinsics,
        t_world_camera: [[f64; 4]; 4],
        depth: Option<Cow<'a, [f32]>>,
    ) -> Result<Self, TrackerError> {
        let bad = |field, reason: String| Err(TrackerError::InvalidCamera { field, reason });
        let k = &intrinsics;
        for (field, f) in [("intrinsics.fx", k.fx), ("intrinsics.fy", k.fy)] {
            if !(f.is_finite() && f > 0.0) {
                return bad(
                    field,
                    format!("focal length must be finite and > 0, got {f}"),
                );
            }
        }
        for (field, c) in [("intrinsics.cx", k.cx), ("intrinsics.cy", k.cy)] {
            if !c.is_finite() {
                return bad(field, format!("must be finite, got {c}"));
            }
        }
        for (field, side) in [
            ("intrinsics.width", k.width),
            ("intrinsics.height", k.height),
        ] {
            if side == 0 || side > MAX_IMAGE_SIDE {
                return bad(
                    field,
                    format!("must be in 1..={MAX_IMAGE_SIDE}, got {side}"),
                );
            }
        }
        let t = &t_world_camera;
        if !t.iter().flatten().all(|v| v.is_finite()) {
            return bad("T_world_camera", "contains NaN or inf".into());
        }
        let last_row_err = (0..4)
            .map(|c| (t[3][c] - if c == 3 { 1.0 } else { 0.0 }).abs())
            .fold(0.0, f64::max);
        if last_row_err > POSE_TOLERANCE {
            return bad(
                "T_world_camera",
                format!("last row must be [0, 0, 0, 1], got {:?}", t[3]),
            );
        }
        let rotation = Matrix3::from_fn(|r, c| t[r][c]);
        let orthonormality = (rotation.transpose() * rotation - Matrix3::identity()).amax();
        let det = rotation.determinant();
        if orthonormality > POSE_TOLERANCE || det <= 0.0 {
            return bad(
                "T_world_camera",
                format!(
                    "not rigid: the rotation part must be orthonormal with determinant +1 \
                     (largest |R^T R - I| = {orthonormality:e}, det = {det})"
                ),
            );
        }
        if let Some(d) = &depth {
            let expected = k.width * k.height;
            if d.len() != expected {
                return Err(TrackerError::Shape {
                    field: "depth",
                    reason: format!(
                        "expected {} x {} = {expected} values (height x width), got {}",
                        k.height,
                        k.width,
                        d.len()
                    ),
                });
            }
            // one branch-free pass (the image is large); locate the pixel only on failure
            let all_ok = d
                .iter()
                .fold(true, |ok, &v| ok & (v.is_finite() & (v >= 0.0)));
            if !all_ok {
                let p = d
                    .iter()
                    .position(|v| !(v.is_finite() && *v >= 0.0))
                    .unwrap_or(0);
                return bad(
                    "depth",
                    format!(
                        "pixel (row {}, column {}) is {}: depth must be finite and >= 0 \
                         (0 = no return)",
                        p / k.width,
                        p % k.width,
                        d[p]
                    ),
                );
            }
        }
        Ok(Self {
            intrinsics,
            rotation,
            centre: Vector3::new(t[0][3], t[1][3], t[2][3]),
            depth,
        })
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// The camera centre in the world.
    pub fn centre(&self) -> [f64; 3] {
        [self.centre.x, self.centre.y, self.centre.z]
    }

    /// The depth image, if any (row-major, metres, 0 = no return).
    pub fn depth(&self) -> Option<&[f32]> {
        self.depth.as_deref()
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, world: [f64; 3]) -> [f64; 3] {
        let p = self.rotation.transpose() * (Vector3::from(world) - self.centre);
        [p.x, p.y, p.z]
    }

    /// Pixel coordinates `(u, v)` of a camera-frame point with `z > 0`, else `None`.
    pub fn project(&self, camera_point: [f64; 3]) -> Option<(f64, f64)> {
        let [x, y, z] = camera_point;
        let k = &self.intrinsics;
        (z > 0.0).then(|| (k.fx * x / z + k.cx, k.fy * y / z + k.cy))
    }

    /// The depth at the pixel nearest to `(u, v)` (clamped into the image), if the camera has
    /// a depth image.
    fn depth_near(&self, u: f64, v: f64) -> Option<f32> {
        let d = self.depth.as_deref()?;
        let k = &self.intrinsics;
        let col = (u.round().max(0.0) as usize).min(k.width - 1);
        let row = (v.round().max(0.0) as usize).min(k.height - 1);
        Some(d[row * k.width + col])
    }
}

/// An object in view, by the frustum test: what the occlusion tests need.
struct InView {
    index: usize,
    z: f64,
    u: f64,
    v: f64,
}

/// The radius of an object for the visibility tests.
#[inline]
fn radius_of(object: &TrackedObject, config: &VisibilityConfig) -> f64 {
    object.radius().unwrap_or(config.default_radius)
}

/// For every object (in world-model order): is it expected visible from `camera`? Inactive
/// objects are never expected visible and never hide others. `mode` must not be `Off`
/// (then nothing is expected visible).
pub(crate) fn expected_visible(
    objects: &[TrackedObject],
    camera: &Camera<'_>,
    config: &VisibilityConfig,
) -> Vec<bool> {
    let mut visible = vec![false; objects.len()];
    if config.mode == VisibilityMode::Off {
        return visible;
    }
    let k = &camera.intrinsics;
    let world_to_camera = camera.rotation.transpose();
    let (near, far) = config.sensor_range;
    // the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5] (pixel centres at integers)
    let (mu, mv) = (
        config.image_margin * k.width as f64,
        config.image_margin * k.height as f64,
    );
    let (u_lo, u_hi) = (mu - 0.5, k.width as f64 - 0.5 - mu);
    let (v_lo, v_hi) = (mv - 0.5, k.height as f64 - 0.5 - mv);
    let mut in_view = Vec::new();
    for (index, object) in objects.iter().enumerate() {
        if !object.active {
            continue;
        }
        let p = world_to_camera * (object.mean - camera.centre);
        let z = p.z;
        // `!(..)` also rejects NaN
        if !(z >= near && z <= far) {
            continue;
        }
        let (u, v) = (k.fx * p.x / z + k.cx, k.fy * p.y / z + k.cy);
        if u >= u_lo && u <= u_hi && v >= v_lo && v <= v_hi {
            visible[index] = true;
            in_view.push(InView { index, z, u, v });
        }
    }
    if config.mode != VisibilityMode::Occlusion || in_view.is_empty() {
        return visible;
    }

    // Behind the measured surface? (Cheap: done first, so that hidden objects cast no ray.)
    if camera.depth.is_some() {
        for o in &in_view {
            let front = o.z - radius_of(&objects[o.index], config);
            // no return (0) says nothing: the other tests decide
            if let Some(d) = camera.depth_near(o.u, o.v).filter(|d| *d > 0.0) {
                if front - d as f64 > config.depth_margin {
                    visible[o.index] = false;
                }
            }
        }
    }

    // Hidden behind another object's sphere? One BVH of the spheres in front of the camera
    // (centres relative to the camera centre), one ray per remaining candidate.
    let forward = camera.rotation.column(2).into_owned();
    let mut spheres: Vec<(PVector, f32)> = Vec::with_capacity(objects.len());
    // leaf k of the BVH is object `occluders[k]`: parry 0.31's `Bvh::from_iter` assumes leaf
    // ids 0 and 1 when it is given one or two leaves, so the ids are kept contiguous
    let mut occluders: Vec<u32> = Vec::with_capacity(objects.len());
    let mut leaves: Vec<Aabb> = Vec::with_capacity(objects.len());
    for (index, object) in objects.iter().enumerate() {
        let rel = object.mean - camera.centre;
        let r = radius_of(object, config);
        let c = PVector::new(rel.x as f32, rel.y as f32, rel.z as f32);
        spheres.push((c, r as f32));
        // an active sphere reaching in front of the camera can hide something
        if object.active && rel.dot(&forward) + r > 0.0 {
            let half = PVector::splat(r as f32);
            occluders.push(index as u32);
            leaves.push(Aabb::new(c - half, c + half));
        }
    }
    let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves);
    for o in &in_view {
        if !visible[o.index] {
            continue;
        }
        let (centre, radius) = spheres[o.index];
        let distance = centre.length();
        let max_toi = distance - radius - config.occlusion_margin as f32;
        // the camera at or inside the object's own sphere (and margin): nothing can be in front
        if max_toi <= 0.0 {
            continue;
        }
        let ray = Ray::new(PVector::ZERO, centre / distance);
        let target = o.index as u32;
        let hit = bvh.cast_ray(&ray, max_toi, |leaf, best| {
            let index = occluders[leaf as usize];
            if index == target {
                return None;
            }
            let (c, r) = spheres[index as usize];
            ray_toi_with_ball(c, r, &ray, true)
                .1
                .filter(|toi| *toi <= best)
        });
        if hit.is_some() {
            visible[o.index] = false;
        }
    }
    visible
}
