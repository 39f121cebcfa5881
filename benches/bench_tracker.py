"""minksort.Tracker against the same algorithm written in NumPy + SciPy.

The reference below is what a user would otherwise write: vectorised NumPy for the costs,
``scipy.optimize.linear_sum_assignment`` with forbidden pairs at a large constant (dropped
afterwards), a Python list of per-object galleries. It implements exactly the semantics of
the Rust tracker, so both must give identical ids on the same input; this script checks that
on several random scenes, then times both on the benchmark scene (100 objects, 30 detections
per frame, 128-d features, gallery budget 50, 100 frames).

    .venv/bin/python benches/bench_tracker.py            # check + timing
    .venv/bin/python benches/bench_tracker.py --quick    # check only, small scenes

The tests (tests/test_tracker.py) import ``ReferenceTracker`` and ``make_scene`` from here.
"""

from __future__ import annotations

import os

# The reference's matrix products are tiny (3x3 batches, 50x128 galleries): OpenBLAS threads
# gain nothing there and their busy-waiting steals the second core from both contestants.
# Set before NumPy is imported; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.optimize import linear_sum_assignment


class ReferenceTracker:
    """NumPy + SciPy implementation of the MinkSORT step (same semantics as minksort.Tracker)."""

    def __init__(self, appearance_weight=0.0, position_gate=7.8147, feature_gate=None,
                 process_noise=1e-3, covariance="track", gallery_budget=None):
        self.lam = appearance_weight
        self.gate = position_gate
        self.tau = feature_gate
        self.q = process_noise
        self.innovation = covariance == "innovation"
        self.budget = gallery_budget
        self.means = np.zeros((0, 3))
        self.covs = np.zeros((0, 3, 3))
        self.galleries: list = []
        self.ids: list = []
        self.next_id = 1

    def step(self, means, covs, features=None):
        means = np.asarray(means, dtype=np.float64)
        covs = np.asarray(covs, dtype=np.float64)
        covs = 0.5 * (covs + covs.transpose(0, 2, 1))
        n, k = len(means), len(self.ids)
        if features is not None:
            f64 = np.asarray(features, dtype=np.float32).astype(np.float64)
            features = (f64 * (1.0 / np.linalg.norm(f64, axis=1, keepdims=True))).astype(np.float32)
        self.covs = self.covs + self.q * np.eye(3)
        out = np.zeros(n, dtype=np.int64)
        if k and n:
            diff = means[None, :, :] - self.means[:, None, :]  # (K, N, 3)
            if self.innovation:
                inv = np.linalg.inv(self.covs[:, None] + covs[None])  # (K, N, 3, 3)
                c_pos = np.einsum("kni,knij,knj->kn", diff, inv, diff)
            else:
                inv = np.linalg.inv(self.covs)
                c_pos = np.einsum("kni,kij,knj->kn", diff, inv, diff)
            allowed = c_pos <= self.gate
            cost = c_pos
            if self.lam > 0:
                c_feat = np.ones((k, n))
                if features is not None:
                    for i in np.flatnonzero(allowed.any(axis=1)):
                        g = self.galleries[i]
                        if len(g) == 0:
                            continue
                        cols = np.flatnonzero(allowed[i])
                        d = 1.0 - (g @ features[cols].T).max(axis=0).astype(np.float64)
                        c_feat[i, cols] = d
                        if self.tau is not None:
                            allowed[i, cols] &= d <= self.tau
                cost = (1 - self.lam) * c_pos + self.lam * c_feat
            if allowed.any():
                # a constant larger than the cost of any matching: more matches always win
                big = 2.0 * (np.abs(cost[allowed]).sum() + 1.0)
                rows, cols = linear_sum_assignment(np.where(allowed, cost, big))
                keep = allowed[rows, cols]
                rows, cols = rows[keep], cols[keep]
                p, r = self.covs[rows], covs[cols]
                gain = p @ np.linalg.inv(p + r)
                self.means[rows] += np.einsum("mij,mj->mi", gain, means[cols] - self.means[rows])
                ik = np.eye(3) - gain
                joseph = ik @ p @ ik.transpose(0, 2, 1) + gain @ r @ gain.transpose(0, 2, 1)
                self.covs[rows] = 0.5 * (joseph + joseph.transpose(0, 2, 1))
                for i, j in zip(rows, cols):
                    out[j] = self.ids[i]
                    if self.lam > 0 and features is not None:
                        g = np.vstack([self.galleries[i], features[j:j + 1]])
                        self.galleries[i] = g[-self.budget:] if self.budget else g
        new = np.flatnonzero(out == 0)
        if len(new):
            self.means = np.concatenate([self.means, means[new]])
            self.covs = np.concatenate([self.covs, covs[new]])
            dim = features.shape[1] if features is not None else 0
            for j in new:
                out[j] = self.next_id
                self.ids.append(self.next_id)
                self.next_id += 1
                if self.lam > 0 and features is not None:
                    self.galleries.append(features[j:j + 1].copy())
                else:
                    self.galleries.append(np.zeros((0, dim), dtype=np.float32))
        return out


@dataclass
class Scene:
    means: list  # per frame (N, 3)
    covs: list  # per frame (N, 3, 3)
    features: list  # per frame (N, D) float32
    truth: list  # per frame (N,) true object index


def make_scene(seed=0, objects=100, detections=30, frames=100, dim=128, extent=(1.0, 1.0, 0.5),
               sigma=0.02, feature_noise=0.3) -> Scene:
    """Static objects in a box; each frame a random subset is detected with Gaussian noise
    (random anisotropic covariances around ``sigma``) and a noisy copy of the object's feature."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 1, (objects, 3)) * np.asarray(extent)
    base = rng.standard_normal((objects, dim))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    scene = Scene([], [], [], [])
    for _ in range(frames):
        who = rng.choice(objects, size=min(detections, objects), replace=False)
        a = rng.standard_normal((len(who), 3, 3)) * 0.3 + np.eye(3)
        covs = sigma**2 * (a @ a.transpose(0, 2, 1))
        noise = np.einsum("nij,nj->ni", np.linalg.cholesky(covs), rng.standard_normal((len(who), 3)))
        feats = base[who] + feature_noise * rng.standard_normal((len(who), dim)) / np.sqrt(dim)
        scene.means.append(centres[who] + noise)
        scene.covs.append(covs)
        scene.features.append(feats.astype(np.float32))
        scene.truth.append(who)
    return scene


def run(tracker, scene: Scene, use_features=True) -> list:
    out = []
    for m, c, f in zip(scene.means, scene.covs, scene.features):
        out.append(tracker.step(m, c, features=f if use_features else None))
    return out


CHECK_CONFIGS = [
    dict(appearance_weight=0.0),
    dict(appearance_weight=0.5, feature_gate=0.5, gallery_budget=50),
    dict(appearance_weight=1.0, feature_gate=0.6),
    dict(appearance_weight=0.3, covariance="innovation", gallery_budget=5),
]


def check_identical(seeds=range(3), frames=40, objects=60, detections=20, dim=32) -> int:
    """Runs both trackers on random scenes; returns the number of (scene, config) pairs checked.
    Raises AssertionError naming the first frame where the ids differ."""
    import minksort

    checked = 0
    for seed in seeds:
        scene = make_scene(seed, objects=objects, detections=detections, frames=frames, dim=dim)
        for cfg in CHECK_CONFIGS:
            ours = run(minksort.Tracker(**cfg), scene)
            ref = run(ReferenceTracker(**cfg), scene)
            for t, (a, b) in enumerate(zip(ours, ref)):
                if not np.array_equal(a, b):
                    raise AssertionError(f"seed {seed}, config {cfg}, frame {t}: ids differ\n{a}\n{b}")
            checked += 1
    return checked


def best_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="only the identical-ids check, small scenes")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args(argv)
    import minksort

    n = check_identical()
    print(f"identical ids: {n} (scene, config) runs of minksort.Tracker and the NumPy/SciPy reference agree")
    if args.quick:
        return 0
    cfg = dict(appearance_weight=0.5, feature_gate=0.5, gallery_budget=50)
    scene = make_scene(seed=42, objects=100, detections=30, frames=args.frames, dim=128)
    ours, ref = run(minksort.Tracker(**cfg), scene), run(ReferenceTracker(**cfg), scene)
    assert all(np.array_equal(a, b) for a, b in zip(ours, ref)), "benchmark scene: ids differ"
    # interleaved, best of many: the machine is shared, and the minimum is the least disturbed run
    t_ref, t_rs = float("inf"), float("inf")
    for _ in range(args.repeats):
        t_ref = min(t_ref, best_time(lambda: run(ReferenceTracker(**cfg), scene), 1))
        t_rs = min(t_rs, best_time(lambda: run(minksort.Tracker(**cfg), scene), 5))
    created = int(max(a.max() for a in ours))
    print(f"scene: 100 objects, 30 detections/frame, 128-d features, gallery 50, {args.frames} frames "
          f"(lambda 0.5, feature gate 0.5); {created} objects created")
    print(f"NumPy+SciPy reference: {t_ref * 1e3:9.2f} ms  ({t_ref / args.frames * 1e3:.3f} ms/frame)")
    print(f"minksort.Tracker:      {t_rs * 1e3:9.2f} ms  ({t_rs / args.frames * 1e3:.3f} ms/frame)")
    print(f"speed-up: {t_ref / t_rs:.1f}x (best of {args.repeats} / {5 * args.repeats} interleaved runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
