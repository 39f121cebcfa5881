"""Side by side on this machine's CPU: minksort-net's sparse-conv feature network against
spconv 2.3.8 (stock layers, and spconv's indice-conv ops running our voxels and kernel maps).

What it measures, in one run with interleaved rounds (the machine's load hits all alike),
medians over rounds, wall and process CPU time, 2 threads (rayon for ours, torch/MKL for spconv):
- training step of the default network (6 convs 32-32-64-64-128-128, strides 1-2-1-2-1-2,
  3x3x3, batch norm + ReLU, average pooling, fc 128-128-16, cross-entropy, AdamW) on the
  batch of `crates/minksort-net/benches/net.rs` (32 synthetic clouds of 2000 points):
  ours = the bench's `train_step_b32_cached_maps`; stock spconv = SubMConv3d for stride 1,
  SparseConv3d(k=3, s=2, p=1) for stride 2, pairs rebuilt by spconv every step, as spconv
  trains; spconv on our maps = the same torch modules with spconv's SubMConvFunction /
  SparseConvFunction fed our rulebooks (fixed, like our cached maps);
- inference per cloud on the bench's 64 clouds (one batch): ours from points (the bench's
  `embed_64_clouds_incl_maps`), ours from voxels (maps + forward, what stock spconv does),
  ours from cached maps (forward only, what spconv on our maps does).

Inputs are identical: the Rust example `dump_maps` writes our voxels, features and kernel
maps; spconv gets exactly those voxels (coordinates shifted by a multiple of 8 so that its
stride-2 grid is ours). Before timing, the spconv replica on our maps is checked against our
network on 4 clouds with our weights copied in (logits, loss, every gradient, running
statistics, eval embeddings), and stock spconv's first layer against ours; the per-layer
voxel and pair counts (MACs) of stock spconv and ours are printed (stock spconv keeps more
stride-2 voxels: an odd coordinate belongs to two output cells).

Set-up (outside the project venv; PyPI's Linux torch wheel pulls the CUDA libraries, ~6 GB,
although only its CPU is used; spconv 2.3.8 pins cumm 0.7.x):

    python3.11 -m venv /tmp/spconv-venv
    /tmp/spconv-venv/bin/pip install torch==2.16.0 spconv==2.3.8
    CARGO_TARGET_DIR=/tmp/spconv-target cargo build --release --locked -p minksort-net --example dump_maps
    /tmp/spconv-venv/bin/python benches/bench_spconv.py --bin /tmp/spconv-target/release/examples/dump_maps

On a machine shared with other jobs (load above the core count), torch's OpenMP threads spin
at every barrier waiting for a descheduled partner: at load 8-10 on 2 cores a 2-thread stock
spconv step took 4.9 s with the default policy and 0.7 s with `OMP_WAIT_POLICY=PASSIVE` (set it
before Python starts); `--threads 1` compares single-core cost, least disturbed by load. Our side
can be run several times with different environments, e.g. `--ours "ours AVX2:MINKSORT_SIMD=avx2"
--ours "ours gathered:MINKSORT_SIMD=off"` (the fused kernels and the gathered matrixmultiply path).

Without torch and spconv (e.g. `make bench` with the project venv) it prints why and exits 0.
spconv 2.3.8's CPU backward asks torch for the current CUDA stream, which fails without an
NVIDIA driver; the stream is unused on the CPU path, so it is patched to 0 here.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WIDTHS = [32, 32, 64, 64, 128, 128]
STRIDES = [1, 2, 1, 2, 1, 2]
HIDDEN, CLASSES, IN_CH = 128, 16, 6


def load(d: Path, name: str) -> np.ndarray:
    return np.load(d / f"{name}.npy")


def batch_arrays(d: Path, tag: str) -> dict:
    b = {k: load(d, f"{tag}_{k}") for k in ("coords", "feats", "batch", "labels")}
    b["n"] = int(b["batch"].max()) + 1
    b["layers"] = []
    for i in range(len(WIDTHS)):
        pairs, starts, info = (load(d, f"{tag}_L{i}_{k}") for k in ("pairs", "starts", "info"))
        b["layers"].append({"pairs": pairs, "starts": starts, "n_src": int(info[0]), "n_dst": int(info[1]),
                            "same_rows": bool(info[2])})
    b["last_batch"] = load(d, f"{tag}_level{len(WIDTHS)}_batch")
    return b


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_bin = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "examples" / "dump_maps"
    ap.add_argument("--bin", type=Path, default=default_bin, help="the dump_maps example binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5, help="training steps per side per round")
    ap.add_argument("--embeds", type=int, default=5, help="64-cloud inference passes per side per round")
    ap.add_argument("--ours", action="append", metavar="LABEL[:VAR=VALUE,...]",
                    help="one of our sides, a `dump_maps serve` with these environment variables (repeatable; "
                         "e.g. 'ours gathered:MINKSORT_SIMD=off'); default: one, 'ours', as inherited")
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--keep-dump", action="store_true", help="keep the temporary folder of dumped arrays")
    args = ap.parse_args()
    try:
        import spconv
        import spconv.pytorch as sp
        import torch
    except ImportError as e:
        print(f"bench_spconv: skipped ({e}); needs torch + spconv==2.3.8 in another venv, see the docstring")
        return 0
    if not args.bin.exists():
        print(f"bench_spconv: skipped: {args.bin} missing; build it (see the docstring)")
        return 0
    import torch.nn.functional as F
    from spconv.pytorch import functional as Fsp
    from spconv.pytorch import ops as spops
    from spconv.pytorch.core import ConvAlgo
    from torch import nn

    if not torch.cuda.is_available():
        spops.get_current_stream = lambda: 0  # read but unused by the CPU path of indice_conv_backward
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    tmp = Path(tempfile.mkdtemp(prefix="bench_spconv_"))
    t = time.perf_counter()
    subprocess.run([str(args.bin), "dump", str(tmp)], check=True)
    print(f"dump_maps dump: {time.perf_counter() - t:.2f} s -> {tmp}")
    train, embed, check = (batch_arrays(tmp, tag) for tag in ("train", "embed", "check"))

    # ---- the two torch replicas ------------------------------------------------------------
    def to_sp_weight(w27: np.ndarray) -> torch.Tensor:
        """Ours (27, cin, cout), offset k = dx + 3 dy + 9 dz + 13 -> spconv KRSC (cout, 3, 3, 3, cin)
        with spconv's spatial axes (z, y, x): its flat kernel index is then our k."""
        k, cin, cout = w27.shape
        return torch.from_numpy(np.ascontiguousarray(w27.transpose(2, 0, 1))).reshape(cout, 3, 3, 3, cin).clone()

    def from_sp_weight(w: torch.Tensor) -> np.ndarray:
        cout, cin = w.shape[0], w.shape[-1]
        return w.detach().reshape(cout, 27, cin).permute(1, 2, 0).numpy()

    class Head(nn.Module):
        def __init__(self):
            super().__init__()
            self.bns = nn.ModuleList(nn.BatchNorm1d(c, eps=1e-5, momentum=0.1) for c in WIDTHS)
            self.fc1 = nn.Linear(WIDTHS[-1], HIDDEN)
            self.fc2 = nn.Linear(HIDDEN, CLASSES)

        def pool(self, feats: torch.Tensor, bidx: torch.Tensor, nb: int) -> torch.Tensor:
            s = torch.zeros(nb, feats.shape[1], dtype=feats.dtype).index_add_(0, bidx, feats)
            cnt = torch.bincount(bidx, minlength=nb).clamp_(min=1).to(feats.dtype)
            return s / cnt[:, None]

        def classify(self, pooled: torch.Tensor) -> torch.Tensor:
            return self.fc2(F.relu(self.fc1(pooled)))

    class StockNet(Head):
        """spconv's stock layers: pairs built by spconv from the voxel coordinates."""

        def __init__(self):
            super().__init__()
            convs, cin = [], IN_CH
            for i, (w, s) in enumerate(zip(WIDTHS, STRIDES)):
                if s == 1:
                    convs.append(sp.SubMConv3d(cin, w, 3, bias=False, indice_key=f"subm{i}"))
                else:
                    convs.append(sp.SparseConv3d(cin, w, 3, stride=2, padding=1, bias=False))
                cin = w
            self.convs = nn.ModuleList(convs)

        def weights(self):
            return [c.weight for c in self.convs]

        def forward(self, x, nb: int, classify: bool):
            for conv, bn in zip(self.convs, self.bns):
                x = conv(x)
                x = x.replace_feature(F.relu(bn(x.features)))
            pooled = self.pool(x.features, x.indices[:, 0].long(), nb)
            return self.classify(pooled) if classify else F.normalize(pooled, dim=1), x

    class MapNet(Head):
        """The same modules; spconv's indice-conv autograd functions run our rulebooks."""

        def __init__(self):
            super().__init__()
            self.w = nn.ParameterList()
            cin = IN_CH
            for w in WIDTHS:
                self.w.append(nn.Parameter(torch.zeros(w, 3, 3, 3, cin)))
                cin = w

        def weights(self):
            return list(self.w)

        def forward(self, b: dict, nb: int, classify: bool):
            x = b["x0"]
            for w, bn, m in zip(self.w, self.bns, b["maps"]):
                fn = Fsp.SubMConvFunction if m["same_rows"] else Fsp.SparseConvFunction
                x = fn.apply(x, w, m["pairs_t"], m["num_t"], m["n_dst"], ConvAlgo.Native)
                x = F.relu(bn(x))
            pooled = self.pool(x, b["last_t"], nb)
            return self.classify(pooled) if classify else F.normalize(pooled, dim=1), x

    def spconv_maps(b: dict) -> dict:
        """Our rulebooks as spconv indice pairs: [2, 27, max] int32 (input rows, output rows) + counts."""
        maps = []
        for layer in b["layers"]:
            st, pr = layer["starts"], layer["pairs"]
            nums = np.diff(st).astype(np.int32)
            ip = np.full((2, 27, max(int(nums.max()), 1)), -1, np.int32)
            for k in range(27):
                p = pr[st[k]:st[k + 1]]
                ip[0, k, :len(p)], ip[1, k, :len(p)] = p[:, 0], p[:, 1]
            if layer["same_rows"]:
                # spconv's subm path: centre = identity GEMM, offset 26-k has as many pairs as k
                assert np.array_equal(nums, nums[::-1]), "stride-1 map not symmetric"
                assert nums[13] == layer["n_dst"]
            maps.append(dict(layer, pairs_t=torch.from_numpy(ip), num_t=torch.from_numpy(nums)))
        return {"x0": torch.from_numpy(b["feats"]), "maps": maps,
                "last_t": torch.from_numpy(b["last_batch"]).long(), "nb": b["n"],
                "labels": torch.from_numpy(b["labels"]).long()}

    lo = min(int(a["coords"].min()) for a in (train, embed, check))
    shift = -(lo // 8) * 8 + 8  # multiple of 8: spconv's stride-2 cells are ours at every level

    def stock_input(b: dict):
        c = b["coords"].astype(np.int64) + shift
        idx = np.stack([b["batch"], c[:, 2], c[:, 1], c[:, 0]], 1).astype(np.int32)  # (b, z, y, x)
        shape = [int(v) + 8 - int(v) % 8 for v in c.max(0)[::-1]]
        feats, idx_t = torch.from_numpy(b["feats"]), torch.from_numpy(idx)
        return lambda: sp.SparseConvTensor(feats, idx_t, shape, b["n"])

    def set_params(net, d: Path):
        with torch.no_grad():
            for i, w in enumerate(net.weights()):
                w.copy_(to_sp_weight(load(d, f"P_conv{i}")))
                net.bns[i].weight.copy_(torch.from_numpy(load(d, f"P_gamma{i}")))
                net.bns[i].bias.copy_(torch.from_numpy(load(d, f"P_beta{i}")))
            net.fc1.weight.copy_(torch.from_numpy(load(d, "P_fc1_w").T.copy()))
            net.fc1.bias.copy_(torch.from_numpy(load(d, "P_fc1_b")))
            net.fc2.weight.copy_(torch.from_numpy(load(d, "P_fc2_w").T.copy()))
            net.fc2.bias.copy_(torch.from_numpy(load(d, "P_fc2_b")))

    def rel(a, b) -> float:
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))

    # ---- equivalence checks on 4 clouds ------------------------------------------------------
    # at 1 thread: spconv 2.3.8's CPU scatter-add (GatherCPU::scatter_add, csrc/sparse/gather.py)
    # shares its row pointers between the OpenMP threads (declared outside the parallel lambda),
    # so with more threads rows get added to the wrong place; measured below
    torch.set_num_threads(1)
    chk = spconv_maps(check)
    mnet = MapNet()
    set_params(mnet, tmp)
    mnet.train()
    logits, _ = mnet(chk, chk["nb"], True)
    loss = F.cross_entropy(logits, chk["labels"])
    loss.backward()
    errs = {"logits": rel(logits.detach(), load(tmp, "R_logits")), "loss": rel(loss.item(), load(tmp, "R_loss"))}
    g = []
    for i, w in enumerate(mnet.weights()):
        g.append(rel(from_sp_weight(w.grad), load(tmp, f"R_gconv{i}")))
        g.append(rel(mnet.bns[i].weight.grad, load(tmp, f"R_ggamma{i}")))
        g.append(rel(mnet.bns[i].bias.grad, load(tmp, f"R_gbeta{i}")))
        g.append(rel(mnet.bns[i].running_mean, load(tmp, f"R_bn_mean{i}")))
        g.append(rel(mnet.bns[i].running_var, load(tmp, f"R_bn_var{i}")))
    g.append(rel(mnet.fc1.weight.grad.T, load(tmp, "R_gfc1_w")))
    g.append(rel(mnet.fc2.weight.grad.T, load(tmp, "R_gfc2_w")))
    errs["gradients+running stats (worst)"] = max(g)
    mnet.eval()
    with torch.no_grad():
        emb, _ = mnet(chk, chk["nb"], False)
    errs["eval embeddings"] = rel(emb, load(tmp, "R_embed"))
    snet = StockNet()
    set_params(snet, tmp)
    with torch.no_grad():
        c0 = snet.convs[0](stock_input(check)()).features
    errs["stock conv0 output"] = rel(c0, load(tmp, "R_conv0_out"))
    print("check, 4 clouds, our weights copied in, 1 thread (max |diff| / max |ours|):")
    for k, v in errs.items():
        print(f"  {k:34s} {v:.2e}")
    ok = all(v < 1e-3 for v in errs.values())  # the float checks only
    print("  -> spconv on our maps computes our function" if ok else "  -> MISMATCH")
    torch.set_num_threads(args.threads)
    race = []
    for _ in range(20):
        with torch.no_grad():
            race.append(rel(snet.convs[0](stock_input(check)()).features, load(tmp, "R_conv0_out")))
    bad = sum(r > 1e-5 for r in race)
    print(f"  stock conv0 at {args.threads} threads, 20 runs: {bad} wrong (worst {max(race):.2e})")
    errs[f"stock conv0 at {args.threads} threads: wrong runs of 20"] = bad

    # ---- per-layer voxels and pairs (MACs) on the training batch -------------------------------
    for conv in snet.convs:
        conv.indice_key = conv.indice_key or f"count{id(conv)}"
    with torch.no_grad():
        _, xs = snet(stock_input(train)(), train["n"], True)
    print("layer  cin->cout | ours: out voxels, pairs, MMAC | stock spconv: out voxels, pairs, MMAC")
    tot_o = tot_s = 0
    cin = IN_CH
    for i, (conv, w) in enumerate(zip(snet.convs, WIDTHS)):
        ld = train["layers"][i]
        d = xs.indice_dict[conv.indice_key]
        nums = d.indice_pair_num.numpy().astype(np.int64)
        n_out = int(d.out_indices.shape[0])
        # a subm layer: spconv counts offsets 0..12 only (offset 26-k mirrors k), the centre is
        # the identity GEMM over all rows
        pairs_s = int(nums.sum()) if not d.is_subm else n_out + 2 * int(nums[:13].sum())
        mo, ms = len(ld["pairs"]) * cin * w, pairs_s * cin * w
        tot_o, tot_s = tot_o + mo, tot_s + ms
        print(f"conv{i}  {cin:3d}->{w:3d}  | {ld['n_dst']:7d} {len(ld['pairs']):8d} {mo / 1e6:8.1f} "
              f"| {n_out:7d} {pairs_s:8d} {ms / 1e6:8.1f}")
        cin = w
    print(f"forward conv MACs: ours {tot_o / 1e9:.3f} G, stock spconv {tot_s / 1e9:.3f} G ({tot_s / tot_o:.2f}x)")
    counts = {"ours_gmac": tot_o / 1e9, "stock_gmac": tot_s / 1e9}
    # restore the stock (unkeyed) stride-2 layers for timing
    for conv, s in zip(snet.convs, STRIDES):
        if s == 2:
            conv.indice_key = None

    # ---- timed sides -------------------------------------------------------------------------
    servers = {}
    for spec in args.ours or ["ours"]:
        label, _, envs = spec.partition(":")
        env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
        env.update(kv.split("=", 1) for kv in envs.split(",") if kv)
        servers[label] = subprocess.Popen([str(args.bin), "serve"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          text=True, env=env)
        print(f"{label} ({envs or 'inherited environment'}):", servers[label].stdout.readline().strip())

    def ask(label: str, cmd: str):
        def run(n: int):
            srv = servers[label]
            srv.stdin.write(f"{cmd} {n}\n")
            srv.stdin.flush()
            r = json.loads(srv.stdout.readline())
            return r["wall_ms"], r["cpu_ms"]
        return run

    def timed(fn):
        def run(n: int):
            wall, cpu = [], []
            for _ in range(n):
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                wall.append((time.perf_counter() - t0) * 1e3)
                cpu.append((time.process_time() - c0) * 1e3)
            return wall, cpu
        return run

    def trainer(net, make_input, b: dict):
        decay = [p for n, p in net.named_parameters() if "bns" not in n and not n.endswith("bias")]
        rest = [p for n, p in net.named_parameters() if "bns" in n or n.endswith("bias")]
        opt = torch.optim.AdamW([{"params": decay, "weight_decay": 1e-4}, {"params": rest, "weight_decay": 0.0}],
                                lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
        labels = torch.from_numpy(b["labels"]).long()
        net.train()

        def step():
            opt.zero_grad(set_to_none=True)
            logits, _ = net(make_input(), b["n"], True)
            F.cross_entropy(logits, labels).backward()
            opt.step()
        return step

    def inferer(net, make_input, nb: int):
        def run():
            net.eval()
            with torch.no_grad():
                net(make_input(), nb, False)
        return run

    tr_maps, em_maps = spconv_maps(train), spconv_maps(embed)
    nets = [StockNet(), MapNet(), StockNet(), MapNet()]
    for net in nets:
        set_params(net, tmp)
    sides = {}
    for label in servers:
        sides[f"train {label}"] = ask(label, "train")
    sides["train stock spconv"] = timed(trainer(nets[0], stock_input(train), train))
    sides["train spconv on our maps"] = timed(trainer(nets[1], lambda: tr_maps, train))
    for label in servers:
        sides[f"infer {label} (points->feature)"] = ask(label, "embed")
        sides[f"infer {label} (voxels->feature)"] = ask(label, "embedvox")
        sides[f"infer {label} (cached maps)"] = ask(label, "embedfwd")
    sides["infer stock spconv (voxels->feature)"] = timed(inferer(nets[2], stock_input(embed), embed["n"]))
    sides["infer spconv on our maps"] = timed(inferer(nets[3], lambda: em_maps, embed["n"]))
    names = list(sides)
    for name in names:  # warm-up: thread pools, page faults, spconv's first calls
        sides[name](2)
    res = {n: {"wall": [], "cpu": [], "round_med": []} for n in names}
    loads = [os.getloadavg()[0]]
    t_start = time.strftime("%H:%M:%S")
    for r in range(args.rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for name in order:
            n = args.steps if name.startswith("train") else args.embeds
            wall, cpu = sides[name](n)
            res[name]["wall"] += wall
            res[name]["cpu"] += cpu
            res[name]["round_med"].append(statistics.median(wall))
        loads.append(os.getloadavg()[0])
        print(f"round {r + 1}/{args.rounds} done, load {loads[-1]:.2f}", flush=True)
    t_end = time.strftime("%H:%M:%S")
    for srv in servers.values():
        srv.stdin.write("quit\n")
        srv.stdin.flush()
        srv.wait()

    med = {n: statistics.median(v["wall"]) for n, v in res.items()}
    cpu = {n: statistics.median(v["cpu"]) for n, v in res.items()}
    print(f"\n{args.rounds} interleaved rounds {t_start}-{t_end}, load average (1 min) "
          f"{min(loads):.2f}-{max(loads):.2f}, {args.threads} threads; torch {torch.__version__}, "
          f"spconv {spconv.__version__}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}")
    print("| measurement | median wall | (range of round medians) | median CPU |")
    print("|---|---|---|---|")
    for n in names:
        per = 1 if n.startswith("train") else embed["n"]
        unit = "ms/step" if per == 1 else "ms/cloud"
        rm = res[n]["round_med"]
        print(f"| {n} | {med[n] / per:.2f} {unit} | {min(rm) / per:.2f}-{max(rm) / per:.2f} | "
              f"{cpu[n] / per:.2f} |")
    print("\nratios, wall (CPU) (goal: >= 2x stock spconv on training and inference, > 1x spconv on our maps):")
    ratios = {}

    def ratio(a: str, b: str) -> str:
        ratios[f"{a} / {b}"] = (med[a] / med[b], cpu[a] / cpu[b])
        return f"{med[a] / med[b]:.2f}x ({cpu[a] / cpu[b]:.2f}x)"
    for label in servers:
        print(f"  {label}: training: stock spconv / {label} = {ratio('train stock spconv', f'train {label}')}, "
              f"spconv on our maps / {label} = {ratio('train spconv on our maps', f'train {label}')}")
        st = "infer stock spconv (voxels->feature)"
        print(f"  {label}: inference: stock spconv / {label} from points = "
              f"{ratio(st, f'infer {label} (points->feature)')}, from voxels = "
              f"{ratio(st, f'infer {label} (voxels->feature)')}; spconv on our maps / {label} on cached maps = "
              f"{ratio('infer spconv on our maps', f'infer {label} (cached maps)')}")
    if args.json:
        args.json.write_text(json.dumps({"checks": errs, "counts": counts, "loads": loads, "median_wall_ms": med,
                                         "median_cpu_ms": cpu, "ratios_wall_cpu": ratios, "samples": res,
                                         "torch": torch.__version__, "spconv": spconv.__version__,
                                         "threads": args.threads, "ours": args.ours or ["ours"],
                                         "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY")}, indent=1))
    if not args.keep_dump:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
