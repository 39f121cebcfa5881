//! Bit-exact regression fingerprints of short training runs and of embeddings.
//!
//! The expected values were recorded with the code before the trainer refactor and the
//! fused convolution kernels (AVX-512, later AVX2 + FMA; commit 3ca8e82): both changes are meant to keep every bit of
//! the weights, the curves and the features. The fingerprints hold on x86-64 with FMA (GEMM
//! sums are FMA chains there, in the kernels of matrixmultiply as in ours); elsewhere the test
//! only checks that the run is repeatable.

use minksort_net::synthetic::{tomato_cloud, TomatoLook};
use minksort_net::{
    Architecture, Augmentation, FeatureNet, History, LabelledClouds, LossKind, TrainConfig,
};

/// FNV-1a over 64-bit words.
struct Fnv(u64);
impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn f32s(&mut self, v: &[f32]) {
        self.word(v.len() as u64);
        for x in v {
            self.word(x.to_bits() as u64);
        }
    }
}

fn params_hash(net: &FeatureNet) -> u64 {
    let p = &net.params;
    let mut h = Fnv::new();
    for group in [&p.conv, &p.bn_gamma, &p.bn_beta, &p.bn_mean, &p.bn_var] {
        for t in group {
            h.f32s(t);
        }
    }
    for t in [&p.fc1_w, &p.fc1_b, &p.fc2_w, &p.fc2_b, &p.centres] {
        h.f32s(t);
    }
    h.0
}

fn history_hash(hist: &History, gate: Option<f64>) -> u64 {
    let mut h = Fnv::new();
    for e in &hist.epochs {
        h.word(e.epoch as u64);
        h.word(e.lr.to_bits());
        h.word(e.train_loss.to_bits());
        h.word(e.train_acc.to_bits());
        h.word(e.val_loss.map_or(1, f64::to_bits));
        h.word(e.val_acc.map_or(1, f64::to_bits));
    }
    h.word(gate.map_or(1, f64::to_bits));
    h.word(hist.train_size as u64);
    h.word(hist.val_size as u64);
    h.0
}

fn clouds(ids: u64, per_id: u64, points: usize) -> (Vec<Vec<f32>>, Vec<i64>) {
    let mut c = vec![];
    let mut l = vec![];
    for id in 0..ids {
        for k in 0..per_id {
            c.push(tomato_cloud(
                TomatoLook::of_id(id),
                [0.4, 0.1, 1.0],
                points,
                id * 100 + k,
            ));
            l.push(id as i64 * 3 + 1);
        }
    }
    (c, l)
}

/// (params, history + tau, embedding of the training clouds) fingerprints of a short run.
fn run(arch: Architecture, loss: LossKind, augment: Augmentation, epochs: usize) -> [u64; 3] {
    let (c, l) = clouds(4, 5, 600);
    let r: Vec<&[f32]> = c.iter().map(|v| v.as_slice()).collect();
    let mut net = FeatureNet::new(arch, 11).unwrap();
    let cfg = TrainConfig {
        loss,
        epochs,
        batch_size: 8,
        augment,
        seed: 5,
        ..Default::default()
    };
    let set = LabelledClouds {
        clouds: &r,
        labels: &l,
        centres: None,
    };
    let hist = net.fit(set, None, &cfg, &mut |_| true).unwrap();
    let feats = net.embed(&r, None).unwrap();
    let mut h = Fnv::new();
    h.f32s(&feats);
    [
        params_hash(&net),
        history_hash(&hist, net.feature_gate),
        h.0,
    ]
}

fn exact_platform() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn check(name: &str, got: [u64; 3], want: [u64; 3]) {
    if exact_platform() {
        assert_eq!(
            got, want,
            "{name}: fingerprints (params, history, features) changed: {got:#018x?}"
        );
    } else {
        eprintln!("{name}: not an FMA x86-64 machine, fingerprints not compared: {got:#018x?}");
    }
}

/// Widths that are multiples of 16 (the vector width) and a 6-channel input.
fn wide_arch() -> Architecture {
    Architecture {
        widths: vec![16, 32, 32, 48, 64, 64],
        hidden: 32,
        voxel_size: 0.004,
        ..Default::default()
    }
}

/// Widths that are not (masked vector tails).
fn odd_arch() -> Architecture {
    Architecture {
        widths: vec![8, 24, 20, 40, 8, 36],
        hidden: 12,
        voxel_size: 0.005,
        ..Default::default()
    }
}

#[test]
fn training_and_embedding_fingerprints_are_unchanged() {
    let a = run(wide_arch(), LossKind::Ce, Augmentation::default(), 2);
    let b = run(odd_arch(), LossKind::CeCentre, Augmentation::none(), 2);
    let c = run(wide_arch(), LossKind::CeTriplet, Augmentation::none(), 1);
    assert_eq!(
        a,
        run(wide_arch(), LossKind::Ce, Augmentation::default(), 2),
        "repeatable"
    );
    eprintln!("a {a:#018x?}\nb {b:#018x?}\nc {c:#018x?}");
    check(
        "wide/ce/augmented",
        a,
        [0x0d59b5bfbeee8500, 0x4abf03cdc8842e50, 0x3c675f07d210d73c],
    );
    check(
        "odd/ce+centre",
        b,
        [0xf822e9303fc747d0, 0x6173259b2c953c4f, 0x572f74ebd0fe95fe],
    );
    check(
        "wide/ce+triplet",
        c,
        [0xb57b43dcc633f4fe, 0x5248d222e61b5f49, 0x98bf9ec5a05bb2d6],
    );
}

/// The default (paper) architecture: embeddings of a few full-size clouds and the gradients
/// of one training step, bit for bit (recorded by running this test on commit 3ca8e82).
#[test]
fn default_architecture_fingerprints_are_unchanged() {
    use minksort_net::feature_net::loss_and_gradients;
    use minksort_net::model::Params;
    let (c, _) = clouds(4, 3, 2000);
    let r: Vec<&[f32]> = c.iter().map(|v| v.as_slice()).collect();
    let arch = Architecture::default();
    let net = FeatureNet::new(arch.clone(), 3).unwrap();
    let mut h = Fnv::new();
    h.f32s(&net.embed(&r, None).unwrap());
    let feats = h.0;
    let prepared = net.prepare(&r, None, "cloud").unwrap();
    let labels: Vec<usize> = (0..r.len()).map(|i| i / 3).collect();
    let mut p: Params<f32> = Params::init(&arch, 4, 3);
    let cfg = TrainConfig {
        loss: LossKind::CeCentre,
        ..Default::default()
    };
    let (loss, mut g, _) = loss_and_gradients(&arch, &mut p, &prepared, &labels, &cfg);
    let mut h = Fnv::new();
    h.word(loss.to_bits());
    for (t, _) in g.trainable_mut() {
        h.f32s(t);
    }
    for t in p.bn_mean.iter().chain(&p.bn_var) {
        h.f32s(t);
    }
    let got = [feats, h.0, 0];
    eprintln!("default {got:#018x?}");
    check(
        "default architecture",
        got,
        [0x58891215cef314c0, 0xce08e7a9518ac2d5, 0],
    );
}
