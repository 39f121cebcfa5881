//! Checkpoints: safetensors files with the architecture, voxel size, feature dimension,
//! training ids, feature gate and training metadata in the header's `__metadata__`.
//!
//! Tensors (all f32, row-major): `conv{i}.weight` (27, cin, cout), `bn{i}.weight`,
//! `bn{i}.bias`, `bn{i}.running_mean`, `bn{i}.running_var` (c), `fc1.weight` (D, hidden),
//! `fc1.bias`, `fc2.weight` (hidden, classes), `fc2.bias`, `centres` (classes, D).
//! Writes are atomic (temporary file in the same folder, then rename).

use crate::error::{NetError, Result};
use crate::feature_net::FeatureNet;
use crate::kernel_map::KERNEL_VOLUME;
use crate::model::{Architecture, Params};
use safetensors::tensor::{Dtype, SafeTensors};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Value of the `format` metadata key.
pub const FORMAT: &str = "minksort-featurenet/1";

/// Largest JSON header a checkpoint may have (16 MiB; the safetensors crate allows 100 MB).
/// Ours are a few kB plus the training history (~300 bytes per epoch). Parsing JSON
/// allocates up to ~34x its length (a `serde_json::Value` per number of a long array), so
/// this bounds what a header can make the loader allocate; the tensor data costs ~3x its
/// length (read, converted, and the architecture's buffers).
pub const MAX_HEADER_BYTES: u64 = 16 << 20;

fn ck_err(path: &Path, reason: impl Into<String>) -> NetError {
    NetError::Checkpoint {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Expected tensor names and shapes of an architecture with `classes` ids.
fn expected_shapes(arch: &Architecture, classes: usize) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    for (i, l) in arch.conv_layers().iter().enumerate() {
        out.push((
            format!("conv{i}.weight"),
            vec![KERNEL_VOLUME, l.cin, l.cout],
        ));
        for s in ["weight", "bias", "running_mean", "running_var"] {
            out.push((format!("bn{i}.{s}"), vec![l.cout]));
        }
    }
    let (d, h) = (arch.feature_dim(), arch.hidden);
    out.push(("fc1.weight".into(), vec![d, h]));
    out.push(("fc1.bias".into(), vec![h]));
    out.push(("fc2.weight".into(), vec![h, classes]));
    out.push(("fc2.bias".into(), vec![classes]));
    out.push(("centres".into(), vec![classes, d]));
    out
}

fn tensors_of(p: &Params<f32>) -> Vec<(String, &Vec<f32>)> {
    let mut out = Vec::new();
    for i in 0..p.conv.len() {
        out.push((format!("conv{i}.weight"), &p.conv[i]));
        out.push((format!("bn{i}.weight"), &p.bn_gamma[i]));
        out.push((format!("bn{i}.bias"), &p.bn_beta[i]));
        out.push((format!("bn{i}.running_mean"), &p.bn_mean[i]));
        out.push((format!("bn{i}.running_var"), &p.bn_var[i]));
    }
    out.push(("fc1.weight".into(), &p.fc1_w));
    out.push(("fc1.bias".into(), &p.fc1_b));
    out.push(("fc2.weight".into(), &p.fc2_w));
    out.push(("fc2.bias".into(), &p.fc2_b));
    out.push(("centres".into(), &p.centres));
    out
}

impl FeatureNet {
    /// Serialises the network to safetensors bytes.
    ///
    /// The header is written here rather than by `safetensors::serialize` because that
    /// function emits `__metadata__` in hash-map order, and the same seed must give the same
    /// bytes. Layout as the format requires: u64 little-endian header length, the JSON header
    /// (space-padded to a multiple of 8), then the tensors back to back in name order.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let shapes = expected_shapes(&self.arch, self.params.num_classes);
        let mut tensors: Vec<(String, &Vec<f32>, Vec<usize>)> = Vec::new();
        for ((n, v), (_, s)) in tensors_of(&self.params).into_iter().zip(shapes) {
            if v.len() != s.iter().product::<usize>() {
                return Err(NetError::InvalidInput(format!(
                    "cannot save: tensor {n} has {} values but the architecture needs shape {s:?}",
                    v.len()
                )));
            }
            tensors.push((n, v, s));
        }
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let mut meta = BTreeMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert(
            "architecture".to_string(),
            serde_json::to_string(&self.arch).unwrap(),
        );
        meta.insert("voxel_size".to_string(), self.arch.voxel_size.to_string());
        meta.insert("feature_dim".to_string(), self.feature_dim().to_string());
        meta.insert(
            "classes".to_string(),
            serde_json::to_string(&self.classes).unwrap(),
        );
        meta.insert("seed".to_string(), self.seed.to_string());
        meta.insert(
            "feature_gate".to_string(),
            self.feature_gate
                .map_or("null".to_string(), |t| format!("{t:.17e}")),
        );
        if let Some(t) = &self.training {
            meta.insert("training".to_string(), t.to_string());
        }
        let mut header = serde_json::Map::new();
        header.insert("__metadata__".into(), serde_json::to_value(&meta).unwrap());
        let mut offset = 0usize;
        for (n, v, s) in &tensors {
            let len = v.len() * 4;
            header.insert(
                n.clone(),
                serde_json::json!({"dtype": "F32", "shape": s, "data_offsets": [offset, offset + len]}),
            );
            offset += len;
        }
        let mut hbytes = serde_json::to_vec(&serde_json::Value::Object(header)).unwrap();
        while !hbytes.len().is_multiple_of(8) {
            hbytes.push(b' ');
        }
        let mut buf = Vec::with_capacity(8 + hbytes.len() + offset);
        buf.extend_from_slice(&(hbytes.len() as u64).to_le_bytes());
        buf.extend_from_slice(&hbytes);
        for (_, v, _) in &tensors {
            buf.extend(bytes(v));
        }
        Ok(buf)
    }

    /// Writes a checkpoint atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let buf = self.to_bytes()?;
        let name = path
            .file_name()
            .ok_or_else(|| ck_err(path, "not a file path"))?;
        let tmp = path.with_file_name(format!(
            ".{}.tmp-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        let io = |e: std::io::Error| NetError::Io {
            path: path.display().to_string(),
            source: e,
        };
        // a failed write (a full disk) must not leave its partial temporary file behind
        std::fs::write(&tmp, &buf).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e)
        })?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e)
        })
    }

    /// Reads a checkpoint; the architecture comes from its header and every tensor is
    /// checked against it.
    pub fn load(path: impl AsRef<Path>) -> Result<FeatureNet> {
        let path = path.as_ref();
        let buf = std::fs::read(path).map_err(|e| NetError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_bytes(&buf, path)
    }

    /// Like [`FeatureNet::load`], and fails unless the checkpoint has architecture `expected`.
    pub fn load_expecting(path: impl AsRef<Path>, expected: &Architecture) -> Result<FeatureNet> {
        let net = Self::load(path.as_ref())?;
        if &net.arch != expected {
            return Err(ck_err(
                path.as_ref(),
                format!(
                    "architecture differs: checkpoint has {}, expected {}",
                    serde_json::to_string(&net.arch).unwrap(),
                    serde_json::to_string(expected).unwrap()
                ),
            ));
        }
        Ok(net)
    }

    /// Parses checkpoint bytes (`path` only names the source in errors).
    pub fn from_bytes(buf: &[u8], path: &Path) -> Result<FeatureNet> {
        if let Some(prefix) = buf.get(..8) {
            let n = u64::from_le_bytes(prefix.try_into().unwrap_or([0; 8]));
            if n > MAX_HEADER_BYTES {
                return Err(ck_err(
                    path,
                    format!(
                        "not a safetensors file or corrupt header (its length field says \
                         {n} bytes, more than the limit of {MAX_HEADER_BYTES}, MAX_HEADER_BYTES)"
                    ),
                ));
            }
        }
        let (_, header) = SafeTensors::read_metadata(buf).map_err(|e| {
            ck_err(
                path,
                format!("not a safetensors file or corrupt header ({e})"),
            )
        })?;
        let st = SafeTensors::deserialize(buf)
            .map_err(|e| ck_err(path, format!("corrupt safetensors data ({e})")))?;
        let meta = header
            .metadata()
            .clone()
            .ok_or_else(|| ck_err(path, "no __metadata__ (not a MinkSORT checkpoint)"))?;
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| ck_err(path, format!("metadata key {k:?} missing")))
        };
        let format = get("format")?;
        if format != FORMAT {
            return Err(ck_err(path, format!("format {format:?} is not {FORMAT:?}")));
        }
        let arch: Architecture = serde_json::from_str(get("architecture")?)
            .map_err(|e| ck_err(path, format!("metadata \"architecture\" unreadable: {e}")))?;
        arch.validate().map_err(|e| ck_err(path, e.to_string()))?;
        let classes: Vec<i64> = serde_json::from_str(get("classes")?)
            .map_err(|e| ck_err(path, format!("metadata \"classes\" unreadable: {e}")))?;
        // class index i is id classes[i]: two indices for one id would make its
        // classification target ambiguous
        let mut sorted = classes.clone();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(ck_err(
                path,
                format!("metadata \"classes\" lists id {} more than once", w[0]),
            ));
        }
        let fd: usize = get("feature_dim")?
            .parse()
            .map_err(|_| ck_err(path, "metadata \"feature_dim\" is not an integer"))?;
        if fd != arch.feature_dim() {
            return Err(ck_err(
                path,
                format!(
                    "feature_dim {fd} does not match the architecture's {}",
                    arch.feature_dim()
                ),
            ));
        }
        let gate = get("feature_gate")?;
        let feature_gate = if gate == "null" {
            None
        } else {
            let tau = gate
                .parse::<f64>()
                .map_err(|_| ck_err(path, format!("feature_gate {gate:?} is not a number")))?;
            // a cosine distance lies in [0, 2]; anything else is a corrupt or edited file
            if !(0.0..=2.0).contains(&tau) {
                return Err(ck_err(
                    path,
                    format!("feature_gate {gate} is not in [0, 2]"),
                ));
            }
            Some(tau)
        };
        let seed: u64 = get("seed")?
            .parse()
            .map_err(|_| ck_err(path, "metadata \"seed\" is not an integer"))?;
        let training = match meta.get("training") {
            Some(t) => Some(
                serde_json::from_str(t)
                    .map_err(|e| ck_err(path, format!("metadata \"training\" unreadable: {e}")))?,
            ),
            None => None,
        };
        let expected = expected_shapes(&arch, classes.len());
        if st.len() != expected.len() {
            return Err(ck_err(
                path,
                format!(
                    "{} tensors, the architecture has {}",
                    st.len(),
                    expected.len()
                ),
            ));
        }
        let mut values: HashMap<String, Vec<f32>> = HashMap::new();
        for (name, shape) in &expected {
            let t = st
                .tensor(name)
                .map_err(|_| ck_err(path, format!("tensor {name:?} missing")))?;
            if t.dtype() != Dtype::F32 {
                return Err(ck_err(
                    path,
                    format!("tensor {name:?} is {:?}, expected F32", t.dtype()),
                ));
            }
            if t.shape() != shape.as_slice() {
                return Err(ck_err(
                    path,
                    format!(
                        "tensor {name:?} has shape {:?}, the architecture needs {shape:?}",
                        t.shape()
                    ),
                ));
            }
            let v: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if v.iter().any(|x| !x.is_finite()) {
                return Err(ck_err(
                    path,
                    format!("tensor {name:?} holds non-finite values"),
                ));
            }
            // batch norm divides by sqrt(running_var + eps): a negative variance gives NaN
            // features (or a division by ~0) on the first embed
            if name.ends_with(".running_var") {
                if let Some(x) = v.iter().find(|x| **x < 0.0) {
                    return Err(ck_err(
                        path,
                        format!("tensor {name:?} holds a negative variance ({x})"),
                    ));
                }
            }
            values.insert(name.clone(), v);
        }
        let mut take = |n: &str| values.remove(n).unwrap();
        let nl = arch.widths.len();
        let mut p = Params::<f32>::init(&arch, 0, 0);
        for i in 0..nl {
            p.conv[i] = take(&format!("conv{i}.weight"));
            p.bn_gamma[i] = take(&format!("bn{i}.weight"));
            p.bn_beta[i] = take(&format!("bn{i}.bias"));
            p.bn_mean[i] = take(&format!("bn{i}.running_mean"));
            p.bn_var[i] = take(&format!("bn{i}.running_var"));
        }
        p.fc1_w = take("fc1.weight");
        p.fc1_b = take("fc1.bias");
        p.fc2_w = take("fc2.weight");
        p.fc2_b = take("fc2.bias");
        p.centres = take("centres");
        p.num_classes = classes.len();
        Ok(FeatureNet {
            arch,
            params: p,
            classes,
            feature_gate,
            seed,
            training,
        })
    }
}
