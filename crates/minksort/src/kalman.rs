//! The static Kalman filter of the world model: state = the object's 3D centre.
//!
//! Tomatoes do not move (the plant sways a little, which the process noise absorbs), so the
//! motion model is the identity: prediction only grows the covariance, `P += Q` per step
//! (or `P_post + Q dt` over a recording time `dt` since the last update). The
//! measurement is the centre itself (`H = I`), with the detection's own covariance `R`.

use nalgebra::{Matrix3, Vector3};

/// Static prediction: the mean stays, the uncertainty grows by the process noise `Q`.
pub fn predict(cov: &mut Matrix3<f64>, process_noise: &Matrix3<f64>) {
    *cov += process_noise;
}

/// Static prediction over an elapsed (recording) time: `P_post + Q elapsed`, from the
/// covariance `P_post` right after the last update. With `elapsed = 1` it is exactly one
/// [`predict`] of `P_post`.
#[inline]
pub fn predicted(
    cov_post: &Matrix3<f64>,
    process_noise: &Matrix3<f64>,
    elapsed: f64,
) -> Matrix3<f64> {
    cov_post + process_noise * elapsed
}

/// Kalman update with `H = I`, in Joseph form.
///
/// The Joseph form `P' = (I - K) P (I - K)^T + K R K^T` stays symmetric positive
/// semi-definite under rounding, which the textbook `(I - K) P` does not; objects here are
/// updated hundreds of times, so that matters. The result is re-symmetrised for the same
/// reason.
///
/// `P` and `R` are symmetric positive definite (the tracker validates every `R` and starts
/// every `P` from one), so `S = P + R` is too. Should rounding ever make `S` fail its
/// Cholesky factorisation, the state is left unchanged instead of being corrupted.
pub fn update(
    mean: &mut Vector3<f64>,
    cov: &mut Matrix3<f64>,
    measurement: &Vector3<f64>,
    measurement_cov: &Matrix3<f64>,
) {
    let Some(s_inv) = spd_inverse(&(*cov + measurement_cov)) else {
        return;
    };
    let gain = *cov * s_inv;
    let innovation = measurement - *mean;
    *mean += gain * innovation;
    let i_minus_k = Matrix3::identity() - gain;
    let joseph =
        i_minus_k * *cov * i_minus_k.transpose() + gain * measurement_cov * gain.transpose();
    *cov = (joseph + joseph.transpose()) * 0.5;
}

/// Squared Mahalanobis distance `d^T M^-1 d` given the inverse `M^-1` (symmetric).
#[inline]
pub fn squared_mahalanobis(diff: &Vector3<f64>, inverse: &Matrix3<f64>) -> f64 {
    diff.dot(&(inverse * diff))
}

/// Whether a symmetric 3x3 matrix is positive definite (Sylvester: all leading principal
/// minors positive). Only the upper triangle is read.
pub fn is_positive_definite(m: &Matrix3<f64>) -> bool {
    let (a, b, c, d, e, f) = (
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 2)],
    );
    let minor2 = a * d - b * b;
    let det = a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d);
    a > 0.0 && minor2 > 0.0 && det > 0.0
}

/// Inverse of a symmetric positive-definite 3x3 matrix (closed form: adjugate over
/// determinant; exactly symmetric). `None` if it is not positive definite. Only the upper
/// triangle is read.
///
/// Closed form rather than a general factorisation: this runs once per object and per
/// matched pair every step, and 3x3 is small enough for the adjugate to be accurate.
pub fn spd_inverse(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let (a, b, c, d, e, f) = (
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 2)],
    );
    let (ca, cb, cc) = (d * f - e * e, c * e - b * f, b * e - c * d);
    let det = a * ca + b * cb + c * cc;
    if !(a > 0.0 && a * d - b * b > 0.0 && det > 0.0 && det.is_finite()) {
        return None;
    }
    let (cd, ce, cf) = (a * f - c * c, b * c - a * e, a * d - b * b);
    let s = 1.0 / det;
    Some(Matrix3::new(
        ca * s,
        cb * s,
        cc * s,
        cb * s,
        cd * s,
        ce * s,
        cc * s,
        ce * s,
        cf * s,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn update_of_equal_variances_halves_the_variance_and_averages_the_mean() {
        // P = R = 2 I: K = 1/2 I, mean -> midpoint, P' = (1/2)^2 2 + (1/2)^2 2 = 1.
        let mut mean = Vector3::new(0.0, 0.0, 0.0);
        let mut cov = Matrix3::identity() * 2.0;
        update(
            &mut mean,
            &mut cov,
            &Vector3::new(2.0, -4.0, 6.0),
            &(Matrix3::identity() * 2.0),
        );
        assert!((mean - Vector3::new(1.0, -2.0, 3.0)).norm() < 1e-12);
        assert!((cov - Matrix3::identity()).norm() < 1e-12);
    }

    #[test]
    fn update_matches_the_information_form() {
        // Posterior covariance = (P^-1 + R^-1)^-1, mean = P' (P^-1 x + R^-1 z).
        let p = Matrix3::new(0.04, 0.01, 0.0, 0.01, 0.03, 0.005, 0.0, 0.005, 0.02);
        let r = Matrix3::new(0.01, -0.002, 0.001, -0.002, 0.02, 0.0, 0.001, 0.0, 0.015);
        let x = Vector3::new(0.1, 0.2, 0.3);
        let z = Vector3::new(0.15, 0.1, 0.35);
        let (pi, ri) = (p.try_inverse().unwrap(), r.try_inverse().unwrap());
        let post = (pi + ri).try_inverse().unwrap();
        let post_mean = post * (pi * x + ri * z);
        let (mut mean, mut cov) = (x, p);
        update(&mut mean, &mut cov, &z, &r);
        assert!((mean - post_mean).norm() < 1e-12);
        assert!((cov - post).norm() < 1e-12);
        assert_eq!(cov, cov.transpose());
    }

    #[test]
    fn predict_adds_process_noise() {
        let mut cov = Matrix3::identity();
        predict(&mut cov, &(Matrix3::identity() * 1e-3));
        assert!((cov - Matrix3::identity() * 1.001).norm() < 1e-15);
    }

    #[test]
    fn mahalanobis_of_a_diagonal_covariance() {
        let inv = spd_inverse(&Matrix3::from_diagonal(&Vector3::new(1.0, 4.0, 9.0))).unwrap();
        let d = Vector3::new(1.0, 2.0, 3.0);
        assert!((squared_mahalanobis(&d, &inv) - 3.0).abs() < 1e-12);
        assert!(spd_inverse(&Matrix3::zeros()).is_none());
        assert!(!is_positive_definite(&Matrix3::from_diagonal(
            &Vector3::new(1.0, -1.0, 1.0)
        )));
        // indefinite although every diagonal entry is positive
        let indefinite = Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(!is_positive_definite(&indefinite) && spd_inverse(&indefinite).is_none());
        // indefinite with a positive determinant and a positive a * d (eigenvalues 3, -1, -1):
        // only the second leading minor, a d - b^2 = -3, tells
        let two_negative = Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, -1.0);
        assert!(two_negative.determinant() > 0.0);
        assert!(!is_positive_definite(&two_negative) && spd_inverse(&two_negative).is_none());
        // singular, with both leading minors positive: only `det > 0` (strict) refuses it
        // (the third row is the sum of the first two; every product here is exact)
        let singular = Matrix3::<f64>::new(1.0, 0.5, 1.5, 0.5, 1.0, 1.5, 1.5, 1.5, 3.0);
        assert!(singular.determinant().abs() < 1e-15);
        assert!(!is_positive_definite(&singular) && spd_inverse(&singular).is_none());
    }

    /// Sylvester's test against a Cholesky factorisation on a grid of symmetric matrices whose
    /// off-diagonal terms are all non-zero (every term of the determinant counts), away from
    /// the boundary (|det| > 1e-6), positive definite or not.
    #[test]
    fn positive_definite_test_agrees_with_cholesky() {
        let vals = [-0.9, -0.55, -0.2, 0.3, 0.65, 0.95];
        let (mut yes, mut no) = (0, 0);
        for &b in &vals {
            for &c in &vals {
                for &e in &vals {
                    // the last triple: a + d - b^2 > 0 although a d - b^2 < 0, with det > 0
                    // for some c, e (a wrong second minor would pass them)
                    for &(a, d, f) in &[
                        (1.0, 1.0, 1.0),
                        (0.5, 2.0, 1.5),
                        (2.0, 0.3, 0.8),
                        (0.1, 5.0, -1.0),
                    ] {
                        let m = Matrix3::new(a, b, c, b, d, e, c, e, f);
                        if f64::abs(m.determinant()) < 1e-6 {
                            continue;
                        }
                        let want = m.cholesky().is_some();
                        assert_eq!(is_positive_definite(&m), want, "{m}");
                        assert_eq!(spd_inverse(&m).is_some(), want, "{m}");
                        if let Some(inv) = spd_inverse(&m) {
                            assert!((inv * m - Matrix3::identity()).norm() < 1e-9, "{m}");
                        }
                        if want {
                            yes += 1
                        } else {
                            no += 1
                        }
                    }
                }
            }
        }
        assert!(yes > 50 && no > 50, "{yes} positive definite, {no} not");
    }

    #[test]
    fn closed_form_inverse_matches_a_general_inverse() {
        let m = Matrix3::new(0.04, 0.01, -0.003, 0.01, 0.03, 0.005, -0.003, 0.005, 0.02);
        assert!(is_positive_definite(&m));
        let ours = spd_inverse(&m).unwrap();
        let general = m.try_inverse().unwrap();
        assert!((ours - general).norm() < 1e-9 * general.norm());
        assert!((ours * m - Matrix3::identity()).norm() < 1e-12);
    }
}
