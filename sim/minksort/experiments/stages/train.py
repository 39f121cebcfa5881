"""Stage: one feature network per loss on the training plants' ground-truth-mask clouds."""

from __future__ import annotations

import functools
import json

import numpy as np

from ...features import FeatureNet
from ...io.atomic import atomic_write_text
from ...io.detections import load_detections
from ...perception.training import training_set
from ...progress import progress_bar
from ..context import RunContext, context_key, worker_context
from ..record import jsonable

__all__ = ["run", "training_set_of", "training_data", "train_one", "train_group", "batch_groups"]


def training_set_of(ctx: RunContext) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Clouds, labels (one per tomato of each training plant) and centres, GT masks."""
    return training_set((p, load_detections(ctx.layout.detections_path(d, "gt")))
                        for p, d in enumerate(ctx.plant_dirs("train")))


def training_data(ctx: RunContext) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """:func:`training_set_of`, refused when empty."""
    clouds, labels, centres = training_set_of(ctx)
    if len(clouds) == 0:
        raise ValueError("no ground-truth detections on the training plants")
    return clouds, labels, centres


def run(ctx: RunContext) -> None:
    todo = [loss for loss in ctx.cfg.losses if not ctx.layout.model_path(loss).exists()]
    engine = ctx.engine

    def go():
        if engine is not None and engine.remote:
            # one task per network, each reserving whole cores (its Rust thread pool spans
            # them); each reads the training set from the run folder itself
            key = context_key(ctx)
            engine.map(_job, [(key, loss) for loss in todo], desc="train", progress=ctx.progress,
                       num_cpus=engine.train_cpus)
            return
        data = training_data(ctx)
        groups = batch_groups(todo)
        # The groups train at once, one thread each (the GIL is released while training): each
        # step's parallel regions share the one Rust thread pool, which fills the cores that a
        # single training leaves idle between them. Within a group the networks draw the same
        # batches, so FeatureNet.fit_many augments and voxelises each batch once for all of them.
        # Weights are bit-identical either way: a network's arithmetic depends on nothing else.
        fits = [functools.partial(train_group, ctx, group, data, first=todo.index(group[0]))
                for group in groups]
        if len(fits) == 1:
            fits[0]()
        else:
            ctx.concurrently(fits)

    ctx.stages.run("train", not todo, go, detail=", ".join(todo) or "all models present")


def batch_groups(losses: list[str]) -> list[list[str]]:
    """``losses`` grouped by the batches their networks draw: the losses that take shuffled
    passes over the clouds (CE, CE+centre: the same batches and augmentations for the same
    seed) together, each triplet loss (P x K batches of its own) alone."""
    shuffled = [loss for loss in losses if loss != "ce+triplet"]
    return ([shuffled] if shuffled else []) + [[loss] for loss in losses if loss == "ce+triplet"]


def train_group(ctx: RunContext, losses: list[str], data: tuple, first: int = 0) -> None:
    """Train the networks of ``losses`` on ``data`` (:func:`training_data`) in one pass
    (:meth:`FeatureNet.fit_many`), write each one's files."""
    clouds, labels, centres = data
    cfg = ctx.cfg
    nets = [FeatureNet(seed=ctx.seed, **cfg.net_options) for _ in losses]
    bars = [progress_bar(total=cfg.epochs, desc=f"train {loss}", unit="epoch", enabled=ctx.progress,
                         position=first + k) for k, loss in enumerate(losses)]

    def on_epoch(k: int, e: dict) -> None:
        ctx.check_cancelled()  # raised out of fit: an interrupted network is not saved
        post = {"loss": f"{e['train_loss']:.3f}", "acc": f"{100 * e['train_acc']:.1f}"}
        if e.get("val_acc") is not None:
            post["val_acc"] = f"{100 * e['val_acc']:.1f}"
        bars[k].set_postfix(post, refresh=False)
        bars[k].update(1)

    try:
        options = {"patience": cfg.patience} if cfg.patience else {}
        hists = FeatureNet.fit_many(nets, losses, clouds, labels, epochs=cfg.epochs, centres=centres,
                                    callback=on_epoch, **options)
    finally:
        for bar in bars:
            bar.close()
    for loss, net, hist in zip(losses, nets, hists):
        path = ctx.layout.model_path(loss)
        path.parent.mkdir(parents=True, exist_ok=True)
        # history first: the model file's presence is what marks this loss as trained
        atomic_write_text(ctx.layout.history_path(loss), json.dumps(jsonable(hist), indent=1))
        net.save(str(path))


def train_one(ctx: RunContext, loss: str, data: tuple, position: int = 0) -> None:
    """Train the network of ``loss`` on ``data`` (:func:`training_data`), write its files."""
    train_group(ctx, [loss], data, first=position)


def _job(args: tuple) -> None:
    """Remote entry: ``(context key, loss)``."""
    key, loss = args
    ctx = worker_context(key)
    train_one(ctx, loss, training_data(ctx))
