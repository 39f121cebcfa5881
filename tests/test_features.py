"""minksort.FeatureNet from Python: fit / embed / gate / checkpoints / errors / GIL."""

import threading
import time

import numpy as np
import pytest

from minksort import FeatureNet

SMALL = dict(widths=[8, 8, 16, 16, 16, 16], hidden=16, voxel_size=0.005)


def tomato(rng, radius, rgb, centre, n=300):
    """Camera-facing half of a sphere with a colour, 1 mm noise."""
    d = rng.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = rng.uniform(0, 2 * np.pi)
    view = np.array([np.cos(a), np.sin(a), 0.0])
    d = d[d @ view > 0.1][:n]
    xyz = np.asarray(centre) + d * (radius + rng.normal(0, 0.001, size=(len(d), 1)))
    col = np.clip(np.asarray(rgb) * (0.8 + 0.2 * d[:, 2:3]) + rng.normal(0, 0.02, (len(d), 3)), 0, 1)
    return np.hstack([xyz, col]).astype(np.float32)


LOOKS = {11: (0.02, (0.9, 0.1, 0.1)), 22: (0.035, (0.9, 0.6, 0.1)), 33: (0.028, (0.3, 0.8, 0.2))}


def dataset(per_id=6, seed=0):
    rng = np.random.default_rng(seed)
    clouds, labels, centres = [], [], []
    for k, (ident, (r, rgb)) in enumerate(LOOKS.items()):
        for j in range(per_id):
            c = (0.3 + 0.1 * k, 0.2, 1.0 + 0.01 * j)
            clouds.append(tomato(rng, r, rgb, c))
            labels.append(ident)
            centres.append(c)
    return clouds, np.array(labels), np.array(centres, dtype=np.float32)


@pytest.fixture(scope="module")
def trained():
    clouds, labels, centres = dataset()
    net = FeatureNet(seed=1, **SMALL)
    hist = net.fit(clouds, labels, loss="ce", epochs=4, centres=centres, batch_size=8)
    return net, hist, clouds, labels, centres


def test_fit_returns_curves_and_sets_the_gate(trained):
    net, hist, clouds, labels, _ = trained
    assert hist["epoch"] == [1, 2, 3, 4]
    for key in ("lr", "train_loss", "train_acc", "val_loss", "val_acc"):
        assert len(hist[key]) == 4
    assert hist["val_size"] == 6 and hist["train_size"] == 12  # 2 of each id's 6 held out
    assert hist["gate_source"] == "validation"
    assert isinstance(net.feature_gate, float) and 0.0 <= net.feature_gate <= 2.0
    assert net.classes == [11, 22, 33]
    assert net.training["config"]["epochs"] == 4


def test_embed_is_unit_norm_float32_and_per_cloud(trained):
    net, _, clouds, _, centres = trained
    f = net.embed(clouds, centres=centres)
    assert f.shape == (len(clouds), 16) and f.dtype == np.float32
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-5)
    one = net.embed(clouds[3:4], centres=centres[3:4])
    assert np.allclose(one[0], f[3], atol=1e-6)
    # centring on the centroid differs from centring on the given centre
    assert not np.allclose(net.embed(clouds[:2]), f[:2])
    assert net.embed([]).shape == (0, 16)


def test_checkpoint_round_trip(tmp_path, trained):
    net, _, clouds, _, centres = trained
    path = tmp_path / "m.safetensors"
    net.save(path)
    back = FeatureNet.load(path)
    # every number of the training record is read back exactly: a loaded network is its file
    assert back.to_bytes() == path.read_bytes() == net.to_bytes()
    assert back.feature_gate == net.feature_gate
    assert back.architecture == net.architecture
    assert np.array_equal(back.embed(clouds, centres), net.embed(clouds, centres))
    assert FeatureNet.load(path, architecture={"widths": SMALL["widths"], "voxel_size": 0.005}).feature_dim == 16
    with pytest.raises(ValueError, match="architecture widths"):
        FeatureNet.load(path, architecture={"widths": [32, 32, 64, 64, 128, 128]})
    with pytest.raises(ValueError, match="unknown architecture key"):
        FeatureNet.load(path, architecture={"depth": 6})
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="bad.safetensors"):
        FeatureNet.load(bad)
    with pytest.raises(OSError):
        FeatureNet.load(tmp_path / "missing.safetensors")


def test_same_seed_same_bytes():
    clouds, labels, centres = dataset(per_id=4, seed=3)
    def run(seed):
        net = FeatureNet(seed=seed, **SMALL)
        net.fit(clouds, labels, loss="ce+triplet", epochs=2, centres=centres, batch_size=6)
        return net.to_bytes()
    a = run(5)
    assert a == run(5)
    assert a != run(6)


@pytest.mark.parametrize("loss", ["ce+center", "ce+triplet"])
def test_other_losses_train(loss):
    clouds, labels, centres = dataset(per_id=4, seed=4)
    net = FeatureNet(seed=0, **SMALL)
    hist = net.fit(clouds, labels, loss=loss, epochs=2, centres=centres, batch_size=6)
    assert np.isfinite(hist["train_loss"]).all()
    assert net.feature_gate is not None


def test_explicit_validation_set_and_callback_stop():
    clouds, labels, centres = dataset(per_id=4, seed=5)
    vclouds, vlabels, vcentres = dataset(per_id=2, seed=6)
    seen = []
    net = FeatureNet(seed=0, **SMALL)
    hist = net.fit(clouds, labels, epochs=5, val_clouds=vclouds, val_labels=vlabels,
                   centres=centres, val_centres=vcentres, batch_size=6,
                   callback=lambda s: (seen.append(s["epoch"]), s["epoch"] < 2)[1])
    assert seen == [1, 2] and hist["epoch"] == [1, 2]
    assert hist["val_size"] == 6 and hist["train_size"] == 12
    assert all(v is not None for v in hist["val_acc"])


def test_callback_exception_propagates_and_leaves_net_untrained():
    clouds, labels, _ = dataset(per_id=4)
    net = FeatureNet(seed=0, **SMALL)
    before = net.to_bytes()
    def boom(_):
        raise RuntimeError("stop here")
    with pytest.raises(RuntimeError, match="stop here"):
        net.fit(clouds, labels, epochs=3, batch_size=6, callback=boom)
    assert net.to_bytes() == before and net.feature_gate is None


def test_bad_inputs_are_value_errors():
    clouds, labels, _ = dataset(per_id=4)
    net = FeatureNet(seed=0, **SMALL)
    nan = clouds[1].copy()
    nan[5, 2] = np.nan
    with pytest.raises(ValueError, match="cloud 1.*non-finite"):
        net.embed([clouds[0], nan])
    with pytest.raises(ValueError, match="cloud 1 is empty"):
        net.embed([clouds[0], np.zeros((0, 6), np.float32)])
    with pytest.raises(ValueError, match=r"cloud 0 has shape \(300, 3\)"):
        net.embed([clouds[0][:, :3]])
    with pytest.raises(ValueError, match="centres"):
        net.embed(clouds[:2], centres=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="labels"):
        net.fit(clouds, labels[:-1])
    with pytest.raises(ValueError, match="loss"):
        net.fit(clouds, labels, loss="mse")
    with pytest.raises(ValueError, match="2 distinct ids"):
        net.fit(clouds[:3], [1, 1, 1])
    with pytest.raises(ValueError, match="strides"):
        FeatureNet(strides=[1, 3, 1, 2, 1, 2])
    assert net.feature_gate is None


def test_embed_releases_the_gil():
    rng = np.random.default_rng(0)
    clouds = [tomato(rng, 0.03, (0.9, 0.2, 0.1), (0, 0, 0), n=3000) for _ in range(300)]
    net = FeatureNet(seed=0)
    done = threading.Event()
    errors = []
    def work():
        try:
            net.embed(clouds)
        except BaseException as e:  # surfaced below, never a hang
            errors.append(e)
        finally:
            done.set()
    t = threading.Thread(target=work)
    stamps = []
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        stamps.append(time.perf_counter())
        time.sleep(0.001)
    t.join()
    total = time.perf_counter() - start
    assert not errors, errors
    gaps = np.diff([start] + stamps)
    # with the GIL held during the native embedding this thread would stall for all of it
    assert total > 0.05 and gaps.max() < 0.5 * total, (gaps.max(), total)


def test_fit_many_leaves_each_network_as_its_own_fit_would():
    clouds, labels, centres = dataset(per_id=5, seed=7)
    losses = ["ce", "ce+center", "ce+triplet"]
    alone = []
    for loss in losses:
        net = FeatureNet(seed=2, **SMALL)
        hist = net.fit(clouds, labels, loss=loss, epochs=3, centres=centres, batch_size=6)
        alone.append((net.to_bytes(), hist))
    nets = [FeatureNet(seed=2, **SMALL) for _ in losses]
    seen = []
    hists = FeatureNet.fit_many(nets, losses, clouds, labels, epochs=3, centres=centres, batch_size=6,
                                callback=lambda k, s: seen.append((k, s["epoch"])))
    for net, hist, (b, h) in zip(nets, hists, alone):
        assert net.to_bytes() == b  # weights, tau, ids and the training record, to the byte
        assert hist == h
    assert sorted(seen) == [(k, e) for k in range(3) for e in (1, 2, 3)]
    # the callback stops one network, not the others
    nets = [FeatureNet(seed=2, **SMALL) for _ in losses[:2]]
    hists = FeatureNet.fit_many(nets, losses[:2], clouds, labels, epochs=3, centres=centres, batch_size=6,
                                callback=lambda k, s: not (k == 0 and s["epoch"] == 1))
    assert hists[0]["epoch"] == [1] and hists[1]["epoch"] == [1, 2, 3]


def test_fit_many_refuses_what_it_cannot_do_and_changes_nothing():
    clouds, labels, centres = dataset(per_id=4)
    a, b = FeatureNet(seed=0, **SMALL), FeatureNet(seed=1, **SMALL)
    before = (a.to_bytes(), b.to_bytes())
    with pytest.raises(ValueError, match="2 networks but 1 losses"):
        FeatureNet.fit_many([a, b], ["ce"], clouds, labels, epochs=1)
    with pytest.raises(ValueError, match="loss must be one of"):
        FeatureNet.fit_many([a, b], ["ce", "ce+fancy"], clouds, labels, epochs=1)
    with pytest.raises(ValueError, match="same network twice"):
        FeatureNet.fit_many([a, a], ["ce", "ce+center"], clouds, labels, epochs=1)
    with pytest.raises(ValueError, match="lr must be positive"):
        FeatureNet.fit_many([a, b], ["ce", "ce+center"], clouds, labels, epochs=1, lr=-1.0)
    def boom(k, _):
        raise RuntimeError(f"stop {k}")
    with pytest.raises(RuntimeError, match="stop 0"):
        FeatureNet.fit_many([a, b], ["ce", "ce+center"], clouds, labels, epochs=2, batch_size=6, callback=boom)
    assert (a.to_bytes(), b.to_bytes()) == before and a.feature_gate is None


def test_early_stopping_keeps_the_best_epoch_and_is_off_by_default():
    from minksort import _native

    assert _native.TRAIN_DEFAULTS["patience"] == 0
    clouds, labels, centres = dataset(per_id=8, seed=8)
    net = FeatureNet(seed=0, **SMALL)
    hist = net.fit(clouds, labels, epochs=30, centres=centres, batch_size=6, lr=0.05, patience=2)
    losses = hist["val_loss"]
    best = int(np.argmin(losses))
    assert hist["best_epoch"] == best + 1
    assert len(losses) == best + 1 + 2 < 30, losses
    plain = FeatureNet(seed=0, **SMALL).fit(clouds, labels, epochs=2, centres=centres, batch_size=6)
    assert "best_epoch" not in plain
    with pytest.raises(ValueError, match="patience"):
        FeatureNet(seed=0, **SMALL).fit(clouds, labels, epochs=2, val_fraction=0.0, patience=1)
    with pytest.raises(ValueError, match="patience must be an integer >= 0"):
        FeatureNet(seed=0, **SMALL).fit(clouds, labels, epochs=2, patience=-1)
