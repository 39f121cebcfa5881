//! Detection covariances: how uncertain a sphere-fit centre is, as a 3x3 matrix in the world frame.
//!
//! A single RGB-D view constrains a fruit's centre well across the viewing ray (the visible
//! rim fixes it) and poorly along it (the fit must infer the unseen back half, and depth
//! noise acts along the ray). The view-aligned covariance expresses exactly that.

use crate::error::{GeomError, Result};
use nalgebra::{Matrix3, Vector3};

/// `sigma_across^2 I + (sigma_along^2 - sigma_across^2) d d^T`, with `d` the unit viewing ray
/// from the camera centre to the detection: variance `sigma_along^2` along the ray and
/// `sigma_across^2` in the two directions across it, already expressed in the world frame.
///
/// ```
/// use minksort_geom::view_aligned_covariance;
/// let c = view_aligned_covariance([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 0.02, 0.01).unwrap();
/// assert!((c[2][2] - 0.0004).abs() < 1e-15 && (c[0][0] - 0.0001).abs() < 1e-15);
/// ```
pub fn view_aligned_covariance(
    centre: [f64; 3],
    camera_centre: [f64; 3],
    sigma_along: f64,
    sigma_across: f64,
) -> Result<[[f64; 3]; 3]> {
    for (name, v) in [("sigma_along", sigma_along), ("sigma_across", sigma_across)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(GeomError::invalid(
                "covariance",
                format!("{name} must be finite and > 0, got {v}"),
            ));
        }
    }
    if centre
        .iter()
        .chain(camera_centre.iter())
        .any(|v| !v.is_finite())
    {
        return Err(GeomError::invalid(
            "covariance",
            "centre and camera centre must be finite",
        ));
    }
    let ray = Vector3::from(centre) - Vector3::from(camera_centre);
    let len = ray.norm();
    if len < 1e-9 {
        return Err(GeomError::invalid(
            "covariance",
            "the detection coincides with the camera centre",
        ));
    }
    let d = ray / len;
    let m: Matrix3<f64> = Matrix3::identity() * sigma_across.powi(2)
        + d * d.transpose() * (sigma_along.powi(2) - sigma_across.powi(2));
    Ok([
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_structure_matches_the_ray() {
        let centre = [0.3, -0.2, 0.9];
        let cam = [0.1, 0.1, 0.2];
        let c = view_aligned_covariance(centre, cam, 0.03, 0.005).unwrap();
        let m = Matrix3::from_fn(|i, j| c[i][j]);
        assert!((m - m.transpose()).abs().max() < 1e-18);
        let d = (Vector3::from(centre) - Vector3::from(cam)).normalize();
        assert!((m * d - d * 0.0009).norm() < 1e-15);
        let across = d.cross(&Vector3::x()).normalize();
        assert!((m * across - across * 0.000025).norm() < 1e-15);
    }

    /// A detection 1 nm from the camera centre is still a direction; nearer, it is refused.
    #[test]
    fn the_camera_centre_is_refused_within_one_nanometre() {
        let cam = [0.5, 0.0, 0.0];
        for (dx, ok) in [(1e-9, true), (0.5e-9, false), (0.0, false)] {
            let got = view_aligned_covariance([dx, 0.0, 0.0], [0.0; 3], 0.03, 0.005);
            assert_eq!(got.is_ok(), ok, "{dx:e}: {got:?}");
        }
        // the same away from the origin, where the difference is not exact: only the far
        // side of the bound is checked there
        assert!(view_aligned_covariance([0.5 + 1e-6, 0.0, 0.0], cam, 0.03, 0.005).is_ok());
        assert!(view_aligned_covariance(cam, cam, 0.03, 0.005).is_err());
    }

    #[test]
    fn bad_inputs() {
        assert!(view_aligned_covariance([0.0; 3], [0.0; 3], 0.1, 0.1).is_err());
        assert!(view_aligned_covariance([1.0; 3], [0.0; 3], 0.0, 0.1).is_err());
        assert!(view_aligned_covariance([1.0; 3], [0.0; 3], 0.1, f64::NAN).is_err());
        assert!(view_aligned_covariance([f64::INFINITY, 0.0, 0.0], [0.0; 3], 0.1, 0.1).is_err());
    }
}
