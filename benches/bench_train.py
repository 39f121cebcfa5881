"""Training the experiment's three feature networks: one after the other, or at once.

The experiment's train stage fits one network per loss on the same clouds. This times the
three fits one after the other and the three on concurrent threads (the GIL is released while
training, so their parallel regions share the one Rust thread pool), on synthetic clouds of a
tomato's size, and checks that the weights do not depend on it (final loss and embeddings)::

    .venv/bin/python benches/bench_train.py [--epochs 4] [--ids 40] [--per-id 15]

Prints seconds for both and their ratio (medians of --repeat runs).
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import numpy as np

from minksort import FeatureNet

LOSSES = ("ce", "ce+center", "ce+triplet")


def synthetic_clouds(ids: int, per_id: int, seed: int = 0):
    """Coloured sphere caps of 3 cm radius, 300-900 points each, ``per_id`` clouds per id."""
    rng = np.random.default_rng(seed)
    clouds, labels, centres = [], [], []
    for k in range(ids):
        c, colour = rng.normal(0, 0.3, 3), rng.random(3)
        for _ in range(per_id):
            n = int(rng.integers(300, 900))
            d = rng.normal(size=(n, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            p = c + 0.03 * d + rng.normal(0, 0.002, (n, 3))
            rgb = np.clip(colour + rng.normal(0, 0.05, (n, 3)), 0, 1)
            clouds.append(np.hstack([p, rgb]).astype(np.float32))
            labels.append(k)
            centres.append(c)
    return clouds, np.array(labels), np.array(centres)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--ids", type=int, default=40)
    ap.add_argument("--per-id", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    clouds, labels, centres = synthetic_clouds(args.ids, args.per_id)

    def fit(loss, out):
        net = FeatureNet(seed=0)
        hist = net.fit(clouds, labels, loss=loss, epochs=args.epochs, centres=centres)
        out[loss] = (hist["train_loss"][-1], net.embed(clouds[:20], centres=centres[:20]))

    seq_t, par_t = [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        seq = {}
        for loss in LOSSES:
            fit(loss, seq)
        seq_t.append(time.perf_counter() - t)
        t = time.perf_counter()
        par = {}
        threads = [threading.Thread(target=fit, args=(loss, par)) for loss in LOSSES]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        par_t.append(time.perf_counter() - t)
        for loss in LOSSES:
            if seq[loss][0] != par[loss][0] or not np.array_equal(seq[loss][1], par[loss][1]):
                raise SystemExit(f"{loss}: concurrent training changed the network")
    a, b = statistics.median(seq_t), statistics.median(par_t)
    print(f"{len(clouds)} clouds, {args.epochs} epochs, 3 losses: one after the other {a:.2f} s, "
          f"at once {b:.2f} s, ratio {a / b:.2f} (weights identical)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
