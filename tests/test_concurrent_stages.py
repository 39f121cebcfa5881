"""The experiment's concurrent chains (generation + detection of each split, training beside the
test plants): a failure or an interrupt stops the other chains at their next check, the failure
that caused it is the one raised, and an interrupted network is not saved."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from minksort.experiments.config import get_preset
from minksort.experiments.context import Cancelled, RunContext
from minksort.experiments.runner import Experiment
from minksort.experiments.stages import detect, generate, inputs, train


def _experiment(tmp_path) -> RunContext:
    return Experiment(get_preset("tiny"), tmp_path / "run", seed=0, workers=1, progress=False,
                      log=lambda _: None).ctx


def _waits_for_cancel(ctx: RunContext, seen: list) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        try:
            ctx.check_cancelled()
        except Cancelled:
            seen.append(time.monotonic() - t0)
            raise
        time.sleep(0.01)
    seen.append("never cancelled")


def test_a_failing_chain_stops_the_others_and_its_error_is_raised(tmp_path):
    exp = _experiment(tmp_path)
    seen: list = []

    def fails():
        time.sleep(0.1)
        raise ValueError("plant 3 is broken")

    with pytest.raises(ValueError, match="plant 3 is broken"):
        exp.concurrently([lambda: _waits_for_cancel(exp, seen), fails])
    assert len(seen) == 1 and isinstance(seen[0], float) and seen[0] < 5, seen


def test_chains_that_succeed_all_run_to_their_end(tmp_path):
    exp = _experiment(tmp_path)
    done = []
    exp.concurrently([lambda k=k: (time.sleep(0.05 * k), done.append(k)) for k in range(4)])
    assert sorted(done) == [0, 1, 2, 3] and not exp.cancel.is_set()


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals need the main thread")
def test_an_interrupt_of_the_waiting_thread_stops_every_chain_before_returning(tmp_path):
    exp = _experiment(tmp_path)
    seen: list = []
    main = threading.main_thread().ident
    # Python's own Ctrl-C handler, whatever this process inherited (a shell starts background
    # jobs with SIGINT ignored, and Python then keeps it ignored)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.3, lambda: signal.pthread_kill(main, signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            exp.concurrently([lambda: _waits_for_cancel(exp, seen), lambda: _waits_for_cancel(exp, seen)])
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, before)
    # both chains saw the cancel and had ended when the interrupt came out of _concurrently
    assert len(seen) == 2 and all(isinstance(s, float) and s < 5 for s in seen), seen


def test_an_interrupted_network_is_not_saved(tmp_path):
    exp = _experiment(tmp_path)
    rng = np.random.default_rng(0)
    clouds = [np.column_stack([rng.normal(scale=0.02, size=(60, 3)) + [0, 0, 0.5], rng.uniform(0, 1, (60, 3))])
              .astype(np.float32) for _ in range(12)]
    labels = np.repeat(np.arange(4), 3)
    centres = np.tile([0.0, 0.0, 0.5], (12, 1))
    exp.cancel.set()  # as if another chain failed or the run was interrupted
    with pytest.raises(Cancelled):
        train.train_one(exp, "ce", (clouds, labels, centres))
    assert not exp.layout.model_path("ce").exists()
    assert not exp.layout.model_path("ce").with_suffix(".history.json").exists()


def _recording(ctx: RunContext, monkeypatch, train_fails: bool = False) -> list:
    """Replace the stages by ones that log (stage, split) when they start and end."""
    log: list = []
    monkeypatch.setattr(ctx.engine, "start", lambda: None)  # no worker processes needed here

    def stage(name, split, seconds):
        log.append((name, split, "start"))
        time.sleep(seconds)
        log.append((name, split, "end"))

    def train_stage(ctx):
        stage("train", "train", 0.4)
        if train_fails:
            raise RuntimeError("training diverged")

    monkeypatch.setattr(generate, "run", lambda ctx, split, dens=None: stage("generate", (split, dens), 0.05))
    monkeypatch.setattr(detect, "run", lambda ctx, dirs, dets: stage("detect", tuple(sorted(dets)), 0.05))
    monkeypatch.setattr(train, "run", train_stage)
    return log


def test_the_training_chain_runs_first_and_the_test_plants_beside_the_training(tmp_path, monkeypatch):
    exp = Experiment(get_preset("tiny"), tmp_path / "run", seed=0, workers=2, progress=False, log=lambda _: None).ctx
    log = _recording(exp, monkeypatch)
    inputs.prepare(exp, ["train", "test"], [4.0], ["paper"])
    at = {e: k for k, e in enumerate(log)}
    assert at[("generate", ("train", None), "end")] < at[("detect", ("gt", "paper"), "start")]
    train_start, train_end = at[("train", "train", "start")], at[("train", "train", "end")]
    for split in (("test", None), ("test", 4.0)):
        # nothing of a test split before the training started; all of it while it trains
        assert train_start < at[("generate", split, "start")] < train_end
    assert sum(1 for e in log if e[0] == "detect" and e[2] == "end") == 3


def test_a_failed_training_chain_cancels_the_waiting_splits(tmp_path, monkeypatch):
    exp = Experiment(get_preset("tiny"), tmp_path / "run", seed=0, workers=2, progress=False, log=lambda _: None).ctx
    log = _recording(exp, monkeypatch)
    monkeypatch.setattr(detect, "run", lambda ctx, dirs, dets: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError, match="disk full"):
        inputs.prepare(exp, ["train", "test"], [], ["paper"])
    assert [e for e in log if e[1] != ("train", None)] == []  # no test plant was started


def test_one_worker_runs_the_chains_one_after_the_other(tmp_path, monkeypatch):
    exp = Experiment(get_preset("tiny"), tmp_path / "run", seed=0, workers=1, progress=False, log=lambda _: None).ctx
    log = _recording(exp, monkeypatch)
    inputs.prepare(exp, ["train", "test"], [], ["paper"])
    assert [e[:2] for e in log if e[2] == "start"] == [
        ("generate", ("train", None)), ("detect", ("gt", "paper")), ("train", "train"),
        ("generate", ("test", None)), ("detect", ("paper",))]


def _clouds(n_ids: int = 4, per_id: int = 6):
    rng = np.random.default_rng(0)
    clouds = [np.column_stack([rng.normal(scale=0.02, size=(80, 3)) + [0.05 * (k // per_id), 0, 0.5],
                               np.tile(rng.uniform(0, 1, 3), (80, 1))]).astype(np.float32)
              for k in range(n_ids * per_id)]
    labels = np.repeat(np.arange(n_ids), per_id)
    centres = np.array([[0.05 * (k // per_id), 0.0, 0.5] for k in range(n_ids * per_id)], np.float32)
    return clouds, labels, centres


def test_the_losses_that_draw_the_same_batches_train_together():
    assert train.batch_groups(["ce", "ce+center", "ce+triplet"]) == [["ce", "ce+center"], ["ce+triplet"]]
    assert train.batch_groups(["ce+triplet"]) == [["ce+triplet"]]
    assert train.batch_groups(["ce+center", "ce"]) == [["ce+center", "ce"]]
    assert train.batch_groups([]) == []


def test_a_group_writes_the_networks_each_loss_trains_alone(tmp_path):
    import dataclasses

    from minksort import FeatureNet

    ctx = _experiment(tmp_path)
    ctx.cfg = dataclasses.replace(ctx.cfg, epochs=2)
    data = _clouds()
    train.train_group(ctx, ["ce", "ce+center"], data)
    for loss in ("ce", "ce+center"):
        alone = FeatureNet(seed=ctx.seed, **ctx.cfg.net_options)
        alone.fit(data[0], data[1], loss=loss, epochs=2, centres=data[2])
        assert ctx.layout.model_path(loss).read_bytes() == alone.to_bytes()
        assert ctx.layout.history_path(loss).exists()


def test_the_run_s_patience_stops_its_networks_early(tmp_path):
    import dataclasses
    import json

    ctx = _experiment(tmp_path)
    ctx.cfg = dataclasses.replace(ctx.cfg, epochs=30, patience=1)
    train.train_group(ctx, ["ce"], _clouds(per_id=8))
    hist = json.loads(ctx.layout.history_path("ce").read_text())
    assert len(hist["epoch"]) < 30 and hist["best_epoch"] == len(hist["epoch"]) - 1


def test_a_bad_patience_is_refused_before_the_run_folder_is_touched(tmp_path, capsys):
    from minksort.cli import main as cli_main

    out = tmp_path / "run"
    assert cli_main(["experiment", "--preset", "tiny", "--out", str(out), "--patience", "-1", "--no-progress"]) != 0
    assert "patience must be an integer >= 0" in capsys.readouterr().err
    assert not out.exists()


def test_a_bad_option_through_the_api_writes_nothing_either(tmp_path):
    import dataclasses

    out = tmp_path / "run"
    exp = Experiment(dataclasses.replace(get_preset("tiny"), patience=-2), out, progress=False, log=lambda _: None)
    with pytest.raises(ValueError, match="patience must be an integer >= 0"):
        exp.run()
    assert not out.exists()
