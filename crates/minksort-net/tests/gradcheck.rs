//! Gradient checks in f64: every layer's and every loss's analytic backward against central
//! finite differences, and the whole network end to end.

use minksort_net::conv::SparseConv;
use minksort_net::coords::Coord;
use minksort_net::feature_net::loss_and_gradients;
use minksort_net::kernel_map::{build_rulebook, downsample, KERNEL_VOLUME};
use minksort_net::layers::*;
use minksort_net::loss::*;
use minksort_net::model::{Params, Prepared};
use minksort_net::rng::{normal, stream, uniform};
use minksort_net::{Architecture, LossKind, TrainConfig};

const H: f64 = 1e-6;

fn randn(n: usize, seed: u64) -> Vec<f64> {
    let mut r = stream(seed, 77);
    (0..n).map(|_| normal(&mut r)).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Central differences of scalar `f` at `x`, checked against `analytic`, entry by entry.
fn check(name: &str, x: &[f64], analytic: &[f64], f: &mut dyn FnMut(&[f64]) -> f64, tol: f64) {
    assert_eq!(x.len(), analytic.len(), "{name}: gradient length");
    let mut xp = x.to_vec();
    let mut worst = 0.0f64;
    for i in 0..x.len() {
        xp[i] = x[i] + H;
        let fp = f(&xp);
        xp[i] = x[i] - H;
        let fm = f(&xp);
        xp[i] = x[i];
        let num = (fp - fm) / (2.0 * H);
        let err = (num - analytic[i]).abs() / (1.0 + num.abs().max(analytic[i].abs()));
        worst = worst.max(err);
        assert!(
            err < tol,
            "{name}[{i}]: numeric {num} vs analytic {}",
            analytic[i]
        );
    }
    assert!(
        analytic.iter().any(|v| v.abs() > 1e-8),
        "{name}: gradient identically zero, test is vacuous"
    );
    eprintln!("{name}: worst relative error {worst:.2e}");
}

fn random_coords(n: usize, extent: i32, seed: u64) -> Vec<Coord> {
    let mut r = stream(seed, 5);
    let mut v: Vec<Coord> = Vec::new();
    while v.len() < n {
        let c = [0, 1, 2].map(|_| (uniform(&mut r) * extent as f64) as i32 - extent / 2);
        if !v.contains(&c) {
            v.push(c);
        }
    }
    v
}

#[test]
fn sparse_conv_gradients_stride_1_and_2() {
    for (stride, s_in) in [(1u8, 1i32), (2, 1), (1, 2), (2, 2)] {
        let inputs: Vec<Coord> = random_coords(40, 6, stride as u64 * 10 + s_in as u64)
            .into_iter()
            .map(|c| c.map(|v| v * s_in))
            .collect();
        let outputs = if stride == 2 {
            downsample(&inputs, s_in)
        } else {
            inputs.clone()
        };
        let fwd = build_rulebook(&inputs, &outputs, s_in);
        let tr = fwd.transposed();
        let (cin, cout) = (3, 4);
        let conv = SparseConv { cin, cout };
        let x = randn(inputs.len() * cin, 1);
        let w = randn(KERNEL_VOLUME * cin * cout, 2);
        let r = randn(outputs.len() * cout, 3);
        let dx = conv.backward_input(&r, &w, &tr);
        let dw = conv.backward_weight(&x, &r, &fwd);
        let name = format!("conv stride {stride} at tensor stride {s_in}");
        check(
            &format!("{name} dx"),
            &x,
            &dx,
            &mut |xx| dot(&conv.forward(xx, &w, &fwd), &r),
            1e-6,
        );
        check(
            &format!("{name} dw"),
            &w,
            &dw,
            &mut |ww| dot(&conv.forward(&x, ww, &fwd), &r),
            1e-6,
        );
    }
}

#[test]
fn batch_norm_gradients() {
    let (n, c) = (13, 3);
    let bn = BatchNorm::new(c);
    let x = randn(n * c, 4);
    let gamma = vec![0.5, 1.5, -1.0];
    let beta = vec![0.1, -0.2, 0.3];
    let r = randn(n * c, 5);
    let f = |x: &[f64], g: &[f64], b: &[f64]| {
        let (y, _) = bn.forward_train(x, g, b, &mut vec![0.0; c], &mut vec![1.0; c]);
        dot(&y, &r)
    };
    let (_, cache) = bn.forward_train(&x, &gamma, &beta, &mut vec![0.0; c], &mut vec![1.0; c]);
    let (dx, dg, db) = bn.backward(&r, &gamma, &cache);
    check("bn dx", &x, &dx, &mut |xx| f(xx, &gamma, &beta), 1e-6);
    check("bn dgamma", &gamma, &dg, &mut |g| f(&x, g, &beta), 1e-6);
    check("bn dbeta", &beta, &db, &mut |b| f(&x, &gamma, b), 1e-6);
}

/// The batch-norm backward on more rows than one parallel task
/// holds (ROWS_PER_TASK = 1024): every task's chunk of dx must line up with its chunk of dy
/// and xhat. Central differences at a sample of entries spread over all tasks.
#[test]
fn batch_norm_gradients_span_several_tasks() {
    let (n, c) = (2600, 3);
    let bn = BatchNorm::new(c);
    let x = randn(n * c, 14);
    let gamma = vec![0.5, 1.5, -1.0];
    let beta = vec![0.1, -0.2, 0.3];
    let r = randn(n * c, 15);
    let sample: Vec<usize> = (0..n * c).step_by(397).chain([n * c - 1]).collect();
    let numeric = |f: &dyn Fn(&[f64]) -> f64, i: usize| {
        let mut xp = x.clone();
        xp[i] = x[i] + H;
        let fp = f(&xp);
        xp[i] = x[i] - H;
        let fm = f(&xp);
        (fp - fm) / (2.0 * H)
    };
    let close = |name: &str, i: usize, num: f64, ana: f64| {
        let err = (num - ana).abs() / (1.0 + num.abs().max(ana.abs()));
        assert!(
            err < 1e-5,
            "{name}[{i}] (row {}): numeric {num} vs analytic {ana}",
            i / c
        );
    };
    let f = |xx: &[f64]| {
        let (y, _) = bn.forward_train(xx, &gamma, &beta, &mut vec![0.0; c], &mut vec![1.0; c]);
        dot(&y, &r)
    };
    let (_, cache) = bn.forward_train(&x, &gamma, &beta, &mut vec![0.0; c], &mut vec![1.0; c]);
    let (dx, _, _) = bn.backward(&r, &gamma, &cache);
    for &i in &sample {
        close("bn dx", i, numeric(&f, i), dx[i]);
    }
}

/// The weight gradient is linear in `dy` against the forward pass: for any weights `W`,
/// `sum(dy * forward(x, W)) = sum(dW * W)`. Checked in f64 (the gathered path) on an 18^3 block,
/// where every offset has more pairs than one gradient block takes (4096), so the blocks of an
/// offset must add up.
#[test]
fn weight_gradient_of_offsets_with_many_blocks_is_the_forward_pass_adjoint() {
    let coords: Vec<Coord> = (0..18 * 18 * 18)
        .map(|i| [i % 18, (i / 18) % 18, i / 324])
        .collect();
    let rb = build_rulebook(&coords, &coords, 1);
    let fewest = (0..KERNEL_VOLUME)
        .map(|k| rb.starts[k + 1] - rb.starts[k])
        .filter(|&n| n > 0)
        .min()
        .unwrap();
    assert!(fewest > 4096, "{fewest}");
    let (cin, cout) = (2, 3);
    let conv = SparseConv { cin, cout };
    let mut r = stream(21, 0);
    let mut draw = |n: usize| -> Vec<f64> { (0..n).map(|_| normal(&mut r)).collect() };
    let x = draw(coords.len() * cin);
    let dy = draw(coords.len() * cout);
    let dw = conv.backward_weight(&x, &dy, &rb);
    for _ in 0..3 {
        let w = draw(KERNEL_VOLUME * cin * cout);
        let y = conv.forward(&x, &w, &rb);
        let lhs: f64 = dy.iter().zip(&y).map(|(a, b)| a * b).sum();
        let rhs: f64 = dw.iter().zip(&w).map(|(a, b)| a * b).sum();
        assert!(
            (lhs - rhs).abs() <= 1e-9 * lhs.abs().max(1.0),
            "{lhs} vs {rhs}"
        );
    }
}

/// Top-1 of tied logits is the first of them, as `torch.argmax` returns (the paper's stack).
#[test]
fn cross_entropy_counts_a_tie_for_the_first_class() {
    let logits = [2.0f64, 2.0, 1.0, 0.5, 3.0, 3.0];
    let (_, _, correct) = cross_entropy(&logits, &[0, 1], 3);
    assert_eq!(
        correct, 2,
        "ties of classes 0, 1 and of 1, 2 go to classes 0 and 1"
    );
}

/// Two clouds with the same feature are 0 apart: the triplet distance keeps its `eps` inside
/// the root, so loss and gradient stay finite (a plain `sqrt(0)` has an infinite derivative).
#[test]
fn triplet_loss_is_finite_for_coincident_features() {
    let feats = [0.6f64, 0.8, 0.6, 0.8, 1.0, 0.0, 0.0, 1.0];
    let (loss, grad, _) = triplet_loss(&feats, &[0, 0, 1, 1], 2, 1.0);
    assert!(loss.is_finite(), "{loss}");
    assert!(grad.iter().all(|g| g.is_finite()), "{grad:?}");
}

/// Evaluation batch norm from its definition, `gamma (x - mean) / sqrt(var + eps) + beta`, on
/// three channels of their own statistics and more rows than one parallel task takes (the rows
/// are split into tasks of whole rows).
#[test]
fn batch_norm_eval_is_its_definition_on_every_channel_and_row() {
    let c = 3;
    let bn = BatchNorm::new(c);
    let mut r = stream(8, 0);
    let rows = 2 * 1024 + 37;
    let x: Vec<f64> = (0..rows * c).map(|_| normal(&mut r)).collect();
    let (gamma, beta) = ([2.0, -0.5, 1.5], [0.25, 1.0, -2.0]);
    let (mean, var) = ([0.5, -1.0, 3.0], [4.0, 0.25, 9.0]);
    let y = bn.forward_eval(&x, &gamma, &beta, &mean, &var);
    assert_eq!(y.len(), x.len());
    for (i, (&yi, &xi)) in y.iter().zip(&x).enumerate() {
        let j = i % c;
        let want = gamma[j] * (xi - mean[j]) / (var[j] + bn.eps).sqrt() + beta[j];
        assert!(
            (yi - want).abs() < 1e-12,
            "row {} channel {j}: {yi} vs {want}",
            i / c
        );
    }
}

/// A batch of one row has no unbiased variance (n / (n - 1) is undefined): its biased variance
/// (0) enters the running variance as it is, which stays finite.
#[test]
fn batch_norm_training_on_one_row_keeps_the_running_variance_finite() {
    let bn = BatchNorm::new(2);
    let (mut m, mut v) = (vec![0.0f64, 1.0], vec![1.0f64, 2.0]);
    bn.forward_train(&[3.0f64, -1.0], &[1.0, 1.0], &[0.0, 0.0], &mut m, &mut v);
    assert!(
        (m[0] - 0.3).abs() < 1e-12 && (m[1] - 0.8).abs() < 1e-12,
        "{m:?}"
    );
    assert!(
        (v[0] - 0.9).abs() < 1e-12 && (v[1] - 1.8).abs() < 1e-12,
        "{v:?}"
    );
}

#[test]
fn batch_norm_eval_uses_running_statistics() {
    let bn = BatchNorm::new(1);
    let y = bn.forward_eval(&[3.0f64, 5.0], &[2.0], &[1.0], &[1.0], &[4.0 - 1e-5]);
    assert!(
        (y[0] - 3.0).abs() < 1e-9 && (y[1] - 5.0).abs() < 1e-9,
        "{y:?}"
    );
    // training updates the running statistics with momentum 0.1 and the unbiased variance
    let (mut m, mut v) = (vec![0.0f64], vec![1.0f64]);
    bn.forward_train(&[1.0f64, 3.0], &[1.0], &[0.0], &mut m, &mut v);
    assert!((m[0] - 0.2).abs() < 1e-12 && (v[0] - (0.9 + 0.1 * 2.0)).abs() < 1e-12);
}

#[test]
fn relu_gradient() {
    // inputs kept away from the kink
    let x: Vec<f64> = randn(20, 6)
        .into_iter()
        .map(|v| if v.abs() < 0.1 { v + 0.3 } else { v })
        .collect();
    let r = randn(20, 7);
    let f = |x: &[f64]| {
        let mut y = x.to_vec();
        relu_forward(&mut y);
        dot(&y, &r)
    };
    let mut y = x.clone();
    relu_forward(&mut y);
    let mut d = r.clone();
    relu_backward(&mut d, &y);
    check("relu", &x, &d, &mut |xx| f(xx), 1e-6);
}

#[test]
fn pooling_gradients() {
    let c = 3;
    let offsets = vec![0, 4, 5, 9];
    let x = randn(9 * c, 8);
    let r = randn(3 * c, 9);
    for pool in [Pooling::Average, Pooling::Max] {
        let (_, arg) = pool.forward(&x, c, &offsets);
        let dx = pool.backward(&r, c, &offsets, &arg);
        check(
            &format!("{} pool", pool.name()),
            &x,
            &dx,
            &mut |xx| dot(&pool.forward(xx, c, &offsets).0, &r),
            1e-6,
        );
    }
}

/// The pooled values themselves, hand-computed (the gradient check above only checks that
/// backward agrees with forward, so a forward that kept the first row would pass it): per
/// cloud and channel the mean, or the maximum and the row it came from (the first on ties).
#[test]
fn pooling_forward_values() {
    let c = 2;
    let offsets = vec![0, 3, 5];
    #[rustfmt::skip]
    let x: Vec<f64> = vec![
        1.0, -2.0,
        4.0, 0.5,
        -3.0, 0.5,
        2.0, 7.0,
        2.0, -1.0,
    ];
    let (avg, arg) = Pooling::Average.forward(&x, c, &offsets);
    assert!(arg.is_empty());
    let want = [2.0 / 3.0, -1.0 / 3.0, 2.0, 3.0];
    for (a, w) in avg.iter().zip(want) {
        assert!((a - w).abs() < 1e-12, "{avg:?}");
    }
    let (max, arg) = Pooling::Max.forward(&x, c, &offsets);
    assert_eq!(max, vec![4.0, 0.5, 2.0, 7.0]);
    assert_eq!(arg, vec![1, 1, 3, 3]);
}

#[test]
fn linear_and_l2_gradients() {
    let (n, i, o) = (5, 4, 3);
    let x = randn(n * i, 10);
    let w = randn(i * o, 11);
    let b = randn(o, 12);
    let r = randn(n * o, 13);
    let (dx, dw, db) = linear_backward(&x, &w, &r, i, o);
    check(
        "linear dx",
        &x,
        &dx,
        &mut |xx| dot(&linear_forward(xx, &w, &b, i, o), &r),
        1e-6,
    );
    check(
        "linear dw",
        &w,
        &dw,
        &mut |ww| dot(&linear_forward(&x, ww, &b, i, o), &r),
        1e-6,
    );
    check(
        "linear db",
        &b,
        &db,
        &mut |bb| dot(&linear_forward(&x, &w, bb, i, o), &r),
        1e-6,
    );
    let r2 = randn(n * i, 14);
    let (y, norms) = l2_normalize_forward(&x, i);
    let d = l2_normalize_backward(&y, &norms, &r2, i);
    check(
        "l2 normalise",
        &x,
        &d,
        &mut |xx| dot(&l2_normalize_forward(xx, i).0, &r2),
        1e-6,
    );
}

#[test]
fn loss_gradients() {
    let (b, c, d) = (6, 4, 5);
    let labels = vec![0, 1, 2, 0, 1, 3];
    let logits = randn(b * c, 15);
    let (_, dl, _) = cross_entropy(&logits, &labels, c);
    check(
        "cross-entropy",
        &logits,
        &dl,
        &mut |z| cross_entropy(z, &labels, c).0,
        1e-6,
    );

    let feats = randn(b * d, 16);
    let centres = randn(c * d, 17);
    let (_, df, dc) = centre_loss(&feats, &labels, &centres, d);
    check(
        "centre dfeat",
        &feats,
        &df,
        &mut |f| centre_loss(f, &labels, &centres, d).0,
        1e-6,
    );
    check(
        "centre dcentres",
        &centres,
        &dc,
        &mut |cc| centre_loss(&feats, &labels, cc, d).0,
        1e-6,
    );

    // margin large enough that every anchor's hinge is active
    let (_, dt, used) = triplet_loss(&feats, &labels, d, 5.0);
    assert_eq!(
        used, 4,
        "anchors with a positive: labels 0 and 1 (two each)"
    );
    check(
        "triplet",
        &feats,
        &dt,
        &mut |f| triplet_loss(f, &labels, d, 5.0).0,
        1e-5,
    );
}

fn tiny_clouds() -> Vec<Prepared> {
    let arch = tiny_arch();
    (0..4)
        .map(|k| {
            let r = 0.012 + 0.004 * k as f32;
            let pts: Vec<f32> = (0..120)
                .flat_map(|i| {
                    let (t, z) = (i as f32 * 2.4, i as f32 / 60.0 - 1.0);
                    let s = (1.0 - z * z).sqrt();
                    [
                        r * s * t.cos(),
                        r * s * t.sin(),
                        r * z,
                        0.5 + 0.1 * k as f32,
                        0.3,
                        0.2,
                    ]
                })
                .collect();
            Prepared::new(&pts, [0.0; 3], &arch, "c").unwrap()
        })
        .collect()
}

fn tiny_arch() -> Architecture {
    Architecture {
        widths: vec![3, 4, 3, 4, 3, 4],
        hidden: 5,
        voxel_size: 0.005,
        ..Default::default()
    }
}

#[test]
fn whole_network_gradients_for_each_loss() {
    let prepared = tiny_clouds();
    let labels = vec![0, 1, 0, 1];
    for (loss, pooling) in [
        (LossKind::Ce, "avg"),
        (LossKind::CeCentre, "max"),
        (LossKind::CeTriplet, "avg"),
    ] {
        let arch = Architecture {
            pooling: pooling.into(),
            ..tiny_arch()
        };
        let mut p: Params<f64> = Params::init(&arch, 2, 3);
        // non-zero centres so the centre loss has a gradient in every coordinate
        p.centres = randn(p.centres.len(), 18)
            .into_iter()
            .map(|v| 0.3 * v)
            .collect();
        let cfg = TrainConfig {
            loss,
            centre_weight: 0.7,
            triplet_margin: 2.0,
            ..Default::default()
        };
        let (_, g, _) = loss_and_gradients(&arch, &mut p, &prepared, &labels, &cfg);
        let mut g = g;
        let grads: Vec<Vec<f64>> = g
            .trainable_mut()
            .into_iter()
            .map(|(t, _)| t.clone())
            .collect();
        for (ti, grad) in grads.iter().enumerate() {
            let mut base = p.clone();
            let x: Vec<f64> = base.trainable_mut()[ti].0.clone();
            // a few entries per tensor keep the test fast
            let picks: Vec<usize> = (0..x.len()).step_by((x.len() / 6).max(1)).collect();
            let f = |xx: &[f64]| {
                let mut q = base.clone();
                *q.trainable_mut()[ti].0 = xx.to_vec();
                loss_and_gradients(&arch, &mut q, &prepared, &labels, &cfg).0
            };
            let mut worst = 0.0f64;
            for &i in &picks {
                let mut xp = x.clone();
                xp[i] += H;
                let fp = f(&xp);
                xp[i] -= 2.0 * H;
                let fm = f(&xp);
                let num = (fp - fm) / (2.0 * H);
                let err = (num - grad[i]).abs() / (1.0 + num.abs());
                worst = worst.max(err);
                assert!(
                    err < 1e-5,
                    "{loss:?}/{pooling}: tensor {ti}[{i}] numeric {num} vs analytic {}",
                    grads[ti][i]
                );
            }
            let _ = &mut base;
            eprintln!("{loss:?}/{pooling} tensor {ti}: worst {worst:.1e}");
        }
        assert!(
            grads[0].iter().any(|v| v.abs() > 1e-9),
            "first conv gets a gradient"
        );
    }
}
