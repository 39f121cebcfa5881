//! Robust sphere fitting: RANSAC over 4-point minimal samples, then geometric least squares.
//!
//! A tomato seen by one RGB-D view is a cap of 10-50 % of a sphere, with sensor noise, mask
//! bleed onto leaves, and the odd flying pixel. The centroid of such a cap lies about
//! `r/2` in front of the true centre, so the centre comes from a sphere fit:
//!
//! 1. **RANSAC** (MSAC scoring, truncated squared residuals) over spheres through 4 random
//!    points, radius restricted to the allowed range; every new best hypothesis is polished
//!    by a least-squares fit on its inliers (local optimisation), which matters on small caps
//!    where 4-point spheres are poorly conditioned.
//! 2. **Refinement**: Levenberg-Marquardt on the geometric residuals `|p - c| - r` of the
//!    inliers, re-selecting inliers until the set is stable. A radius leaving the allowed
//!    range is pinned to the violated bound and only the centre is re-fitted.
//!
//! Refusals are errors, never a nonsense centre: fewer than 4 points, non-finite values,
//! points on a plane or a line, or no sphere in range explaining `min_inlier_ratio` of them.

use crate::error::{GeomError, Result};
use nalgebra::{Matrix3, Matrix4, SymmetricEigen, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Settings of [`fit_sphere`]. The defaults suit tomatoes (radius 15-50 mm) at wrist-camera
/// range with a few millimetres of depth noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereFitOptions {
    /// Allowed radius range in metres.
    pub min_radius: f64,
    pub max_radius: f64,
    /// A point is an inlier when `||p - c| - r|` is at most this (m).
    pub inlier_threshold: f64,
    /// RANSAC stops once `confidence` says an all-inlier sample was drawn, but never before
    /// `min_iterations` nor after `max_iterations` samples.
    pub min_iterations: usize,
    pub max_iterations: usize,
    pub confidence: f64,
    /// The fit is refused when fewer than this fraction of the points are inliers.
    pub min_inlier_ratio: f64,
    /// Hypotheses are scored on a fixed random subset of at most this many points (speed);
    /// the final refinement always uses every point.
    pub max_score_points: usize,
    /// The final least-squares refinement uses at most this many points (an evenly strided
    /// subset); inlier ratio and rmse are still reported over every point.
    pub max_refine_points: usize,
    /// Seed of the sampler: the same seed and points give the same fit, bit for bit.
    pub seed: u64,
    /// Where the points were seen from (the camera centre, same frame as the points). A depth
    /// camera only sees the half of a sphere that faces it, so when this is given, points on
    /// the far hemisphere of a candidate sphere are outliers whatever their residual. That
    /// keeps clutter behind the fruit from being explained by the sphere's unseen back.
    pub viewpoint: Option<[f64; 3]>,
}

impl Default for SphereFitOptions {
    fn default() -> Self {
        Self {
            min_radius: 0.015,
            max_radius: 0.05,
            inlier_threshold: 0.003,
            min_iterations: 32,
            max_iterations: 1000,
            confidence: 0.999,
            min_inlier_ratio: 0.3,
            max_score_points: 600,
            max_refine_points: 2000,
            seed: 0,
            viewpoint: None,
        }
    }
}

impl SphereFitOptions {
    fn radius_in_range(&self, r: f64) -> bool {
        r >= self.min_radius && r <= self.max_radius
    }

    fn validate(&self) -> Result<()> {
        let bad = |why: String| Err(GeomError::invalid("sphere fit options", why));
        if !(self.min_radius.is_finite()
            && self.max_radius.is_finite()
            && self.min_radius > 0.0
            && self.min_radius <= self.max_radius)
        {
            return bad(format!(
                "radius_range must satisfy 0 < min <= max, got ({}, {})",
                self.min_radius, self.max_radius
            ));
        }
        if !(self.inlier_threshold.is_finite() && self.inlier_threshold > 0.0) {
            return bad(format!(
                "inlier_threshold must be > 0, got {}",
                self.inlier_threshold
            ));
        }
        if !(self.min_inlier_ratio > 0.0 && self.min_inlier_ratio <= 1.0) {
            return bad(format!(
                "min_inlier_ratio must be in (0, 1], got {}",
                self.min_inlier_ratio
            ));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return bad(format!(
                "confidence must be in (0, 1), got {}",
                self.confidence
            ));
        }
        if self.max_iterations == 0 || self.min_iterations > self.max_iterations {
            return bad(format!(
                "need 0 < max_iterations and min_iterations <= max_iterations, got {} / {}",
                self.min_iterations, self.max_iterations
            ));
        }
        if let Some(v) = self.viewpoint {
            if v.iter().any(|x| !x.is_finite()) {
                return bad(format!("viewpoint must be finite, got {v:?}"));
            }
        }
        if self.max_refine_points < POINTS_PER_SPHERE {
            return bad(format!(
                "max_refine_points must be >= {POINTS_PER_SPHERE}, got {}",
                self.max_refine_points
            ));
        }
        if self.max_score_points < POINTS_PER_SPHERE {
            return bad(format!(
                "max_score_points must be >= {POINTS_PER_SPHERE}, got {}",
                self.max_score_points
            ));
        }
        Ok(())
    }
}

/// A fitted sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereFit {
    pub centre: [f64; 3],
    pub radius: f64,
    /// Fraction of all points within `inlier_threshold` of the final sphere.
    pub inlier_ratio: f64,
    pub num_inliers: usize,
    /// Root mean square geometric residual over the inliers (m).
    pub rmse: f64,
}

/// A sphere has four parameters (centre and radius), so four points determine one: RANSAC's
/// samples have this many points, and no fit is attempted on fewer inliers.
const POINTS_PER_SPHERE: usize = 4;

/// LM iterations of the local optimisation inside RANSAC (a polish, not a solve) and of the
/// final refinement (Gauss-Newton on spheres converges in a handful; the cap is a safeguard).
const LOCAL_ITERATIONS: usize = 8;
const FINAL_ITERATIONS: usize = 50;

/// Rounds of "select inliers, re-fit" in the final refinement: a cap, not a target (the loop
/// ends as soon as the inlier set stops changing); it bounds the time when the set keeps
/// swapping a few border points between nearly equal fits.
const MAX_RESELECTIONS: usize = 6;

/// An all-inlier sample this likely counts as certain: RANSAC stops (and `ln(1 - p)`, which
/// goes to minus infinity there, is never taken).
const ALL_INLIERS_CERTAIN: f64 = 1.0 - 1e-12;

/// The median absolute residual times this estimates the residuals' standard deviation when
/// they are normal with mean zero: `1 / Phi^-1(3/4)`, the MAD-to-SD factor of a normal
/// distribution. The median is used because clutter among the inliers inflates a plain RMS.
const MAD_TO_SD: f64 = 1.4826;

/// The robust standard deviation needs this many inlier residuals to mean anything; with
/// fewer the threshold is not tightened.
const MIN_RESIDUALS_FOR_SD: usize = 8;

/// The tightened inlier threshold, in robust standard deviations of the inlier residuals:
/// 2.5 SD keeps 98.8 % of normally distributed surface points.
const TIGHT_THRESHOLD_SDS: f64 = 2.5;

/// The tightened threshold never goes below this fraction of `inlier_threshold`: on nearly
/// noise-free points the SD is close to 0, and a threshold that small would keep only the
/// points that happen to lie closest to the current sphere.
const MIN_TIGHT_THRESHOLD_FRACTION: f64 = 0.25;

#[derive(Debug, Clone, Copy)]
struct Sphere {
    c: Vector3<f64>,
    r: f64,
}

/// Which points a sphere explains: those within `threshold` of its surface and, with a
/// viewpoint, on the hemisphere that faces it (a depth camera cannot see the far side).
#[derive(Debug, Clone, Copy)]
struct InlierTest {
    threshold: f64,
    view: Option<Vector3<f64>>,
}

impl InlierTest {
    fn accepts(&self, p: &[f64; 3], s: &Sphere) -> bool {
        residual(p, s).abs() <= self.threshold && faces(p, s, self.view.as_ref())
    }

    /// MSAC cost of `s` over the points `subset` (inliers add their squared residual, every
    /// other point the squared threshold) and its number of inliers.
    fn msac_cost(&self, points: &[[f64; 3]], subset: &[usize], s: &Sphere) -> (f64, usize) {
        let t2 = self.threshold * self.threshold;
        let mut cost = 0.0;
        let mut inl = 0;
        for &i in subset {
            let e = residual(&points[i], s);
            let e2 = e * e;
            if e2 <= t2 && faces(&points[i], s, self.view.as_ref()) {
                cost += e2;
                inl += 1;
            } else {
                cost += t2;
            }
        }
        (cost, inl)
    }
}

/// Fits one sphere to `points` (metres). See the module documentation.
///
/// ```
/// use minksort_geom::{fit_sphere, SphereFitOptions};
/// // points on a 3 cm sphere around (0.1, 0.2, 0.5): a cap seen from -z
/// let mut pts = Vec::new();
/// for i in 0..20 {
///     for j in 0..20 {
///         let (t, p) = (0.05 * i as f64, 0.314 * j as f64);
///         pts.push([0.1 + 0.03 * t.sin() * p.cos(), 0.2 + 0.03 * t.sin() * p.sin(), 0.5 - 0.03 * t.cos()]);
///     }
/// }
/// let fit = fit_sphere(&pts, &SphereFitOptions::default()).unwrap();
/// assert!((fit.centre[2] - 0.5).abs() < 1e-6 && (fit.radius - 0.03).abs() < 1e-6);
/// ```
pub fn fit_sphere(points: &[[f64; 3]], options: &SphereFitOptions) -> Result<SphereFit> {
    options.validate()?;
    check_points(points)?;
    let n = points.len();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let subset = scoring_subset(n, options.max_score_points, &mut rng);
    let test = InlierTest {
        threshold: options.inlier_threshold,
        view: options.viewpoint.map(Vector3::from),
    };
    let Some(hypothesis) = ransac(points, &subset, test, options, &mut rng) else {
        return Err(no_sphere(
            options,
            format!(
                "no {POINTS_PER_SPHERE}-point sample of {n} points gave a sphere in range with \
                 {POINTS_PER_SPHERE} or more inliers"
            ),
        ));
    };
    let s = refine(points, hypothesis, test, options);
    summarise(points, &s, test, options)
}

fn no_sphere(options: &SphereFitOptions, why: String) -> GeomError {
    GeomError::NoSphere {
        min_radius: options.min_radius,
        max_radius: options.max_radius,
        why,
    }
}

/// Enough points, all finite, spanning 3D.
fn check_points(points: &[[f64; 3]]) -> Result<()> {
    let n = points.len();
    if n < POINTS_PER_SPHERE {
        return Err(GeomError::TooFewPoints(n));
    }
    if let Some((i, p)) = points
        .iter()
        .enumerate()
        .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
    {
        return Err(GeomError::invalid(
            "points",
            format!("point {i} is not finite: {p:?}"),
        ));
    }
    check_spread(points)
}

/// The indices hypotheses are scored on: all `n` points, or, when there are more than
/// `max_points`, the first `max_points` of a seeded partial Fisher-Yates shuffle.
fn scoring_subset(n: usize, max_points: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    if n > max_points {
        let mut idx: Vec<usize> = (0..n).collect();
        for k in 0..max_points {
            let j = rng.random_range(k..n);
            idx.swap(k, j);
        }
        idx.truncate(max_points);
        idx
    } else {
        (0..n).collect()
    }
}

/// Step 1 of the module documentation: the best hypothesis by MSAC cost over `subset`, each
/// new best polished by least squares on its inliers. `None` if no sample gave a sphere in
/// range with enough inliers.
fn ransac(
    points: &[[f64; 3]],
    subset: &[usize],
    test: InlierTest,
    options: &SphereFitOptions,
    rng: &mut ChaCha8Rng,
) -> Option<Sphere> {
    let m = subset.len();
    let mut best: Option<(Sphere, f64, usize)> = None;
    let mut needed = options.max_iterations;
    let mut iter = 0;
    while iter
        < needed
            .max(options.min_iterations)
            .min(options.max_iterations)
    {
        iter += 1;
        let pick = draw_sample(subset, rng);
        let Some(s) = sphere_through(&pick.map(|i| points[i])) else {
            continue;
        };
        if !options.radius_in_range(s.r) {
            continue;
        }
        let (cost, inl) = test.msac_cost(points, subset, &s);
        if inl < POINTS_PER_SPHERE || best.as_ref().is_some_and(|b| cost >= b.1) {
            continue;
        }
        // local optimisation: least squares on this hypothesis' inliers
        let mut cand = (s, cost, inl);
        let inliers: Vec<usize> = subset
            .iter()
            .copied()
            .filter(|&i| test.accepts(&points[i], &s))
            .collect();
        if let Some(r) = refine_in_range(points, &inliers, s, options, LOCAL_ITERATIONS) {
            let (c2, i2) = test.msac_cost(points, subset, &r);
            if c2 < cost {
                cand = (r, c2, i2);
            }
        }
        let w = cand.2 as f64 / m as f64;
        best = Some(cand);
        needed = samples_needed(w, options);
    }
    best.map(|(s, _, _)| s)
}

/// `POINTS_PER_SPHERE` distinct indices drawn uniformly from `subset`.
fn draw_sample(subset: &[usize], rng: &mut ChaCha8Rng) -> [usize; POINTS_PER_SPHERE] {
    let mut pick = [0usize; POINTS_PER_SPHERE];
    for k in 0..POINTS_PER_SPHERE {
        loop {
            let j = subset[rng.random_range(0..subset.len())];
            if !pick[..k].contains(&j) {
                pick[k] = j;
                break;
            }
        }
    }
    pick
}

/// RANSAC's stopping rule: the number of samples after which, with probability
/// `options.confidence`, at least one was all inliers, given the inlier fraction `w` of the
/// best hypothesis so far.
fn samples_needed(w: f64, options: &SphereFitOptions) -> usize {
    let p_good = w.powi(POINTS_PER_SPHERE as i32);
    if p_good >= ALL_INLIERS_CERTAIN {
        0
    } else {
        let k = (1.0 - options.confidence).ln() / (1.0 - p_good).ln();
        if k.is_finite() {
            k.ceil() as usize
        } else {
            options.max_iterations
        }
    }
}

/// Step 2 of the module documentation: least squares on all points (or an evenly strided
/// subset of `max_refine_points`), re-selecting inliers until stable; then once more with the
/// threshold tightened to the inliers' actual spread. When the sensor is less noisy than the
/// threshold assumes, clutter that happens to graze the sphere's shell is what the wide
/// threshold lets in, and what biases the centre.
fn refine(
    points: &[[f64; 3]],
    start: Sphere,
    test: InlierTest,
    options: &SphereFitOptions,
) -> Sphere {
    let refine_set = refinement_subset(points.len(), options.max_refine_points);
    let mut s = reselect_and_fit(points, &refine_set, start, test, options);
    let abs_res: Vec<f64> = refine_set
        .iter()
        .copied()
        .filter(|&i| test.accepts(&points[i], &s))
        .map(|i| residual(&points[i], &s).abs())
        .collect();
    if let Some(tight) = tightened_threshold(abs_res, test.threshold) {
        let tight_test = InlierTest {
            threshold: tight,
            ..test
        };
        s = reselect_and_fit(points, &refine_set, s, tight_test, options);
    }
    s
}

/// All `n` indices, or `max_points` of them evenly strided.
fn refinement_subset(n: usize, max_points: usize) -> Vec<usize> {
    if n > max_points {
        (0..max_points).map(|k| k * n / max_points).collect()
    } else {
        (0..n).collect()
    }
}

/// Alternates inlier selection over `refine_set` and a least-squares fit on the inliers, until
/// the set stops changing, gets too small, or `MAX_RESELECTIONS` rounds have run.
fn reselect_and_fit(
    points: &[[f64; 3]],
    refine_set: &[usize],
    mut s: Sphere,
    test: InlierTest,
    options: &SphereFitOptions,
) -> Sphere {
    let mut inliers: Vec<usize> = Vec::new();
    for _ in 0..MAX_RESELECTIONS {
        let next: Vec<usize> = refine_set
            .iter()
            .copied()
            .filter(|&i| test.accepts(&points[i], &s))
            .collect();
        if next.len() < POINTS_PER_SPHERE || next == inliers {
            break;
        }
        inliers = next;
        match refine_in_range(points, &inliers, s, options, FINAL_ITERATIONS) {
            Some(r) => s = r,
            None => break,
        }
    }
    s
}

/// `TIGHT_THRESHOLD_SDS` robust standard deviations of the inliers' absolute residuals
/// `abs_res`, kept within `[MIN_TIGHT_THRESHOLD_FRACTION * threshold, threshold]`; `None` when
/// there are too few residuals or the result would not be tighter than `threshold`.
fn tightened_threshold(mut abs_res: Vec<f64>, threshold: f64) -> Option<f64> {
    if abs_res.len() < MIN_RESIDUALS_FOR_SD {
        return None;
    }
    abs_res.sort_by(|a, b| a.total_cmp(b));
    let sd = MAD_TO_SD * abs_res[abs_res.len() / 2];
    let tight =
        (TIGHT_THRESHOLD_SDS * sd).clamp(MIN_TIGHT_THRESHOLD_FRACTION * threshold, threshold);
    (tight < threshold).then_some(tight)
}

/// The fit of the refined sphere `s` over every point, or the refusal when it explains too
/// few of them (or the refinement diverged).
fn summarise(
    points: &[[f64; 3]],
    s: &Sphere,
    test: InlierTest,
    options: &SphereFitOptions,
) -> Result<SphereFit> {
    let n = points.len();
    let inliers: Vec<usize> = (0..n).filter(|&i| test.accepts(&points[i], s)).collect();
    let ratio = inliers.len() as f64 / n as f64;
    if inliers.len() < POINTS_PER_SPHERE || ratio < options.min_inlier_ratio {
        return Err(no_sphere(
            options,
            format!(
                "best sphere (radius {:.4} m) explains only {} of {} points ({:.0} % < {:.0} %)",
                s.r,
                inliers.len(),
                n,
                100.0 * ratio,
                100.0 * options.min_inlier_ratio
            ),
        ));
    }
    if !(s.c.iter().all(|v| v.is_finite()) && s.r.is_finite()) {
        return Err(no_sphere(options, "refinement diverged".into()));
    }
    let sse: f64 = inliers
        .iter()
        .map(|&i| residual(&points[i], s).powi(2))
        .sum();
    Ok(SphereFit {
        centre: [s.c.x, s.c.y, s.c.z],
        radius: s.r,
        inlier_ratio: ratio,
        num_inliers: inliers.len(),
        rmse: (sse / inliers.len() as f64).sqrt(),
    })
}

/// Fits many clouds in parallel (rayon). Cloud `i` is fitted with seed `options.seed + i`
/// (wrapping), so the result of each does not depend on the thread schedule.
pub fn fit_spheres<P: AsRef<[[f64; 3]]> + Sync>(
    clouds: &[P],
    options: &SphereFitOptions,
) -> Vec<Result<SphereFit>> {
    clouds
        .par_iter()
        .enumerate()
        .map(|(i, c)| {
            let o = SphereFitOptions {
                seed: options.seed.wrapping_add(i as u64),
                ..*options
            };
            fit_sphere(c.as_ref(), &o)
        })
        .collect()
}

/// Whether `p` lies on the hemisphere of `s` that faces the viewpoint (always true without one).
#[inline]
fn faces(p: &[f64; 3], s: &Sphere, view: Option<&Vector3<f64>>) -> bool {
    match view {
        None => true,
        Some(v) => (Vector3::from(*p) - s.c).dot(&(v - s.c)) > 0.0,
    }
}

#[inline]
fn residual(p: &[f64; 3], s: &Sphere) -> f64 {
    let d = Vector3::new(p[0] - s.c.x, p[1] - s.c.y, p[2] - s.c.z);
    d.norm() - s.r
}

/// Point sets whose largest spread (standard deviation along a principal axis, m) is at most
/// this all sit on one point, to far below any sensor's resolution.
const MIN_SPREAD: f64 = 1e-9;

/// Point sets whose second (third) largest spread is at most this fraction of the largest lie
/// on a line (a plane) to rounding precision, where no sphere is determined. Real caps are far
/// from it: a cap of 10 % of a sphere has a depth/width ratio of about 0.17.
const MIN_SPREAD_RATIO: f64 = 1e-6;

/// Refuses point sets that do not span 3D (see [`MIN_SPREAD`] and [`MIN_SPREAD_RATIO`]).
fn check_spread(points: &[[f64; 3]]) -> Result<()> {
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(Vector3::zeros(), |a, p| a + Vector3::from(*p))
        / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = Vector3::from(*p) - mean;
        cov += d * d.transpose();
    }
    cov /= n;
    let eig = SymmetricEigen::new(cov).eigenvalues;
    let mut ev = [eig[0].max(0.0), eig[1].max(0.0), eig[2].max(0.0)];
    ev.sort_by(|a, b| b.total_cmp(a));
    let (l1, l2, l3) = (ev[0].sqrt(), ev[1].sqrt(), ev[2].sqrt());
    if l1 <= MIN_SPREAD {
        return Err(GeomError::Degenerate("all points coincide".into()));
    }
    if l2 <= MIN_SPREAD_RATIO * l1 {
        return Err(GeomError::Degenerate(format!(
            "points are collinear (spreads {l1:.3e}, {l2:.3e}, {l3:.3e} m)"
        )));
    }
    if l3 <= MIN_SPREAD_RATIO * l1 {
        return Err(GeomError::Degenerate(format!(
            "points are coplanar (spreads {l1:.3e}, {l2:.3e}, {l3:.3e} m)"
        )));
    }
    Ok(())
}

/// `|det Q| / (|q_1| |q_2| |q_3|)` for a sample's edge vectors `q_i = p_i - p_0`: the volume of
/// the parallelepiped they span relative to that of a box with the same edge lengths (1 for
/// orthogonal edges, 0 for coplanar points). Samples at or below this are treated as coplanar:
/// the sphere through them is ill-conditioned (its centre runs off along the plane's normal).
const MIN_SAMPLE_VOLUME_RATIO: f64 = 1e-9;

/// The sphere through four points, or `None` when they are (nearly) coplanar.
fn sphere_through(p: &[[f64; 3]; POINTS_PER_SPHERE]) -> Option<Sphere> {
    let p0 = Vector3::from(p[0]);
    let q: [Vector3<f64>; 3] = [
        Vector3::from(p[1]) - p0,
        Vector3::from(p[2]) - p0,
        Vector3::from(p[3]) - p0,
    ];
    // 2 q_i . c' = |q_i|^2, c = c' + p0
    let a = Matrix3::from_rows(&[
        q[0].transpose() * 2.0,
        q[1].transpose() * 2.0,
        q[2].transpose() * 2.0,
    ]);
    let scale = q[0].norm() * q[1].norm() * q[2].norm();
    let det = a.determinant();
    // the system matrix is 2 Q, so its determinant is 8 det Q
    if scale <= 0.0 || det.abs() <= MIN_SAMPLE_VOLUME_RATIO * 8.0 * scale {
        return None;
    }
    let b = Vector3::new(
        q[0].norm_squared(),
        q[1].norm_squared(),
        q[2].norm_squared(),
    );
    let c = a.lu().solve(&b)?;
    let s = Sphere {
        c: c + p0,
        r: c.norm(),
    };
    (s.r.is_finite() && s.c.iter().all(|v| v.is_finite())).then_some(s)
}

/// Least squares on `idx`, keeping the radius inside the allowed range.
fn refine_in_range(
    points: &[[f64; 3]],
    idx: &[usize],
    start: Sphere,
    o: &SphereFitOptions,
    iters: usize,
) -> Option<Sphere> {
    let s = levenberg_marquardt(points, idx, start, None, iters)?;
    if s.r < o.min_radius {
        levenberg_marquardt(
            points,
            idx,
            Sphere {
                r: o.min_radius,
                ..s
            },
            Some(o.min_radius),
            iters,
        )
    } else if s.r > o.max_radius {
        levenberg_marquardt(
            points,
            idx,
            Sphere {
                r: o.max_radius,
                ..s
            },
            Some(o.max_radius),
            iters,
        )
    } else {
        Some(s)
    }
}

/// Levenberg-Marquardt damping at the start, and how many times one iteration may raise it
/// (x10 each) looking for a step that lowers the cost before giving up.
const LM_INITIAL_DAMPING: f64 = 1e-3;
const LM_DAMPING_TRIES: usize = 10;

/// LM stops when a step moves the sphere less than this (m; 0.1 nm, far below any sensor's
/// resolution) or lowers the cost by less than [`LM_MIN_RELATIVE_DECREASE`] of itself.
const LM_MIN_STEP: f64 = 1e-10;
const LM_MIN_RELATIVE_DECREASE: f64 = 1e-12;

/// Levenberg-Marquardt on `sum (|p - c| - r)^2`; with `fixed_radius` only the centre moves.
fn levenberg_marquardt(
    points: &[[f64; 3]],
    idx: &[usize],
    start: Sphere,
    fixed_radius: Option<f64>,
    max_iter: usize,
) -> Option<Sphere> {
    if idx.len() < POINTS_PER_SPHERE {
        return None;
    }
    let cost = |s: &Sphere| {
        idx.iter()
            .map(|&i| residual(&points[i], s).powi(2))
            .sum::<f64>()
    };
    let mut s = Sphere {
        r: fixed_radius.unwrap_or(start.r),
        ..start
    };
    let mut f = cost(&s);
    let mut lambda = LM_INITIAL_DAMPING;
    for _ in 0..max_iter {
        // normal equations J^T J and J^T e (4 parameters; the 4th is unused when r is fixed)
        let mut jtj = Matrix4::<f64>::zeros();
        let mut jte = Vector4::<f64>::zeros();
        for &i in idx {
            let d = Vector3::new(
                points[i][0] - s.c.x,
                points[i][1] - s.c.y,
                points[i][2] - s.c.z,
            );
            let dn = d.norm();
            // a point at the centre gives no gradient direction
            if dn < 1e-12 {
                continue;
            }
            let g = -d / dn;
            let j = Vector4::new(
                g.x,
                g.y,
                g.z,
                if fixed_radius.is_some() { 0.0 } else { -1.0 },
            );
            let e = dn - s.r;
            jtj += j * j.transpose();
            jte += j * e;
        }
        if fixed_radius.is_some() {
            jtj[(3, 3)] = 1.0;
        }
        let mut improved = false;
        for _ in 0..LM_DAMPING_TRIES {
            // Marquardt's scaling: each parameter damped in proportion to its curvature
            // (floored, so that a zero diagonal entry is damped too)
            let mut a = jtj;
            for k in 0..4 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let step = a.cholesky()?.solve(&(-jte));
            let cand = Sphere {
                c: s.c + Vector3::new(step[0], step[1], step[2]),
                r: fixed_radius.unwrap_or(s.r + step[3]),
            };
            let fc = cost(&cand);
            if fc.is_finite() && fc <= f {
                let small = step.norm() < LM_MIN_STEP;
                let rel = (f - fc) <= LM_MIN_RELATIVE_DECREASE * f.max(1e-300);
                s = cand;
                f = fc;
                // accepted: less damping (towards Gauss-Newton), never none
                lambda = (lambda * 0.1).max(1e-12);
                improved = true;
                if small || rel {
                    return Some(s);
                }
                break;
            }
            // rejected: more damping (a shorter step, towards gradient descent)
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (s.r > 0.0).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform points on the cap of `coverage` of a sphere's area, facing -z, plus Gaussian
    /// noise and uniform outliers in the cap's surrounding box.
    pub(crate) fn partial_sphere(
        centre: [f64; 3],
        r: f64,
        coverage: f64,
        n: usize,
        noise: f64,
        outlier_frac: f64,
        seed: u64,
    ) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cos_max = 1.0 - 2.0 * coverage; // area fraction (1 - cos)/2
        let n_out = (n as f64 * outlier_frac).round() as usize;
        let mut pts = Vec::with_capacity(n);
        let gauss = |rng: &mut ChaCha8Rng| {
            let u1: f64 = rng.random_range(1e-12..1.0);
            let u2: f64 = rng.random_range(0.0..1.0);
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        for _ in 0..n - n_out {
            let ct: f64 = rng.random_range(cos_max..1.0);
            let st = (1.0 - ct * ct).sqrt();
            let ph: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let rr = r + noise * gauss(&mut rng);
            pts.push([
                centre[0] + rr * st * ph.cos(),
                centre[1] + rr * st * ph.sin(),
                centre[2] - rr * ct,
            ]);
        }
        let st_max = (1.0 - cos_max * cos_max).max(0.0).sqrt();
        let half = if cos_max < 0.0 { r } else { r * st_max };
        for _ in 0..n_out {
            pts.push([
                centre[0] + rng.random_range(-half - r..half + r),
                centre[1] + rng.random_range(-half - r..half + r),
                centre[2] - r + rng.random_range(-r..2.0 * r),
            ]);
        }
        pts
    }

    fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    #[test]
    fn exact_sphere_through_four_points() {
        let c = [0.1, -0.2, 0.7];
        let r = 0.03;
        let p = [
            [c[0] + r, c[1], c[2]],
            [c[0], c[1] + r, c[2]],
            [c[0], c[1], c[2] - r],
            [c[0] - r * 0.6, c[1], c[2] - r * 0.8],
        ];
        let s = sphere_through(&p).unwrap();
        assert!((s.c - Vector3::from(c)).norm() < 1e-12 && (s.r - r).abs() < 1e-12);
        let flat = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
        ];
        assert!(sphere_through(&flat).is_none());
    }

    #[test]
    fn partial_caps_with_noise_and_outliers() {
        // the acceptance case: 20 % coverage, 1 mm noise, 30 % outliers -> < 10 % of r.
        // 600 points on 3-4.5 cm fruit; 1500 on 2 cm fruit (1 mm noise is 5 % of its radius,
        // and a 2 cm tomato at wrist-camera range covers well over 1500 pixels).
        let c = [0.3, -0.1, 0.6];
        let camera = [0.3, -0.1, 0.1];
        for (r, n, viewpoints) in [
            (0.02, 1500, vec![Some(camera)]),
            (0.03, 600, vec![None, Some(camera)]),
            (0.045, 600, vec![None, Some(camera)]),
        ] {
            for viewpoint in viewpoints {
                let mut errs = Vec::new();
                for seed in 0..20 {
                    let pts = partial_sphere(c, r, 0.2, n, 0.001, 0.3, seed);
                    let fit = fit_sphere(
                        &pts,
                        &SphereFitOptions {
                            seed,
                            viewpoint,
                            ..Default::default()
                        },
                    )
                    .unwrap();
                    let err = dist(fit.centre, c);
                    assert!(
                        err < 0.1 * r,
                        "seed {seed} r {r} view {viewpoint:?}: centre error {err}"
                    );
                    assert!((fit.radius - r).abs() < 0.1 * r);
                    assert!(
                        fit.inlier_ratio > 0.55 && fit.inlier_ratio < 0.8,
                        "{}",
                        fit.inlier_ratio
                    );
                    assert!(fit.rmse < 0.002);
                    errs.push(err / r);
                }
                errs.sort_by(|a, b| a.total_cmp(b));
                assert!(errs[10] < 0.05, "median error {} of r = {r}", errs[10]);
            }
        }
    }

    #[test]
    fn viewpoint_rejects_clutter_behind_the_fruit() {
        // a cap plus a second cap of a sphere behind it seen through the gap: the far side
        // of a sphere cannot be seen, so with the viewpoint those points are never inliers
        let c = [0.0, 0.0, 0.5];
        let mut pts = partial_sphere(c, 0.03, 0.25, 400, 0.0005, 0.0, 1);
        // points on the back hemisphere of the true sphere (invisible from z = 0)
        let back = partial_sphere([0.0, 0.0, 0.5], 0.03, 0.25, 200, 0.0005, 0.0, 2);
        pts.extend(back.iter().map(|p| [p[0], p[1], 1.0 - p[2]]));
        let with = fit_sphere(
            &pts,
            &SphereFitOptions {
                viewpoint: Some([0.0, 0.0, 0.0]),
                ..Default::default()
            },
        )
        .unwrap();
        let without = fit_sphere(&pts, &SphereFitOptions::default()).unwrap();
        assert!(dist(with.centre, c) < 0.001);
        assert!(
            (with.inlier_ratio - 400.0 / 600.0).abs() < 0.02,
            "{}",
            with.inlier_ratio
        );
        assert!(
            without.inlier_ratio > 0.95,
            "without a viewpoint the back points are explained"
        );
    }

    #[test]
    fn small_and_large_caps() {
        for (cov, tol) in [(0.1, 0.15), (0.3, 0.05), (0.5, 0.03)] {
            let r = 0.03;
            let pts = partial_sphere([0.0, 0.0, 0.5], r, cov, 800, 0.0005, 0.1, 7);
            let fit = fit_sphere(&pts, &SphereFitOptions::default()).unwrap();
            assert!(
                dist(fit.centre, [0.0, 0.0, 0.5]) < tol * r,
                "coverage {cov}: {:?}",
                fit
            );
        }
    }

    #[test]
    fn noise_free_cap_is_exact_and_centroid_is_not() {
        let pts = partial_sphere([0.0, 0.0, 0.5], 0.03, 0.3, 500, 0.0, 0.0, 1);
        let fit = fit_sphere(&pts, &SphereFitOptions::default()).unwrap();
        assert!(dist(fit.centre, [0.0, 0.0, 0.5]) < 1e-9);
        let n = pts.len() as f64;
        let centroid = pts.iter().fold([0.0; 3], |a, p| {
            [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
        });
        assert!(dist(centroid, [0.0, 0.0, 0.5]) > 0.02);
    }

    #[test]
    fn same_seed_same_fit_and_batch_matches_single() {
        let clouds: Vec<Vec<[f64; 3]>> = (0..6)
            .map(|s| partial_sphere([0.0, 0.1 * s as f64, 0.5], 0.03, 0.2, 1500, 0.001, 0.3, s))
            .collect();
        let o = SphereFitOptions {
            seed: 11,
            ..Default::default()
        };
        let batch = fit_spheres(&clouds, &o);
        for (i, c) in clouds.iter().enumerate() {
            let single = fit_sphere(
                c,
                &SphereFitOptions {
                    seed: 11 + i as u64,
                    ..o
                },
            )
            .unwrap();
            assert_eq!(batch[i].as_ref().unwrap(), &single);
            assert_eq!(
                fit_sphere(
                    c,
                    &SphereFitOptions {
                        seed: 11 + i as u64,
                        ..o
                    }
                )
                .unwrap(),
                single
            );
        }
    }

    #[test]
    fn radius_is_kept_in_range() {
        // a 6 cm sphere with a 1.5-5 cm range: pinned to 5 cm or refused, never 6 cm
        let pts = partial_sphere([0.0, 0.0, 0.5], 0.06, 0.3, 400, 0.0, 0.0, 3);
        match fit_sphere(&pts, &SphereFitOptions::default()) {
            Ok(f) => assert!(f.radius <= 0.05 + 1e-12),
            Err(e) => assert!(matches!(e, GeomError::NoSphere { .. }), "{e}"),
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let o = SphereFitOptions::default();
        assert_eq!(
            fit_sphere(&[[0.0; 3]; 3], &o),
            Err(GeomError::TooFewPoints(3))
        );
        assert_eq!(fit_sphere(&[], &o), Err(GeomError::TooFewPoints(0)));
        let mut pts = partial_sphere([0.0, 0.0, 0.5], 0.03, 0.3, 100, 0.0, 0.0, 1);
        pts[5][1] = f64::NAN;
        assert!(matches!(
            fit_sphere(&pts, &o),
            Err(GeomError::InvalidInput { .. })
        ));
        pts[5][1] = f64::INFINITY;
        assert!(matches!(
            fit_sphere(&pts, &o),
            Err(GeomError::InvalidInput { .. })
        ));
        // coplanar and collinear
        let plane: Vec<[f64; 3]> = (0..100)
            .map(|i| [0.001 * (i % 10) as f64, 0.001 * (i / 10) as f64, 0.5])
            .collect();
        assert!(matches!(
            fit_sphere(&plane, &o),
            Err(GeomError::Degenerate(_))
        ));
        let tilted: Vec<[f64; 3]> = plane
            .iter()
            .map(|p| [p[0], p[1], 0.5 + 0.3 * p[0] - 0.7 * p[1]])
            .collect();
        assert!(matches!(
            fit_sphere(&tilted, &o),
            Err(GeomError::Degenerate(_))
        ));
        let line: Vec<[f64; 3]> = (0..50)
            .map(|i| [0.001 * i as f64, 0.002 * i as f64, 0.5])
            .collect();
        assert!(matches!(
            fit_sphere(&line, &o),
            Err(GeomError::Degenerate(_))
        ));
        assert!(matches!(
            fit_sphere(&[[1.0, 2.0, 3.0]; 10], &o),
            Err(GeomError::Degenerate(_))
        ));
        // a 20 cm sphere: nothing in range explains it
        let big = partial_sphere([0.0, 0.0, 0.5], 0.2, 0.4, 500, 0.0, 0.0, 2);
        assert!(matches!(
            fit_sphere(&big, &o),
            Err(GeomError::NoSphere { .. })
        ));
        // uniform noise in a box: no sphere
        let noise = partial_sphere([0.0, 0.0, 0.5], 0.03, 0.2, 300, 0.0, 1.0, 4);
        assert!(matches!(
            fit_sphere(&noise, &o),
            Err(GeomError::NoSphere { .. })
        ));
        // bad options
        for bad in [
            SphereFitOptions {
                min_radius: 0.05,
                max_radius: 0.01,
                ..o
            },
            SphereFitOptions {
                min_radius: -1.0,
                ..o
            },
            SphereFitOptions {
                inlier_threshold: 0.0,
                ..o
            },
            SphereFitOptions {
                min_inlier_ratio: 1.5,
                ..o
            },
            SphereFitOptions {
                max_iterations: 0,
                ..o
            },
        ] {
            assert!(matches!(
                fit_sphere(&pts[..4], &bad),
                Err(GeomError::InvalidInput { .. })
            ));
        }
    }

    /// Validators at their bounds: each limit accepted exactly at it (where inclusive) and
    /// refused just past it.
    #[test]
    fn options_are_validated_at_their_bounds() {
        let pts = partial_sphere([0.0, 0.0, 0.5], 0.03, 0.3, 200, 0.0, 0.0, 1);
        let check = |o: SphereFitOptions, ok: bool, what: &str| {
            let got = fit_sphere(&pts, &o);
            if ok {
                assert!(got.is_ok(), "{what}: {got:?}");
            } else {
                assert!(
                    matches!(got, Err(GeomError::InvalidInput { .. })),
                    "{what}: {got:?}"
                );
            }
        };
        let d = SphereFitOptions::default();
        for (confidence, ok) in [
            (0.0, false),
            (f64::MIN_POSITIVE, true),
            (1.0 - f64::EPSILON, true),
            (1.0, false),
        ] {
            check(
                SphereFitOptions { confidence, ..d },
                ok,
                &format!("confidence {confidence}"),
            );
        }
        for (min_inlier_ratio, ok) in [(0.0, false), (f64::MIN_POSITIVE, true), (1.0, false)] {
            // (a ratio of 1 is valid but this cap's fit is refused at it only if a point
            // misses; noise-free, every point is an inlier)
            let ok = ok || min_inlier_ratio == 1.0;
            check(
                SphereFitOptions {
                    min_inlier_ratio,
                    ..d
                },
                ok,
                &format!("min_inlier_ratio {min_inlier_ratio}"),
            );
        }
        check(
            SphereFitOptions {
                min_inlier_ratio: f64::next_up(1.0),
                ..d
            },
            false,
            "min_inlier_ratio > 1",
        );
        for n in [POINTS_PER_SPHERE - 1, POINTS_PER_SPHERE] {
            let ok = n == POINTS_PER_SPHERE;
            check(
                SphereFitOptions {
                    max_refine_points: n,
                    ..d
                },
                ok,
                &format!("max_refine_points {n}"),
            );
            check(
                SphereFitOptions {
                    max_score_points: n,
                    ..d
                },
                ok,
                &format!("max_score_points {n}"),
            );
        }
    }

    /// The radius range, inlier threshold, iteration counts and viewpoint at their bounds, each
    /// condition on its own (the validator itself, so that no fit outcome can hide a bound).
    #[test]
    fn radius_threshold_iterations_and_viewpoint_are_validated_at_their_bounds() {
        let d = SphereFitOptions::default();
        let radii = |min_radius: f64, max_radius: f64| SphereFitOptions {
            min_radius,
            max_radius,
            ..d
        };
        let iterations = |min_iterations: usize, max_iterations: usize| SphereFitOptions {
            min_iterations,
            max_iterations,
            ..d
        };
        let threshold = |inlier_threshold: f64| SphereFitOptions {
            inlier_threshold,
            ..d
        };
        let viewpoint = |v: [f64; 3]| SphereFitOptions {
            viewpoint: Some(v),
            ..d
        };
        for (o, ok) in [
            (radii(0.0, 0.05), false),
            (radii(-0.01, 0.05), false),
            (radii(f64::MIN_POSITIVE, 0.05), true),
            (radii(0.03, 0.03), true),
            (radii(f64::next_up(0.03), 0.03), false),
            (radii(f64::NAN, 0.05), false),
            (radii(0.015, f64::NAN), false),
            (radii(0.015, f64::INFINITY), false),
            (threshold(0.0), false),
            (threshold(f64::MIN_POSITIVE), true),
            (threshold(f64::INFINITY), false),
            (threshold(f64::NAN), false),
            (iterations(0, 0), false),
            (iterations(0, 1), true),
            (iterations(5, 5), true),
            (iterations(6, 5), false),
            (viewpoint([0.0, 0.0, 0.0]), true),
            (viewpoint([0.0, f64::NAN, 0.0]), false),
            (viewpoint([0.0, 0.0, f64::INFINITY]), false),
        ] {
            let got = o.validate();
            assert_eq!(got.is_ok(), ok, "{o:?}: {got:?}");
        }
    }

    /// Hypotheses are scored on `max_points` distinct indices when there are more points,
    /// on all of them otherwise.
    #[test]
    fn scoring_subset_is_capped_at_max_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let sub = scoring_subset(10, 4, &mut rng);
        assert_eq!(sub.len(), 4);
        let mut sorted = sub.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 4);
        assert!(sub.iter().all(|&i| i < 10));
        assert_eq!(scoring_subset(4, 4, &mut rng), vec![0, 1, 2, 3]);
        assert_eq!(scoring_subset(3, 4, &mut rng), vec![0, 1, 2]);
    }

    /// RANSAC's stopping rule, hand-computed: ln(1 - 0.999) / ln(1 - w^4), rounded up.
    #[test]
    fn samples_needed_is_the_stopping_rule() {
        let o = SphereFitOptions::default();
        assert_eq!(samples_needed(0.5, &o), 108); // 107.03
                                                  // all inliers, or within rounding of it: certain, no further sample
        assert_eq!(samples_needed(1.0, &o), 0);
        assert_eq!(samples_needed(1.0 - 1e-14, &o), 0);
        assert_eq!(samples_needed(0.3, &o), 850); // 849.35
        assert_eq!(samples_needed(0.9, &o), 7); // 6.47
        assert_eq!(samples_needed(1.0, &o), 0);
        assert_eq!(samples_needed(0.0, &o), o.max_iterations);
    }

    /// With 40 % inliers RANSAC needs ~270 samples (the stopping rule); with the floor at a
    /// single iteration the fit still finds the sphere, because the rule, not the floor,
    /// decides how long to search.
    #[test]
    fn ransac_searches_as_long_as_the_stopping_rule_says() {
        let c = [0.0, 0.0, 0.5];
        for seed in 0..8 {
            let pts = partial_sphere(c, 0.03, 0.3, 400, 0.0005, 0.6, seed);
            let fit = fit_sphere(
                &pts,
                &SphereFitOptions {
                    min_iterations: 1,
                    min_inlier_ratio: 0.2,
                    seed,
                    ..Default::default()
                },
            )
            .unwrap();
            assert!(dist(fit.centre, c) < 0.003, "seed {seed}: {fit:?}");
        }
    }

    /// A point exactly on the rim seen from the viewpoint (its direction from the centre at
    /// right angles to the viewpoint's) does not face it; one a hair in front does.
    #[test]
    fn the_rim_does_not_face_the_viewpoint() {
        let s = Sphere {
            c: Vector3::zeros(),
            r: 0.03,
        };
        let v = Vector3::new(0.0, 0.0, 1.0);
        assert!(!faces(&[0.03, 0.0, 0.0], &s, Some(&v)));
        assert!(faces(&[0.03, 0.0, 1e-9], &s, Some(&v)));
        assert!(!faces(&[0.03, 0.0, -1e-9], &s, Some(&v)));
        assert!(faces(&[0.03, 0.0, -1.0], &s, None));
    }

    /// The coplanarity test is relative to the sample's size: a flat but well-defined
    /// tetrahedron of 1 cm edges (volume ratio ~7e-7) gives a sphere, one flatter than the
    /// ratio 1e-9 does not.
    #[test]
    fn near_coplanar_samples_are_judged_relative_to_their_size() {
        let a = 0.01;
        let tet = |h: f64| {
            [
                [0.0, 0.0, 0.5],
                [a, 0.0, 0.5],
                [0.0, a, 0.5],
                [a, a, 0.5 + h],
            ]
        };
        // det(2 Q) / (8 |q0| |q1| |q2|) = a^2 h / (a a sqrt(2 a^2 + h^2)) ~ h / (a sqrt 2)
        assert!(sphere_through(&tet(1e-8)).is_some(), "ratio ~7e-7");
        assert!(sphere_through(&tet(1e-14)).is_none(), "ratio ~7e-13");
        // either side of the ratio 1e-9 itself: h = ratio x a x sqrt(2)
        let h = |ratio: f64| ratio * a * std::f64::consts::SQRT_2;
        assert!(sphere_through(&tet(h(2e-9))).is_some(), "ratio 2e-9");
        assert!(sphere_through(&tet(h(5e-10))).is_none(), "ratio 5e-10");
        // the same shape 100 x larger: the same verdicts
        let big = |h: f64| {
            [
                [0.0, 0.0, 0.5],
                [1.0, 0.0, 0.5],
                [0.0, 1.0, 0.5],
                [1.0, 1.0, 0.5 + h],
            ]
        };
        assert!(sphere_through(&big(1e-6)).is_some());
        assert!(sphere_through(&big(1e-12)).is_none());
    }

    /// A cap of a sphere outside the radius range is fitted with the radius pinned to the
    /// violated bound, not at its own radius: a 6 cm sphere at the upper bound (5 cm), a 1 cm
    /// sphere at the lower one (1.5 cm).
    #[test]
    fn a_radius_outside_the_range_is_pinned_to_the_violated_bound() {
        for (radius, coverage, noise, pinned) in
            [(0.06, 0.05, 0.001, 0.05), (0.01, 0.3, 0.0002, 0.015)]
        {
            let pts = partial_sphere([0.0, 0.0, 0.5], radius, coverage, 400, noise, 0.0, 3);
            let fit = fit_sphere(
                &pts,
                &SphereFitOptions {
                    inlier_threshold: 0.01,
                    ..Default::default()
                },
            )
            .unwrap();
            assert_eq!(fit.radius, pinned, "{fit:?}");
        }
    }

    /// Levenberg-Marquardt converges from a start 1 cm off (many steps, not one), and never
    /// returns a sphere of radius 0.
    #[test]
    fn levenberg_marquardt_converges_and_refuses_radius_zero() {
        let c = [0.0, 0.0, 0.5];
        let pts = partial_sphere(c, 0.03, 0.3, 200, 0.0, 0.0, 5);
        let idx: Vec<usize> = (0..pts.len()).collect();
        let start = Sphere {
            c: Vector3::new(0.01, -0.005, 0.505),
            r: 0.025,
        };
        let s = levenberg_marquardt(&pts, &idx, start, None, 50).unwrap();
        assert!((s.c - Vector3::from(c)).norm() < 1e-9, "{s:?}");
        assert!((s.r - 0.03).abs() < 1e-9, "{s:?}");
        let zero = Sphere {
            c: Vector3::from(c),
            r: 0.0,
        };
        assert!(levenberg_marquardt(&pts, &idx, zero, Some(0.0), 5).is_none());
    }

    /// From a start far off (the Gauss-Newton step overshoots and raises the cost), damping
    /// is raised until a step lowers it, and LM still reaches the sphere; capped at one
    /// iteration it returns where that iteration got to, not a refusal.
    #[test]
    fn levenberg_marquardt_damps_a_far_start_and_stops_at_its_cap() {
        let c = [0.0, 0.0, 0.5];
        let pts = partial_sphere(c, 0.03, 0.3, 200, 0.0, 0.0, 5);
        let idx: Vec<usize> = (0..pts.len()).collect();
        let far = Sphere {
            c: Vector3::new(0.04, 0.03, 0.56),
            r: 0.005,
        };
        let s = levenberg_marquardt(&pts, &idx, far, None, 200).unwrap();
        assert!((s.c - Vector3::from(c)).norm() < 1e-7, "{s:?}");
        assert!((s.r - 0.03).abs() < 1e-7, "{s:?}");
        let near = Sphere {
            c: Vector3::new(0.001, 0.0, 0.5),
            r: 0.03,
        };
        let one = levenberg_marquardt(&pts, &idx, near, None, 1).unwrap();
        assert!(
            one.r > 0.0 && (one.c - Vector3::from(c)).norm() < 0.001,
            "{one:?}"
        );
    }

    /// Four points determine a sphere and are enough for LM and for a fit; three are not.
    #[test]
    fn four_points_are_enough_three_are_not() {
        let r = 0.03;
        let c = Vector3::new(0.0, 0.0, 0.5);
        // a regular tetrahedron inscribed in the sphere
        let dirs = [
            [1.0, 1.0, 1.0],
            [1.0, -1.0, -1.0],
            [-1.0, 1.0, -1.0],
            [-1.0, -1.0, 1.0],
        ];
        let pts: Vec<[f64; 3]> = dirs
            .iter()
            .map(|d| {
                let p = c + Vector3::from(*d).normalize() * r;
                [p.x, p.y, p.z]
            })
            .collect();
        let start = Sphere {
            c: c + Vector3::new(0.002, 0.0, 0.0),
            r: 0.028,
        };
        let s = levenberg_marquardt(&pts, &[0, 1, 2, 3], start, None, 50).unwrap();
        assert!((s.c - c).norm() < 1e-9 && (s.r - r).abs() < 1e-9, "{s:?}");
        assert!(levenberg_marquardt(&pts, &[0, 1, 2], start, None, 50).is_none());
        let fit = fit_sphere(&pts, &SphereFitOptions::default()).unwrap();
        assert_eq!(fit.num_inliers, 4);
        assert!((fit.radius - r).abs() < 1e-9, "{fit:?}");
        assert!(fit_sphere(&pts[..3], &SphereFitOptions::default()).is_err());
    }

    /// Clutter 2 mm outside the surface, inside the 3 mm threshold, would bias the radius by
    /// about 0.3 mm; the threshold tightened to the surface points' spread leaves it out.
    #[test]
    fn the_tightened_threshold_leaves_out_clutter_grazing_the_shell() {
        let c = [0.0, 0.0, 0.5];
        let mut pts = partial_sphere(c, 0.03, 0.3, 400, 0.0001, 0.0, 7);
        pts.extend(partial_sphere(c, 0.032, 0.3, 100, 0.0, 0.0, 8));
        let fit = fit_sphere(&pts, &SphereFitOptions::default()).unwrap();
        assert!((fit.radius - 0.03).abs() < 1e-4, "{fit:?}");
    }

    /// The tightened threshold needs `MIN_RESIDUALS_FOR_SD` residuals, no fewer.
    #[test]
    fn tightened_threshold_needs_enough_residuals() {
        let res = vec![0.0001; MIN_RESIDUALS_FOR_SD];
        assert!(tightened_threshold(res.clone(), 0.003).is_some());
        assert!(tightened_threshold(res[1..].to_vec(), 0.003).is_none());
    }

    /// Points spread less than `MIN_SPREAD` coincide, however many there are.
    #[test]
    fn points_within_min_spread_coincide() {
        let pts: Vec<[f64; 3]> = (0..100)
            .map(|k| {
                let t = (k as f64 / 99.0 - 0.5) * 1e-9;
                [t, -t, 0.5 + t]
            })
            .collect();
        let e = check_spread(&pts).unwrap_err().to_string();
        assert!(e.contains("coincide"), "{e}");
    }

    /// The refinement's subset: every point, or `max_points` of them evenly strided
    /// (`k n / max_points`).
    #[test]
    fn refinement_subset_is_evenly_strided() {
        assert_eq!(refinement_subset(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(refinement_subset(9, 3), vec![0, 3, 6]);
        assert_eq!(refinement_subset(4, 4), vec![0, 1, 2, 3]);
        assert_eq!(refinement_subset(3, 4), vec![0, 1, 2]);
    }

    /// Hypotheses outside the radius range are never chosen, even when they explain more
    /// points: a 3 cm cap beside a larger cap of a 10 cm sphere (outside 1.5-5 cm) is fitted
    /// as the 3 cm sphere, not as the big one with its radius pinned to 5 cm.
    #[test]
    fn hypotheses_outside_the_radius_range_are_never_chosen() {
        let small = [0.0, 0.0, 0.5];
        let mut pts = partial_sphere(small, 0.03, 0.3, 300, 0.0003, 0.0, 1);
        pts.extend(partial_sphere(
            [0.2, 0.0, 0.6],
            0.1,
            0.3,
            700,
            0.0003,
            0.0,
            2,
        ));
        let fit = fit_sphere(
            &pts,
            &SphereFitOptions {
                min_inlier_ratio: 0.2,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(dist(fit.centre, small) < 0.001, "{fit:?}");
        assert!((fit.radius - 0.03).abs() < 0.001, "{fit:?}");
    }

    /// The collinear / coplanar refusals are relative to the largest spread: six points at
    /// +-a, +-b, +-c on the axes (spreads proportional to a, b, c) pass at b / a = c / a =
    /// 2e-6 and are refused at 5e-7 (MIN_SPREAD_RATIO = 1e-6), at 1 cm and at 1 m alike.
    #[test]
    fn spread_ratios_are_relative_to_the_largest_spread() {
        let axes = |a: f64, b: f64, c: f64| {
            vec![
                [a, 0.0, 0.0],
                [-a, 0.0, 0.0],
                [0.0, b, 0.0],
                [0.0, -b, 0.0],
                [0.0, 0.0, c],
                [0.0, 0.0, -c],
            ]
        };
        for a in [0.01, 1.0] {
            assert!(
                check_spread(&axes(a, 2e-6 * a, 2e-6 * a)).is_ok(),
                "a = {a}"
            );
            let thin = check_spread(&axes(a, 5e-7 * a, 2e-6 * a)).unwrap_err();
            assert!(thin.to_string().contains("collinear"), "{thin}");
            let flat = check_spread(&axes(a, 2e-6 * a, 5e-7 * a)).unwrap_err();
            assert!(flat.to_string().contains("coplanar"), "{flat}");
        }
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Any point set (including non-finite values and duplicates) gives an error or a
        /// sphere that honours the options; it never panics.
        #[test]
        fn never_panics_and_results_honour_options(
            pts in prop::collection::vec(prop::array::uniform3(prop_oneof![
                8 => -0.1f64..0.1, 1 => Just(0.0), 1 => Just(f64::NAN), 1 => Just(f64::INFINITY)]), 0..60),
            seed in 0u64..1000,
        ) {
            let o = SphereFitOptions { seed, ..Default::default() };
            if let Ok(f) = fit_sphere(&pts, &o) {
                prop_assert!(f.radius >= o.min_radius - 1e-12 && f.radius <= o.max_radius + 1e-12);
                prop_assert!(f.inlier_ratio >= o.min_inlier_ratio);
                prop_assert!(f.centre.iter().all(|v| v.is_finite()) && f.rmse <= o.inlier_threshold);
            }
        }

        /// Points exactly on a sphere in range are fitted exactly, wherever the sphere is.
        #[test]
        fn exact_points_exact_fit(
            cx in -1.0f64..1.0, cy in -1.0f64..1.0, cz in 0.2f64..2.0, r in 0.016f64..0.049,
            coverage in 0.15f64..0.6, seed in 0u64..1000,
        ) {
            let pts = tests::partial_sphere([cx, cy, cz], r, coverage, 200, 0.0, 0.0, seed);
            let f = fit_sphere(&pts, &SphereFitOptions { seed, ..Default::default() }).unwrap();
            let err = ((f.centre[0] - cx).powi(2) + (f.centre[1] - cy).powi(2) + (f.centre[2] - cz).powi(2)).sqrt();
            prop_assert!(err < 1e-7, "centre error {err}");
            prop_assert!((f.radius - r).abs() < 1e-7);
        }
    }
}
