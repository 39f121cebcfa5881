"""minksort.Tracker against the same algorithm written in NumPy + SciPy.

The reference below is what a user would otherwise write: vectorised NumPy for the costs,
``scipy.optimize.linear_sum_assignment`` with forbidden pairs at a large constant (dropped
afterwards), a Python list of per-object galleries. It implements exactly the semantics of
the Rust tracker, so both must give identical ids on the same input; this script checks that
on several random scenes, then times both on the benchmark scene (100 objects, 30 detections
per frame, 128-d features, gallery budget 50, 100 frames).

    .venv/bin/python benches/bench_tracker.py            # check + timing
    .venv/bin/python benches/bench_tracker.py --quick    # check only, small scenes
    .venv/bin/python benches/bench_tracker.py --visibility   # + minksort with visibility on

``--visibility`` also times minksort.Tracker on the same scene with a camera per frame
(``visibility="frustum"`` / ``"occlusion"``, and occlusion with a 640 x 480 depth image):
a 640 x 480 camera 0.8 m in front of the box that sees most of it. With ``existence_miss=0``
every visibility test, ray cast and evidence update is still done but no object is
deactivated, so the world model and the ids are the paper's (checked) and the ratio is the
cost of the visibility test itself. (With the default evidence this scene would deactivate
real objects: its detections are a random 30 % of the objects, all in view.)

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


def bench_camera(depth: bool = False):
    """640 x 480, fx = fy = 500, at (0.5, -0.8, 0.25) looking along +y at the scene's box (as
    crates/minksort/benches/step.rs); with depth, a wall 2.8 m away (behind the whole box)."""
    import minksort

    K = {"fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    T = np.array([[1.0, 0, 0, 0.5], [0, 0, 1.0, -0.8], [0, -1.0, 0, 0.25], [0, 0, 0, 1.0]])
    return minksort.Camera(K, T, np.full((480, 640), 2.8, np.float32) if depth else None)


def run_seen(tracker, scene: Scene, camera) -> list:
    return [tracker.step(m, c, features=f, camera=camera)
            for m, c, f in zip(scene.means, scene.covs, scene.features)]


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="only the identical-ids check, small scenes")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--visibility", action="store_true",
                    help="also time minksort.Tracker with visibility frustum / occlusion")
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
    if args.visibility:
        bench_visibility(cfg, scene, ours, args)
    return 0


def bench_visibility(cfg: dict, scene: Scene, paper_ids: list, args) -> None:
    """minksort.Tracker with a camera per frame against without, interleaved, best of many."""
    import minksort

    cases = [("frustum", "frustum", bench_camera()), ("occlusion", "occlusion", bench_camera()),
             ("occlusion + depth", "occlusion", bench_camera(depth=True))]
    for name, mode, cam in cases:
        ids = run_seen(minksort.Tracker(**cfg, visibility=mode, existence_miss=0.0), scene, cam)
        assert all(np.array_equal(a, b) for a, b in zip(ids, paper_ids)), f"{name}: ids differ from off"
    t_off = float("inf")
    t_vis = {name: float("inf") for name, _, _ in cases}
    for _ in range(args.repeats):
        t_off = min(t_off, best_time(lambda: run(minksort.Tracker(**cfg), scene), 5))
        for name, mode, cam in cases:
            t_vis[name] = min(t_vis[name], best_time(
                lambda: run_seen(minksort.Tracker(**cfg, visibility=mode, existence_miss=0.0), scene, cam), 5))
    t = minksort.Tracker(**cfg, visibility="occlusion", existence_miss=0.0)
    run_seen(t, scene, bench_camera())
    seen = int(t.expected_visible(bench_camera()).sum())
    print(f"visibility (camera sees {seen} of {len(t)} objects at the end; existence_miss=0: same ids as off, "
          f"checked):")
    print(f"  off:                 {t_off * 1e3:8.2f} ms  ({t_off / args.frames * 1e3:.3f} ms/frame)")
    for name, _, _ in cases:
        print(f"  {name + ':':20s} {t_vis[name] * 1e3:8.2f} ms  ({t_vis[name] / args.frames * 1e3:.3f} ms/frame)"
              f"  {t_vis[name] / t_off:.2f}x off")
    K = bench_camera().intrinsics
    T = bench_camera().T_world_camera
    depth = np.full((480, 640), 2.8, np.float32)

    def build_cameras(d):
        for _ in range(100):  # one at a time, each dropped: as a frame loop does
            minksort.Camera(K, T, d)

    t_cam = best_time(lambda: build_cameras(None), args.repeats) / 100
    t_cam_d = best_time(lambda: build_cameras(depth), args.repeats) / 100
    print(f"  building a Camera per frame: {t_cam * 1e6:.1f} us, with a 640 x 480 depth image "
          f"{t_cam_d * 1e6:.1f} us (validated and copied)")
    for name, mode, cam in cases[:2]:
        t = minksort.Tracker(**cfg, visibility=mode)
        run_seen(t, scene, cam)
        print(f"  default evidence, {name}: {int((~t.objects()['active']).sum())} of {len(t)} objects inactive "
              f"after {args.frames} frames (this scene's detections ignore the camera)")


if __name__ == "__main__":
    sys.exit(main())
