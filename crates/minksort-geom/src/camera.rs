//! Pinhole camera model (OpenCV convention: x right, y down, z forward) and rigid poses.

use crate::error::{GeomError, Result};
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};

/// Pinhole intrinsics in pixels. Pixel `(u, v)` is column `u`, row `v`; the centre of pixel
/// `(0, 0)` has coordinates `(0, 0)` (the convention of OpenCV and RealSense).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Validated constructor: focal lengths must be positive and everything finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        for (name, v) in [("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)] {
            if !v.is_finite() {
                return Err(GeomError::invalid(
                    "intrinsics",
                    format!("{name} = {v} is not finite"),
                ));
            }
        }
        if fx <= 0.0 || fy <= 0.0 {
            return Err(GeomError::invalid(
                "intrinsics",
                format!("focal lengths must be positive, got fx = {fx}, fy = {fy}"),
            ));
        }
        Ok(Self { fx, fy, cx, cy })
    }

    /// The camera-frame point seen at pixel `(u, v)` with z-depth `z` (metres along the
    /// optical axis, not along the ray).
    #[inline]
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Pixel coordinates of a camera-frame point in front of the camera.
    #[inline]
    pub fn project(&self, p: &Vector3<f64>) -> (f64, f64) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// The same camera looking at a crop whose top-left pixel is `(left, top)` of the
    /// original image.
    pub fn cropped(&self, left: usize, top: usize) -> Self {
        Self {
            cx: self.cx - left as f64,
            cy: self.cy - top as f64,
            ..*self
        }
    }
}

/// A rigid transform `T_world_camera` (maps camera-frame points into the world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Pose {
    /// The identity pose (camera frame = world frame).
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From a row-major 4x4 homogeneous matrix. The last row must be `0 0 0 1` and the
    /// rotation block orthonormal with determinant +1 (tolerance 1e-4), so that a pose with
    /// a scale or a mirror in it is refused instead of silently distorting every cloud.
    pub fn from_row_major(m: &[f64; 16]) -> Result<Self> {
        if let Some(v) = m.iter().find(|v| !v.is_finite()) {
            return Err(GeomError::invalid(
                "T_world_camera",
                format!("contains {v}"),
            ));
        }
        let mat = Matrix4::from_row_slice(m);
        let last = [mat[(3, 0)], mat[(3, 1)], mat[(3, 2)], mat[(3, 3)]];
        if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-9 {
            return Err(GeomError::invalid(
                "T_world_camera",
                format!("last row must be [0, 0, 0, 1], got {last:?}"),
            ));
        }
        let rotation: Matrix3<f64> = mat.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (rotation.transpose() * rotation - Matrix3::identity())
            .abs()
            .max();
        let det = rotation.determinant();
        if err > 1e-4 || (det - 1.0).abs() > 1e-4 {
            return Err(GeomError::invalid(
                "T_world_camera",
                format!("rotation block is not a proper rotation (|R^T R - I| = {err:.2e}, det = {det:.6})"),
            ));
        }
        let translation = Vector3::new(mat[(0, 3)], mat[(1, 3)], mat[(2, 3)]);
        Ok(Self {
            rotation,
            translation,
        })
    }

    /// Camera-frame point -> world-frame point.
    #[inline]
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// The camera centre in the world frame.
    pub fn camera_centre(&self) -> Point3<f64> {
        Point3::from(self.translation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backproject_inverts_project() {
        let k = Intrinsics::new(600.0, 610.0, 320.0, 240.0).unwrap();
        let p = Vector3::new(0.1, -0.05, 0.7);
        let (u, v) = k.project(&p);
        assert!((k.backproject(u, v, 0.7) - p).norm() < 1e-12);
    }

    /// A crop moves the principal point by its top-left corner and keeps the focal lengths:
    /// a point projects to the same place less the corner.
    #[test]
    fn a_crop_shifts_the_principal_point() {
        let k = Intrinsics::new(600.0, 610.0, 320.0, 240.0).unwrap();
        let c = k.cropped(100, 40);
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (600.0, 610.0, 220.0, 200.0));
        let p = Vector3::new(0.1, -0.05, 0.7);
        let ((u, v), (uc, vc)) = (k.project(&p), c.project(&p));
        assert!((u - 100.0 - uc).abs() < 1e-12 && (v - 40.0 - vc).abs() < 1e-12);
    }

    #[test]
    fn bad_intrinsics_are_refused() {
        assert!(Intrinsics::new(0.0, 1.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(1.0, 1.0, f64::NAN, 0.0).is_err());
    }

    #[test]
    fn pose_validation() {
        let mut m = [
            1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let pose = Pose::from_row_major(&m).unwrap();
        assert_eq!(pose.apply(&Vector3::zeros()), Vector3::new(1.0, 2.0, 3.0));
        m[0] = 2.0; // a scale is not a rigid transform
        assert!(Pose::from_row_major(&m).is_err());
        m[0] = -1.0; // a mirror neither
        assert!(Pose::from_row_major(&m).is_err());
        m[0] = 1.0;
        m[15] = 2.0;
        assert!(Pose::from_row_major(&m).is_err());
        m[15] = f64::INFINITY;
        assert!(Pose::from_row_major(&m).is_err());
    }

    fn rigid(rotation_rows: [[f64; 3]; 3]) -> [f64; 16] {
        let r = rotation_rows;
        [
            r[0][0], r[0][1], r[0][2], 1.0, r[1][0], r[1][1], r[1][2], 2.0, r[2][0], r[2][1],
            r[2][2], 3.0, 0.0, 0.0, 0.0, 1.0,
        ]
    }

    /// Each entry of the last row is checked on its own (a sum of their deviations, not a
    /// product that one zero entry would cancel).
    #[test]
    fn every_entry_of_the_last_row_is_checked() {
        let good = rigid([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        for k in 12..16 {
            let mut m = good;
            m[k] += 1e-3;
            let err = Pose::from_row_major(&m).unwrap_err().to_string();
            assert!(err.contains("last row must be [0, 0, 0, 1]"), "{k}: {err}");
            m[k] = good[k] + 1e-10; // within the 1e-9 tolerance
            assert!(Pose::from_row_major(&m).is_ok(), "{k}");
        }
    }

    /// The last row's tolerance is inclusive too: an entry off by exactly the float 1e-9
    /// passes, the next float fails.
    #[test]
    fn last_row_tolerance_is_inclusive_at_its_bound() {
        let good = rigid([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        for k in 12..15 {
            for (d, ok) in [(1e-9, true), (-1e-9, true), (f64::next_up(1e-9), false)] {
                let mut m = good;
                m[k] = d;
                assert_eq!(Pose::from_row_major(&m).is_ok(), ok, "entry {k} = {d:e}");
            }
        }
    }

    /// The rotation tolerance is inclusive: |R^T R - I| = 1e-4 exactly (a shear whose R^T R
    /// differs from I by exactly the float 1e-4 off the diagonal) passes, the next float fails.
    #[test]
    fn rotation_tolerance_is_inclusive_at_its_bound() {
        for (a, ok) in [(1e-4, true), (f64::next_up(1e-4), false)] {
            let m = rigid([[1.0, 0.0, 0.0], [a, 1.0, 0.0], [0.0, 0.0, 1.0]]);
            assert_eq!(Pose::from_row_major(&m).is_ok(), ok, "shear {a:e}");
        }
    }
}
