//! Bindings of the `minksort` tracker crate: the `Tracker` and `Camera` classes.
//!
//! Arrays come in as anything NumPy can convert (float64 arrays pass without a copy when
//! contiguous; features may be float32 or float64), shapes are checked here with the field
//! name in the message, and every crate error becomes a `ValueError`.

use std::borrow::Cow;

use minksort::{
    Camera, CovarianceMode, Detection, Intrinsics, ProcessNoiseClock, Tracker, TrackerConfig,
    TrackerError, VisibilityConfig, VisibilityMode,
};
use numpy::prelude::*;
use numpy::{AllowTypeChange, Element, PyArray1, PyArrayLikeDyn, PyUntypedArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};

fn value_error(e: TrackerError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `obj` as an array of `T`. NumPy would convert strings ("1.5"), bools (0/1) and complex
/// numbers (dropping the imaginary part) without a word; those are refused here, naming the
/// field, and so is anything NumPy cannot turn into an array (ragged lists, dicts): a
/// `ValueError`, never a `TypeError` that does not name the field.
fn numeric<'py, T: Element + for<'a> pyo3::FromPyObject<'a, 'py> + 'py>(
    field: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<PyArrayLikeDyn<'py, T, AllowTypeChange>> {
    let py = obj.py();
    let arr = if obj.is_instance_of::<PyUntypedArray>() {
        obj.clone()
    } else {
        py.import("numpy")?
            .getattr("asarray")?
            .call1((obj,))
            .map_err(|e| PyValueError::new_err(format!("{field}: not an array ({e})")))?
    };
    let dtype = arr.cast::<PyUntypedArray>()?.dtype();
    // 'i' signed, 'u' unsigned integers, 'f' floats; an empty array has no values to mistake
    let empty = arr.cast::<PyUntypedArray>()?.len() == 0;
    if !matches!(dtype.kind(), b'i' | b'u' | b'f') && !empty {
        return Err(PyValueError::new_err(format!(
            "{field}: expected a numeric (integer or float) array, got dtype {}",
            dtype.str()?
        )));
    }
    arr.extract::<PyArrayLikeDyn<'py, T, AllowTypeChange>>()
        .map_err(|e| PyValueError::new_err(format!("{field}: {e}")))
}

/// An optional real-number argument; bools and strings are refused (Python would take
/// `True` as 1.0), as is anything not convertible, naming the field.
fn real_arg(field: &str, obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<f64>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    if obj.is_instance_of::<PyBool>() || obj.is_instance_of::<PyString>() {
        return Err(PyValueError::new_err(format!(
            "{field}: must be a number, got {}",
            obj.repr()?
        )));
    }
    obj.extract::<f64>().map(Some).map_err(|_| {
        PyValueError::new_err(format!(
            "{field}: must be a number, got {}",
            obj.repr().map(|r| r.to_string()).unwrap_or_default()
        ))
    })
}

/// An optional integer argument; bools, floats and integers beyond i64 (pyo3's
/// `OverflowError`, which names no field) are refused with the field named.
fn int_arg(field: &str, obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<i64>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    let bad = || {
        PyValueError::new_err(format!(
            "{field}: must be an integer, got {}",
            obj.repr().map(|r| r.to_string()).unwrap_or_default()
        ))
    };
    if obj.is_instance_of::<PyBool>() || !obj.hasattr("__index__")? {
        return Err(bad());
    }
    obj.extract::<i64>().map(Some).map_err(|_| {
        PyValueError::new_err(format!(
            "{field}: {} is out of range",
            obj.repr().map(|r| r.to_string()).unwrap_or_default()
        ))
    })
}

/// A contiguous row-major copy (or view) of an array with its shape.
fn flat<'a, T: Element + Copy>(
    a: &'a PyArrayLikeDyn<'_, T, AllowTypeChange>,
) -> (Cow<'a, [T]>, Vec<usize>) {
    let shape = a.shape().to_vec();
    let data = match a.as_slice() {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => Cow::Owned(a.as_array().iter().copied().collect()),
    };
    (data, shape)
}

/// Checks `shape == (n, trailing...)`; an empty 1-D array counts as zero rows when `n` is
/// not yet known. Returns the number of rows.
fn check_shape(
    field: &str,
    shape: &[usize],
    n: Option<usize>,
    trailing: &[usize],
) -> PyResult<usize> {
    let describe = |n: Option<usize>| {
        let mut dims = vec![n.map_or("N".to_string(), |n| n.to_string())];
        dims.extend(trailing.iter().map(|d| d.to_string()));
        format!("({})", dims.join(", "))
    };
    if shape == [0] && n.unwrap_or(0) == 0 {
        return Ok(0);
    }
    let ok = shape.len() == 1 + trailing.len()
        && shape[1..] == *trailing
        && n.is_none_or(|n| shape[0] == n);
    if !ok {
        return Err(PyValueError::new_err(format!(
            "{field}: expected shape {}, got {:?}",
            describe(n),
            shape
        )));
    }
    Ok(shape[0])
}

/// The MinkSORT / 3D-SORT tracker: a world model of static objects (tomatoes).
///
/// Every argument is optional: an omitted one (or ``None``) takes the Rust crate's default,
/// which is the paper's 3D-SORT baseline; ``TRACKER_DEFAULTS`` lists them.
///
/// Parameters
/// ----------
/// appearance_weight:
///     ``lambda`` in ``C = (1 - lambda) C_pos + lambda C_feat``, in ``[0, 1]``. At 0 (the
///     default) the features play no part (the paper's 3D-SORT baseline).
/// position_gate:
///     Pairs whose squared Mahalanobis distance exceeds this are never matched. Default
///     ``CHI2_95_3DOF``, the chi-square 0.95 quantile with 3 degrees of freedom.
/// feature_gate:
///     Pairs whose minimum cosine distance to the object's gallery exceeds this are never
///     matched (used only when ``appearance_weight > 0``). ``None`` (the default): no
///     feature gate.
/// process_noise:
///     ``q``: each step adds ``q * I`` to every object's covariance (static Kalman filter),
///     or ``q * I`` per unit of recording time with ``process_noise_clock="recording_time"``.
///     In ``[0, 1e6]`` (m^2 per step): with the step clock a covariance then stays finite and
///     usable for any number of steps (at most ``1e20 + 1e6 * 2**64``); with the recording
///     clock a ``time`` that would predict a variance above ``1e24`` m^2 is refused (an
///     object has ``(1e24 - 1e20) / q`` units of time either side of its last update first:
///     detections' variances are at most ``1e20``). The paper states no ``q``: the default
///     ``1e-3`` (m^2 per step) is the authors' later MOT-DETR code's, an unstated parameter
///     (docs/calibration.md).
/// process_noise_clock:
///     ``"step"`` (the default, and the plain reading of the paper's per-frame prediction, which
///     does not say: every processed step adds ``q * I``, wherever in
///     the recording its frame comes from) or ``"recording_time"``: every ``step`` then takes
///     the frame's recording ``time`` (frame number in recording order, or path length in
///     metres; the caller decides) and an object is predicted as ``P_post + q I |time -
///     t_last|`` from its covariance right after its last update (or creation) at ``t_last``,
///     never accumulated per processed step. In recording order with ``time`` = frame number
///     it equals ``"step"`` (up to rounding).
/// covariance:
///     ``"track"`` (the default and the paper: Mahalanobis with the object's covariance
///     ``P``) or ``"innovation"`` (with ``P + R``).
/// gallery_budget:
///     Keep only the newest K features per object; ``None`` (the default) keeps all (the
///     paper).
/// max_age:
///     Forget an object after more than this many consecutive steps without a detection;
///     ``None`` (the default) keeps objects forever (the paper).
/// visibility:
///     ``"off"`` (the default and the paper: byte for byte the tracker without this option),
///     ``"frustum"`` or ``"occlusion"``: the visibility-aware world model. A step may then be
///     given the frame's ``camera`` (:class:`Camera`); every object expected visible from it
///     (``"frustum"``: its centre projects into the image inside ``image_margin`` at a z within
///     ``sensor_range``; ``"occlusion"``: also not hidden behind another object's sphere, by
///     parry3d ray casts, nor behind the camera's measured depth by more than
///     ``depth_margin``) gains existence evidence (log-odds ``existence_hit``) when matched and
///     loses it (``existence_miss``) when not; other objects keep theirs. An object whose
///     evidence falls below ``existence_threshold`` becomes inactive: it takes no further part
///     in association (``objects()["active"]``), and is removed with ``delete_inactive=True``.
/// sensor_range, image_margin, depth_margin, occlusion_margin, default_radius,
/// existence_hit, existence_miss, existence_initial, existence_threshold, existence_max,
/// delete_inactive:
///     The visibility options (``TRACKER_DEFAULTS`` lists their defaults; the Rust crate's
///     ``minksort::config`` states the reason for each): ``sensor_range`` ``(min, max)`` z in
///     metres; ``image_margin`` share of the image width / height left out at each border;
///     ``depth_margin`` and ``occlusion_margin`` in metres; ``default_radius`` (metres) for
///     objects whose detections gave no ``radii``; the evidence increments, start, threshold
///     and cap in log-odds.
///
/// n_init:
///     deep_sort's tentative state: a new object is deleted when a step does not match it,
///     until it has been matched ``n_init`` times after its creation. ``0`` (the default) is
///     the paper's method as written (it states no such rule). The authors' later MOT-DETR
///     code has the rule (its world model defaults to ``1``) but its one application runs
///     with ``0``.
/// soft_gate:
///     ``False`` (the default, the paper): gated pairs are forbidden. ``True``: the public
///     code's rule: a gated pair gets ``1e5`` added, the position costs are divided by their
///     maximum, every pair is offered to the solver (least total cost over full matchings)
///     and a solved pair is dropped only if its combined cost reaches ``1e4`` (a feature-gated
///     pair gets ``1e5`` added to its cosine distance); without appearance the position gate
///     then forbids nothing.
///
/// Gates are hard masks (unless ``soft_gate``): a gated pair is never assigned, whatever
/// ``appearance_weight`` is.
/// Among assignments over allowed pairs, the one with the most matches and, among those, the
/// least total cost is taken. A pair whose object has no stored feature (or whose detection
/// has none) gets ``C_feat = 1`` and is not feature-gated.
///
/// Invalid arguments raise ``ValueError`` naming the field.
#[pyclass(name = "Tracker", module = "minksort", subclass)]
pub struct PyTracker {
    inner: Tracker,
}

#[pymethods]
impl PyTracker {
    // An omitted argument (or None) takes `TrackerConfig::default()`'s value; for
    // `feature_gate`, `gallery_budget` and `max_age` that default is None (no gate, no limit).
    #[new]
    #[pyo3(signature = (appearance_weight=None, position_gate=None, feature_gate=None,
                        process_noise=None, covariance=None, gallery_budget=None, max_age=None,
                        process_noise_clock=None, visibility=None, sensor_range=None,
                        image_margin=None, depth_margin=None, occlusion_margin=None,
                        default_radius=None, existence_hit=None, existence_miss=None,
                        existence_initial=None, existence_threshold=None, existence_max=None,
                        delete_inactive=None, n_init=None, soft_gate=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        appearance_weight: Option<&Bound<'_, PyAny>>,
        position_gate: Option<&Bound<'_, PyAny>>,
        feature_gate: Option<&Bound<'_, PyAny>>,
        process_noise: Option<&Bound<'_, PyAny>>,
        covariance: Option<&str>,
        gallery_budget: Option<&Bound<'_, PyAny>>,
        max_age: Option<&Bound<'_, PyAny>>,
        process_noise_clock: Option<&str>,
        visibility: Option<&str>,
        sensor_range: Option<(f64, f64)>,
        image_margin: Option<f64>,
        depth_margin: Option<f64>,
        occlusion_margin: Option<f64>,
        default_radius: Option<f64>,
        existence_hit: Option<f64>,
        existence_miss: Option<f64>,
        existence_initial: Option<f64>,
        existence_threshold: Option<f64>,
        existence_max: Option<f64>,
        delete_inactive: Option<bool>,
        n_init: Option<&Bound<'_, PyAny>>,
        soft_gate: Option<bool>,
    ) -> PyResult<Self> {
        let appearance_weight = real_arg("appearance_weight", appearance_weight)?;
        let position_gate = real_arg("position_gate", position_gate)?;
        let feature_gate = real_arg("feature_gate", feature_gate)?;
        let process_noise = real_arg("process_noise", process_noise)?;
        let gallery_budget = int_arg("gallery_budget", gallery_budget)?;
        let max_age = int_arg("max_age", max_age)?;
        let n_init = int_arg("n_init", n_init)?;
        let defaults = TrackerConfig::default();
        let covariance = match covariance {
            None => defaults.covariance,
            Some(name) => parse_covariance(name)?,
        };
        let process_noise_clock = match process_noise_clock {
            None => defaults.process_noise_clock,
            Some(name) => parse_clock(name)?,
        };
        let gallery_budget = match gallery_budget {
            None => defaults.gallery_budget,
            Some(k) if k >= 1 => Some(k as usize),
            Some(k) => {
                return Err(PyValueError::new_err(format!(
                    "gallery_budget: must be >= 1 or None, got {k}"
                )))
            }
        };
        let max_age = match max_age {
            None => defaults.max_age,
            Some(a) if a >= 0 => Some(a as u64),
            Some(a) => {
                return Err(PyValueError::new_err(format!(
                    "max_age: must be >= 0 or None, got {a}"
                )))
            }
        };
        let n_init = match n_init {
            None => defaults.n_init,
            Some(n) if n >= 0 => n as u64,
            Some(n) => {
                return Err(PyValueError::new_err(format!(
                    "n_init: must be >= 0, got {n}"
                )))
            }
        };
        let v = defaults.visibility.clone();
        let visibility = VisibilityConfig {
            mode: match visibility {
                None => v.mode,
                Some(name) => parse_visibility(name)?,
            },
            sensor_range: sensor_range.unwrap_or(v.sensor_range),
            image_margin: image_margin.unwrap_or(v.image_margin),
            depth_margin: depth_margin.unwrap_or(v.depth_margin),
            occlusion_margin: occlusion_margin.unwrap_or(v.occlusion_margin),
            default_radius: default_radius.unwrap_or(v.default_radius),
            existence_hit: existence_hit.unwrap_or(v.existence_hit),
            existence_miss: existence_miss.unwrap_or(v.existence_miss),
            existence_initial: existence_initial.unwrap_or(v.existence_initial),
            existence_threshold: existence_threshold.unwrap_or(v.existence_threshold),
            existence_max: existence_max.unwrap_or(v.existence_max),
            delete_inactive: delete_inactive.unwrap_or(v.delete_inactive),
        };
        let config = TrackerConfig {
            appearance_weight: appearance_weight.unwrap_or(defaults.appearance_weight),
            position_gate: position_gate.unwrap_or(defaults.position_gate),
            feature_gate: feature_gate.or(defaults.feature_gate),
            process_noise: process_noise.unwrap_or(defaults.process_noise),
            process_noise_clock,
            covariance,
            gallery_budget,
            max_age,
            visibility,
            n_init,
            soft_gate: soft_gate.unwrap_or(defaults.soft_gate),
        };
        Ok(Self {
            inner: Tracker::new(config).map_err(value_error)?,
        })
    }

    /// Processes one frame of detections and returns the object id of each.
    ///
    /// Parameters
    /// ----------
    /// means: (N, 3) float64, world-frame centres in metres.
    /// covs: (N, 3, 3) float64, symmetric positive-definite covariances of ``means``.
    /// boxes: optional (N, 4) ``left, top, width, height`` in pixels (kept as each object's
    ///     last box).
    /// features: optional (N, D) float32 or float64 appearance features (normalised to unit
    ///     length on entry; D is fixed by the first features given).
    /// scores: optional (N,) detector scores (kept as each object's last score).
    /// time: the frame's recording time (any finite float, in any order): required with
    ///     ``process_noise_clock="recording_time"``, refused with ``"step"`` (which would
    ///     ignore it).
    /// camera: optional :class:`Camera` of the frame (intrinsics, pose, optional depth): with
    ///     ``visibility`` frustum or occlusion the objects expected visible from it gain or
    ///     lose existence evidence; refused with ``visibility="off"`` (which would ignore it).
    ///     Without a camera a step gives no evidence.
    /// radii: optional (N,) fitted sphere radii (metres, > 0): each object's radius is the
    ///     mean of its detections' radii (``default_radius`` if none), used by the occlusion
    ///     test.
    ///
    /// Returns
    /// -------
    /// (N,) int64 array: the id of the object each detection was assigned to (new objects get
    /// new ids, 1, 2, 3, ... in creation order), in input order.
    ///
    /// Each step predicts every object, gates and costs every pair (position first; gallery
    /// distances only for the pairs the position gate allows), assigns, updates the matched
    /// objects (Joseph-form Kalman update, gallery, box) and creates new objects from the
    /// unmatched detections in input order. Zero detections is a valid frame.
    ///
    /// Raises ``ValueError`` (naming the field) for wrong shapes, NaN/inf, non-symmetric or
    /// non-positive-definite covariances or ones with a variance above ``1e20`` m^2, zero
    /// features, a feature dimension that differs from earlier frames, a missing, refused or
    /// non-finite ``time`` (or one that would predict some object's variance above ``1e24``
    /// m^2, naming the object), a camera with visibility off, or radii that are not finite
    /// and positive; the tracker is then exactly as before the call.
    #[pyo3(signature = (means, covs, boxes=None, features=None, scores=None, time=None,
                        camera=None, radii=None))]
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        means: &Bound<'py, PyAny>,
        covs: &Bound<'py, PyAny>,
        boxes: Option<&Bound<'py, PyAny>>,
        features: Option<&Bound<'py, PyAny>>,
        scores: Option<&Bound<'py, PyAny>>,
        time: Option<&Bound<'py, PyAny>>,
        camera: Option<PyRef<'py, PyCamera>>,
        radii: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let means = numeric::<f64>("means", means)?;
        let covs = numeric::<f64>("covs", covs)?;
        let boxes = match boxes.filter(|b| !b.is_none()) {
            Some(b) => Some(numeric::<f64>("boxes", b)?),
            None => None,
        };
        let features = match features.filter(|f| !f.is_none()) {
            Some(f) => Some(numeric::<f32>("features", f)?),
            None => None,
        };
        let scores = match scores.filter(|s| !s.is_none()) {
            Some(s) => Some(numeric::<f64>("scores", s)?),
            None => None,
        };
        let radii = match radii.filter(|r| !r.is_none()) {
            Some(r) => Some(numeric::<f64>("radii", r)?),
            None => None,
        };
        let time = real_arg("time", time)?;
        let (means, shape) = flat(&means);
        let n = check_shape("means", &shape, None, &[3])?;
        let (covs, shape) = flat(&covs);
        check_shape("covs", &shape, Some(n), &[3, 3])?;
        let boxes = boxes.as_ref().map(flat);
        if let Some((b, shape)) = &boxes {
            check_shape("boxes", shape, Some(n), &[4])?;
            // left, top, width, height: a box cannot have a negative extent (NaN is left to
            // the crate's finiteness check)
            if let Some(j) = (0..n).find(|&j| b[4 * j + 2] < 0.0 || b[4 * j + 3] < 0.0) {
                return Err(PyValueError::new_err(format!(
                    "boxes: detection {j} has a negative width or height ({}, {})",
                    b[4 * j + 2],
                    b[4 * j + 3]
                )));
            }
        }
        let scores = scores.as_ref().map(flat);
        if let Some((_, shape)) = &scores {
            check_shape("scores", shape, Some(n), &[])?;
        }
        let radii = radii.as_ref().map(flat);
        if let Some((_, shape)) = &radii {
            check_shape("radii", shape, Some(n), &[])?;
        }
        let features = features.as_ref().map(flat);
        let mut dim = 0;
        if let Some((_, shape)) = &features {
            let rows_ok = shape.len() == 2 && shape[0] == n;
            if !(rows_ok || (n == 0 && shape == &[0])) {
                return Err(PyValueError::new_err(format!(
                    "features: expected shape ({n}, D), got {shape:?}"
                )));
            }
            dim = shape.get(1).copied().unwrap_or(0);
        }
        let mut detections = Vec::with_capacity(n);
        for j in 0..n {
            let m = &means[3 * j..3 * j + 3];
            let c = &covs[9 * j..9 * j + 9];
            let mut d = Detection::new(
                [m[0], m[1], m[2]],
                [[c[0], c[1], c[2]], [c[3], c[4], c[5]], [c[6], c[7], c[8]]],
            );
            if let Some((b, _)) = &boxes {
                d.bbox = Some([b[4 * j], b[4 * j + 1], b[4 * j + 2], b[4 * j + 3]]);
            }
            if let Some((s, _)) = &scores {
                d.score = Some(s[j]);
            }
            if let Some((r, _)) = &radii {
                d.radius = Some(r[j]);
            }
            if let Some((f, _)) = &features {
                d.feature = Some(&f[dim * j..dim * (j + 1)]);
            }
            detections.push(d);
        }
        let camera = camera.as_ref().map(|c| &c.inner);
        let ids = self
            .inner
            .step_with_camera(&detections, time, camera)
            .map_err(value_error)?;
        Ok(PyArray1::from_vec(
            py,
            ids.into_iter().map(|id| id as i64).collect(),
        ))
    }

    /// The world model, objects in creation order, as a dict of arrays.
    ///
    /// Keys: ``"id"`` (K,) int64, ``"mean"`` (K, 3), ``"cov"`` (K, 3, 3), ``"box"`` (K, 4)
    /// (NaN if no box was ever given), ``"hits"`` (K,) int64 detections assigned, and also
    /// ``"score"`` (K,) last score (NaN if none), ``"time_since_update"`` (K,) int64 steps
    /// since last detected, ``"gallery_size"`` (K,) int64, ``"existence"`` (K,) float64
    /// log-odds that the object exists (constant with visibility off), ``"active"`` (K,) bool
    /// (False once the existence fell below the threshold: no longer associated),
    /// ``"radius"`` (K,) mean radius of its detections (NaN if none gave one).
    fn objects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let objects = self.inner.objects();
        let k = objects.len();
        let mut ids = Vec::with_capacity(k);
        let mut means = Vec::with_capacity(3 * k);
        let mut covs: Vec<f64> = Vec::with_capacity(9 * k);
        let mut boxes = Vec::with_capacity(4 * k);
        let mut hits = Vec::with_capacity(k);
        let mut scores = Vec::with_capacity(k);
        let mut ages = Vec::with_capacity(k);
        let mut gallery = Vec::with_capacity(k);
        let mut existence = Vec::with_capacity(k);
        let mut active = Vec::with_capacity(k);
        let mut radius = Vec::with_capacity(k);
        for o in objects {
            ids.push(o.id() as i64);
            means.extend(o.mean());
            covs.extend(o.cov().iter().flatten());
            boxes.extend(o.bbox().unwrap_or([f64::NAN; 4]));
            hits.push(o.hits() as i64);
            scores.push(o.score().unwrap_or(f64::NAN));
            ages.push(o.time_since_update() as i64);
            gallery.push(o.gallery().len() as i64);
            existence.push(o.existence());
            active.push(o.is_active());
            radius.push(o.radius().unwrap_or(f64::NAN));
        }
        let out = PyDict::new(py);
        out.set_item("id", PyArray1::from_vec(py, ids))?;
        out.set_item("mean", PyArray1::from_vec(py, means).reshape([k, 3])?)?;
        out.set_item("cov", PyArray1::from_vec(py, covs).reshape([k, 3, 3])?)?;
        out.set_item("box", PyArray1::from_vec(py, boxes).reshape([k, 4])?)?;
        out.set_item("hits", PyArray1::from_vec(py, hits))?;
        out.set_item("score", PyArray1::from_vec(py, scores))?;
        out.set_item("time_since_update", PyArray1::from_vec(py, ages))?;
        out.set_item("gallery_size", PyArray1::from_vec(py, gallery))?;
        out.set_item("existence", PyArray1::from_vec(py, existence))?;
        out.set_item("active", PyArray1::from_vec(py, active))?;
        out.set_item("radius", PyArray1::from_vec(py, radius))?;
        Ok(out)
    }

    /// For every object (creation order): is it expected visible from ``camera`` now (on the
    /// current world model, without predicting)? The test the next ``step`` with this camera
    /// applies before association. (K,) bool; ``ValueError`` with ``visibility="off"``.
    fn expected_visible<'py>(
        &self,
        py: Python<'py>,
        camera: PyRef<'py, PyCamera>,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let v = self
            .inner
            .expected_visible(&camera.inner)
            .map_err(value_error)?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// Number of objects in the world model.
    fn __len__(&self) -> usize {
        self.inner.objects().len()
    }

    /// ``lambda``, the weight of the appearance cost.
    #[getter]
    fn appearance_weight(&self) -> f64 {
        self.inner.config().appearance_weight
    }

    #[getter]
    fn position_gate(&self) -> f64 {
        self.inner.config().position_gate
    }

    #[getter]
    fn feature_gate(&self) -> Option<f64> {
        self.inner.config().feature_gate
    }

    #[getter]
    fn process_noise(&self) -> f64 {
        self.inner.config().process_noise
    }

    /// ``"step"`` or ``"recording_time"``: what the process noise is counted per.
    #[getter]
    fn process_noise_clock(&self) -> &'static str {
        clock_name(self.inner.config().process_noise_clock)
    }

    #[getter]
    fn covariance(&self) -> &'static str {
        covariance_name(self.inner.config().covariance)
    }

    #[getter]
    fn gallery_budget(&self) -> Option<usize> {
        self.inner.config().gallery_budget
    }

    #[getter]
    fn max_age(&self) -> Option<u64> {
        self.inner.config().max_age
    }

    /// Matches after creation that confirm a new object (0: every object is confirmed).
    #[getter]
    fn n_init(&self) -> u64 {
        self.inner.config().n_init
    }

    /// Whether the public code's soft position gate replaces the paper's hard one.
    #[getter]
    fn soft_gate(&self) -> bool {
        self.inner.config().soft_gate
    }

    /// ``"off"``, ``"frustum"`` or ``"occlusion"``.
    #[getter]
    fn visibility(&self) -> &'static str {
        visibility_name(self.inner.config().visibility.mode)
    }

    /// The visibility options (``sensor_range``, margins, ``default_radius``, evidence
    /// increments, start, threshold and cap, ``delete_inactive``) as a dict.
    #[getter]
    fn visibility_options<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        visibility_items(&out, &self.inner.config().visibility)?;
        out.del_item("visibility")?;
        Ok(out)
    }

    /// Feature dimension fixed by the first features given, or None.
    #[getter]
    fn feature_dim(&self) -> Option<usize> {
        self.inner.feature_dim()
    }

    /// Counts from the latest step: ``pairs`` (active objects x detections),
    /// ``position_allowed``, ``feature_distances`` (gallery distances computed), ``allowed``
    /// (by both gates), ``matched``, ``expected_visible`` (objects the step's camera should
    /// see), ``deactivated`` (objects that became inactive).
    fn last_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.last_stats();
        let out = PyDict::new(py);
        out.set_item("pairs", s.pairs)?;
        out.set_item("position_allowed", s.position_allowed)?;
        out.set_item("feature_distances", s.feature_distances)?;
        out.set_item("allowed", s.allowed)?;
        out.set_item("matched", s.matched)?;
        out.set_item("expected_visible", s.expected_visible)?;
        out.set_item("deactivated", s.deactivated)?;
        out.set_item("tentative_deleted", s.tentative_deleted)?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "Tracker(appearance_weight={}, position_gate={}, feature_gate={}, process_noise={}, \
             covariance={:?}, gallery_budget={}, max_age={}, process_noise_clock={:?}, \
             visibility={:?}, n_init={}, soft_gate={}; {} objects)",
            c.appearance_weight,
            c.position_gate,
            c.feature_gate.map_or("None".into(), |v| v.to_string()),
            c.process_noise,
            self.covariance(),
            c.gallery_budget.map_or("None".into(), |v| v.to_string()),
            c.max_age.map_or("None".into(), |v| v.to_string()),
            self.process_noise_clock(),
            self.visibility(),
            c.n_init,
            if c.soft_gate { "True" } else { "False" },
            self.inner.objects().len()
        )
    }
}

/// The Python name of a covariance mode (the `covariance` argument's values).
fn covariance_name(mode: CovarianceMode) -> &'static str {
    match mode {
        CovarianceMode::Track => "track",
        CovarianceMode::Innovation => "innovation",
    }
}

fn parse_covariance(name: &str) -> PyResult<CovarianceMode> {
    match name {
        "track" => Ok(CovarianceMode::Track),
        "innovation" => Ok(CovarianceMode::Innovation),
        other => Err(PyValueError::new_err(format!(
            "covariance: must be \"track\" or \"innovation\", got {other:?}"
        ))),
    }
}

/// The Python name of a process-noise clock (the `process_noise_clock` argument's values).
fn clock_name(clock: ProcessNoiseClock) -> &'static str {
    match clock {
        ProcessNoiseClock::Step => "step",
        ProcessNoiseClock::RecordingTime => "recording_time",
    }
}

fn parse_clock(name: &str) -> PyResult<ProcessNoiseClock> {
    match name {
        "step" => Ok(ProcessNoiseClock::Step),
        "recording_time" => Ok(ProcessNoiseClock::RecordingTime),
        other => Err(PyValueError::new_err(format!(
            "process_noise_clock: must be \"step\" or \"recording_time\", got {other:?}"
        ))),
    }
}

/// The Python name of a visibility mode (the `visibility` argument's values).
fn visibility_name(mode: VisibilityMode) -> &'static str {
    match mode {
        VisibilityMode::Off => "off",
        VisibilityMode::Frustum => "frustum",
        VisibilityMode::Occlusion => "occlusion",
    }
}

fn parse_visibility(name: &str) -> PyResult<VisibilityMode> {
    match name {
        "off" => Ok(VisibilityMode::Off),
        "frustum" => Ok(VisibilityMode::Frustum),
        "occlusion" => Ok(VisibilityMode::Occlusion),
        other => Err(PyValueError::new_err(format!(
            "visibility: must be \"off\", \"frustum\" or \"occlusion\", got {other:?}"
        ))),
    }
}

/// The visibility options as `Tracker` keyword arguments, into `out`.
fn visibility_items(out: &Bound<'_, PyDict>, v: &VisibilityConfig) -> PyResult<()> {
    out.set_item("visibility", visibility_name(v.mode))?;
    out.set_item("sensor_range", v.sensor_range)?;
    out.set_item("image_margin", v.image_margin)?;
    out.set_item("depth_margin", v.depth_margin)?;
    out.set_item("occlusion_margin", v.occlusion_margin)?;
    out.set_item("default_radius", v.default_radius)?;
    out.set_item("existence_hit", v.existence_hit)?;
    out.set_item("existence_miss", v.existence_miss)?;
    out.set_item("existence_initial", v.existence_initial)?;
    out.set_item("existence_threshold", v.existence_threshold)?;
    out.set_item("existence_max", v.existence_max)?;
    out.set_item("delete_inactive", v.delete_inactive)?;
    Ok(())
}

/// `TrackerConfig::default()` as the keyword arguments of `Tracker`.
fn default_config<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
    let d = TrackerConfig::default();
    let out = PyDict::new(py);
    out.set_item("appearance_weight", d.appearance_weight)?;
    out.set_item("position_gate", d.position_gate)?;
    out.set_item("feature_gate", d.feature_gate)?;
    out.set_item("process_noise", d.process_noise)?;
    out.set_item("covariance", covariance_name(d.covariance))?;
    out.set_item("gallery_budget", d.gallery_budget)?;
    out.set_item("max_age", d.max_age)?;
    out.set_item("process_noise_clock", clock_name(d.process_noise_clock))?;
    out.set_item("n_init", d.n_init)?;
    out.set_item("soft_gate", d.soft_gate)?;
    visibility_items(&out, &d.visibility)?;
    Ok(out)
}

/// One intrinsic of the dataset's dict: a finite number (``width``/``height``: a positive
/// integer).
fn intrinsic(d: &Bound<'_, PyAny>, key: &str) -> PyResult<f64> {
    let item = d.get_item(key).map_err(|_| {
        PyValueError::new_err(format!(
            "intrinsics.{key} missing (intrinsics must hold fx, fy, cx, cy, width, height)"
        ))
    })?;
    if item.is_instance_of::<pyo3::types::PyBool>() {
        return Err(PyValueError::new_err(format!(
            "intrinsics.{key} must be a number, got {item}"
        )));
    }
    item.extract::<f64>().map_err(|_| {
        PyValueError::new_err(format!("intrinsics.{key} must be a number, got {item}"))
    })
}

fn image_side(d: &Bound<'_, PyAny>, key: &str) -> PyResult<usize> {
    let v = intrinsic(d, key)?;
    if !(v.is_finite()
        && v >= 1.0
        && v.fract() == 0.0
        && v <= minksort::visibility::MAX_IMAGE_SIDE as f64)
    {
        return Err(PyValueError::new_err(format!(
            "intrinsics.{key} must be an integer in 1..={}, got {v}",
            minksort::visibility::MAX_IMAGE_SIDE
        )));
    }
    Ok(v as usize)
}

/// A frame's camera for ``Tracker.step(..., camera=...)``: pinhole intrinsics, pose and an
/// optional depth image, validated here.
///
/// Parameters
/// ----------
/// intrinsics:
///     The dataset's dict ``{"fx", "fy", "cx", "cy", "width", "height"}`` (pixels; OpenCV
///     camera frame: x right, y down, z forward).
/// T_world_camera:
///     (4, 4) rigid pose, camera -> world (rotation orthonormal with determinant +1 to 1e-5,
///     last row ``[0, 0, 0, 1]``), as in poses.json.
/// depth:
///     Optional (height, width) z-depth in metres (0 = no return), e.g. a frame's ``depth``
///     from ``SequenceReader``; copied (as float32).
///
/// Raises ``ValueError`` naming the field: a missing or non-numeric intrinsic, a focal length
/// that is not finite and > 0, a non-finite principal point, a non-integer image size, a pose
/// that is not a finite rigid 4 x 4, a depth of the wrong shape or with NaN, inf or negative
/// values.
#[pyclass(name = "Camera", module = "minksort", frozen)]
pub struct PyCamera {
    inner: Camera<'static>,
    t_world_camera: [[f64; 4]; 4],
}

#[pymethods]
impl PyCamera {
    #[new]
    #[pyo3(signature = (intrinsics, T_world_camera, depth=None))]
    #[allow(non_snake_case)]
    fn new(
        intrinsics: &Bound<'_, PyAny>,
        T_world_camera: PyArrayLikeDyn<'_, f64, AllowTypeChange>,
        depth: Option<PyArrayLikeDyn<'_, f32, AllowTypeChange>>,
    ) -> PyResult<Self> {
        let k = Intrinsics {
            fx: intrinsic(intrinsics, "fx")?,
            fy: intrinsic(intrinsics, "fy")?,
            cx: intrinsic(intrinsics, "cx")?,
            cy: intrinsic(intrinsics, "cy")?,
            width: image_side(intrinsics, "width")?,
            height: image_side(intrinsics, "height")?,
        };
        let (pose, shape) = flat(&T_world_camera);
        if shape != [4, 4] {
            return Err(PyValueError::new_err(format!(
                "T_world_camera: expected shape (4, 4), got {shape:?}"
            )));
        }
        let t: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| pose[4 * r + c]));
        let depth = match &depth {
            None => None,
            Some(d) => {
                if d.shape() != [k.height, k.width] {
                    return Err(PyValueError::new_err(format!(
                        "depth: expected shape (height, width) = ({}, {}) as the intrinsics, got {:?}",
                        k.height,
                        k.width,
                        d.shape()
                    )));
                }
                Some(Cow::Owned(flat(d).0.into_owned()))
            }
        };
        let inner = Camera::new(k, t, depth).map_err(value_error)?;
        Ok(Self {
            inner,
            t_world_camera: t,
        })
    }

    /// The intrinsics as the dataset's dict (``width``, ``height`` ints).
    #[getter]
    fn intrinsics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let k = self.inner.intrinsics();
        let out = PyDict::new(py);
        out.set_item("fx", k.fx)?;
        out.set_item("fy", k.fy)?;
        out.set_item("cx", k.cx)?;
        out.set_item("cy", k.cy)?;
        out.set_item("width", k.width)?;
        out.set_item("height", k.height)?;
        Ok(out)
    }

    /// The pose, camera -> world, (4, 4).
    #[getter]
    #[allow(non_snake_case)]
    fn T_world_camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = self.t_world_camera.iter().flatten().copied().collect();
        Ok(PyArray1::from_vec(py, flat).reshape([4, 4])?.into_any())
    }

    /// The depth image (height, width) float32 (a copy), or None.
    #[getter]
    fn depth<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let k = self.inner.intrinsics();
        match self.inner.depth() {
            None => Ok(None),
            Some(d) => Ok(Some(
                PyArray1::from_slice(py, d)
                    .reshape([k.height, k.width])?
                    .into_any(),
            )),
        }
    }

    /// The camera centre in the world, (3,).
    #[getter]
    fn centre<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.inner.centre().to_vec())
    }

    fn __repr__(&self) -> String {
        let k = self.inner.intrinsics();
        let c = self.inner.centre();
        format!(
            "Camera({}x{}, fx={}, fy={}, centre=[{:.4}, {:.4}, {:.4}], depth={})",
            k.width,
            k.height,
            k.fx,
            k.fy,
            c[0],
            c[1],
            c[2],
            if self.inner.depth().is_some() {
                "yes"
            } else {
                "None"
            }
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTracker>()?;
    m.add_class::<PyCamera>()?;
    m.add("CHI2_95_3DOF", minksort::CHI2_95_3DOF)?;
    m.add("TRACKER_DEFAULTS", default_config(m.py())?)?;
    Ok(())
}
