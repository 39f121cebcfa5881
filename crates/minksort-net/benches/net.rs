//! Feature-network benchmarks at the default widths: one training step at batch 32 (with and
//! without re-voxelising augmented clouds), embedding (voxelisation + kernel maps included),
//! kernel-map construction alone, and the machine's GEMM peak for the GFLOP/s comparison.
//!
//! `cargo bench -p minksort-net --bench net`; prints the MAC count of the benchmark batch.

use criterion::{criterion_group, criterion_main, Criterion};
use minksort_net::feature_net::{loss_and_gradients_in, StepWorkspace, TrainConfig};
use minksort_net::float::{gemm, Trans};
use minksort_net::model::{forward_macs, stack, Params, Prepared};
use minksort_net::optim::AdamW;
use minksort_net::synthetic::{tomato_cloud, TomatoLook};
use minksort_net::{Architecture, Augmentation, FeatureNet};
use rayon::prelude::*;
use std::hint::black_box;
use std::time::Duration;

#[path = "support/cpu_clock.rs"]
mod cpu_clock;

/// Points per synthetic cloud: a 2-4 cm tomato at 0.4-0.6 m fills a few thousand pixels.
const POINTS: usize = 2000;

/// `MINKSORT_BENCH_CPU_TIME=1`: the conv benches report process CPU time instead of wall
/// time (for A/B runs on a machine shared with other jobs; with `RAYON_NUM_THREADS=1` it is
/// the single-core cost of the pass, undisturbed by waiting for the CPU).
fn cpu_time() -> Option<Duration> {
    std::env::var_os("MINKSORT_BENCH_CPU_TIME")?;
    Some(cpu_clock::process_cpu_time())
}

/// Times `f` with wall time, or CPU time (see [`cpu_time`]).
fn timed(b: &mut criterion::Bencher, mut f: impl FnMut()) {
    if cpu_time().is_none() {
        return b.iter(f);
    }
    b.iter_custom(|iters| {
        let t0 = cpu_time().unwrap();
        for _ in 0..iters {
            f();
        }
        cpu_time().unwrap() - t0
    })
}

fn clouds(n: usize) -> Vec<Vec<f32>> {
    (0..n as u64)
        .map(|i| tomato_cloud(TomatoLook::of_id(i % 16), [0.4, 0.1, 1.0], POINTS, i))
        .collect()
}

fn bench(c: &mut Criterion) {
    let arch = Architecture::default();
    let net = FeatureNet::new(arch.clone(), 0).unwrap();
    let data = clouds(64);
    let refs: Vec<&[f32]> = data.iter().map(|v| v.as_slice()).collect();
    let prepared: Vec<Prepared> = net.prepare(&refs[..32], None, "cloud").unwrap();
    let labels: Vec<usize> = (0..32).map(|i| i % 16).collect();
    let (_, geo) = stack::<f32>(&prepared);
    let macs = forward_macs(&arch, &geo, 16);
    let voxels: usize = geo.level_sizes[0];
    eprintln!(
        "batch 32: {voxels} input voxels ({:.0}/cloud), levels {:?}, forward {:.3} GMAC, training step ~{:.3} GMAC (fwd + 2x bwd)",
        voxels as f64 / 32.0,
        geo.level_sizes,
        macs as f64 / 1e9,
        3.0 * macs as f64 / 1e9
    );

    for (i, (l, m)) in arch.conv_layers().iter().zip(&geo.maps).enumerate() {
        eprintln!(
            "  conv{i} {}->{} : {} -> {} rows, {} pairs ({:.1} per output, density {:.2}), {:.1} MMAC",
            l.cin,
            l.cout,
            m.forward.n_src,
            m.forward.n_dst,
            m.forward.pairs.len(),
            m.forward.pairs.len() as f64 / m.forward.n_dst as f64,
            m.forward.pairs.len() as f64 / (27 * m.forward.n_dst) as f64,
            m.forward.macs(l.cin, l.cout) as f64 / 1e6
        );
    }
    let mut g = c.benchmark_group("net");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));

    let cfg = TrainConfig::default();
    let mut params: Params<f32> = Params::init(&arch, 16, 0);
    let sizes: Vec<usize> = params
        .trainable_mut()
        .iter()
        .map(|(t, _)| t.len())
        .collect();
    let decay: Vec<bool> = params.trainable_mut().iter().map(|(_, d)| *d).collect();
    let mut opt = AdamW::new(&sizes, 1e-4);
    // buffers kept from step to step, as FeatureNet::fit keeps them
    let mut ws = StepWorkspace::default();
    g.bench_function("train_step_b32_cached_maps", |b| {
        timed(b, || {
            let (l, grads, _) =
                loss_and_gradients_in(&arch, &mut params, &prepared, &labels, &cfg, &mut ws);
            let gr: Vec<&Vec<f32>> = grads
                .trainable_mut()
                .into_iter()
                .map(|(t, _)| &*t)
                .collect();
            let mut ps: Vec<&mut Vec<f32>> =
                params.trainable_mut().into_iter().map(|(t, _)| t).collect();
            opt.step(&mut ps, &gr, &decay, 1e-3);
            black_box(l);
        })
    });
    let aug = Augmentation::default();
    g.bench_function("train_step_b32_augmented", |b| {
        let mut it = 0u64;
        b.iter(|| {
            it += 1;
            let prep: Vec<Prepared> = refs[..32]
                .par_iter()
                .enumerate()
                .map(|(i, c)| {
                    let mut r = minksort_net::rng::stream(it, i as u64);
                    let ctr = minksort_net::voxel::centroid(c);
                    let centred = minksort_net::voxel::centred(c, ctr);
                    Prepared::new(&aug.apply(&centred, &mut r), [0.0; 3], &arch, "c").unwrap()
                })
                .collect();
            let (l, grads, _) =
                loss_and_gradients_in(&arch, &mut params, &prep, &labels, &cfg, &mut ws);
            let gr: Vec<&Vec<f32>> = grads
                .trainable_mut()
                .into_iter()
                .map(|(t, _)| &*t)
                .collect();
            let mut ps: Vec<&mut Vec<f32>> =
                params.trainable_mut().into_iter().map(|(t, _)| t).collect();
            opt.step(&mut ps, &gr, &decay, 1e-3);
            black_box(l)
        })
    });
    g.bench_function("embed_64_clouds_incl_maps", |b| {
        timed(b, || {
            black_box(net.embed(&refs, None).unwrap());
        })
    });
    g.bench_function("prepare_64_clouds_voxels_and_maps", |b| {
        b.iter(|| black_box(net.prepare(&refs, None, "c").unwrap()))
    });

    g.finish();

    // each convolution pass of each layer alone (GFLOP/s per pass: 2 * MACs / time)
    let mut g2 = c.benchmark_group("conv");
    g2.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for (i, (l, m)) in arch.conv_layers().iter().zip(&geo.maps).enumerate() {
        let x: Vec<f32> = (0..m.forward.n_src * l.cin)
            .map(|j| ((j * 7919) % 1000) as f32 * 1e-3 - 0.5)
            .collect();
        let dy: Vec<f32> = (0..m.forward.n_dst * l.cout)
            .map(|j| ((j * 104_729) % 1000) as f32 * 1e-3 - 0.5)
            .collect();
        let w = &params.conv[i];
        let mut out = Vec::new();
        g2.bench_function(format!("conv{i}_forward"), |b| {
            timed(b, || l.forward_into(&x, w, &m.forward, &mut out))
        });
        g2.bench_function(format!("conv{i}_weight_grad"), |b| {
            timed(b, || l.backward_weight_into(&x, &dy, &m.forward, &mut out))
        });
        if i > 0 {
            g2.bench_function(format!("conv{i}_input_grad"), |b| {
                timed(b, || l.backward_input_into(&dy, w, &m.transposed, &mut out))
            });
        }
    }
    g2.finish();
    let mut g = c.benchmark_group("net");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));

    // GEMMs of the layer shapes: each layer's forward MACs as one contiguous
    // (pairs x cin) * (cin x cout) sgemm, rows split over the threads; the best a plain GEMM
    // does at these shapes
    let threads = rayon::current_num_threads();
    let shapes: Vec<(usize, usize, usize)> = arch
        .conv_layers()
        .iter()
        .zip(&geo.maps)
        .map(|(l, m)| (m.forward.pairs.len(), l.cin, l.cout))
        .collect();
    let mats: Vec<(Vec<f32>, Vec<f32>)> = shapes
        .iter()
        .map(|&(m, k, n)| {
            (
                (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect(),
                (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect(),
            )
        })
        .collect();
    let mut outs: Vec<Vec<f32>> = shapes.iter().map(|&(m, _, n)| vec![0.0; m * n]).collect();
    g.bench_function(format!("sgemm_layer_shapes_fwd_x{threads}_threads"), |b| {
        timed(b, || {
            for ((&(m, k, n), (a, w)), c) in shapes.iter().zip(&mats).zip(outs.iter_mut()) {
                let rows = m.div_ceil(threads);
                c.par_chunks_mut(rows * n)
                    .zip(a.par_chunks(rows * k))
                    .for_each(|(cc, aa)| {
                        gemm(Trans::None, aa.len() / k, k, n, aa, w, 0.0, cc);
                    });
            }
            black_box(&outs);
        })
    });

    // GEMM peak: 2 threads each running a 256^3 sgemm (the machine has 2 cores)
    let n = 256;
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let bm: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
    g.bench_function(format!("sgemm_256_x{threads}_threads"), |b| {
        timed(b, || {
            (0..threads).into_par_iter().for_each(|_| {
                let mut cm = vec![0.0f32; n * n];
                gemm(Trans::None, n, n, n, &a, &bm, 0.0, &mut cm);
                black_box(&cm);
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
