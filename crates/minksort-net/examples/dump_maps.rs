//! The benchmark batch of `benches/net.rs` for other sparse-conv libraries
//! (`benches/bench_spconv.py`): voxels, kernel maps and reference outputs as `.npy`, and a
//! timing server for our side of a side-by-side run.
//!
//! `cargo run --release -p minksort-net --example dump_maps -- dump DIR` writes to DIR:
//! - `train_*` (the bench's 32 clouds) and `embed_*` (its 64 clouds): `coords` (N x 3 i32,
//!   voxel x y z, clouds stacked), `batch` (N i32), `feats` (N x 6 f32), `labels` (i32),
//!   per layer `L{i}_pairs` (P x 2 i32, (input row, output row), grouped by kernel offset
//!   k = dx + 3 dy + 9 dz + 13), `L{i}_starts` (28 i64), `L{i}_info` (n_src, n_dst,
//!   same_rows) and `level{l}_batch` (cloud of each row at level l);
//! - `check_*`: the same for the first 4 clouds, with the initial parameters (`P_*`, our
//!   layouts: conv `27 x cin x cout`, linear `in x out`) and our outputs on them: one
//!   training-mode step (`R_logits`, `R_loss`, `R_conv0_out`, gradients `R_g*`, running
//!   statistics after it `R_bn_mean*`/`R_bn_var*`) and eval-mode embeddings with those
//!   statistics (`R_embed`).
//!
//! `... dump_maps -- serve` reads commands on stdin and answers one JSON line each with
//! per-iteration wall and process-CPU milliseconds: `train N` (N training steps exactly as
//! the bench's `train_step_b32_cached_maps`), `embed N` (`embed_64_clouds_incl_maps`: points
//! -> voxels -> maps -> features), `embedvox N` (voxels -> maps -> features), `embedfwd N`
//! (features from cached maps).

use minksort_net::feature_net::{loss_and_gradients_in, StepWorkspace, TrainConfig};
use minksort_net::kernel_map::{BatchGeometry, CloudGeometry};
use minksort_net::model::{forward_eval_pooled, stack, Params, Pool, Prepared};
use minksort_net::optim::AdamW;
use minksort_net::synthetic::{tomato_cloud, TomatoLook};
use minksort_net::{Architecture, FeatureNet};
use rayon::prelude::*;
use std::io::{BufRead, Write};
use std::path::Path;
use std::time::Instant;

#[path = "../benches/support/cpu_clock.rs"]
mod cpu_clock;

const POINTS: usize = 2000;

fn clouds(n: usize) -> Vec<Vec<f32>> {
    (0..n as u64)
        .map(|i| tomato_cloud(TomatoLook::of_id(i % 16), [0.4, 0.1, 1.0], POINTS, i))
        .collect()
}

/// Process CPU time, seconds (all threads).
fn cpu_seconds() -> f64 {
    cpu_clock::process_cpu_time().as_secs_f64()
}

/// A little-endian `.npy` file (format 1.0).
fn npy(dir: &Path, name: &str, descr: &str, shape: &[usize], data: &[u8]) {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {tuple}, }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(data);
    std::fs::write(dir.join(format!("{name}.npy")), out).expect("write .npy");
}

fn f32s(dir: &Path, name: &str, shape: &[usize], v: &[f32]) {
    let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    npy(dir, name, "<f4", shape, &b);
}

fn i32s(dir: &Path, name: &str, shape: &[usize], v: &[i32]) {
    let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    npy(dir, name, "<i4", shape, &b);
}

fn i64s(dir: &Path, name: &str, v: &[i64]) {
    let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    npy(dir, name, "<i8", &[v.len()], &b);
}

/// Voxels, features and maps of a stacked batch.
fn dump_batch(dir: &Path, tag: &str, prepared: &[Prepared], labels: &[usize]) -> BatchGeometry {
    let (x0, geo) = stack::<f32>(prepared);
    let coords: Vec<i32> = prepared
        .iter()
        .flat_map(|p| p.vox.coords.iter().flatten().copied())
        .collect();
    let n = coords.len() / 3;
    i32s(dir, &format!("{tag}_coords"), &[n, 3], &coords);
    f32s(dir, &format!("{tag}_feats"), &[n, 6], &x0);
    let lab: Vec<i32> = labels.iter().map(|&l| l as i32).collect();
    i32s(dir, &format!("{tag}_labels"), &[lab.len()], &lab);
    for (l, offs) in geo.level_offsets.iter().enumerate() {
        let b: Vec<i32> = (0..offs.len() - 1)
            .flat_map(|b| std::iter::repeat_n(b as i32, offs[b + 1] - offs[b]))
            .collect();
        if l == 0 {
            i32s(dir, &format!("{tag}_batch"), &[b.len()], &b);
        }
        i32s(dir, &format!("{tag}_level{l}_batch"), &[b.len()], &b);
    }
    for (i, m) in geo.maps.iter().enumerate() {
        let f = &m.forward;
        let pairs: Vec<i32> = f
            .pairs
            .iter()
            .flat_map(|&(s, d)| [s as i32, d as i32])
            .collect();
        i32s(
            dir,
            &format!("{tag}_L{i}_pairs"),
            &[f.pairs.len(), 2],
            &pairs,
        );
        let starts: Vec<i64> = f.starts.iter().map(|&s| s as i64).collect();
        i64s(dir, &format!("{tag}_L{i}_starts"), &starts);
        let info = [f.n_src as i64, f.n_dst as i64, f.same_rows as i64];
        i64s(dir, &format!("{tag}_L{i}_info"), &info);
    }
    geo
}

fn dump(dir: &Path) {
    std::fs::create_dir_all(dir).expect("create the output folder");
    let arch = Architecture::default();
    let net = FeatureNet::new(arch.clone(), 0).unwrap();
    let data = clouds(64);
    let refs: Vec<&[f32]> = data.iter().map(|v| v.as_slice()).collect();
    let prepared = net.prepare(&refs, None, "cloud").unwrap();
    let labels: Vec<usize> = (0..64).map(|i| i % 16).collect();
    dump_batch(dir, "train", &prepared[..32], &labels[..32]);
    dump_batch(dir, "embed", &prepared, &labels);

    // reference outputs on a small batch
    let small = &prepared[..4];
    let lab = &labels[..4];
    let geo = dump_batch(dir, "check", small, lab);
    let mut p: Params<f32> = Params::init(&arch, 16, 0);
    let layers = arch.conv_layers();
    for (i, l) in layers.iter().enumerate() {
        f32s(dir, &format!("P_conv{i}"), &[27, l.cin, l.cout], &p.conv[i]);
        f32s(dir, &format!("P_gamma{i}"), &[l.cout], &p.bn_gamma[i]);
        f32s(dir, &format!("P_beta{i}"), &[l.cout], &p.bn_beta[i]);
    }
    let (d, h) = (arch.feature_dim(), arch.hidden);
    f32s(dir, "P_fc1_w", &[d, h], &p.fc1_w);
    f32s(dir, "P_fc1_b", &[h], &p.fc1_b);
    f32s(dir, "P_fc2_w", &[h, 16], &p.fc2_w);
    f32s(dir, "P_fc2_b", &[16], &p.fc2_b);
    let (x0, _) = stack::<f32>(small);
    let conv0 = layers[0].forward(&x0, &p.conv[0], &geo.maps[0].forward);
    f32s(
        dir,
        "R_conv0_out",
        &[conv0.len() / layers[0].cout, layers[0].cout],
        &conv0,
    );
    let cfg = TrainConfig::default();
    let mut ws = StepWorkspace::default();
    let (loss, g, _) = loss_and_gradients_in(&arch, &mut p, small, lab, &cfg, &mut ws);
    f32s(dir, "R_loss", &[1], &[loss as f32]);
    for (i, l) in layers.iter().enumerate() {
        f32s(
            dir,
            &format!("R_gconv{i}"),
            &[27, l.cin, l.cout],
            &g.conv[i],
        );
        f32s(dir, &format!("R_ggamma{i}"), &[l.cout], &g.bn_gamma[i]);
        f32s(dir, &format!("R_gbeta{i}"), &[l.cout], &g.bn_beta[i]);
    }
    f32s(dir, "R_gfc1_w", &[d, h], &g.fc1_w);
    f32s(dir, "R_gfc2_w", &[h, 16], &g.fc2_w);
    for i in 0..layers.len() {
        f32s(
            dir,
            &format!("R_bn_mean{i}"),
            &[p.bn_mean[i].len()],
            &p.bn_mean[i],
        );
        f32s(
            dir,
            &format!("R_bn_var{i}"),
            &[p.bn_var[i].len()],
            &p.bn_var[i],
        );
    }
    // logits and embeddings of the same (untouched) weights: training-mode logits from a
    // fresh copy, eval-mode embeddings with the running statistics the step left
    let mut p0: Params<f32> = Params::init(&arch, 16, 0);
    let fwd = minksort_net::model::forward(
        &arch,
        &mut p0,
        &geo,
        x0.clone(),
        minksort_net::model::Mode::Train,
        true,
    );
    f32s(dir, "R_logits", &[4, 16], &fwd.logits);
    let e = forward_eval_pooled(&arch, &p, &geo, x0, false, &mut Pool::default());
    f32s(dir, "R_embed", &[4, d], &e.feat);
    eprintln!("dump_maps: wrote {}", dir.display());
}

/// Runs `f` `n` times; JSON with per-iteration wall and CPU milliseconds.
fn timed(n: usize, mut f: impl FnMut()) -> String {
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let (t, c) = (Instant::now(), cpu_seconds());
        f();
        wall.push(format!("{:.4}", t.elapsed().as_secs_f64() * 1e3));
        cpu.push(format!("{:.4}", (cpu_seconds() - c) * 1e3));
    }
    format!(
        "{{\"wall_ms\": [{}], \"cpu_ms\": [{}]}}",
        wall.join(", "),
        cpu.join(", ")
    )
}

fn serve() {
    let arch = Architecture::default();
    let net = FeatureNet::new(arch.clone(), 0).unwrap();
    let data = clouds(64);
    let refs: Vec<&[f32]> = data.iter().map(|v| v.as_slice()).collect();
    let prepared = net.prepare(&refs, None, "cloud").unwrap();
    let labels: Vec<usize> = (0..32).map(|i| i % 16).collect();
    // the bench's training state
    let cfg = TrainConfig::default();
    let mut params: Params<f32> = Params::init(&arch, 16, 0);
    let sizes: Vec<usize> = params
        .trainable_mut()
        .iter()
        .map(|(t, _)| t.len())
        .collect();
    let decay: Vec<bool> = params.trainable_mut().iter().map(|(_, d)| *d).collect();
    let mut opt = AdamW::new(&sizes, 1e-4);
    let mut ws = StepWorkspace::default();
    let mut step = || {
        let (l, grads, _) =
            loss_and_gradients_in(&arch, &mut params, &prepared[..32], &labels, &cfg, &mut ws);
        let gr: Vec<&Vec<f32>> = grads
            .trainable_mut()
            .into_iter()
            .map(|(t, _)| &*t)
            .collect();
        let mut ps: Vec<&mut Vec<f32>> =
            params.trainable_mut().into_iter().map(|(t, _)| t).collect();
        opt.step(&mut ps, &gr, &decay, 1e-3);
        std::hint::black_box(l);
    };
    let out = std::io::stdout();
    println!(
        "{{\"ready\": true, \"threads\": {}}}",
        rayon::current_num_threads()
    );
    out.lock().flush().unwrap();
    for line in std::io::stdin().lock().lines() {
        let line = line.unwrap();
        let mut it = line.split_whitespace();
        let cmd = it.next().unwrap_or("");
        let n: usize = it.next().and_then(|v| v.parse().ok()).unwrap_or(1);
        let reply = match cmd {
            "train" => timed(n, &mut step),
            "embed" => timed(n, || {
                std::hint::black_box(net.embed(&refs, None).unwrap());
            }),
            "embedvox" => timed(n, || {
                let again: Vec<Prepared> = prepared
                    .par_iter()
                    .map(|p| Prepared {
                        vox: p.vox.clone(),
                        geo: CloudGeometry::build(&p.vox.coords, &arch.strides),
                    })
                    .collect();
                std::hint::black_box(net.embed_prepared(&again));
            }),
            "embedfwd" => timed(n, || {
                std::hint::black_box(net.embed_prepared(&prepared));
            }),
            "quit" | "" => break,
            other => format!("{{\"error\": \"unknown command {other}\"}}"),
        };
        println!("{reply}");
        out.lock().flush().unwrap();
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("dump") if args.len() == 2 => dump(Path::new(&args[1])),
        Some("serve") => serve(),
        _ => {
            eprintln!("usage: dump_maps dump DIR | dump_maps serve");
            std::process::exit(2);
        }
    }
}
