//! The MinkSORT feature network (the paper's Figure 4): six 3x3x3 sparse convolutions with
//! batch norm and ReLU, global pooling, and two fully connected layers classifying training
//! ids. At inference the pooled vector, L2-normalised, is the appearance feature.

use crate::conv::SparseConv;
use crate::error::{invalid, Result};
use crate::float::Float;
use crate::kernel_map::{BatchGeometry, CloudGeometry, KERNEL_VOLUME};
use crate::layers::{
    l2_normalize_backward, l2_normalize_forward, linear_backward, linear_forward, relu_backward,
    relu_forward, BatchNorm, BatchNormCache, Pooling,
};
use crate::rng::{normal, stream, uniform_in};
use crate::voxel::{voxelize, VoxelCloud, POINT_CHANNELS};
use serde::{Deserialize, Serialize};

/// Largest channel count of a layer.
pub const MAX_WIDTH: usize = 4096;
/// Most convolution layers.
pub const MAX_LAYERS: usize = 32;
/// Most stride-2 layers (each doubles the tensor stride).
pub const MAX_STRIDE2_LAYERS: usize = 16;

/// The shape of the network and of its input; stored in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Architecture {
    /// Output channels of the sparse convolutions (the last is the feature dimension).
    pub widths: Vec<usize>,
    /// Stride (1 or 2) of each convolution.
    pub strides: Vec<u8>,
    /// Width of the first fully connected layer.
    pub hidden: usize,
    /// "avg" or "max".
    pub pooling: String,
    /// Edge of an input voxel, metres.
    pub voxel_size: f32,
    /// Positions enter as (point - centre) / coord_scale.
    pub coord_scale: f32,
}

impl Default for Architecture {
    /// Paper-like: six convolutions 32-32-64-64-128-128, every second one of stride 2,
    /// 3 mm voxels (a 2-4 cm tomato spans 15-25 voxels), 128-d features.
    fn default() -> Self {
        Self {
            widths: vec![32, 32, 64, 64, 128, 128],
            strides: vec![1, 2, 1, 2, 1, 2],
            hidden: 128,
            pooling: "avg".into(),
            voxel_size: 0.003,
            coord_scale: 0.05,
        }
    }
}

impl Architecture {
    pub fn validate(&self) -> Result<()> {
        if self.widths.is_empty() || self.widths.len() != self.strides.len() {
            return Err(invalid(format!(
                "architecture: widths ({}) and strides ({}) must be non-empty and of equal length",
                self.widths.len(),
                self.strides.len()
            )));
        }
        if self.widths.contains(&0) || self.hidden == 0 {
            return Err(invalid("architecture: widths and hidden must be positive"));
        }
        // bounds that keep every buffer size and the tensor stride (doubled per stride-2
        // layer, an i32) far from overflow: errors instead of aborts
        if self.widths.iter().any(|&w| w > MAX_WIDTH) || self.hidden > MAX_WIDTH {
            return Err(invalid(format!(
                "architecture: widths and hidden must be <= {MAX_WIDTH}, got {:?} and {}",
                self.widths, self.hidden
            )));
        }
        if self.widths.len() > MAX_LAYERS
            || self.strides.iter().filter(|&&s| s == 2).count() > MAX_STRIDE2_LAYERS
        {
            return Err(invalid(format!(
                "architecture: at most {MAX_LAYERS} layers of which {MAX_STRIDE2_LAYERS} with stride 2, got strides {:?}",
                self.strides
            )));
        }
        if self.strides.iter().any(|&s| s != 1 && s != 2) {
            return Err(invalid(format!(
                "architecture: strides must be 1 or 2, got {:?}",
                self.strides
            )));
        }
        if self.pooling_kind().is_none() {
            return Err(invalid(format!(
                "architecture: pooling must be \"avg\" or \"max\", got {:?}",
                self.pooling
            )));
        }
        let usable = |v: f32| v.is_finite() && v >= 1e-6;
        if !usable(self.voxel_size) || !usable(self.coord_scale) {
            return Err(invalid(
                "architecture: voxel_size and coord_scale must be positive and finite",
            ));
        }
        Ok(())
    }
    pub fn pooling_kind(&self) -> Option<Pooling> {
        Pooling::parse(&self.pooling)
    }
    pub fn feature_dim(&self) -> usize {
        *self.widths.last().unwrap()
    }
    pub fn conv_layers(&self) -> Vec<SparseConv> {
        let mut cin = POINT_CHANNELS;
        self.widths
            .iter()
            .map(|&w| {
                let l = SparseConv { cin, cout: w };
                cin = w;
                l
            })
            .collect()
    }
}

/// Parameters (and batch-norm running statistics) of the network.
#[derive(Clone, Debug, PartialEq)]
pub struct Params<F> {
    /// Per conv: `27 x cin x cout`.
    pub conv: Vec<Vec<F>>,
    pub bn_gamma: Vec<Vec<F>>,
    pub bn_beta: Vec<Vec<F>>,
    pub bn_mean: Vec<Vec<F>>,
    pub bn_var: Vec<Vec<F>>,
    /// `D x hidden`, `hidden`, `hidden x classes`, `classes`.
    pub fc1_w: Vec<F>,
    pub fc1_b: Vec<F>,
    pub fc2_w: Vec<F>,
    pub fc2_b: Vec<F>,
    /// Centre-loss centres, `classes x D`.
    pub centres: Vec<F>,
    pub num_classes: usize,
}

impl<F: Float> Params<F> {
    /// He-initialised convolutions (fan-in of the 27 offsets), unit batch norm, PyTorch-like
    /// uniform linear layers; the classifier is sized `num_classes` (may be 0 before fit).
    pub fn init(arch: &Architecture, num_classes: usize, seed: u64) -> Self {
        let mut rng = stream(seed, 1);
        let conv = arch
            .conv_layers()
            .iter()
            .map(|l| {
                let std = (2.0 / (KERNEL_VOLUME * l.cin) as f64).sqrt();
                (0..KERNEL_VOLUME * l.cin * l.cout)
                    .map(|_| F::from_f64(std * normal(&mut rng)))
                    .collect()
            })
            .collect();
        let ones = |c: usize| vec![F::ONE; c];
        let zeros = |c: usize| vec![F::ZERO; c];
        let mut p = Params {
            conv,
            bn_gamma: arch.widths.iter().map(|&c| ones(c)).collect(),
            bn_beta: arch.widths.iter().map(|&c| zeros(c)).collect(),
            bn_mean: arch.widths.iter().map(|&c| zeros(c)).collect(),
            bn_var: arch.widths.iter().map(|&c| ones(c)).collect(),
            fc1_w: vec![],
            fc1_b: vec![],
            fc2_w: vec![],
            fc2_b: vec![],
            centres: vec![],
            num_classes: 0,
        };
        p.init_classifier(arch, num_classes, seed);
        p
    }

    /// (Re)creates the two fully connected layers and the centres for `num_classes` ids.
    pub fn init_classifier(&mut self, arch: &Architecture, num_classes: usize, seed: u64) {
        let mut rng = stream(seed, 2);
        let d = arch.feature_dim();
        let h = arch.hidden;
        let mut unif = |n: usize, fan_in: usize| -> Vec<F> {
            let b = 1.0 / (fan_in as f64).sqrt();
            (0..n)
                .map(|_| F::from_f64(uniform_in(&mut rng, -b, b)))
                .collect()
        };
        self.fc1_w = unif(d * h, d);
        self.fc1_b = unif(h, d);
        self.fc2_w = unif(h * num_classes, h);
        self.fc2_b = unif(num_classes, h);
        self.centres = vec![F::ZERO; num_classes * d];
        self.num_classes = num_classes;
    }

    /// The same parameters in another float type (f32 <-> f64 for gradient checks).
    pub fn cast<G: Float>(&self) -> Params<G> {
        let c = |v: &Vec<F>| {
            v.iter()
                .map(|x| G::from_f64(x.to_f64()))
                .collect::<Vec<G>>()
        };
        let cc = |v: &Vec<Vec<F>>| v.iter().map(c).collect::<Vec<_>>();
        Params {
            conv: cc(&self.conv),
            bn_gamma: cc(&self.bn_gamma),
            bn_beta: cc(&self.bn_beta),
            bn_mean: cc(&self.bn_mean),
            bn_var: cc(&self.bn_var),
            fc1_w: c(&self.fc1_w),
            fc1_b: c(&self.fc1_b),
            fc2_w: c(&self.fc2_w),
            fc2_b: c(&self.fc2_b),
            centres: c(&self.centres),
            num_classes: self.num_classes,
        }
    }

    /// Trainable tensors in a fixed order, with whether each gets weight decay.
    pub fn trainable_mut(&mut self) -> Vec<(&mut Vec<F>, bool)> {
        let mut v: Vec<(&mut Vec<F>, bool)> = Vec::new();
        for w in self.conv.iter_mut() {
            v.push((w, true));
        }
        for g in self.bn_gamma.iter_mut() {
            v.push((g, false));
        }
        for b in self.bn_beta.iter_mut() {
            v.push((b, false));
        }
        v.push((&mut self.fc1_w, true));
        v.push((&mut self.fc1_b, false));
        v.push((&mut self.fc2_w, true));
        v.push((&mut self.fc2_b, false));
        v.push((&mut self.centres, false));
        v
    }

    /// A zero gradient of the same shapes.
    pub fn zeros_like(&self) -> Params<F> {
        let z = |v: &Vec<F>| vec![F::ZERO; v.len()];
        let zz = |v: &Vec<Vec<F>>| v.iter().map(z).collect::<Vec<_>>();
        Params {
            conv: zz(&self.conv),
            bn_gamma: zz(&self.bn_gamma),
            bn_beta: zz(&self.bn_beta),
            bn_mean: vec![],
            bn_var: vec![],
            fc1_w: z(&self.fc1_w),
            fc1_b: z(&self.fc1_b),
            fc2_w: z(&self.fc2_w),
            fc2_b: z(&self.fc2_b),
            centres: z(&self.centres),
            num_classes: self.num_classes,
        }
    }
}

/// Batch norm with batch statistics (training) or running statistics (evaluation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// Activations kept for the backward pass.
pub struct Forward<F> {
    pub x0: Vec<F>,
    /// Post-ReLU output of each conv block.
    pub outs: Vec<Vec<F>>,
    pub bn: Vec<BatchNormCache<F>>,
    pub pooled: Vec<F>,
    pub pool_arg: Vec<u32>,
    /// L2-normalised pooled features (the embedding) and the norms.
    pub feat: Vec<F>,
    pub norms: Vec<F>,
    /// Post-ReLU hidden layer and logits (empty when the classifier was not run).
    pub hidden: Vec<F>,
    pub logits: Vec<F>,
}

/// One cloud ready for the network: voxels and their kernel maps.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub vox: VoxelCloud,
    pub geo: CloudGeometry,
}

impl Prepared {
    pub fn new(points: &[f32], centre: [f32; 3], arch: &Architecture, what: &str) -> Result<Self> {
        let vox = voxelize(points, centre, arch.voxel_size, arch.coord_scale, what)?;
        let geo = CloudGeometry::build(&vox.coords, &arch.strides);
        Ok(Prepared { vox, geo })
    }
}

/// Stacks prepared clouds into one input: features `(N0 x 6)` and the batch geometry.
pub fn stack<'a, F: Float>(
    items: impl IntoIterator<Item = &'a Prepared>,
) -> (Vec<F>, BatchGeometry) {
    let mut geo = BatchGeometry::default();
    let x0 = stack_into(items, &mut Vec::new(), &mut geo);
    (x0, geo)
}

/// [`stack`] reusing the allocations of `x0` and `geo`; returns the features.
pub fn stack_into<'a, F: Float>(
    items: impl IntoIterator<Item = &'a Prepared>,
    x0: &mut Vec<F>,
    geo: &mut BatchGeometry,
) -> Vec<F> {
    let items: Vec<&Prepared> = items.into_iter().collect();
    let mut x = std::mem::take(x0);
    x.clear();
    x.extend(
        items
            .iter()
            .flat_map(|p| p.vox.feats.iter().map(|&v| F::from_f64(v as f64))),
    );
    let geos: Vec<&CloudGeometry> = items.iter().map(|p| &p.geo).collect();
    geo.concat_from(&geos);
    x
}

/// Buffers recycled between passes: a training step takes its activation buffers from here
/// and gives them back when done, so that steps after the first allocate (and page-fault)
/// almost nothing. Measured: fresh multi-megabyte buffers every step cost ~20 % of a step in
/// `mmap`/`munmap`, page faults and TLB shoot-downs.
#[derive(Debug, Default)]
pub struct Pool<F> {
    free: Vec<Vec<F>>,
}

impl<F: Float> Pool<F> {
    /// A free buffer that fits `n` values (the smallest such), else the largest one.
    fn pick(&mut self, n: usize) -> Vec<F> {
        let fit = (0..self.free.len())
            .filter(|&i| self.free[i].capacity() >= n)
            .min_by_key(|&i| self.free[i].capacity());
        let any = || (0..self.free.len()).max_by_key(|&i| self.free[i].capacity());
        match fit.or_else(any) {
            Some(i) => self.free.swap_remove(i),
            None => Vec::new(),
        }
    }

    /// An empty buffer (its capacity reused) for `resize`-ing callees.
    pub fn empty(&mut self, n: usize) -> Vec<F> {
        let mut v = self.pick(n);
        v.clear();
        v
    }

    /// Gives a buffer back.
    pub fn give(&mut self, v: Vec<F>) {
        if v.capacity() > 0 {
            self.free.push(v);
        }
    }
}

impl<F: Float> Forward<F> {
    /// Returns every buffer of the pass to `pool`.
    pub fn recycle(self, pool: &mut Pool<F>) {
        pool.give(self.x0);
        for o in self.outs {
            pool.give(o);
        }
        for c in self.bn {
            pool.give(c.xhat);
        }
    }
}

/// Forward pass. `classify` also runs the fully connected layers.
pub fn forward<F: Float>(
    arch: &Architecture,
    p: &mut Params<F>,
    geo: &BatchGeometry,
    x0: Vec<F>,
    mode: Mode,
    classify: bool,
) -> Forward<F> {
    forward_pooled(arch, p, geo, x0, mode, classify, &mut Pool::default())
}

/// [`forward`] with its buffers from `pool`. Each block is conv -> batch norm + ReLU (one
/// fused pass; in training the conv output becomes the normalised `xhat` in place).
pub fn forward_pooled<F: Float>(
    arch: &Architecture,
    p: &mut Params<F>,
    geo: &BatchGeometry,
    x0: Vec<F>,
    mode: Mode,
    classify: bool,
    pool: &mut Pool<F>,
) -> Forward<F> {
    match mode {
        Mode::Eval => forward_impl(arch, p, None, geo, x0, classify, pool),
        Mode::Train => {
            // the running statistics are updated: moved out for the pass, then back
            let mut mean = std::mem::take(&mut p.bn_mean);
            let mut var = std::mem::take(&mut p.bn_var);
            let f = forward_impl(
                arch,
                p,
                Some((&mut mean, &mut var)),
                geo,
                x0,
                classify,
                pool,
            );
            p.bn_mean = mean;
            p.bn_var = var;
            f
        }
    }
}

/// Evaluation-mode forward on shared parameters (inference: nothing is written).
pub fn forward_eval_pooled<F: Float>(
    arch: &Architecture,
    p: &Params<F>,
    geo: &BatchGeometry,
    x0: Vec<F>,
    classify: bool,
    pool: &mut Pool<F>,
) -> Forward<F> {
    forward_impl(arch, p, None, geo, x0, classify, pool)
}

/// Running statistics to update: training mode.
type RunningStats<'a, F> = Option<(&'a mut Vec<Vec<F>>, &'a mut Vec<Vec<F>>)>;

fn forward_impl<F: Float>(
    arch: &Architecture,
    p: &Params<F>,
    mut train: RunningStats<'_, F>,
    geo: &BatchGeometry,
    x0: Vec<F>,
    classify: bool,
    pool: &mut Pool<F>,
) -> Forward<F> {
    let layers = arch.conv_layers();
    let mut outs: Vec<Vec<F>> = Vec::with_capacity(layers.len());
    let mut bns = Vec::with_capacity(layers.len());
    for (i, l) in layers.iter().enumerate() {
        let input = if i == 0 { &x0 } else { &outs[i - 1] };
        let n_out = geo.maps[i].forward.n_dst * l.cout;
        let mut z = pool.empty(n_out);
        l.forward_into(input, &p.conv[i], &geo.maps[i].forward, &mut z);
        let bn = BatchNorm::new(l.cout);
        let y = match &mut train {
            Some((mean, var)) => {
                let mut y = pool.empty(n_out);
                let inv_std = bn.forward_train_relu(
                    &mut z,
                    &p.bn_gamma[i],
                    &p.bn_beta[i],
                    &mut mean[i],
                    &mut var[i],
                    &mut y,
                );
                bns.push(BatchNormCache { xhat: z, inv_std });
                y
            }
            None => {
                bn.forward_eval_relu(
                    &mut z,
                    &p.bn_gamma[i],
                    &p.bn_beta[i],
                    &p.bn_mean[i],
                    &p.bn_var[i],
                );
                z
            }
        };
        outs.push(y);
    }
    let d = arch.feature_dim();
    let pool_kind = arch.pooling_kind().expect("validated architecture");
    let (pooled, pool_arg) =
        pool_kind.forward(outs.last().unwrap(), d, geo.level_offsets.last().unwrap());
    let (feat, norms) = l2_normalize_forward(&pooled, d);
    let (mut hidden, mut logits) = (Vec::new(), Vec::new());
    if classify && p.num_classes > 0 {
        hidden = linear_forward(&pooled, &p.fc1_w, &p.fc1_b, d, arch.hidden);
        relu_forward(&mut hidden);
        logits = linear_forward(&hidden, &p.fc2_w, &p.fc2_b, arch.hidden, p.num_classes);
    }
    Forward {
        x0,
        outs,
        bn: bns,
        pooled,
        pool_arg,
        feat,
        norms,
        hidden,
        logits,
    }
}

/// Backward pass of a training-mode forward, given the loss gradients with respect to the
/// logits, the normalised features and/or the pooled (unnormalised) features.
pub fn backward<F: Float>(
    arch: &Architecture,
    p: &Params<F>,
    geo: &BatchGeometry,
    fwd: &Forward<F>,
    dlogits: Option<&[F]>,
    dfeat: Option<&[F]>,
    dpooled_extra: Option<&[F]>,
) -> Params<F> {
    let mut g = p.zeros_like();
    let loss = LossInputs {
        dlogits,
        dfeat,
        dpooled: dpooled_extra,
    };
    backward_pooled(arch, p, geo, fwd, loss, &mut g, &mut Pool::default());
    g
}

/// The gradients a loss hands to [`backward_pooled`].
#[derive(Clone, Copy, Default)]
pub struct LossInputs<'a, F> {
    pub dlogits: Option<&'a [F]>,
    pub dfeat: Option<&'a [F]>,
    pub dpooled: Option<&'a [F]>,
}

/// [`backward`] into the gradient buffers `g` (shaped as [`Params::zeros_like`]; the conv,
/// batch-norm and linear gradients are overwritten, the centres' gradient is left alone) with
/// temporaries from `pool`. Each block backwards is ReLU + batch norm (one fused pass, in
/// place), weight gradient, input gradient.
pub fn backward_pooled<F: Float>(
    arch: &Architecture,
    p: &Params<F>,
    geo: &BatchGeometry,
    fwd: &Forward<F>,
    loss: LossInputs<'_, F>,
    g: &mut Params<F>,
    pool: &mut Pool<F>,
) {
    let d = arch.feature_dim();
    let b = fwd.pooled.len() / d;
    let mut dpooled = vec![F::ZERO; b * d];
    if let Some(dl) = loss.dlogits {
        let (mut dh, dw2, db2) =
            linear_backward(&fwd.hidden, &p.fc2_w, dl, arch.hidden, p.num_classes);
        g.fc2_w = dw2;
        g.fc2_b = db2;
        relu_backward(&mut dh, &fwd.hidden);
        let (dp, dw1, db1) = linear_backward(&fwd.pooled, &p.fc1_w, &dh, d, arch.hidden);
        g.fc1_w = dw1;
        g.fc1_b = db1;
        for (a, v) in dpooled.iter_mut().zip(dp) {
            *a += v;
        }
    } else {
        for t in [&mut g.fc1_w, &mut g.fc1_b, &mut g.fc2_w, &mut g.fc2_b] {
            t.iter_mut().for_each(|v| *v = F::ZERO);
        }
    }
    if let Some(df) = loss.dfeat {
        let dp = l2_normalize_backward(&fwd.feat, &fwd.norms, df, d);
        for (a, v) in dpooled.iter_mut().zip(dp) {
            *a += v;
        }
    }
    if let Some(dp) = loss.dpooled {
        for (a, v) in dpooled.iter_mut().zip(dp) {
            *a += *v;
        }
    }
    let pool_kind = arch.pooling_kind().expect("validated architecture");
    let layers = arch.conv_layers();
    let mut dy = pool_kind.backward(
        &dpooled,
        d,
        geo.level_offsets.last().unwrap(),
        &fwd.pool_arg,
    );
    for i in (0..layers.len()).rev() {
        let l = &layers[i];
        // dy becomes the gradient on the conv output, in place
        let (dgamma, dbeta) =
            BatchNorm::new(l.cout).backward_relu(&mut dy, &fwd.outs[i], &p.bn_gamma[i], &fwd.bn[i]);
        g.bn_gamma[i] = dgamma;
        g.bn_beta[i] = dbeta;
        let input = if i == 0 { &fwd.x0 } else { &fwd.outs[i - 1] };
        l.backward_weight_into(input, &dy, &geo.maps[i].forward, &mut g.conv[i]);
        if i > 0 {
            let mut dx = pool.empty(geo.maps[i].transposed.n_dst * l.cin);
            l.backward_input_into(&dy, &p.conv[i], &geo.maps[i].transposed, &mut dx);
            pool.give(std::mem::replace(&mut dy, dx));
        }
    }
    pool.give(dy);
}

/// Multiply-accumulates of one forward pass over `geo` (convolutions and linear layers).
pub fn forward_macs(arch: &Architecture, geo: &BatchGeometry, num_classes: usize) -> u64 {
    let layers = arch.conv_layers();
    let b = geo.level_offsets[0].len() as u64 - 1;
    let conv: u64 = layers
        .iter()
        .zip(&geo.maps)
        .map(|(l, m)| m.forward.macs(l.cin, l.cout))
        .sum();
    conv + b * (arch.feature_dim() * arch.hidden + arch.hidden * num_classes) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pool hands out the smallest free buffer that fits (else the largest), emptied, and
    /// keeps no buffer without capacity (nothing to reuse in it).
    #[test]
    fn the_pool_reuses_the_smallest_fitting_buffer() {
        let mut pool = Pool::<f32>::default();
        pool.give(Vec::new());
        assert!(pool.free.is_empty(), "a buffer without capacity was kept");
        for n in [10, 100, 1000] {
            pool.give(vec![1.0; n]);
        }
        let fits = pool.empty(50);
        assert!(fits.is_empty() && (100..1000).contains(&fits.capacity()));
        let largest = pool.empty(5000);
        assert!(largest.is_empty() && largest.capacity() >= 1000);
        assert_eq!(pool.free.len(), 1);
        let last = pool.empty(1);
        assert!(last.capacity() >= 10 && pool.free.is_empty());
        assert_eq!(
            pool.empty(8).capacity(),
            0,
            "an empty pool gives a new buffer"
        );
    }

    /// Every width and the hidden size must be positive, each on its own.
    #[test]
    fn zero_widths_or_hidden_are_refused() {
        let d = Architecture::default();
        assert!(d.validate().is_ok());
        let mut widths = d.widths.clone();
        widths[3] = 0;
        for bad in [
            Architecture {
                widths,
                ..d.clone()
            },
            Architecture { hidden: 0, ..d },
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains("must be positive"), "{e}");
        }
        // widths and strides of unequal (non-zero) lengths
        let short = Architecture {
            strides: vec![1, 2, 1],
            ..Architecture::default()
        };
        let e = short.validate().unwrap_err().to_string();
        assert!(e.contains("of equal length"), "{e}");
        // each bound on its own: one width, the hidden size, the stride-2 count, the layer
        // count, the voxel size, the coordinate scale
        let d = Architecture::default();
        let mut wide = d.widths.clone();
        wide[1] = MAX_WIDTH + 1;
        let many = MAX_STRIDE2_LAYERS + 1;
        let deep = MAX_LAYERS + 1;
        for (bad, what) in [
            (
                Architecture {
                    widths: wide,
                    ..d.clone()
                },
                "widths and hidden must be <=",
            ),
            (
                Architecture {
                    hidden: MAX_WIDTH + 1,
                    ..d.clone()
                },
                "widths and hidden must be <=",
            ),
            (
                Architecture {
                    widths: vec![8; many],
                    strides: vec![2; many],
                    ..d.clone()
                },
                "at most",
            ),
            (
                Architecture {
                    widths: vec![8; deep],
                    strides: vec![1; deep],
                    ..d.clone()
                },
                "at most",
            ),
            (
                Architecture {
                    voxel_size: 0.0,
                    ..d.clone()
                },
                "voxel_size and coord_scale",
            ),
            (
                Architecture {
                    coord_scale: f32::NAN,
                    ..d.clone()
                },
                "voxel_size and coord_scale",
            ),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
        let mut widest = vec![8; MAX_STRIDE2_LAYERS];
        widest[0] = MAX_WIDTH;
        let at_bounds = Architecture {
            widths: widest,
            strides: vec![2; MAX_STRIDE2_LAYERS],
            hidden: MAX_WIDTH,
            ..d.clone()
        };
        assert!(at_bounds.validate().is_ok());
        let deepest = Architecture {
            widths: vec![8; MAX_LAYERS],
            strides: vec![1; MAX_LAYERS],
            ..d
        };
        assert!(deepest.validate().is_ok());
    }

    /// A finished pass gives its input, block outputs and batch-norm caches back to the pool
    /// (what the next training step reuses).
    #[test]
    fn a_pass_returns_its_activation_buffers() {
        let v = |n: usize| vec![0.5f32; n];
        let pass = Forward {
            x0: v(6),
            outs: vec![v(8), v(16)],
            bn: vec![crate::layers::BatchNormCache {
                xhat: v(8),
                inv_std: v(2),
            }],
            pooled: v(4),
            pool_arg: vec![0; 4],
            feat: v(4),
            norms: v(1),
            hidden: Vec::new(),
            logits: Vec::new(),
        };
        let mut pool = Pool::default();
        pass.recycle(&mut pool);
        // the four buffers of x0, outs and xhat (each of at least its length)
        let mut sizes: Vec<usize> = pool.free.iter().map(|b| b.capacity()).collect();
        sizes.sort_unstable();
        assert_eq!(sizes.len(), 4, "{sizes:?}");
        assert!(
            sizes
                .iter()
                .zip([6, 8, 8, 16])
                .all(|(got, min)| *got >= min),
            "{sizes:?}"
        );
    }
}
