//! The training loop of [`FeatureNet::fit`], one named step at a time:
//!
//! ```text
//! Trainer::new      check the config, list the ids, split off validation clouds, voxelise
//!                   what never changes (validation; training without augmentation), size
//!                   the classifier and the optimiser
//! per epoch:
//!   batches         a shuffled pass, or P x K id sampling for the triplet loss
//!   per batch:
//!     prepare_batch augment + voxelise + kernel maps (or the cached clouds)
//!     step          learning rate -> forward -> loss -> backward -> AdamW
//!   validate        eval-mode cross-entropy / top-1 on validation clouds of trained ids
//!   record          EpochStats into the history; `progress` may stop training
//! feature_gate      tau on the validation clouds (the training clouds if no id repeats)
//! ```
//!
//! [`FeatureNet::fit_many`] runs several such loops in step, one network each, on the same
//! clouds: where two networks draw the same batch (same rows, seed, augmentation and input
//! geometry; the CE and CE+centre losses do, P x K triplet batches do not) the batch is
//! augmented and voxelised once for both. Each network's numbers are those of its own `fit`.
//!
//! Every random draw comes from a stream derived from `cfg.seed` and the step's position
//! (epoch, batch, sample), so a run does not depend on the thread count.

use crate::error::{invalid, Result};
use crate::feature_net::{
    centre_of, check_set, make_batches, EpochStats, FeatureNet, History, LabelledClouds,
    StepWorkspace, TrainConfig,
};
use crate::gate;
use crate::model::Prepared;
use crate::optim::{learning_rate, AdamW};
use crate::rng::{shuffle, stream};
use crate::voxel::POINT_CHANNELS;
use crate::Architecture;
use rayon::prelude::*;

/// A training cloud: points, class index, centre.
type TrainItem<'a> = (&'a [f32], usize, [f32; 3]);
/// A validation cloud: points, id (possibly never trained), centre.
type ValItem<'a> = (&'a [f32], i64, [f32; 3]);

/// Checks the options that `fit` takes from the user.
fn check_config(cfg: &TrainConfig) -> Result<()> {
    if cfg.batch_size < 2 || cfg.epochs == 0 {
        return Err(invalid("batch_size must be >= 2 and epochs >= 1"));
    }
    if !(cfg.lr > 0.0 && cfg.lr.is_finite()) {
        return Err(invalid(format!(
            "lr must be positive and finite, got {}",
            cfg.lr
        )));
    }
    if cfg.patience > 0 && cfg.val_fraction == 0.0 {
        return Err(invalid(
            "patience (early stopping) needs validation clouds: val_fraction is 0",
        ));
    }
    if !(0.0..1.0).contains(&cfg.val_fraction) {
        return Err(invalid(format!(
            "val_fraction must be in [0, 1), got {}",
            cfg.val_fraction
        )));
    }
    for (name, v) in [
        ("weight_decay", cfg.weight_decay),
        ("centre_weight", cfg.centre_weight),
        ("triplet_weight", cfg.triplet_weight),
        ("triplet_margin", cfg.triplet_margin),
    ] {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(invalid(format!("{name} must be finite and >= 0, got {v}")));
        }
    }
    Ok(())
}

/// The distinct training ids, ascending (class index = position).
fn class_ids(labels: &[i64]) -> Result<Vec<i64>> {
    let mut classes: Vec<i64> = labels.to_vec();
    classes.sort_unstable();
    classes.dedup();
    if classes.len() < 2 {
        return Err(invalid(format!(
            "training needs at least 2 distinct ids, got {}",
            classes.len()
        )));
    }
    Ok(classes)
}

/// Rows of `train` to train on and to hold out: a seeded `val_fraction` of each id with at
/// least 4 clouds (at least 2 held out), nothing when a validation set is given.
fn split(
    train: &LabelledClouds<'_>,
    classes: &[i64],
    has_val: bool,
    cfg: &TrainConfig,
) -> (Vec<usize>, Vec<usize>) {
    if has_val || cfg.val_fraction == 0.0 {
        return ((0..train.clouds.len()).collect(), vec![]);
    }
    let mut rng = stream(cfg.seed, 3);
    let (mut tr, mut held) = (vec![], vec![]);
    for &id in classes {
        let mut idx: Vec<usize> = (0..train.labels.len())
            .filter(|&i| train.labels[i] == id)
            .collect();
        shuffle(&mut rng, &mut idx);
        let n_hold = if idx.len() >= 4 {
            ((idx.len() as f64 * cfg.val_fraction).round() as usize).max(2)
        } else {
            0
        };
        held.extend_from_slice(&idx[..n_hold]);
        tr.extend_from_slice(&idx[n_hold..]);
    }
    tr.sort_unstable();
    held.sort_unstable();
    (tr, held)
}

/// Augmented clouds are voxelised inside the loop: their extent is checked before training
/// starts so that no error can surface later (a failed fit changes nothing).
fn check_extents(items: &[TrainItem<'_>], voxel_size: f32) -> Result<()> {
    let max_extent = 0.5 * crate::coords::COORD_LIMIT as f64 * voxel_size as f64;
    for (i, (c, _, ctr)) in items.iter().enumerate() {
        let far = c
            .chunks_exact(POINT_CHANNELS)
            .map(|p| {
                (0..3)
                    .map(|a| (p[a] - ctr[a]).abs() as f64)
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        if far > max_extent {
            return Err(invalid(format!(
                "train cloud {i} has a point {far:.1} m from its centre (limit {max_extent:.0} m): wrong centre or units?"
            )));
        }
    }
    Ok(())
}

/// Voxels and kernel maps of un-augmented training clouds.
fn prepare_train(items: &[TrainItem<'_>], arch: &Architecture) -> Result<Vec<Prepared>> {
    items
        .par_iter()
        .enumerate()
        .map(|(i, (c, _, ctr))| Prepared::new(c, *ctr, arch, &format!("train cloud {i}")))
        .collect()
}

/// State of one `fit`: the data as the loop sees it, the optimiser and the schedule.
pub(crate) struct Trainer<'a> {
    cfg: &'a TrainConfig,
    arch: Architecture,
    /// Training id of each class index.
    classes: Vec<i64>,
    train_items: Vec<TrainItem<'a>>,
    /// Training rows of each class (for P x K batches).
    by_class: Vec<Vec<usize>>,
    /// Voxelised training clouds when they are not augmented (fixed coordinates).
    cached_train: Option<Vec<Prepared>>,
    val_items: Vec<ValItem<'a>>,
    val_prepared: Vec<Prepared>,
    /// Validation clouds whose id is trained, and that id's class index.
    val_known_prep: Vec<Prepared>,
    val_known_cls: Vec<usize>,
    opt: AdamW,
    /// Activation and gradient buffers kept from step to step.
    ws: StepWorkspace<f32>,
    decay: Vec<bool>,
    steps_per_epoch: usize,
    total_steps: usize,
    warmup: usize,
    /// Optimisation steps taken.
    step: usize,
    /// Early stopping: the best validation loss so far, its epoch and the weights then.
    best: Option<(f64, usize, crate::model::Params<f32>)>,
    /// Epochs since the validation loss last improved.
    since_best: usize,
}

/// What identifies a batch's augmented, voxelised clouds: equal keys, equal `Prepared`s.
#[derive(PartialEq)]
struct BatchKey<'k> {
    seed: u64,
    epoch: usize,
    batch: usize,
    augment: &'k crate::augment::Augmentation,
    arch: &'k Architecture,
    /// Per sample: its row (part of the random stream's key), the cloud's address and length,
    /// and its centre's bits.
    rows: Vec<(usize, usize, usize, [u32; 3])>,
}

/// Running sums of one epoch's training steps.
#[derive(Default)]
struct EpochSums {
    loss: f64,
    correct: usize,
    seen: usize,
    lr: f64,
}

// `fit` lives beside the loop it runs, so that feature_net (the model) does not import the
// trainer that imports it: the dependency goes one way, trainer -> feature_net.
impl FeatureNet {
    /// Trains the network as ID classification on `train` (labels are arbitrary ids) and sets
    /// `feature_gate`. Without `val`, a seeded share (`cfg.val_fraction`) of each id's clouds
    /// (ids with at least 4 clouds, at least 2 held out) is held out. `progress` is called
    /// after each epoch; returning false stops training early.
    pub fn fit(
        &mut self,
        train: LabelledClouds<'_>,
        val: Option<LabelledClouds<'_>>,
        cfg: &TrainConfig,
        progress: &mut dyn FnMut(&EpochStats) -> bool,
    ) -> Result<History> {
        let hist = Trainer::new(self, train, val, cfg)?.run(self, progress)?;
        self.training = Some(serde_json::json!({
            "config": cfg,
            "history": hist,
        }));
        Ok(hist)
    }

    /// Trains `nets[k]` with `cfgs[k]` on the same clouds, every network's epochs in step
    /// (module docs): the result of each is that of `nets[k].fit(train, val, &cfgs[k], ..)`,
    /// bit for bit, but a batch that several networks draw alike is augmented and voxelised
    /// once. `progress(k, stats)` follows each epoch of network `k`; false stops that one.
    /// On an error no network is changed.
    pub fn fit_many(
        nets: &mut [FeatureNet],
        train: LabelledClouds<'_>,
        val: Option<LabelledClouds<'_>>,
        cfgs: &[TrainConfig],
        progress: &mut dyn FnMut(usize, &EpochStats) -> bool,
    ) -> Result<Vec<History>> {
        if nets.len() != cfgs.len() {
            return Err(invalid(format!(
                "{} networks but {} training configs",
                nets.len(),
                cfgs.len()
            )));
        }
        // work on copies: a network is replaced only when every one has trained
        let mut work: Vec<FeatureNet> = nets.to_vec();
        let mut trainers = Vec::with_capacity(work.len());
        for (net, cfg) in work.iter_mut().zip(cfgs) {
            trainers.push(Trainer::new(net, train, val, cfg)?);
        }
        let mut history: Vec<Vec<EpochStats>> = vec![vec![]; trainers.len()];
        let mut active: Vec<bool> = vec![true; trainers.len()];
        let last = cfgs.iter().map(|c| c.epochs).max().unwrap_or(0);
        for epoch in 0..last {
            let live: Vec<usize> = (0..trainers.len())
                .filter(|&k| active[k] && epoch < cfgs[k].epochs)
                .collect();
            if live.is_empty() {
                break;
            }
            let batches: Vec<Vec<Vec<usize>>> =
                live.iter().map(|&k| trainers[k].batches(epoch)).collect();
            let mut sums: Vec<EpochSums> = live.iter().map(|_| EpochSums::default()).collect();
            let steps = batches.iter().map(|b| b.len()).max().unwrap_or(0);
            for bi in 0..steps {
                // the prepared batches of this step, each with the key it was made for
                let mut made: Vec<(Option<BatchKey>, Vec<Prepared>)> = vec![];
                let mut which: Vec<Option<usize>> = vec![None; live.len()];
                for (j, &k) in live.iter().enumerate() {
                    let Some(batch) = batches[j].get(bi) else {
                        continue;
                    };
                    let key = trainers[k].batch_key(epoch, bi, batch);
                    let found = key
                        .as_ref()
                        .and_then(|key| made.iter().position(|(m, _)| m.as_ref() == Some(key)));
                    which[j] = Some(match found {
                        Some(m) => m,
                        None => {
                            made.push((key, trainers[k].prepare_batch(epoch, bi, batch)?));
                            made.len() - 1
                        }
                    });
                }
                // (the keys borrow the trainers, which the steps change)
                let made: Vec<Vec<Prepared>> = made.into_iter().map(|(_, p)| p).collect();
                for (j, &k) in live.iter().enumerate() {
                    if let Some(m) = which[j] {
                        trainers[k].take_step(
                            &mut work[k],
                            &made[m],
                            &batches[j][bi],
                            &mut sums[j],
                        );
                    }
                }
            }
            for (j, &k) in live.iter().enumerate() {
                let stats = trainers[k].end_epoch(&work[k], epoch, &sums[j]);
                history[k].push(stats.clone());
                if !progress(k, &stats) || trainers[k].should_stop() {
                    active[k] = false;
                }
            }
        }
        let mut out = Vec::with_capacity(trainers.len());
        for ((t, net), (hist, cfg)) in trainers
            .into_iter()
            .zip(work.iter_mut())
            .zip(history.into_iter().zip(cfgs))
        {
            let h = t.finish(net, hist)?;
            net.training = Some(serde_json::json!({"config": cfg, "history": h}));
            out.push(h);
        }
        nets.clone_from_slice(&work);
        Ok(out)
    }
}

impl<'a> Trainer<'a> {
    /// Validates the inputs, splits, voxelises what is reused, and (re)creates the classifier
    /// of `net` for the training ids. Nothing of `net` changes when this fails.
    pub(crate) fn new(
        net: &mut FeatureNet,
        train: LabelledClouds<'a>,
        val: Option<LabelledClouds<'a>>,
        cfg: &'a TrainConfig,
    ) -> Result<Self> {
        check_set(&train, "train")?;
        if let Some(v) = &val {
            check_set(v, "validation")?;
        }
        check_config(cfg)?;
        let classes = class_ids(train.labels)?;
        let class_of = |id: i64| classes.binary_search(&id).ok();

        let (train_idx, held_idx) = split(&train, &classes, val.is_some(), cfg);
        let val_items: Vec<ValItem<'a>> = match &val {
            Some(v) => (0..v.clouds.len())
                .map(|i| {
                    Ok((
                        v.clouds[i],
                        v.labels[i],
                        centre_of(v.clouds[i], v.centres, i)?,
                    ))
                })
                .collect::<Result<_>>()?,
            None => held_idx
                .iter()
                .map(|&i| {
                    Ok((
                        train.clouds[i],
                        train.labels[i],
                        centre_of(train.clouds[i], train.centres, i)?,
                    ))
                })
                .collect::<Result<_>>()?,
        };
        let train_items: Vec<TrainItem<'a>> = train_idx
            .iter()
            .map(|&i| {
                Ok((
                    train.clouds[i],
                    class_of(train.labels[i]).unwrap(),
                    centre_of(train.clouds[i], train.centres, i)?,
                ))
            })
            .collect::<Result<_>>()?;
        check_extents(&train_items, net.arch.voxel_size)?;

        // Kernel maps valid for the whole run: validation clouds are never augmented, so
        // their voxels and maps are built once and reused every epoch. Training clouds are
        // re-voxelised each step when augmentation is on (their coordinates change).
        let arch = net.arch.clone();
        let val_prepared: Vec<Prepared> = val_items
            .par_iter()
            .enumerate()
            .map(|(i, (c, _, ctr))| Prepared::new(c, *ctr, &arch, &format!("validation cloud {i}")))
            .collect::<Result<_>>()?;
        let val_known: Vec<(usize, usize)> = val_items
            .iter()
            .enumerate()
            .filter_map(|(i, v)| class_of(v.1).map(|c| (i, c)))
            .collect();
        let val_known_prep: Vec<Prepared> = val_known
            .iter()
            .map(|&(i, _)| val_prepared[i].clone())
            .collect();
        let val_known_cls: Vec<usize> = val_known.iter().map(|&(_, c)| c).collect();
        if cfg.patience > 0 && val_known_prep.is_empty() {
            return Err(invalid(
                "patience (early stopping) needs validation clouds of trained ids; there are none",
            ));
        }
        let cached_train = if cfg.augment.is_none() {
            Some(prepare_train(&train_items, &arch)?)
        } else {
            None
        };

        // classifier and optimiser
        net.params.init_classifier(&arch, classes.len(), net.seed);
        let sizes: Vec<usize> = net
            .params
            .trainable_mut()
            .iter()
            .map(|(t, _)| t.len())
            .collect();
        let decay: Vec<bool> = net.params.trainable_mut().iter().map(|(_, d)| *d).collect();
        let opt = AdamW::new(&sizes, cfg.weight_decay);
        let n_train = train_items.len();
        let steps_per_epoch = n_train.div_ceil(cfg.batch_size).max(1);
        let by_class: Vec<Vec<usize>> = (0..classes.len())
            .map(|c| (0..n_train).filter(|&i| train_items[i].1 == c).collect())
            .collect();
        Ok(Trainer {
            cfg,
            arch,
            classes,
            train_items,
            by_class,
            cached_train,
            val_items,
            val_prepared,
            val_known_prep,
            val_known_cls,
            opt,
            ws: StepWorkspace::default(),
            decay,
            steps_per_epoch,
            total_steps: steps_per_epoch * cfg.epochs,
            warmup: (cfg.warmup_epochs * steps_per_epoch as f64).round() as usize,
            step: 0,
            best: None,
            since_best: 0,
        })
    }

    /// The epochs, each reported to `progress` (false stops), then tau; returns the history.
    pub(crate) fn run(
        mut self,
        net: &mut FeatureNet,
        progress: &mut dyn FnMut(&EpochStats) -> bool,
    ) -> Result<History> {
        let mut history = Vec::with_capacity(self.cfg.epochs);
        for epoch in 0..self.cfg.epochs {
            let stats = self.epoch(net, epoch)?;
            history.push(stats.clone());
            if !progress(&stats) || self.should_stop() {
                break;
            }
        }
        self.finish(net, history)
    }

    /// After the last epoch: the best epoch's weights (early stopping), the ids, tau.
    fn finish(mut self, net: &mut FeatureNet, history: Vec<EpochStats>) -> Result<History> {
        let best_epoch = self.best.take().map(|(_, epoch, params)| {
            net.params = params;
            epoch
        });
        net.classes = self.classes.clone();
        let (tau, gate_source) = self.feature_gate(net)?;
        net.feature_gate = tau;
        Ok(History {
            epochs: history,
            gate_source: gate_source.into(),
            train_size: self.train_items.len(),
            val_size: self.val_items.len(),
            best_epoch,
        })
    }

    /// One pass over the training clouds, then validation.
    fn epoch(&mut self, net: &mut FeatureNet, epoch: usize) -> Result<EpochStats> {
        let batches = self.batches(epoch);
        let mut sums = EpochSums {
            lr: self.cfg.lr,
            ..EpochSums::default()
        };
        for (bi, batch) in batches.iter().enumerate() {
            let prepared = self.prepare_batch(epoch, bi, batch)?;
            self.take_step(net, &prepared, batch, &mut sums);
        }
        Ok(self.end_epoch(net, epoch, &sums))
    }

    /// One optimisation step on a prepared batch, added to the epoch's sums.
    fn take_step(
        &mut self,
        net: &mut FeatureNet,
        prepared: &[Prepared],
        batch: &[usize],
        sums: &mut EpochSums,
    ) {
        let labels: Vec<usize> = batch.iter().map(|&i| self.train_items[i].1).collect();
        let (l, c, lr) = self.step(net, prepared, &labels);
        sums.loss += l * labels.len() as f64;
        sums.correct += c;
        sums.seen += labels.len();
        sums.lr = lr;
    }

    /// Validation after an epoch's steps, the epoch's statistics, and early stopping's record.
    fn end_epoch(&mut self, net: &FeatureNet, epoch: usize, sums: &EpochSums) -> EpochStats {
        let (val_loss, val_acc) = self.validate(net);
        if self.cfg.patience > 0 {
            let loss = val_loss.unwrap_or(f64::INFINITY);
            if self.best.as_ref().is_none_or(|(b, _, _)| loss < *b) {
                self.best = Some((loss, epoch + 1, net.params.clone()));
                self.since_best = 0;
            } else {
                self.since_best += 1;
            }
        }
        EpochStats {
            epoch: epoch + 1,
            // (an epoch without steps keeps the configured rate, as before any step)
            lr: if sums.seen == 0 { self.cfg.lr } else { sums.lr },
            train_loss: sums.loss / sums.seen.max(1) as f64,
            train_acc: sums.correct as f64 / sums.seen.max(1) as f64,
            val_loss,
            val_acc,
        }
    }

    /// Early stopping: `patience` epochs without a better validation loss.
    fn should_stop(&self) -> bool {
        self.cfg.patience > 0 && self.since_best >= self.cfg.patience
    }

    /// What makes this batch's prepared clouds (None: the cached un-augmented clouds, which
    /// cost nothing to share).
    fn batch_key(&self, epoch: usize, bi: usize, batch: &[usize]) -> Option<BatchKey<'_>> {
        if self.cached_train.is_some() {
            return None;
        }
        Some(BatchKey {
            seed: self.cfg.seed,
            epoch,
            batch: bi,
            augment: &self.cfg.augment,
            arch: &self.arch,
            rows: batch
                .iter()
                .map(|&i| {
                    let (c, _, ctr) = self.train_items[i];
                    (i, c.as_ptr() as usize, c.len(), ctr.map(f32::to_bits))
                })
                .collect(),
        })
    }

    /// The epoch's batches of training rows (seeded per epoch).
    fn batches(&self, epoch: usize) -> Vec<Vec<usize>> {
        let mut rng = stream(self.cfg.seed, 1000 + epoch as u64);
        make_batches(
            self.cfg,
            &self.by_class,
            self.train_items.len(),
            self.steps_per_epoch,
            &mut rng,
        )
    }

    /// The batch's clouds ready for the network: cached, or augmented (one random stream per
    /// (epoch, batch, sample)) and voxelised with fresh kernel maps.
    fn prepare_batch(&self, epoch: usize, bi: usize, batch: &[usize]) -> Result<Vec<Prepared>> {
        if let Some(c) = &self.cached_train {
            return Ok(batch.iter().map(|&i| c[i].clone()).collect());
        }
        #[cfg(test)]
        tests::AUGMENTED_BATCHES.with(|n| n.set(n.get() + 1));
        batch
            .par_iter()
            .map(|&i| {
                let mut r = stream(
                    self.cfg.seed ^ 0xA5A5,
                    ((epoch as u64) << 40) | ((bi as u64) << 20) | i as u64,
                );
                let (c, _, ctr) = self.train_items[i];
                let centred = crate::voxel::centred(c, ctr);
                let aug = self.cfg.augment.apply(&centred, &mut r);
                Prepared::new(&aug, [0.0; 3], &self.arch, &format!("train cloud {i}"))
            })
            .collect()
    }

    /// One optimisation step at the scheduled learning rate (forward, loss, backward, AdamW);
    /// returns (mean loss, #correct top-1, learning rate).
    fn step(
        &mut self,
        net: &mut FeatureNet,
        prepared: &[Prepared],
        labels: &[usize],
    ) -> (f64, usize, f64) {
        let cfg = self.cfg;
        let lr = learning_rate(
            cfg.lr,
            self.step,
            self.total_steps,
            self.warmup,
            cfg.lr_floor,
        );
        let (l, c) = net.train_step_in(
            &mut self.ws,
            prepared,
            labels,
            cfg,
            &mut self.opt,
            &self.decay,
            lr,
        );
        self.step += 1;
        (l, c, lr)
    }

    /// Eval-mode cross-entropy and top-1 on the validation clouds of trained ids.
    fn validate(&self, net: &FeatureNet) -> (Option<f64>, Option<f64>) {
        if self.val_known_prep.is_empty() {
            return (None, None);
        }
        let (l, a) = net.evaluate(&self.val_known_prep, &self.val_known_cls);
        (Some(l), Some(a))
    }

    /// tau on the validation clouds; on the training clouds (un-augmented) if no id repeats
    /// there. Returns tau and where it came from.
    fn feature_gate(&self, net: &FeatureNet) -> Result<(Option<f64>, &'static str)> {
        let d = net.feature_dim();
        let val_labels: Vec<i64> = self.val_items.iter().map(|v| v.1).collect();
        let tau = gate::feature_gate(&net.embed_prepared(&self.val_prepared), &val_labels, d);
        if tau.is_some() {
            return Ok((tau, "validation"));
        }
        let fresh;
        let prep: &[Prepared] = match &self.cached_train {
            Some(c) => c,
            None => {
                fresh = prepare_train(&self.train_items, &self.arch)?;
                &fresh
            }
        };
        let labels: Vec<i64> = self.train_items.iter().map(|t| self.classes[t.1]).collect();
        Ok((
            gate::feature_gate(&net.embed_prepared(prep), &labels, d),
            "train",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::feature_net::LossKind;
    use crate::synthetic::{tomato_cloud, TomatoLook};
    use std::cell::Cell;

    thread_local! {
        /// Batches augmented and voxelised on this thread (by `prepare_batch`).
        pub(super) static AUGMENTED_BATCHES: Cell<usize> = const { Cell::new(0) };
    }

    fn augmented_batches() -> usize {
        AUGMENTED_BATCHES.with(|n| n.get())
    }

    fn clouds(ids: u64, per_id: u64) -> (Vec<Vec<f32>>, Vec<i64>, Vec<[f32; 3]>) {
        let (mut clouds, mut labels, mut centres) = (vec![], vec![], vec![]);
        for id in 0..ids {
            for k in 0..per_id {
                let c = [0.3 + 0.1 * id as f32, 0.5, 1.0 + 0.01 * k as f32];
                clouds.push(tomato_cloud(TomatoLook::of_id(id), c, 200, id * 100 + k));
                labels.push(id as i64 + 3);
                centres.push(c);
            }
        }
        (clouds, labels, centres)
    }

    fn small_net() -> FeatureNet {
        let arch = Architecture {
            widths: vec![8, 8, 16, 16, 16, 16],
            hidden: 16,
            voxel_size: 0.005,
            ..Default::default()
        };
        FeatureNet::new(arch, 2).unwrap()
    }

    /// Three losses trained together equal each trained alone, bit for bit (weights,
    /// curves, tau, the checkpoint's training record), and the CE and CE+centre networks,
    /// which draw the same batches, have each batch augmented and voxelised once for both;
    /// the triplet network's P x K batches are its own.
    #[test]
    fn fit_many_equals_separate_fits_and_prepares_a_shared_batch_once() {
        let (c, labels, centres) = clouds(6, 6);
        let r: Vec<&[f32]> = c.iter().map(|v| v.as_slice()).collect();
        let set = LabelledClouds {
            clouds: &r,
            labels: &labels,
            centres: Some(&centres),
        };
        let cfgs: Vec<TrainConfig> = [LossKind::Ce, LossKind::CeCentre, LossKind::CeTriplet]
            .into_iter()
            .map(|loss| TrainConfig {
                loss,
                epochs: 3,
                batch_size: 8,
                ..TrainConfig::default()
            })
            .collect();
        let mut alone = vec![];
        let mut each = vec![];
        for cfg in &cfgs {
            let before = augmented_batches();
            let mut net = small_net();
            let h = net.fit(set, None, cfg, &mut |_| true).unwrap();
            each.push(augmented_batches() - before);
            alone.push((net, h));
        }
        assert!(each.iter().all(|&n| n > 0), "{each:?}");
        let before = augmented_batches();
        let mut nets = vec![small_net(), small_net(), small_net()];
        let mut seen = vec![0usize; 3];
        let hists = FeatureNet::fit_many(&mut nets, set, None, &cfgs, &mut |k, s| {
            seen[k] += 1;
            assert_eq!(s.epoch, seen[k]);
            true
        })
        .unwrap();
        assert_eq!(
            augmented_batches() - before,
            each[0] + each[2],
            "CE and CE+centre share"
        );
        assert_eq!(seen, vec![3, 3, 3]);
        for ((net, h), ((a, ha), cfg)) in nets.iter().zip(&hists).zip(alone.iter().zip(&cfgs)) {
            assert_eq!(net.params, a.params, "{:?}", cfg.loss);
            assert_eq!(net.feature_gate, a.feature_gate);
            assert_eq!(net.classes, a.classes);
            assert_eq!(net.training, a.training);
            assert_eq!(h.epochs, ha.epochs);
            assert_eq!(
                (h.train_size, h.val_size, &h.gate_source),
                (ha.train_size, ha.val_size, &ha.gate_source)
            );
        }
        // a refused config changes no network
        let mut bad = cfgs.clone();
        bad[2].lr = 0.0;
        let mut nets2 = nets.clone();
        assert!(FeatureNet::fit_many(&mut nets2, set, None, &bad, &mut |_, _| true).is_err());
        assert!(nets2.iter().zip(&nets).all(|(a, b)| a.params == b.params));
        assert!(FeatureNet::fit_many(&mut nets2, set, None, &cfgs[..2], &mut |_, _| true).is_err());
    }

    /// Early stopping ends `patience` epochs after the best validation loss and keeps that
    /// epoch's weights: the kept network's validation loss is the best of the curve.
    #[test]
    fn early_stopping_keeps_the_best_epoch() {
        let (c, labels, centres) = clouds(6, 8);
        let r: Vec<&[f32]> = c.iter().map(|v| v.as_slice()).collect();
        let set = LabelledClouds {
            clouds: &r,
            labels: &labels,
            centres: Some(&centres),
        };
        // a learning rate that overshoots, so that the validation loss turns up again
        let cfg = TrainConfig {
            epochs: 30,
            batch_size: 8,
            lr: 0.05,
            patience: 2,
            ..TrainConfig::default()
        };
        let mut net = small_net();
        let h = net.fit(set, None, &cfg, &mut |_| true).unwrap();
        let losses: Vec<f64> = h.epochs.iter().map(|e| e.val_loss.unwrap()).collect();
        let best = (0..losses.len())
            .min_by(|&a, &b| losses[a].total_cmp(&losses[b]))
            .unwrap();
        assert_eq!(h.best_epoch, Some(best + 1), "{losses:?}");
        assert!(losses.len() < cfg.epochs, "stopped early: {losses:?}");
        assert_eq!(losses.len(), best + 1 + cfg.patience, "{losses:?}");
        // the kept weights are the best epoch's: their validation loss is that epoch's
        let t = Trainer::new(&mut net.clone(), set, None, &cfg).unwrap();
        let (val_loss, _) = t.validate(&net);
        assert_eq!(val_loss, Some(losses[best]));
        // off by default; refused without validation clouds
        assert_eq!(TrainConfig::default().patience, 0);
        let no_val = TrainConfig {
            val_fraction: 0.0,
            ..cfg.clone()
        };
        let e = small_net()
            .fit(set, None, &no_val, &mut |_| true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("patience"), "{e}");
    }

    /// The extent check leaves augmentation room: a point just inside half the coordinate
    /// range (in metres at the voxel size) is accepted, one just beyond refused naming its cloud.
    #[test]
    fn training_clouds_beyond_half_the_coordinate_range_are_refused() {
        let voxel = 0.005f32;
        let limit = 0.5 * crate::coords::COORD_LIMIT as f64 * voxel as f64;
        let centre = [400.0f32, -300.0, 50.0];
        let near = [400.0 + (limit * 0.999) as f32, -300.0, 50.0, 0.5, 0.5, 0.5];
        let far = [400.0, -300.0 - (limit * 1.001) as f32, 50.0, 0.5, 0.5, 0.5];
        assert!(check_extents(&[(&near[..], 0, centre)], voxel).is_ok());
        let e = check_extents(&[(&near[..], 0, centre), (&far[..], 1, centre)], voxel)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("train cloud 1") && e.contains("limit 1311 m"),
            "{e}"
        );
        // inclusive: at a voxel of 2^-8 m the limit is 1024 m, and a point exactly there passes
        let exact = [400.0 + 1024.0, -300.0, 50.0, 0.5, 0.5, 0.5];
        assert!(check_extents(&[(&exact[..], 0, centre)], 1.0 / 256.0).is_ok());
    }

    /// P x K sampling needs positives: ids with a single cloud are left out while at least
    /// two ids have two or more; with fewer such ids every id is drawn from.
    #[test]
    fn triplet_batches_draw_ids_with_positives() {
        let cfg = TrainConfig {
            loss: crate::feature_net::LossKind::CeTriplet,
            batch_size: 4,
            triplet_k: 2,
            ..TrainConfig::default()
        };
        let mut rng = crate::rng::stream(7, 0);
        let by_class = vec![vec![0], vec![1, 2, 3], vec![4], vec![5, 6], vec![7]];
        let batches = make_batches(&cfg, &by_class, 8, 50, &mut rng);
        assert_eq!(batches.len(), 50);
        for b in &batches {
            // two ids (P = 4 / 2), two clouds each
            assert_eq!(b.len(), 4, "{b:?}");
            assert!(b.iter().all(|r| ![0, 4, 7].contains(r)), "{b:?}");
        }
        let by_class = vec![vec![0], vec![1, 2], vec![3]];
        let batches = make_batches(&cfg, &by_class, 4, 200, &mut rng);
        let mut seen: Vec<usize> = batches.concat();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen, vec![0, 1, 2, 3]);
    }

    /// Every training option at the bounds of its rule: accepted at the bound where it is
    /// inclusive, refused just past it (and at NaN / inf).
    #[test]
    fn config_is_validated_at_its_bounds() {
        let d = TrainConfig::default();
        let ok = |c: TrainConfig, what: &str| assert!(check_config(&c).is_ok(), "{what}");
        let bad = |c: TrainConfig, what: &str| assert!(check_config(&c).is_err(), "{what}");
        ok(d.clone(), "default");
        bad(
            TrainConfig {
                batch_size: 1,
                ..d.clone()
            },
            "batch_size 1",
        );
        ok(
            TrainConfig {
                batch_size: 2,
                ..d.clone()
            },
            "batch_size 2",
        );
        bad(
            TrainConfig {
                epochs: 0,
                ..d.clone()
            },
            "epochs 0",
        );
        ok(
            TrainConfig {
                epochs: 1,
                ..d.clone()
            },
            "epochs 1",
        );
        for lr in [0.0, -1.0, f64::INFINITY, f64::NAN] {
            bad(TrainConfig { lr, ..d.clone() }, &format!("lr {lr}"));
        }
        ok(
            TrainConfig {
                lr: f64::MIN_POSITIVE,
                ..d.clone()
            },
            "lr tiny",
        );
        for v in [-f64::MIN_POSITIVE, 1.0, f64::NAN] {
            bad(
                TrainConfig {
                    val_fraction: v,
                    ..d.clone()
                },
                &format!("val_fraction {v}"),
            );
        }
        for v in [0.0, f64::next_down(1.0)] {
            ok(
                TrainConfig {
                    val_fraction: v,
                    ..d.clone()
                },
                &format!("val_fraction {v}"),
            );
        }
        type Set = fn(&mut TrainConfig, f64);
        let fields: [(&str, Set); 4] = [
            ("weight_decay", |c, v| c.weight_decay = v),
            ("centre_weight", |c, v| c.centre_weight = v),
            ("triplet_weight", |c, v| c.triplet_weight = v),
            ("triplet_margin", |c, v| c.triplet_margin = v),
        ];
        for (name, set) in fields {
            for (v, accepted) in [
                (0.0, true),
                (1e300, true),
                (-f64::MIN_POSITIVE, false),
                (-1.0, false),
                (f64::INFINITY, false),
                (f64::NAN, false),
            ] {
                let mut c = d.clone();
                set(&mut c, v);
                let got = check_config(&c);
                assert_eq!(got.is_ok(), accepted, "{name} = {v}: {got:?}");
                if let Err(e) = got {
                    assert!(e.to_string().contains(name), "{e}");
                }
            }
        }
    }
}
