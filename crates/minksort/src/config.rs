//! The tracker's configuration: every option of the paper's method and each named deviation,
//! with the paper's values as `Default` (and, where the paper states none, the authors' later
//! code's: `process_noise`), and the range check that [`crate::Tracker::new`]
//! applies. The costs and the tracker both read it; it depends on neither.

use crate::error::TrackerError;

/// The chi-square 0.95 quantile with 3 degrees of freedom: the paper's position gate.
pub const CHI2_95_3DOF: f64 = 7.8147;

/// Which covariance the squared Mahalanobis position cost uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CovarianceMode {
    /// The object's (predicted) covariance `P`, as in the paper and its code.
    #[default]
    Track,
    /// The innovation covariance `S = P + R`, as a textbook Kalman gate would use.
    Innovation,
}

/// What the process noise is integrated over: how much `Q` an object's covariance has
/// gained when it is predicted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ProcessNoiseClock {
    /// Every processed step adds `Q` to every object's covariance, whatever part of the
    /// recording the step's frame comes from: the plain reading of the paper's per-frame
    /// prediction (the paper does not say which clock).
    #[default]
    Step,
    /// The recording's own clock: each step gives its frame's recording time `t` (a frame
    /// number in recording order, a path length in metres, ...; the caller decides), and an
    /// object is predicted as `P = P_post + Q |t - t_last|` from its covariance `P_post`
    /// right after its last update (or creation) at time `t_last`; nothing accumulates per
    /// processed step. A jump across the plant (random order) then costs what the recording
    /// says it does. In recording order with `t` = frame number this is [`Step`](Self::Step)
    /// (up to the rounding of `k` additions of `Q` against one `k Q`).
    RecordingTime,
}

/// Tracker options; `Default` gives the paper's 3D-SORT baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// `lambda` in `C = (1 - lambda) C_pos + lambda C_feat`, in `[0, 1]`. At 0 features are
    /// ignored for association (3D-SORT).
    pub appearance_weight: f64,
    /// Pairs with `C_pos` above this are forbidden. Default [`CHI2_95_3DOF`].
    pub position_gate: f64,
    /// Pairs with `C_feat` above this are forbidden (only when `appearance_weight > 0`).
    /// `None`: no feature gate.
    pub feature_gate: Option<f64>,
    /// Process noise variance `q`; prediction adds `Q = q I` to every covariance, per step
    /// or per unit of recording time (see `process_noise_clock`). In `[0, MAX_PROCESS_NOISE]`
    /// (`1e6`; see the crate's "Covariance growth" rule). The paper states no `Q`: the default
    /// `1e-3` m^2 is the authors' later MOT-DETR code's (`tracking/world_model.py`), an
    /// unstated parameter, not the paper's value.
    pub process_noise: f64,
    /// What `Q` is counted per: processed steps (the paper) or recording time.
    pub process_noise_clock: ProcessNoiseClock,
    /// Covariance used by the position cost.
    pub covariance: CovarianceMode,
    /// Keep only the newest K features per object; `None` keeps all (the paper).
    pub gallery_budget: Option<usize>,
    /// Drop an object once it has gone this many steps without a detection; `None` keeps
    /// objects forever (the paper).
    pub max_age: Option<u64>,
    /// Whether the tracker asks if an object should have been seen (existence evidence from
    /// the camera); `Default` is off, the paper.
    pub visibility: VisibilityConfig,
    /// deep_sort's tentative state: a new object is *tentative* until it has been matched
    /// `n_init` times after its creation, and a tentative object that a step does not match
    /// is deleted (its id is never reused). `0` (the default) is the paper: no object is ever
    /// tentative, none is removed by this rule. The paper states no such rule. The authors'
    /// later MOT-DETR code (github.com/drapado/mot-detr, `tracking/`) has it (its world model
    /// defaults to `1`) but its one application (`inference.py`) runs with `0`: weak evidence
    /// either way. With `1`, in recording order the next frame is the neighbouring view, which
    /// usually sees the new tomato again; in random order it is anywhere on the path.
    pub n_init: u64,
    /// The public code's soft position gate instead of the paper's hard one: every pair's
    /// squared Mahalanobis distance is computed, a gated pair gets [`SOFT_GATE_PENALTY`]
    /// added, the matrix is divided by its largest entry, feature-gated pairs get
    /// `SOFT_GATE_PENALTY` added to their cosine distance, every pair is offered to the
    /// solver, and a solved pair is dropped only if its combined cost reaches
    /// [`SOFT_GATE_DROP_COST`]. Without appearance nothing reaches it, so the position gate
    /// forbids nothing. `false` (the default) is the paper: gated pairs are never matched.
    pub soft_gate: bool,
}

/// What the soft gate adds to a gated pair's cost (the public code's `tracking/cost.py`).
pub const SOFT_GATE_PENALTY: f64 = 1e5;
/// The combined cost from which a pair the soft-gated solve assigned is dropped (the public
/// code's `tracking/tracker.py`).
pub const SOFT_GATE_DROP_COST: f64 = 1e4;

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            appearance_weight: 0.0,
            position_gate: CHI2_95_3DOF,
            feature_gate: None,
            process_noise: 1e-3,
            process_noise_clock: ProcessNoiseClock::Step,
            covariance: CovarianceMode::Track,
            gallery_budget: None,
            max_age: None,
            visibility: VisibilityConfig::default(),
            n_init: 0,
            soft_gate: false,
        }
    }
}

impl TrackerConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), TrackerError> {
        let bad = |field, reason: String| Err(TrackerError::InvalidConfig { field, reason });
        let w = self.appearance_weight;
        if !(0.0..=1.0).contains(&w) {
            return bad("appearance_weight", format!("must be in [0, 1], got {w}"));
        }
        let g = self.position_gate;
        if !(g.is_finite() && g > 0.0) {
            return bad("position_gate", format!("must be finite and > 0, got {g}"));
        }
        if let Some(tau) = self.feature_gate {
            if !(tau.is_finite() && tau >= 0.0) {
                return bad(
                    "feature_gate",
                    format!("must be finite and >= 0, got {tau}"),
                );
            }
        }
        let q = self.process_noise;
        if !(q.is_finite() && q >= 0.0) {
            return bad("process_noise", format!("must be finite and >= 0, got {q}"));
        }
        if self.gallery_budget == Some(0) {
            return bad(
                "gallery_budget",
                "must be >= 1 (or None for no limit)".into(),
            );
        }
        // the gallery reserves budget x feature_dim floats up front: bound it so that a typo
        // is an error, not an allocation failure that aborts the process
        if let Some(b) = self.gallery_budget {
            if b > MAX_GALLERY_BUDGET {
                return bad(
                    "gallery_budget",
                    format!("must be <= {MAX_GALLERY_BUDGET} (or None for no limit), got {b}"),
                );
            }
        }
        if q > MAX_PROCESS_NOISE {
            return bad(
                "process_noise",
                format!(
                    "must be <= {MAX_PROCESS_NOISE:e} m^2 per step (or per unit of recording \
                     time), got {q}"
                ),
            );
        }
        self.visibility.validate()
    }
}

/// Largest accepted `process_noise` `q` (m^2 per step, or per unit of recording time).
///
/// With the step clock a covariance grows by exactly `q I` per step, so by at most
/// `1e6 x 2^64 ~ 1.8e25` m^2 over any number of steps a `u64` can count: starting from a
/// detection's covariance (at most [`MAX_DETECTION_VARIANCE`] per variance) it stays below
/// `2e25` m^2, where its determinant and inverse are far inside `f64` range, so gating and
/// the Kalman update keep working however long an object goes unseen (see [`MAX_VARIANCE`]
/// for the recording-time clock).
pub const MAX_PROCESS_NOISE: f64 = 1e6;

/// Largest variance (m^2, a diagonal entry) of a covariance the tracker predicts: with the
/// recording-time clock a step whose `time` would predict some object's variance above it
/// is refused (`time`, naming the object). `1e24` m^2 is a standard deviation of `1e12` m.
/// Detections have a lower limit of their own, [`MAX_DETECTION_VARIANCE`], so that every
/// object keeps room to be predicted.
///
/// Why there: a covariance is only useful while the gate and the update can use it. Up to
/// here every 3x3 covariance has a finite determinant (at most ~`1e72`; `f64` overflows it
/// near `5e102`) and inverse, so the Mahalanobis gate is computed, never silently failed;
/// and the Joseph-form update after a prior `P` is exact up to rounding of `1 - K`, an
/// excess of about `2^-106 P` (measured: `1.2e-32 P`), which is `1e-8` m^2 at `1e24` (and
/// `2.4e-7` m^2 at the step clock's `2e25` after `2^64` steps), against `0.01` m^2 at `1e30`.
pub const MAX_VARIANCE: f64 = 1e24;

/// Largest variance (m^2, a diagonal entry) of a detection's covariance: above it a step is
/// refused (`covs`, naming the detection). `1e20` m^2 is a standard deviation of `1e10` m.
///
/// Why below [`MAX_VARIANCE`]: an object's covariance right after its creation or an update
/// is at most its detection's (the posterior of a Kalman update is below both the prior and
/// `R`), so with the recording-time clock every object can be predicted `(MAX_VARIANCE -
/// MAX_DETECTION_VARIANCE) / q` units of time away from its last update (`~1e18` at the
/// largest `q`, [`MAX_PROCESS_NOISE`]) before a `time` is refused. With one limit for both,
/// a detection accepted at the limit made an object whose every later prediction more than
/// about 100 time units away (half the spacing of floats at `1e24`, over `q = 1e6`) was
/// refused for as long as the object lived.
pub const MAX_DETECTION_VARIANCE: f64 = 1e20;

/// Largest accepted `gallery_budget` (features kept per object).
pub const MAX_GALLERY_BUDGET: usize = 100_000;

/// What the camera of a step is used for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VisibilityMode {
    /// No visibility reasoning: every object always takes part in association (the paper,
    /// and byte for byte the tracker without this option). A step must not be given a camera.
    #[default]
    Off,
    /// An object is expected visible when its centre projects into the image (inside the
    /// margin) and its depth lies within the sensor's range.
    Frustum,
    /// As `Frustum`, and not hidden: no other (active) world-model object's sphere lies on
    /// the ray from the camera to its centre (parry3d BVH ray casts), and, when the camera
    /// has a depth image, the measured surface at its projection is not in front of it by
    /// more than `depth_margin`.
    Occlusion,
}

// Existence evidence. Each object carries the log-odds `L = ln(p / (1 - p))` that it exists.
// A step whose camera expects the object to be visible is a Bernoulli observation: it was
// matched or not. With P_D = P(matched | exists, expected visible) and P_F = P(matched |
// does not exist, expected visible), Bayes in log-odds adds ln(P_D / P_F) for a match and
// ln((1 - P_D) / (1 - P_F)) for a miss; a step that does not expect the object to be visible
// tells nothing and adds 0.

/// P_D: a tomato in view and not hidden is matched in 7 of 10 views: the simulated detector's
/// miss rate is 0.3 (docs/results.md, the demo), so a real tomato should not be expected to do
/// better.
pub const EXISTENCE_DETECTION_PROBABILITY: f64 = 0.7;
/// P_F: an object that does not exist (a false positive's object) is still matched in 2 of
/// 10 views where it is expected visible: a nearby detection inside its gate, or a recurring
/// false positive at the same place.
pub const EXISTENCE_FALSE_MATCH_PROBABILITY: f64 = 0.2;
/// Log-odds added when an expected-visible object is matched: `ln(P_D / P_F) = ln(0.7 / 0.2)`.
pub const EXISTENCE_HIT: f64 = 1.252_762_968_495_368;
/// Log-odds added when an expected-visible object is not matched:
/// `ln((1 - P_D) / (1 - P_F)) = ln(0.3 / 0.8)`.
pub const EXISTENCE_MISS: f64 = -0.980_829_253_011_726_4;
/// A new object's log-odds: the prior 0.5 (log-odds 0) plus its creating detection counted
/// as one match.
pub const EXISTENCE_INITIAL: f64 = EXISTENCE_HIT;
/// Below this an object is inactive (no longer associated): existence probability 0.1,
/// `ln(0.1 / 0.9)`. A new object that is then missed 4 times in view falls below it (1.25 -
/// 4 x 0.98 = -2.67); one missed 3 times does not (-1.69).
pub const EXISTENCE_THRESHOLD: f64 = -2.197_224_577_336_219;
/// Evidence is capped at existence probability 0.99 (`ln(0.99 / 0.01)`), so that an object
/// seen many times can still be given up after about 7 consecutive misses in view (it can
/// be a split track's duplicate, or a recurring false positive that stopped firing).
pub const EXISTENCE_MAX: f64 = 4.595_119_850_134_59;

/// The radius of an object whose detections never gave one: 3 cm, the middle of the
/// simulated tomatoes' U(0.02, 0.036) m and of a round tomato's size.
pub const DEFAULT_OBJECT_RADIUS: f64 = 0.03;
/// The sensor's range on z (metres): the L515's 0.25 m minimum range and the bench's 3 m
/// maximum (docs/sensor-model.md). Nearer or farther, the sensor gives no depth, so no
/// detection can be expected.
pub const DEFAULT_SENSOR_RANGE: (f64, f64) = (0.25, 3.0);
/// Share of the image width (height) left out at the left and right (top and bottom): a
/// tomato whose centre projects that close to the border is mostly cut off and often missed.
pub const DEFAULT_IMAGE_MARGIN: f64 = 0.05;
/// How far (metres) the object's front (`z - radius`) may lie behind the measured depth at its
/// centre's pixel before it counts as hidden: sphere-fit error along the ray (~1 cm), the
/// radius's error when it is the default, and the sensor's noise.
pub const DEFAULT_DEPTH_MARGIN: f64 = 0.03;
/// How much nearer than the object's front (metres) another object's sphere must be hit on
/// the ray to hide it. Two world-model objects of the same tomato (a split track) lie within
/// about 2 cm of each other; without this margin the farther twin would always be hidden and
/// never lose evidence.
pub const DEFAULT_OCCLUSION_MARGIN: f64 = 0.02;

/// The visibility-aware world model's options: what is expected visible, and how existence
/// evidence is counted. `Default`: off (the paper), with the constants above.
#[derive(Debug, Clone, PartialEq)]
pub struct VisibilityConfig {
    /// Off (the paper), frustum, or occlusion.
    pub mode: VisibilityMode,
    /// `[min, max]` z (metres) within which the sensor measures; `max` may be infinite.
    pub sensor_range: (f64, f64),
    /// Share of the image width / height excluded at each border, in `[0, 0.5)`.
    pub image_margin: f64,
    /// See [`DEFAULT_DEPTH_MARGIN`].
    pub depth_margin: f64,
    /// See [`DEFAULT_OCCLUSION_MARGIN`].
    pub occlusion_margin: f64,
    /// Radius of objects whose detections gave none (metres).
    pub default_radius: f64,
    /// Log-odds added per match in view (>= 0).
    pub existence_hit: f64,
    /// Log-odds added per miss in view (<= 0).
    pub existence_miss: f64,
    /// A new object's log-odds.
    pub existence_initial: f64,
    /// Objects below this log-odds are inactive: they take no part in association (and do
    /// not hide other objects).
    pub existence_threshold: f64,
    /// Cap on the log-odds.
    pub existence_max: f64,
    /// Remove inactive objects from the world model instead of keeping them (reported
    /// inactive).
    pub delete_inactive: bool,
}

impl Default for VisibilityConfig {
    fn default() -> Self {
        Self {
            mode: VisibilityMode::Off,
            sensor_range: DEFAULT_SENSOR_RANGE,
            image_margin: DEFAULT_IMAGE_MARGIN,
            depth_margin: DEFAULT_DEPTH_MARGIN,
            occlusion_margin: DEFAULT_OCCLUSION_MARGIN,
            default_radius: DEFAULT_OBJECT_RADIUS,
            existence_hit: EXISTENCE_HIT,
            existence_miss: EXISTENCE_MISS,
            existence_initial: EXISTENCE_INITIAL,
            existence_threshold: EXISTENCE_THRESHOLD,
            existence_max: EXISTENCE_MAX,
            delete_inactive: false,
        }
    }
}

impl VisibilityConfig {
    /// The default options with the given mode.
    pub fn with_mode(mode: VisibilityMode) -> Self {
        Self {
            mode,
            ..Self::default()
        }
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), TrackerError> {
        let bad = |field, reason: String| Err(TrackerError::InvalidConfig { field, reason });
        let (lo, hi) = self.sensor_range;
        if !(lo.is_finite() && lo >= 0.0 && !hi.is_nan() && hi > lo) {
            return bad(
                "sensor_range",
                format!(
                    "must be (min, max) with 0 <= min < max (max may be inf), got ({lo}, {hi})"
                ),
            );
        }
        let m = self.image_margin;
        if !(0.0..0.5).contains(&m) {
            return bad("image_margin", format!("must be in [0, 0.5), got {m}"));
        }
        for (field, v) in [
            ("depth_margin", self.depth_margin),
            ("occlusion_margin", self.occlusion_margin),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("must be finite and >= 0, got {v}"));
            }
        }
        let r = self.default_radius;
        if !(r.is_finite() && r > 0.0) {
            return bad("default_radius", format!("must be finite and > 0, got {r}"));
        }
        let (hit, miss) = (self.existence_hit, self.existence_miss);
        if !(hit.is_finite() && hit >= 0.0) {
            return bad(
                "existence_hit",
                format!("must be finite and >= 0, got {hit}"),
            );
        }
        if !(miss.is_finite() && miss <= 0.0) {
            return bad(
                "existence_miss",
                format!("must be finite and <= 0, got {miss}"),
            );
        }
        let (init, thr, max) = (
            self.existence_initial,
            self.existence_threshold,
            self.existence_max,
        );
        if !(thr.is_finite() && init.is_finite() && max.is_finite() && thr < init && init <= max) {
            return bad(
                "existence_threshold",
                format!(
                    "must satisfy existence_threshold < existence_initial <= existence_max \
                     (all finite), got {thr}, {init}, {max}"
                ),
            );
        }
        Ok(())
    }
}
