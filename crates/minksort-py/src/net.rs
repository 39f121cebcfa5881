//! Bindings of `minksort-net`: the `FeatureNet` class. Clouds arrive as C-contiguous float32
//! `(N, 6)` arrays (the Python wrapper in `minksort/features.py` converts); the heavy work
//! runs with the GIL released (`py.detach`).

use minksort_net::{
    Architecture, Augmentation, EpochStats, FeatureNet, LabelledClouds, LossKind, NetError,
    TrainConfig,
};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

fn to_py(e: NetError) -> PyErr {
    match e {
        NetError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// Borrowed flat slices of `(N, 6)` float32 arrays; errors name the cloud.
fn slices<'a>(arrays: &'a [PyReadonlyArray2<'_, f32>], what: &str) -> PyResult<Vec<&'a [f32]>> {
    arrays
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let s = a.shape();
            if s[1] != 6 {
                return Err(PyValueError::new_err(format!(
                    "{what} {i} has shape ({}, {}): expected (N, 6) XYZRGB",
                    s[0], s[1]
                )));
            }
            a.as_slice()
                .map_err(|_| PyValueError::new_err(format!("{what} {i} is not C-contiguous")))
        })
        .collect()
}

fn centres_of(
    c: Option<PyReadonlyArray2<'_, f32>>,
    n: usize,
    what: &str,
) -> PyResult<Option<Vec<[f32; 3]>>> {
    let Some(c) = c else { return Ok(None) };
    let s = c.shape();
    if s[0] != n || s[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "{what} has shape ({}, {}): expected ({n}, 3)",
            s[0], s[1]
        )));
    }
    let v = c
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} is not C-contiguous")))?;
    Ok(Some(
        v.chunks_exact(3).map(|r| [r[0], r[1], r[2]]).collect(),
    ))
}

/// The MinkSORT sparse-convolutional appearance network (native part).
#[pyclass(name = "FeatureNet", module = "minksort._native")]
#[derive(Clone)]
pub struct PyFeatureNet {
    net: FeatureNet,
}

#[pymethods]
impl PyFeatureNet {
    #[new]
    #[pyo3(signature = (seed=0, widths=None, strides=None, hidden=None, pooling=None, voxel_size=None, coord_scale=None))]
    fn new(
        seed: u64,
        widths: Option<Vec<usize>>,
        strides: Option<Vec<u8>>,
        hidden: Option<usize>,
        pooling: Option<String>,
        voxel_size: Option<f32>,
        coord_scale: Option<f32>,
    ) -> PyResult<Self> {
        let d = Architecture::default();
        let arch = Architecture {
            widths: widths.unwrap_or(d.widths),
            strides: strides.unwrap_or(d.strides),
            hidden: hidden.unwrap_or(d.hidden),
            pooling: pooling.unwrap_or(d.pooling),
            voxel_size: voxel_size.unwrap_or(d.voxel_size),
            coord_scale: coord_scale.unwrap_or(d.coord_scale),
        };
        Ok(Self {
            net: FeatureNet::new(arch, seed).map_err(to_py)?,
        })
    }

    /// Trains `nets[k]` with `losses[k]` on the same clouds and options, in one pass over the
    /// batches (`minksort_net::FeatureNet::fit_many`); returns one history dict per network.
    /// `callback(k, stats)` follows each epoch of network `k`. Omitted (None) numbers take the
    /// crate's defaults (`TRAIN_DEFAULTS`). The one training entry: `FeatureNet.fit` in Python
    /// is this with one network.
    #[staticmethod]
    #[pyo3(signature = (nets, losses, clouds, labels, epochs=None, val_clouds=None, val_labels=None, centres=None,
        val_centres=None, batch_size=None, lr=None, weight_decay=None, augment=true, val_fraction=None,
        train_seed=None, callback=None, centre_weight=None, triplet_weight=None, triplet_margin=None,
        patience=None))]
    #[allow(clippy::too_many_arguments)]
    fn fit_many<'py>(
        py: Python<'py>,
        nets: Vec<PyRefMut<'py, Self>>,
        losses: Vec<String>,
        clouds: Vec<PyReadonlyArray2<'py, f32>>,
        labels: Vec<i64>,
        epochs: Option<usize>,
        val_clouds: Option<Vec<PyReadonlyArray2<'py, f32>>>,
        val_labels: Option<Vec<i64>>,
        centres: Option<PyReadonlyArray2<'py, f32>>,
        val_centres: Option<PyReadonlyArray2<'py, f32>>,
        batch_size: Option<usize>,
        lr: Option<f64>,
        weight_decay: Option<f64>,
        augment: bool,
        val_fraction: Option<f64>,
        train_seed: Option<u64>,
        callback: Option<Py<PyAny>>,
        centre_weight: Option<f64>,
        triplet_weight: Option<f64>,
        triplet_margin: Option<f64>,
        patience: Option<usize>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        if nets.len() != losses.len() {
            return Err(PyValueError::new_err(format!(
                "{} networks but {} losses",
                nets.len(),
                losses.len()
            )));
        }
        let opts = FitOptions {
            epochs,
            batch_size,
            lr,
            weight_decay,
            augment,
            val_fraction,
            train_seed,
            centre_weight,
            triplet_weight,
            triplet_margin,
            patience,
        };
        let cfgs = nets
            .iter()
            .zip(&losses)
            .map(|(n, l)| opts.config(l, n.net.seed))
            .collect::<PyResult<Vec<_>>>()?;
        let data = FitData::new(clouds, labels, val_clouds, val_labels, centres, val_centres)?;
        let mut work: Vec<FeatureNet> = nets.iter().map(|n| n.net.clone()).collect();
        let hists = fit_nets(py, &mut work, &cfgs, &data, callback)?;
        for (mut n, w) in nets.into_iter().zip(work) {
            n.net = w;
        }
        hists.iter().map(|h| history_dict(py, h)).collect()
    }

    /// `(M, D)` float32 unit-norm features.
    #[pyo3(signature = (clouds, centres=None))]
    fn embed<'py>(
        &self,
        py: Python<'py>,
        clouds: Vec<PyReadonlyArray2<'py, f32>>,
        centres: Option<PyReadonlyArray2<'py, f32>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let s = slices(&clouds, "cloud")?;
        let c = centres_of(centres, s.len(), "centres")?;
        let net = &self.net;
        let feats = py.detach(|| net.embed(&s, c.as_deref())).map_err(to_py)?;
        let d = net.feature_dim();
        let m = s.len();
        Ok(PyArray1::from_vec(py, feats).reshape([m, d])?.into_any())
    }

    /// Writes a safetensors checkpoint (atomic).
    fn save(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let net = &self.net;
        py.detach(|| net.save(&path)).map_err(to_py)
    }

    /// Reads a checkpoint.
    #[staticmethod]
    fn load(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let net = py.detach(|| FeatureNet::load(&path)).map_err(to_py)?;
        Ok(Self { net })
    }

    #[getter]
    fn feature_gate(&self) -> Option<f64> {
        self.net.feature_gate
    }
    #[getter]
    fn feature_dim(&self) -> usize {
        self.net.feature_dim()
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.net.seed
    }
    #[getter]
    fn classes(&self) -> Vec<i64> {
        self.net.classes.clone()
    }
    /// The architecture as a JSON string (as stored in checkpoints).
    #[getter]
    fn architecture_json(&self) -> String {
        serde_json::to_string(&self.net.arch).unwrap()
    }
    /// Training metadata (config and curves) as a JSON string, or None before training.
    #[getter]
    fn training_json(&self) -> Option<String> {
        self.net.training.as_ref().map(|t| t.to_string())
    }
    /// The checkpoint bytes (what `save` writes), e.g. to compare two trainings.
    fn parameters_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(PyBytes::new(py, &self.net.to_bytes().map_err(to_py)?))
    }
}

/// The training options `fit_many` takes; None = the crate's default.
struct FitOptions {
    epochs: Option<usize>,
    batch_size: Option<usize>,
    lr: Option<f64>,
    weight_decay: Option<f64>,
    augment: bool,
    val_fraction: Option<f64>,
    train_seed: Option<u64>,
    centre_weight: Option<f64>,
    triplet_weight: Option<f64>,
    triplet_margin: Option<f64>,
    patience: Option<usize>,
}

impl FitOptions {
    /// The config of a network of seed `net_seed` trained with `loss`.
    fn config(&self, loss: &str, net_seed: u64) -> PyResult<TrainConfig> {
        let d = TrainConfig::default();
        Ok(TrainConfig {
            loss: LossKind::parse(loss).map_err(to_py)?,
            epochs: self.epochs.unwrap_or(d.epochs),
            batch_size: self.batch_size.unwrap_or(d.batch_size),
            lr: self.lr.unwrap_or(d.lr),
            weight_decay: self.weight_decay.unwrap_or(d.weight_decay),
            augment: if self.augment {
                Augmentation::default()
            } else {
                Augmentation::none()
            },
            val_fraction: self.val_fraction.unwrap_or(d.val_fraction),
            seed: self.train_seed.unwrap_or(net_seed),
            centre_weight: self.centre_weight.unwrap_or(d.centre_weight),
            triplet_weight: self.triplet_weight.unwrap_or(d.triplet_weight),
            triplet_margin: self.triplet_margin.unwrap_or(d.triplet_margin),
            patience: self.patience.unwrap_or(d.patience),
            ..d
        })
    }
}

/// The clouds of a fit, checked, borrowed from the Python arrays.
struct FitData<'py> {
    clouds: Vec<PyReadonlyArray2<'py, f32>>,
    labels: Vec<i64>,
    centres: Option<Vec<[f32; 3]>>,
    val_clouds: Vec<PyReadonlyArray2<'py, f32>>,
    val_labels: Vec<i64>,
    val_centres: Option<Vec<[f32; 3]>>,
}

impl<'py> FitData<'py> {
    fn new(
        clouds: Vec<PyReadonlyArray2<'py, f32>>,
        labels: Vec<i64>,
        val_clouds: Option<Vec<PyReadonlyArray2<'py, f32>>>,
        val_labels: Option<Vec<i64>>,
        centres: Option<PyReadonlyArray2<'py, f32>>,
        val_centres: Option<PyReadonlyArray2<'py, f32>>,
    ) -> PyResult<Self> {
        let centres = centres_of(centres, clouds.len(), "centres")?;
        let val_clouds = val_clouds.unwrap_or_default();
        let val_centres = centres_of(val_centres, val_clouds.len(), "val_centres")?;
        let val_labels = val_labels.unwrap_or_default();
        if val_clouds.len() != val_labels.len() {
            return Err(PyValueError::new_err(format!(
                "{} validation clouds but {} validation labels",
                val_clouds.len(),
                val_labels.len()
            )));
        }
        Ok(FitData {
            clouds,
            labels,
            centres,
            val_clouds,
            val_labels,
            val_centres,
        })
    }
}

/// Trains `nets` (one config each) with the GIL released; the callback gets `(k, stats)`.
/// Ctrl-C or a callback's exception stops training and is raised; the networks are changed
/// only on success.
fn fit_nets(
    py: Python<'_>,
    nets: &mut [FeatureNet],
    cfgs: &[TrainConfig],
    data: &FitData<'_>,
    callback: Option<Py<PyAny>>,
) -> PyResult<Vec<minksort_net::History>> {
    let train = slices(&data.clouds, "cloud")?;
    let val = slices(&data.val_clouds, "validation cloud")?;
    // (the arrays stay behind: only the borrowed numbers go where the GIL is released)
    let (labels, centres) = (&data.labels, data.centres.as_deref());
    let (val_labels, val_centres) = (&data.val_labels, data.val_centres.as_deref());
    let mut work: Vec<FeatureNet> = nets.to_vec();
    let mut cb_err: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut progress = |k: usize, s: &EpochStats| -> bool {
            if cb_err.is_some() {
                // an error ends every network's training (at its next epoch); the first is raised
                return false;
            }
            Python::attach(|py| {
                if let Err(e) = py.check_signals() {
                    cb_err = Some(e);
                    return false;
                }
                let Some(cb) = &callback else { return true };
                let r = (|| -> PyResult<bool> {
                    let d = PyDict::new(py);
                    d.set_item("epoch", s.epoch)?;
                    d.set_item("lr", s.lr)?;
                    d.set_item("train_loss", s.train_loss)?;
                    d.set_item("train_acc", s.train_acc)?;
                    d.set_item("val_loss", s.val_loss)?;
                    d.set_item("val_acc", s.val_acc)?;
                    let out = cb.call1(py, (k, d))?;
                    // returning False stops training; None or True continues
                    Ok(!out.bind(py).is(pyo3::types::PyBool::new(py, false)))
                })();
                r.unwrap_or_else(|e| {
                    cb_err = Some(e);
                    false
                })
            })
        };
        let train_set = LabelledClouds {
            clouds: &train,
            labels,
            centres,
        };
        let val_set = if val.is_empty() {
            None
        } else {
            Some(LabelledClouds {
                clouds: &val,
                labels: val_labels,
                centres: val_centres,
            })
        };
        FeatureNet::fit_many(&mut work, train_set, val_set, cfgs, &mut progress)
    });
    if let Some(e) = cb_err {
        return Err(e);
    }
    let hists = result.map_err(to_py)?;
    nets.clone_from_slice(&work);
    Ok(hists)
}

/// A history as `fit` returns it: per-epoch lists and the run's facts.
fn history_dict<'py>(
    py: Python<'py>,
    hist: &minksort_net::History,
) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    let col = |f: &dyn Fn(&EpochStats) -> Option<f64>| {
        hist.epochs.iter().map(f).collect::<Vec<Option<f64>>>()
    };
    out.set_item(
        "epoch",
        hist.epochs.iter().map(|e| e.epoch).collect::<Vec<_>>(),
    )?;
    out.set_item("lr", col(&|e| Some(e.lr)))?;
    out.set_item("train_loss", col(&|e| Some(e.train_loss)))?;
    out.set_item("train_acc", col(&|e| Some(e.train_acc)))?;
    out.set_item("val_loss", col(&|e| e.val_loss))?;
    out.set_item("val_acc", col(&|e| e.val_acc))?;
    out.set_item("gate_source", &hist.gate_source)?;
    out.set_item("train_size", hist.train_size)?;
    out.set_item("val_size", hist.val_size)?;
    if let Some(b) = hist.best_epoch {
        out.set_item("best_epoch", b)?;
    }
    Ok(out)
}

/// The defaults of `FeatureNet.fit`'s numeric keywords (`TrainConfig::default()`).
fn train_defaults<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
    let d = TrainConfig::default();
    let out = PyDict::new(py);
    out.set_item("epochs", d.epochs)?;
    out.set_item("batch_size", d.batch_size)?;
    out.set_item("lr", d.lr)?;
    out.set_item("weight_decay", d.weight_decay)?;
    out.set_item("val_fraction", d.val_fraction)?;
    out.set_item("centre_weight", d.centre_weight)?;
    out.set_item("triplet_weight", d.triplet_weight)?;
    out.set_item("triplet_margin", d.triplet_margin)?;
    out.set_item("patience", d.patience)?;
    Ok(out)
}

/// The paper's feature gate tau for any features: the 0.95 quantile, over every occurrence of
/// an id that occurs more than once, of its smallest cosine distance to another occurrence of
/// the same id (the gate `FeatureNet.fit` computes on its validation clouds). `features`:
/// (M, D) float32 unit rows; `labels`: (M,) ids. None when no id occurs twice.
#[pyfunction]
fn feature_gate(
    features: PyReadonlyArray2<'_, f32>,
    labels: numpy::PyReadonlyArray1<'_, i64>,
) -> PyResult<Option<f64>> {
    let shape = features.shape();
    let (m, dim) = (shape[0], shape[1]);
    if labels.len() != m {
        return Err(PyValueError::new_err(format!(
            "labels: expected shape ({m},) for {m} features, got ({},)",
            labels.len()
        )));
    }
    let feats: Vec<f32> = features.as_array().iter().copied().collect();
    let labels: Vec<i64> = labels.as_array().iter().copied().collect();
    Ok(minksort_net::gate::feature_gate(&feats, &labels, dim))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFeatureNet>()?;
    m.add_function(wrap_pyfunction!(feature_gate, m)?)?;
    m.add("TRAIN_DEFAULTS", train_defaults(m.py())?)?;
    Ok(())
}
