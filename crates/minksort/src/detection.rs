//! One frame's detections, as the tracker receives them.

/// A detected object in one frame: its 3D centre with covariance, and optionally its 2D box,
/// appearance feature and detector score.
///
/// The feature is borrowed (a feature is just a `&[f32]`; this crate knows nothing of the
/// network that made it) and need not be normalised: the tracker L2-normalises it on entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection<'a> {
    /// World-frame centre `[x, y, z]`, metres.
    pub mean: [f64; 3],
    /// Covariance of `mean`, row-major 3x3, symmetric positive definite.
    pub cov: [[f64; 3]; 3],
    /// Image box `[left, top, width, height]`, pixels.
    pub bbox: Option<[f64; 4]>,
    /// Appearance feature (any non-zero length-`D` vector).
    pub feature: Option<&'a [f32]>,
    /// Detector confidence.
    pub score: Option<f64>,
    /// Fitted sphere radius (metres), used by the visibility tests.
    pub radius: Option<f64>,
}

impl<'a> Detection<'a> {
    /// A detection with only a position and its covariance.
    pub fn new(mean: [f64; 3], cov: [[f64; 3]; 3]) -> Self {
        Self {
            mean,
            cov,
            bbox: None,
            feature: None,
            score: None,
            radius: None,
        }
    }

    /// A detection with an isotropic covariance `variance * I`.
    pub fn isotropic(mean: [f64; 3], variance: f64) -> Self {
        let v = variance;
        Self::new(mean, [[v, 0.0, 0.0], [0.0, v, 0.0], [0.0, 0.0, v]])
    }

    /// The same detection with an image box.
    pub fn with_box(mut self, bbox: [f64; 4]) -> Self {
        self.bbox = Some(bbox);
        self
    }

    /// The same detection with an appearance feature.
    pub fn with_feature(mut self, feature: &'a [f32]) -> Self {
        self.feature = Some(feature);
        self
    }

    /// The same detection with a fitted radius.
    pub fn with_radius(mut self, radius: f64) -> Self {
        self.radius = Some(radius);
        self
    }

    /// The same detection with a detector score.
    pub fn with_score(mut self, score: f64) -> Self {
        self.score = Some(score);
        self
    }
}
