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
//!   than `occlusion_margin` before the object's own front. The spheres of the active
//!   objects are the leaves of a parry3d [`Bvh`] that the tracker keeps across steps
//!   (`OccluderIndex`): objects are static, so per step only the few that were updated,
//!   created or deactivated change a leaf (parry's partial update, then one refit), which
//!   costs far less than rebuilding the tree; the rays are cast with parry's best-first
//!   traversal.
//!
//! The BVH and rays are f32 (parry3d's precision) in world coordinates: about 1e-7 m within a
//! few metres of the origin, far below the margins. The decision for an object does not
//! depend on the tree's shape (it is "any sphere hit before the object's front"), so an
//! incrementally updated tree and a fresh one give the same answers.

use std::borrow::Cow;
use std::fmt;

use nalgebra::{Matrix3, Vector3};
use parry3d::bounding_volume::Aabb;
use parry3d::math::Vector as PVector;
use parry3d::partitioning::{Bvh, BvhBuildStrategy, BvhLeafUpdateStatus, BvhWorkspace};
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
///
/// `minksort-geom` has a pinhole `Intrinsics` too, but the tracker crate depends on no other
/// crate of the workspace (it knows nothing of clouds or files: its boundary is the tracker), and this one also
/// carries the image size that the frustum test needs; the bindings fill both from the same
/// dataset dict.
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

/// How far (metres) a leaf box is enlarged beyond its sphere, so that the small moves of an
/// updated object (Kalman updates of a static tomato: millimetres) leave the tree unchanged.
const LEAF_MARGIN: f32 = 0.005;

/// The active objects' spheres as the leaves of a parry3d BVH (leaf key = index of the object
/// in the world model), kept across steps and brought up to date by [`sync`](Self::sync).
///
/// A cache derived from the world model: two trackers with the same objects are equal
/// whatever their indexes hold, so `PartialEq` ignores it.
#[derive(Clone, Default)]
pub(crate) struct OccluderIndex {
    bvh: Bvh,
    workspace: BvhWorkspace,
    /// Per object index: the object's id and its sphere (world centre, radius) as in the
    /// tree, `None` if it has no leaf (inactive).
    slots: Vec<(u64, Option<(PVector, f32)>)>,
    /// Leaf count at the last full (binned) build.
    built_at: usize,
}

impl PartialEq for OccluderIndex {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl fmt::Debug for OccluderIndex {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "OccluderIndex({} leaves)", self.bvh.leaf_count())
    }
}

impl OccluderIndex {
    /// Brings the tree up to date with `objects`: leaves removed for objects that became
    /// inactive, moved for objects whose sphere left its leaf box, added for new objects; one
    /// refit if anything changed. When objects were removed from the world model (max age,
    /// deleted inactive objects) the indices shift and the tree is rebuilt from scratch.
    fn sync(&mut self, objects: &[TrackedObject], config: &VisibilityConfig) {
        let shifted = self.slots.len() > objects.len()
            || self
                .slots
                .iter()
                .zip(objects)
                .any(|(slot, o)| slot.0 != o.id);
        if shifted {
            *self = Self::default();
        }
        let sphere = |o: &TrackedObject| {
            o.active.then(|| {
                let c = PVector::new(o.mean.x as f32, o.mean.y as f32, o.mean.z as f32);
                (c, radius_of(o, config) as f32)
            })
        };
        // removals first: they propagate up the tree, which must still be consistent then
        for (index, (slot, object)) in self.slots.iter_mut().zip(objects).enumerate() {
            if slot.1.is_some() && !object.active {
                self.bvh.remove(index as u32);
                slot.1 = None;
            }
        }
        let mut changed = false;
        for (index, object) in objects.iter().enumerate() {
            if index == self.slots.len() {
                self.slots.push((object.id, None));
            }
            let want = sphere(object);
            let slot = &mut self.slots[index].1;
            if *slot == want {
                continue;
            }
            if let Some((c, r)) = want {
                let half = PVector::splat(r);
                let status = self.bvh.insert_or_update_partially(
                    Aabb::new(c - half, c + half),
                    index as u32,
                    LEAF_MARGIN,
                );
                changed |= status != BvhLeafUpdateStatus::Unchanged;
            }
            *slot = want;
        }
        if changed {
            self.bvh.refit(&mut self.workspace);
            // Leaves inserted one by one make a looser tree than a binned build; rebuild once
            // the tree has grown by a quarter since the last build (amortised: O(log) builds
            // over a growing world model, none in the steady state).
            let n = self.bvh.leaf_count() as usize;
            if 4 * n > 5 * self.built_at.max(2) {
                self.bvh
                    .rebuild(&mut self.workspace, BvhBuildStrategy::Binned);
                self.built_at = n;
            }
        }
    }

    /// Does a sphere other than `target`'s cross the ray within `max_toi`?
    fn blocked(&self, ray: &Ray, max_toi: f32, target: u32) -> bool {
        self.bvh
            .cast_ray(ray, max_toi, |leaf, best| {
                if leaf == target {
                    return None;
                }
                let (c, r) = self.slots[leaf as usize].1?;
                ray_toi_with_ball(c, r, ray, true)
                    .1
                    .filter(|toi| *toi <= best)
            })
            .is_some()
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
/// objects are never expected visible and never hide others. With mode `Off` nothing is
/// expected visible. `index` is synchronised with `objects` first (occlusion mode only).
pub(crate) fn expected_visible(
    objects: &[TrackedObject],
    camera: &Camera<'_>,
    config: &VisibilityConfig,
    index: &mut OccluderIndex,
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

    // Hidden behind another object's sphere? One ray per remaining candidate, from the camera
    // centre to the object's centre, stopping `occlusion_margin` before the object's front.
    index.sync(objects, config);
    let origin = camera.centre;
    let origin32 = PVector::new(origin.x as f32, origin.y as f32, origin.z as f32);
    for o in &in_view {
        if !visible[o.index] {
            continue;
        }
        let object = &objects[o.index];
        let to_centre = object.mean - origin;
        let distance = to_centre.norm();
        let max_toi = distance - radius_of(object, config) - config.occlusion_margin;
        // the camera at or inside the object's own sphere (and margin): nothing can be in front
        if max_toi <= 0.0 {
            continue;
        }
        let dir = to_centre / distance;
        let ray = Ray::new(
            origin32,
            PVector::new(dir.x as f32, dir.y as f32, dir.z as f32),
        );
        if index.blocked(&ray, max_toi as f32, o.index as u32) {
            visible[o.index] = false;
        }
    }
    visible
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrackerConfig;
    use crate::{Detection, Tracker};

    /// The kept tree is rebuilt (binned) once it has grown by more than a quarter since its
    /// last build, and not before: 8 leaves built, 10 (exactly a quarter more) kept, 11 rebuilt.
    #[test]
    fn the_tree_is_rebuilt_once_it_has_grown_by_a_quarter() {
        let config = TrackerConfig {
            visibility: VisibilityConfig::with_mode(VisibilityMode::Occlusion),
            ..Default::default()
        };
        let mut tracker = Tracker::new(config.clone()).unwrap();
        let mut index = OccluderIndex::default();
        let dets = |n: usize| -> Vec<Detection<'static>> {
            (0..n)
                .map(|k| Detection::isotropic([k as f64, 0.0, 2.0], 1e-4))
                .collect()
        };
        for (n, built_at) in [(8, 8), (10, 8), (11, 11)] {
            tracker.step(&dets(n)).unwrap();
            assert_eq!(tracker.objects().len(), n);
            index.sync(tracker.objects(), &config.visibility);
            assert_eq!(index.bvh.leaf_count() as usize, n);
            assert_eq!(index.built_at, built_at, "{n} leaves");
        }
    }

    /// The index a tracker keeps across steps (partial updates, removals, refits, rebuilds
    /// after objects were forgotten) answers exactly as one built afresh, step after step.
    #[test]
    fn incremental_index_answers_as_a_fresh_one() {
        let k = Intrinsics {
            fx: 200.0,
            fy: 200.0,
            cx: 159.5,
            cy: 119.5,
            width: 320,
            height: 240,
        };
        let mut state = 12345u64;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        // dense tomatoes in a 0.4 m box 1 m in front of cameras on a small arc
        let centres: Vec<[f64; 3]> = (0..150)
            .map(|_| {
                [
                    0.4 * uniform() - 0.2,
                    0.4 * uniform() - 0.2,
                    0.8 + 0.4 * uniform(),
                ]
            })
            .collect();
        for (max_age, delete_inactive) in [(None, false), (Some(3), true)] {
            let mut config = TrackerConfig {
                max_age,
                ..Default::default()
            };
            config.visibility = VisibilityConfig {
                delete_inactive,
                ..VisibilityConfig::with_mode(VisibilityMode::Occlusion)
            };
            let mut tracker = Tracker::new(config.clone()).unwrap();
            let mut persistent = OccluderIndex::default();
            let mut hidden_seen = 0;
            for step in 0..40 {
                let angle = 0.3 * ((step as f64) * 0.7).sin();
                let (s, c) = angle.sin_cos();
                // camera at x = -sin, z = 1 - cos (on a unit circle around (0, 0, 1)), looking
                // at (0, 0, 1): rotation about the y axis
                let pose = [
                    [c, 0.0, s, -s],
                    [0.0, 1.0, 0.0, 0.0],
                    [-s, 0.0, c, 1.0 - c],
                    [0.0, 0.0, 0.0, 1.0],
                ];
                let camera = Camera::new(k, pose, None).unwrap();
                let fresh = expected_visible(
                    tracker.objects(),
                    &camera,
                    &config.visibility,
                    &mut OccluderIndex::default(),
                );
                let kept = expected_visible(
                    tracker.objects(),
                    &camera,
                    &config.visibility,
                    &mut persistent,
                );
                assert_eq!(fresh, kept, "step {step}");
                hidden_seen += fresh.iter().filter(|v| !**v).count();
                let mut dets = Vec::new();
                for p in &centres {
                    if uniform() < 0.5 {
                        let n = 0.01 * (uniform() - 0.5);
                        let r = 0.02 + 0.02 * uniform();
                        dets.push(
                            Detection::isotropic([p[0] + n, p[1] - n, p[2] + n], 1e-4)
                                .with_radius(r),
                        );
                    }
                }
                tracker
                    .step_with_camera(&dets, None, Some(&camera))
                    .unwrap();
            }
            assert!(
                hidden_seen > 100,
                "the scene must have occlusions: {hidden_seen}"
            );
        }
    }
}
