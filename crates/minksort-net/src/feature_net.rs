//! [`FeatureNet`]: the network with its parameters, training ids and feature gate; embedding
//! of clouds and training.

use crate::augment::Augmentation;
use crate::error::{invalid, Result};
use crate::kernel_map::BatchGeometry;
use crate::loss::{centre_loss, cross_entropy, triplet_loss};
use crate::model::{
    backward_pooled, forward_eval_pooled, forward_pooled, stack_into, Architecture, Forward,
    LossInputs, Mode, Params, Pool, Prepared,
};
use crate::optim::AdamW;
use crate::rng::shuffle;
use crate::voxel::{centroid, validate_cloud};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Clouds embedded per forward pass.
pub const EMBED_BATCH: usize = 64;

/// Which loss trains the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LossKind {
    /// Softmax cross-entropy over the training ids.
    Ce,
    /// CE + centre loss on the normalised features.
    CeCentre,
    /// CE + batch-hard triplet loss on the pooled features before normalisation (PK-sampled
    /// batches, weight `triplet_weight`). With weight 1 on the normalised features the
    /// batch-hard term collapsed the features on simulated tomatoes (train top-1 3 %,
    /// tau 0.02); see `TrainConfig::default` for the weight.
    CeTriplet,
}

impl LossKind {
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "ce" => Ok(LossKind::Ce),
            "ce+center" => Ok(LossKind::CeCentre),
            "ce+triplet" => Ok(LossKind::CeTriplet),
            _ => Err(invalid(format!(
                "loss must be \"ce\", \"ce+center\" or \"ce+triplet\", got {s:?}"
            ))),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            LossKind::Ce => "ce",
            LossKind::CeCentre => "ce+center",
            LossKind::CeTriplet => "ce+triplet",
        }
    }
}

/// Training options.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub loss: LossKind,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Warm-up length in epochs (linear from lr/10), then cosine decay to `lr * lr_floor`.
    pub warmup_epochs: f64,
    pub lr_floor: f64,
    pub centre_weight: f64,
    pub triplet_weight: f64,
    pub triplet_margin: f64,
    /// Samples per id in a triplet batch (P x K sampling).
    pub triplet_k: usize,
    pub augment: Augmentation,
    /// Share of each id's clouds held out for validation when no validation set is given.
    pub val_fraction: f64,
    pub seed: u64,
    /// Early stopping: training ends once the validation loss has not improved for this many
    /// epochs, and the network keeps the weights of its best epoch (0 = off: every epoch).
    /// Needs validation clouds of trained ids. Left out of a checkpoint's config when 0, so
    /// that a checkpoint trained without it is the file it always was.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub patience: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            loss: LossKind::Ce,
            epochs: 40,
            batch_size: 32,
            lr: 2e-3,
            weight_decay: 1e-4,
            warmup_epochs: 1.0,
            lr_floor: 0.02,
            centre_weight: 0.5,
            // measured end to end (2 simulated plants, 45 ids, 25 epochs): weight 1.0 stops
            // the classifier from learning (train top-1 5 %), 0.1 trains (28 %; 31 % with 0)
            triplet_weight: 0.1,
            triplet_margin: 0.3,
            triplet_k: 4,
            augment: Augmentation::default(),
            val_fraction: 0.2,
            seed: 0,
            patience: 0,
        }
    }
}

/// One epoch of the training curves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    pub epoch: usize,
    pub lr: f64,
    pub train_loss: f64,
    pub train_acc: f64,
    /// Cross-entropy and top-1 on validation clouds whose id was trained (eval mode).
    pub val_loss: Option<f64>,
    pub val_acc: Option<f64>,
}

/// Clouds with labels and optional centres (`None` = each cloud's centroid).
#[derive(Clone, Copy, Debug)]
pub struct LabelledClouds<'a> {
    pub clouds: &'a [&'a [f32]],
    pub labels: &'a [i64],
    pub centres: Option<&'a [[f32; 3]]>,
}

/// What `fit` returns besides the trained network.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct History {
    pub epochs: Vec<EpochStats>,
    /// Where tau came from: "validation" (given or held out) or "train" (no repeated id in
    /// the validation clouds).
    pub gate_source: String,
    pub train_size: usize,
    pub val_size: usize,
    /// With early stopping: the epoch (1-based) whose weights the network keeps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_epoch: Option<usize>,
}

/// The MinkSORT appearance network.
///
/// ```
/// use minksort_net::{Architecture, FeatureNet, LabelledClouds, TrainConfig};
/// // two synthetic "tomatoes": a small red and a large orange ball of points
/// fn ball(r: f32, rgb: [f32; 3], seed: u32) -> Vec<f32> {
///     (0..300).flat_map(|i| {
///         let (u, v) = (i as f32 * 0.618 + seed as f32, i as f32 * 0.37);
///         let (t, p) = (u * 6.283 % 6.283, (v % 3.14) - 1.57);
///         [r * p.cos() * t.cos(), r * p.cos() * t.sin(), r * p.sin(), rgb[0], rgb[1], rgb[2]]
///     }).collect()
/// }
/// let arch = Architecture { widths: vec![8, 8, 8, 8, 8, 8], hidden: 8, voxel_size: 0.006, ..Default::default() };
/// let mut net = FeatureNet::new(arch, 0).unwrap();
/// let clouds: Vec<Vec<f32>> = (0..8).map(|i| if i % 2 == 0 { ball(0.02, [0.9, 0.1, 0.1], i) } else { ball(0.035, [0.9, 0.5, 0.1], i) }).collect();
/// let refs: Vec<&[f32]> = clouds.iter().map(|c| c.as_slice()).collect();
/// let labels = [1, 2, 1, 2, 1, 2, 1, 2];
/// let cfg = TrainConfig { epochs: 2, batch_size: 4, ..Default::default() };
/// let hist = net.fit(LabelledClouds { clouds: &refs, labels: &labels, centres: None }, None, &cfg, &mut |_| true).unwrap();
/// assert_eq!(hist.epochs.len(), 2);
/// let feats = net.embed(&refs, None).unwrap();          // (8 x 8), unit rows
/// assert_eq!(feats.len(), 8 * net.feature_dim());
/// assert!(net.feature_gate.is_some());
/// ```
#[derive(Clone, Debug)]
pub struct FeatureNet {
    pub arch: Architecture,
    pub params: Params<f32>,
    /// Training id of each class index, ascending.
    pub classes: Vec<i64>,
    /// tau: cosine-distance gate for the tracker (set by `fit` or a checkpoint).
    pub feature_gate: Option<f64>,
    pub seed: u64,
    /// Free-form training metadata (config and curves), stored in checkpoints.
    pub training: Option<serde_json::Value>,
}

/// Resolves the centre of cloud `i`.
pub(crate) fn centre_of(
    points: &[f32],
    centres: Option<&[[f32; 3]]>,
    i: usize,
) -> Result<[f32; 3]> {
    match centres {
        Some(c) => {
            let c = c[i];
            if c.iter().any(|v| !v.is_finite()) {
                return Err(invalid(format!("centre {i} is not finite: {c:?}")));
            }
            Ok(c)
        }
        None => Ok(centroid(points)),
    }
}

pub(crate) fn check_set(set: &LabelledClouds<'_>, what: &str) -> Result<()> {
    if set.clouds.len() != set.labels.len() {
        return Err(invalid(format!(
            "{what}: {} clouds but {} labels",
            set.clouds.len(),
            set.labels.len()
        )));
    }
    if let Some(c) = set.centres {
        if c.len() != set.clouds.len() {
            return Err(invalid(format!(
                "{what}: {} clouds but {} centres",
                set.clouds.len(),
                c.len()
            )));
        }
    }
    for (i, c) in set.clouds.iter().enumerate() {
        validate_cloud(c, &format!("{what} cloud {i}"))?;
    }
    Ok(())
}

impl FeatureNet {
    /// A freshly initialised network (no classifier until `fit`).
    pub fn new(arch: Architecture, seed: u64) -> Result<Self> {
        arch.validate()?;
        let params = Params::init(&arch, 0, seed);
        Ok(Self {
            arch,
            params,
            classes: vec![],
            feature_gate: None,
            seed,
            training: None,
        })
    }

    pub fn feature_dim(&self) -> usize {
        self.arch.feature_dim()
    }

    /// Voxelises and builds kernel maps of clouds in parallel (validation first, so a bad
    /// cloud is reported by index before any work).
    pub fn prepare(
        &self,
        clouds: &[&[f32]],
        centres: Option<&[[f32; 3]]>,
        what: &str,
    ) -> Result<Vec<Prepared>> {
        if let Some(c) = centres {
            if c.len() != clouds.len() {
                return Err(invalid(format!(
                    "{} clouds but {} centres",
                    clouds.len(),
                    c.len()
                )));
            }
        }
        for (i, c) in clouds.iter().enumerate() {
            validate_cloud(c, &format!("{what} {i}"))?;
            centre_of(c, centres, i)?;
        }
        clouds
            .par_iter()
            .enumerate()
            .map(|(i, c)| {
                Prepared::new(
                    c,
                    centre_of(c, centres, i)?,
                    &self.arch,
                    &format!("{what} {i}"),
                )
            })
            .collect()
    }

    /// Unit-norm features of prepared clouds, `(M x D)` row-major.
    pub fn embed_prepared(&self, prepared: &[Prepared]) -> Vec<f32> {
        let mut out = Vec::with_capacity(prepared.len() * self.feature_dim());
        self.eval_batches(prepared, false, |f, _| out.extend_from_slice(&f.feat));
        out
    }

    /// Eval-mode forward passes over `prepared` in batches of [`EMBED_BATCH`], buffers
    /// recycled from batch to batch; `each(forward, batch index)`.
    fn eval_batches(
        &self,
        prepared: &[Prepared],
        classify: bool,
        mut each: impl FnMut(&Forward<f32>, usize),
    ) {
        let mut ws = StepWorkspace::default();
        for (bi, chunk) in prepared.chunks(EMBED_BATCH).enumerate() {
            let x0 = stack_into(chunk, &mut ws.x0, &mut ws.geo);
            let f = forward_eval_pooled(
                &self.arch,
                &self.params,
                &ws.geo,
                x0,
                classify,
                &mut ws.pool,
            );
            each(&f, bi);
            ws.recycle(f);
        }
    }

    /// Unit-norm appearance features `(M x D)` of XYZRGB clouds (`centres`: the detections'
    /// sphere centres; `None` centres each cloud on its centroid).
    pub fn embed(&self, clouds: &[&[f32]], centres: Option<&[[f32; 3]]>) -> Result<Vec<f32>> {
        let prepared = self.prepare(clouds, centres, "cloud")?;
        let out = self.embed_prepared(&prepared);
        // the promise is unit rows: a degenerate input (e.g. every voxel feature zero) pools to
        // a zero or non-finite vector, which is an error rather than a feature
        let d = self.feature_dim().max(1);
        for (i, row) in out.chunks(d).enumerate() {
            let n2: f32 = row.iter().map(|x| x * x).sum();
            if !n2.is_finite() || n2 < 0.25 {
                return Err(invalid(format!(
                    "cloud {i}: the network gives no usable feature for it (norm {}); \
                     check its coordinates and colours",
                    n2.sqrt()
                )));
            }
        }
        Ok(out)
    }

    /// Class logits in evaluation mode plus the cross-entropy / top-1 on labelled clouds.
    pub(crate) fn evaluate(&self, prepared: &[Prepared], classes: &[usize]) -> (f64, f64) {
        let (mut loss, mut correct) = (0.0, 0usize);
        let labels: Vec<&[usize]> = classes.chunks(EMBED_BATCH).collect();
        self.eval_batches(prepared, true, |f, bi| {
            let lab = labels[bi];
            let (l, _, c) = cross_entropy(&f.logits, lab, self.params.num_classes);
            loss += l as f64 * lab.len() as f64;
            correct += c;
        });
        let n = classes.len().max(1) as f64;
        (loss / n, correct as f64 / n)
    }

    /// One optimisation step on a prepared batch; returns (mean loss, #correct top-1).
    pub fn train_step(
        &mut self,
        prepared: &[Prepared],
        labels: &[usize],
        cfg: &TrainConfig,
        opt: &mut AdamW,
        decay: &[bool],
        lr: f64,
    ) -> (f64, usize) {
        self.train_step_in(
            &mut StepWorkspace::default(),
            prepared,
            labels,
            cfg,
            opt,
            decay,
            lr,
        )
    }

    /// [`Self::train_step`] with buffers kept in `ws` from step to step.
    #[allow(clippy::too_many_arguments)]
    pub fn train_step_in(
        &mut self,
        ws: &mut StepWorkspace<f32>,
        prepared: &[Prepared],
        labels: &[usize],
        cfg: &TrainConfig,
        opt: &mut AdamW,
        decay: &[bool],
        lr: f64,
    ) -> (f64, usize) {
        let (loss, g, correct) =
            loss_and_gradients_in(&self.arch, &mut self.params, prepared, labels, cfg, ws);
        let gref: Vec<&Vec<f32>> = g.trainable_mut().into_iter().map(|(t, _)| &*t).collect();
        let mut ps: Vec<&mut Vec<f32>> = self
            .params
            .trainable_mut()
            .into_iter()
            .map(|(t, _)| t)
            .collect();
        opt.step(&mut ps, &gref, decay, lr);
        (loss, correct)
    }
}

/// The configured loss of a training-mode forward pass and its gradients with respect to
/// what the network produced.
pub struct LossGradients<F> {
    /// Total loss (cross-entropy + the weighted extra term).
    pub total: f64,
    /// Top-1 hits of the classifier.
    pub correct: usize,
    pub dlogits: Vec<F>,
    /// Gradient on the normalised features (centre loss).
    pub dfeat: Option<Vec<F>>,
    /// Gradient on the pooled features (triplet loss).
    pub dpooled: Option<Vec<F>>,
    /// Gradient on the loss centres (centre loss).
    pub dcentres: Option<Vec<F>>,
}

/// The loss step: cross-entropy on the logits plus the configured extra term.
pub fn batch_loss<F: crate::Float>(
    arch: &Architecture,
    params: &Params<F>,
    fwd: &Forward<F>,
    labels: &[usize],
    cfg: &TrainConfig,
) -> LossGradients<F> {
    let (ce, dlogits, correct) = cross_entropy(&fwd.logits, labels, params.num_classes);
    let mut out = LossGradients {
        total: ce.to_f64(),
        correct,
        dlogits,
        dfeat: None,
        dpooled: None,
        dcentres: None,
    };
    let d = arch.feature_dim();
    match cfg.loss {
        LossKind::Ce => {}
        LossKind::CeCentre => {
            let w = F::from_f64(cfg.centre_weight);
            let (l, df, dc) = centre_loss(&fwd.feat, labels, &params.centres, d);
            out.total += cfg.centre_weight * l.to_f64();
            out.dfeat = Some(df.into_iter().map(|v| v * w).collect());
            out.dcentres = Some(dc.into_iter().map(|v| v * w).collect());
        }
        LossKind::CeTriplet => {
            let w = F::from_f64(cfg.triplet_weight);
            let (l, df, _) = triplet_loss(&fwd.pooled, labels, d, F::from_f64(cfg.triplet_margin));
            out.total += cfg.triplet_weight * l.to_f64();
            out.dpooled = Some(df.into_iter().map(|v| v * w).collect());
        }
    }
    out
}

/// Training-mode forward + backward of the configured loss on one batch.
/// Returns (total loss, gradients, #correct top-1).
pub fn loss_and_gradients<F: crate::Float>(
    arch: &Architecture,
    params: &mut Params<F>,
    prepared: &[Prepared],
    labels: &[usize],
    cfg: &TrainConfig,
) -> (f64, Params<F>, usize) {
    let mut ws = StepWorkspace::default();
    let (loss, _, correct) = loss_and_gradients_in(arch, params, prepared, labels, cfg, &mut ws);
    (loss, ws.grads.take().unwrap(), correct)
}

/// What a training loop keeps from step to step so that steps allocate almost nothing: the
/// activation buffers, the gradients and the batch's kernel maps.
#[derive(Debug, Default)]
pub struct StepWorkspace<F> {
    pool: Pool<F>,
    grads: Option<Params<F>>,
    x0: Vec<F>,
    geo: BatchGeometry,
}

impl<F: crate::Float> StepWorkspace<F> {
    fn recycle(&mut self, mut f: Forward<F>) {
        self.x0 = std::mem::take(&mut f.x0);
        f.recycle(&mut self.pool);
    }
}

/// [`loss_and_gradients`] with buffers kept in `ws`; the gradients are borrowed from it.
/// The named steps of one batch: stack -> forward -> loss -> backward.
pub fn loss_and_gradients_in<'w, F: crate::Float>(
    arch: &Architecture,
    params: &mut Params<F>,
    prepared: &[Prepared],
    labels: &[usize],
    cfg: &TrainConfig,
    ws: &'w mut StepWorkspace<F>,
) -> (f64, &'w mut Params<F>, usize) {
    let x0 = stack_into(prepared, &mut ws.x0, &mut ws.geo);
    let mut fwd = forward_pooled(arch, params, &ws.geo, x0, Mode::Train, true, &mut ws.pool);
    let loss = batch_loss(arch, params, &fwd, labels, cfg);
    let reuse = ws.grads.as_ref().is_some_and(|g| {
        g.num_classes == params.num_classes
            && g.conv
                .iter()
                .map(Vec::len)
                .eq(params.conv.iter().map(Vec::len))
    });
    if !reuse {
        ws.grads = Some(params.zeros_like());
    }
    let g = ws.grads.as_mut().unwrap();
    let inputs = LossInputs {
        dlogits: Some(&loss.dlogits),
        dfeat: loss.dfeat.as_deref(),
        dpooled: loss.dpooled.as_deref(),
    };
    backward_pooled(arch, params, &ws.geo, &fwd, inputs, g, &mut ws.pool);
    match loss.dcentres {
        Some(dc) => g.centres = dc,
        None => g.centres.iter_mut().for_each(|v| *v = F::ZERO),
    }
    ws.x0 = std::mem::take(&mut fwd.x0);
    fwd.recycle(&mut ws.pool);
    (loss.total, g, loss.correct)
}

/// An epoch's batches of training rows: a shuffled pass (CE, centre) or P x K id sampling
/// (triplet: every batch holds K clouds of each of P ids, so each anchor has positives).
pub(crate) fn make_batches(
    cfg: &TrainConfig,
    by_class: &[Vec<usize>],
    n: usize,
    steps: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<Vec<usize>> {
    if cfg.loss != LossKind::CeTriplet {
        let mut order: Vec<usize> = (0..n).collect();
        shuffle(rng, &mut order);
        return order.chunks(cfg.batch_size).map(|c| c.to_vec()).collect();
    }
    let k = cfg.triplet_k.max(2);
    let p = (cfg.batch_size / k).max(2);
    let eligible: Vec<usize> = (0..by_class.len())
        .filter(|&c| by_class[c].len() >= 2)
        .collect();
    let pool: Vec<usize> = if eligible.len() >= 2 {
        eligible
    } else {
        (0..by_class.len()).collect()
    };
    (0..steps)
        .map(|_| {
            let mut ids = pool.clone();
            shuffle(rng, &mut ids);
            ids.truncate(p);
            let mut batch = Vec::with_capacity(p * k);
            for c in ids {
                let mut rows = by_class[c].clone();
                shuffle(rng, &mut rows);
                batch.extend_from_slice(&rows[..k.min(rows.len())]);
            }
            batch
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{tomato_cloud, TomatoLook};

    fn small_net_and_batch() -> (FeatureNet, Vec<Prepared>) {
        let arch = Architecture {
            widths: vec![8, 8],
            strides: vec![1, 2],
            hidden: 8,
            voxel_size: 0.005,
            ..Default::default()
        };
        let net = FeatureNet::new(arch, 1).unwrap();
        let clouds: Vec<Vec<f32>> = (0..4)
            .map(|i| tomato_cloud(TomatoLook::of_id(i), [0.0; 3], 80, i))
            .collect();
        let refs: Vec<&[f32]> = clouds.iter().map(|c| c.as_slice()).collect();
        let prepared = net.prepare(&refs, None, "cloud").unwrap();
        (net, prepared)
    }

    /// A workspace carried from one network to another with a different classifier gives the
    /// gradients a fresh workspace gives: its gradient buffers are rebuilt, not reused.
    #[test]
    fn a_workspace_moves_between_networks_of_other_classifiers() {
        let (net, prepared) = small_net_and_batch();
        let cfg = TrainConfig::default();
        let mut ws = StepWorkspace::<f32>::default();
        for classes in [3usize, 5, 2] {
            let mut p = net.params.clone();
            p.init_classifier(&net.arch, classes, 7);
            let labels: Vec<usize> = (0..4).map(|i| i % classes).collect();
            let (l1, g1, c1) =
                loss_and_gradients_in(&net.arch, &mut p.clone(), &prepared, &labels, &cfg, &mut ws);
            let g1 = g1.clone();
            let (l2, g2, c2) = loss_and_gradients(&net.arch, &mut p, &prepared, &labels, &cfg);
            assert_eq!(l1.to_bits(), l2.to_bits(), "{classes} classes");
            assert_eq!(c1, c2);
            assert!(g1 == g2, "{classes} classes: gradients differ");
        }
    }

    /// `train_step` is `train_step_in` with a fresh workspace: the same loss, hits and step.
    #[test]
    fn train_step_is_one_step_in_a_fresh_workspace() {
        let (mut a, prepared) = small_net_and_batch();
        a.params.init_classifier(&a.arch, 2, 2);
        let (mut b, before) = (a.clone(), a.params.clone());
        let sizes: Vec<usize> = a
            .params
            .trainable_mut()
            .iter()
            .map(|(t, _)| t.len())
            .collect();
        let decay: Vec<bool> = a.params.trainable_mut().iter().map(|(_, d)| *d).collect();
        let (mut oa, mut ob) = (AdamW::new(&sizes, 0.01), AdamW::new(&sizes, 0.01));
        let cfg = TrainConfig::default();
        let labels = [0, 1, 0, 1];
        let ra = a.train_step(&prepared, &labels, &cfg, &mut oa, &decay, 1e-3);
        let mut ws = StepWorkspace::default();
        let rb = b.train_step_in(&mut ws, &prepared, &labels, &cfg, &mut ob, &decay, 1e-3);
        assert!(ra.0.is_finite() && ra.0 > 0.0, "{ra:?}");
        assert_eq!((ra.0.to_bits(), ra.1), (rb.0.to_bits(), rb.1));
        assert!(a.params == b.params && a.params != before);
    }

    /// Between steps the workspace keeps the pass's input buffer for the next batch's stack
    /// and its other activation buffers in its pool.
    #[test]
    fn the_step_workspace_keeps_a_pass_buffers() {
        let pass = Forward {
            x0: vec![0.5f32; 6],
            outs: vec![vec![0.5; 300]],
            bn: Vec::new(),
            pooled: Vec::new(),
            pool_arg: Vec::new(),
            feat: Vec::new(),
            norms: Vec::new(),
            hidden: Vec::new(),
            logits: Vec::new(),
        };
        let mut ws = StepWorkspace::<f32>::default();
        ws.recycle(pass);
        assert!(ws.x0.capacity() >= 6);
        assert!(ws.pool.empty(200).capacity() >= 300);
    }
}
