"""Training the experiment's three feature networks: one after the other, at once, or grouped.

The experiment's train stage fits one network per loss on the same clouds. This times, in one
loop side by side, the three fits one after the other; the three on concurrent threads (the GIL
is released while training, so their parallel regions share the one Rust thread pool); and the
train stage's way, the groups of ``stages.train.batch_groups`` on concurrent threads, CE and
CE+centre in one ``FeatureNet.fit_many`` (each batch augmented and voxelised once for both) beside
the triplet network. On synthetic clouds of a tomato's size; checks that the weights do not
depend on the way (the saved bytes of every network)::

    .venv/bin/python benches/bench_train.py [--epochs 4] [--ids 40] [--per-id 15]

Prints seconds for each (medians of --repeat rounds) and the ratios to one after the other.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import numpy as np

from minksort import FeatureNet
from minksort.experiments.stages.train import batch_groups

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

    def fit(losses, out):
        nets = [FeatureNet(seed=0) for _ in losses]
        FeatureNet.fit_many(nets, losses, clouds, labels, epochs=args.epochs, centres=centres)
        out.update({loss: net.to_bytes() for loss, net in zip(losses, nets)})

    def at_once(groups):
        out: dict = {}
        threads = [threading.Thread(target=fit, args=(g, out)) for g in groups]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        return out

    def one_after_the_other():
        out: dict = {}
        for loss in LOSSES:
            fit([loss], out)
        return out

    ways = {"one after the other": one_after_the_other,
            "at once (3 threads)": lambda: at_once([[loss] for loss in LOSSES]),
            "grouped (train stage)": lambda: at_once(batch_groups(list(LOSSES)))}
    times: dict = {w: [] for w in ways}
    nets: dict = {}
    for _ in range(args.repeat):
        for way, go in ways.items():
            t = time.perf_counter()
            got = go()
            times[way].append(time.perf_counter() - t)
            if nets and got != nets:
                raise SystemExit(f"{way}: changed a network")
            nets = got
    base = statistics.median(times["one after the other"])
    print(f"{len(clouds)} clouds, {args.epochs} epochs, 3 losses (networks identical every way):")
    for way, ts in times.items():
        m = statistics.median(ts)
        print(f"  {way:24s} {m:6.2f} s  (min {min(ts):.2f})  {base / m:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
