"""``minksort bench`` (minksort.bench): a suite's data are the experiment's (the built-in
3d-sort card equals ``minksort experiment``'s 3D-SORT numbers on the same config, subset for
subset); the same tracker as a class and as a process gives the same card; the fingerprint
seals the data (a changed detections file makes cards incomparable); comparisons are paired
t-tests; a crashing tracker writes no card."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from minksort.bench import compare_cards, load_card, load_suite, prepare_suite
from minksort.cli import main as cli_main
from minksort.experiments.runner import Experiment

HERE = Path(__file__).parent
NEAREST_CMD = f"cmd:{sys.executable} {HERE / 'plugins' / 'nearest.py'}"


@pytest.fixture(scope="module")
def cards(tmp_path_factory):
    base = tmp_path_factory.mktemp("bench")
    cache = base / "cache"
    out = {}
    for name, spec in (("sort", "3d-sort"), ("class", "plugins.nearest:Nearest"), ("cmd", NEAREST_CMD)):
        assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", spec, "--out", str(base / name),
                         "--cache", str(cache)]) == 0
        out[name] = load_card(base / name)
    return base, cache, out


def test_the_builtin_card_is_the_experiments_numbers(cards):
    base, cache, c = cards
    suite = load_suite("tiny")
    cond = suite.conditions[0]
    res = Experiment(suite.experiment_config(cond), cache / "tiny-v1" / cond.name, seed=suite.seed, workers=1,
                     progress=False, log=lambda _: None).run()
    for order in suite.orders:
        theirs = sorted((r for r in res["runs"] if r["tracker"] == "3d-sort" and r["order"] == order),
                        key=lambda r: r["subset"])
        for k in ("HOTA", "AssA", "IDSW", "IDF1", "DetRe"):
            assert c["sort"]["conditions"][cond.name][order][k]["subsets"] == [r["metrics"][k] for r in theirs]


def test_a_class_and_a_process_give_the_same_card(cards):
    _, _, c = cards
    assert c["class"]["conditions"] == c["cmd"]["conditions"]
    assert c["class"]["suite"] == c["cmd"]["suite"] == c["sort"]["suite"]
    assert c["cmd"]["tracker"]["name"] == "nearest (process)"
    assert (cards[0] / "cmd" / "card.md").read_text().startswith("# cmd:")


def test_compare_is_paired_over_the_subsets(cards, capsys):
    base, _, c = cards
    rows = compare_cards([c["sort"], c["class"]])
    from scipy import stats

    r = next(x for x in rows if x["tracker"].startswith("plugins") and x["order"] == "random")
    a = c["class"]["conditions"]["tiny"]["random"]["HOTA"]["subsets"]
    b = c["sort"]["conditions"]["tiny"]["random"]["HOTA"]["subsets"]
    assert r["diff"] == pytest.approx(np.mean(a) - np.mean(b))
    d = np.subtract(a, b)
    if np.allclose(d, d[0]):
        assert r["p"] in (0.0,) or np.isnan(r["p"])
    else:
        assert r["p"] == pytest.approx(stats.ttest_rel(a, b).pvalue)
    assert cli_main(["bench", "compare", str(base / "sort"), str(base / "class")]) == 0
    assert "| tiny | random | plugins.nearest:Nearest |" in capsys.readouterr().out


def test_the_fingerprint_seals_the_data(cards, tmp_path):
    import shutil

    base, cache, c = cards
    suite = load_suite("tiny")
    assert prepare_suite(suite, cache, log=lambda _: None) == c["sort"]["suite"]["fingerprint"]
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    det = next((copy / "tiny-v1" / "tiny" / "detections").rglob("*.paper.npz"))
    from minksort.io.detections import load_detections, save_detections

    d = load_detections(det)
    d["score"] = d["score"] * 0.99
    save_detections(det, d)
    assert prepare_suite(suite, copy, log=lambda _: None) != c["sort"]["suite"]["fingerprint"]
    # a frame's pixels are data too (a tracker may ask for its crops) ...
    shutil.rmtree(copy)
    shutil.copytree(cache, copy)
    plant = next((copy / "tiny-v1" / "tiny" / "data" / "test").iterdir())
    rgb = plant / "frames" / "000001" / "rgb.png"
    from minksort.io.png import read_png, write_png

    pixels = read_png(rgb, "rgb").copy()
    pixels[0, 0] = 255 - pixels[0, 0]
    write_png(rgb, pixels)
    assert prepare_suite(suite, copy, log=lambda _: None) != c["sort"]["suite"]["fingerprint"]
    # ... but the record of how the plant was made is not: a config key more moves nothing
    shutil.rmtree(copy)
    shutil.copytree(cache, copy)
    seq = plant / "sequence.json"
    meta = json.loads(seq.read_text())
    meta["source"]["config"]["realism"]["a_new_knob"] = 0.0
    seq.write_text(json.dumps(meta))
    assert prepare_suite(suite, copy, log=lambda _: None) == c["sort"]["suite"]["fingerprint"]
    assert c["sort"]["suite"]["fingerprint_scheme"] == 2
    other = json.loads(json.dumps(c["sort"]))
    other["suite"]["fingerprint"] = "0" * 64
    with pytest.raises(ValueError, match="not comparable"):
        compare_cards([c["sort"], other])


def test_a_crashing_tracker_writes_no_card(cards, tmp_path, capsys):
    _, cache, _ = cards
    crash = f"cmd:{sys.executable} {HERE / 'plugins' / 'faulty.py'} crash"
    assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", crash, "--out", str(tmp_path / "x"),
                     "--cache", str(cache)]) == 1
    assert "step 2" in capsys.readouterr().err and not (tmp_path / "x" / "card.json").exists()
    with pytest.raises(ValueError, match="unknown suite"):
        load_suite("nosuch")


def test_the_leaderboard_ranks_comparable_cards(cards, tmp_path):
    base, _, c = cards
    out = tmp_path / "leaderboard.md"
    assert cli_main(["bench", "leaderboard", str(base / "sort"), str(base / "class"), "--out", str(out)]) == 0
    md = out.read_text()
    table = md.split("## tiny, random order")[1].split("\n\n")[1]
    ranked = [line.split(" | ")[1] for line in table.splitlines()[2:]]
    by_hota = sorted(("3d-sort", "plugins.nearest:Nearest"),
                     key=lambda n: -c["sort" if n == "3d-sort" else "class"]["conditions"]["tiny"]["random"]["HOTA"]["mean"])
    assert ranked == by_hota


def test_the_card_breaks_hota_down_by_visibility_and_draws_it(cards):
    base, _, c = cards
    vis = c["sort"]["hota_by_visibility"]["tiny"]
    assert set(vis) == {"sequential", "random"}
    for order, bins in vis.items():
        assert list(bins) == ["0.00-0.25", "0.25-0.50", "0.50-0.75", "0.75-1.00"]
        for b in bins.values():
            assert len(b["HOTA"]) == 2 and b["mean"] == pytest.approx(np.mean(b["HOTA"]))
    for name in ("hota.png", "hota_by_visibility.png"):
        assert (base / "sort" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "HOTA by ground-truth visible fraction" in (base / "sort" / "card.md").read_text()
    # the breakdown is the experiment's occlusion-stage one (per-visibility-bin evaluation)
    from minksort.bench import VISIBILITY_BINS
    from minksort.experiments.context import RunContext
    from minksort.experiments.evaluate import Cell, evaluate_cell
    from minksort.trackers import TrackerSetup

    suite = load_suite("tiny")
    cond = suite.conditions[0]
    ctx = RunContext(suite.experiment_config(cond), cards[1] / "tiny-v1" / cond.name, suite.seed, progress=False)
    cell = Cell(TrackerSetup(), tuple(ctx.plant_dirs("test")), "paper", threshold=suite.threshold,
                gt_ignore_bins=VISIBILITY_BINS)
    for s in range(suite.subsets):
        theirs = evaluate_cell(ctx, cell, "random", s)["visibility_bins"]
        assert [vis["random"][b]["HOTA"][s] for b in theirs] == [theirs[b]["HOTA"] for b in theirs]


def test_the_card_breaks_assa_down_by_steps_since_seen_and_hota_by_range(cards):
    base, _, c = cards
    card = c["sort"]
    for key, metric, first in (("assa_by_views_since_seen", "AssA", "0-1"), ("hota_by_range", "HOTA", "0-0.25")):
        per_order = card[key]["tiny"]
        assert set(per_order) == {"sequential", "random"}
        for order, bins in per_order.items():
            assert next(iter(bins)) == first
            for b in bins.values():
                have = [x for x, n in zip(b[metric], b["gt_rows"]) if n]
                assert len(b[metric]) == 2 and all((x is None) == (n == 0) for x, n in zip(b[metric], b["gt_rows"]))
                assert b["mean"] == (pytest.approx(np.mean(have)) if have else None)
        assert (base / "sort" / f"{key}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every GT row is in exactly one steps-since-seen bin; each object's first sight is in bin 0-1
    steps = card["assa_by_views_since_seen"]["tiny"]
    for order in ("sequential", "random"):
        rows = [sum(b["gt_rows"][s] for b in steps[order].values()) for s in range(2)]
        assert rows[0] > 0 and rows == [sum(b["gt_rows"][s] for b in card["hota_by_range"]["tiny"][order].values())
                                        for s in range(2)]
    # random order spreads the gaps: fewer rows seen one step before than in sequential order
    assert steps["random"]["1-2"]["gt_rows"][0] < steps["sequential"]["1-2"]["gt_rows"][0]
    # a bin no subset has rows in has no value (sequential order on the tiny path never waits 16 steps)
    assert steps["sequential"]["16-inf"] == {"AssA": [None, None], "gt_rows": [0, 0], "mean": None}
    md = (base / "sort" / "card.md").read_text()
    assert "AssA by processing steps since the object was last in the ground truth" in md
    assert "HOTA by camera-to-fruit distance" in md


def test_the_card_places_each_condition_at_its_leaf_density(cards):
    from minksort.bench import Condition

    base, _, c = cards
    suite = load_suite("tiny")
    assert c["sort"]["leaf_density"] == {name: cond.leaf_density() for cond in suite.conditions
                                         for name in (cond.name, cond.name + "+gt-masks")}
    assert Condition("x", "default").leaf_density() == 1.0
    assert Condition("x", "default", (("plant.leaf_density", 4.0),)).leaf_density() == 4.0
    assert (base / "sort" / "hota_by_leaf_density.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "HOTA by the condition's leaf density" in (base / "sort" / "card.md").read_text()


def test_a_tracker_that_asks_for_clouds_gets_them_as_a_class_and_as_a_process(cards, tmp_path):
    base, cache, c = cards
    got = {}
    for name, spec in (("class", "plugins.centroid:Centroid"),
                       ("cmd", f"cmd:{sys.executable} {HERE / 'plugins' / 'centroid.py'}")):
        assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", spec, "--out", str(tmp_path / name),
                         "--cache", str(cache)]) == 0
        got[name] = load_card(tmp_path / name)
    # both fail (no card) when a frame comes without one cloud per detection
    assert got["class"]["conditions"] == got["cmd"]["conditions"]
    assert got["cmd"]["tracker"]["name"] == "centroid (process)"


def test_a_tracker_that_asks_for_rgbd_crops_gets_the_frame_s_pixels_at_each_box(cards, tmp_path):
    """`wants = ("crops",)`: each detection's RGB and depth cut from its frame at its box, the
    same pixels as a class and as a process (identical cards), and they change what it reports."""
    from minksort.io.dataset import SequenceReader
    from minksort.pipeline.frames import box_crops

    base, cache, c = cards
    got = {}
    for name, spec in (("class", "plugins.ripe:Ripe"), ("cmd", f"cmd:{sys.executable} {HERE / 'plugins' / 'ripe.py'}")):
        assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", spec, "--out", str(tmp_path / name),
                         "--cache", str(cache)]) == 0
        got[name] = load_card(tmp_path / name)
    assert got["class"]["conditions"] == got["cmd"]["conditions"]
    assert got["cmd"]["tracker"]["name"] == "ripe (process)"
    # the crops hide the green tomatoes: fewer detections reported than by the same rule on all
    ripe, every = got["class"]["conditions"]["tiny"], c["class"]["conditions"]["tiny"]
    assert ripe["sequential"]["DetRe"]["mean"] < every["sequential"]["DetRe"]["mean"]
    # a crop is the frame's pixels at the box, clipped to the image
    plant = next((cache / "tiny-v1" / "tiny" / "data" / "test").iterdir())
    f = SequenceReader(plant).frame(1)
    crops = box_crops(f["rgb"], f["depth"], np.array([[10.2, 5.7, 20.1, 9.0], [150.0, 110.0, 30.0, 30.0],
                                                     [-5.0, -5.0, 3.0, 3.0]]))
    assert crops[0]["origin"] == (10, 5) and np.array_equal(crops[0]["rgb"], f["rgb"][5:15, 10:31])
    assert np.array_equal(crops[0]["depth"], f["depth"][5:15, 10:31]) and crops[0]["depth"].dtype == np.float32
    assert crops[1]["rgb"].shape == (10, 10, 3)  # the image is 160 x 120
    assert crops[2]["rgb"].shape == (0, 0, 3)


def test_a_tracker_asking_for_what_the_bench_does_not_give_is_refused(tmp_path, capsys):
    from minksort.trackers.plugins import load_tracker

    class Greedy:
        wants = ("rgbd_crops",)

        def reset(self, sequence):
            pass

        def step(self, frame):
            return []

    import types

    mod = types.ModuleType("greedy_plugin")
    mod.Greedy = Greedy
    sys.modules["greedy_plugin"] = mod
    try:
        with pytest.raises(ValueError, match=r"asks for \['rgbd_crops'\], which the bench does not give"):
            load_tracker("greedy_plugin:Greedy")
    finally:
        del sys.modules["greedy_plugin"]


def test_the_gt_mask_track_is_the_experiments_evaluation_on_gt_masks(cards):
    """Each condition is also tracked on ground-truth masks (every GT tomato, no threshold): the
    card's values are the experiment's evaluation of the same tracker on its `gt` detections."""
    from minksort.experiments.context import RunContext
    from minksort.experiments.evaluate import Cell, evaluate_cell
    from minksort.trackers import TrackerSetup

    base, cache, c = cards
    suite = load_suite("tiny")
    assert suite.detections == ("paper", "gt")
    cond = suite.conditions[0]
    gt = c["sort"]["conditions"][cond.name + "+gt-masks"]
    ctx = RunContext(suite.experiment_config(cond), cache / "tiny-v1" / cond.name, suite.seed, progress=False)
    cell = Cell(TrackerSetup(), tuple(ctx.plant_dirs("test")), "gt", threshold=0.0)
    for order in suite.orders:
        theirs = [evaluate_cell(ctx, cell, order, s)["combined"]["HOTA"] for s in range(suite.subsets)]
        assert gt[order]["HOTA"]["subsets"] == theirs
    # perfect masks find more of the tomatoes than the simulated detector
    paper = c["sort"]["conditions"][cond.name]
    assert gt["sequential"]["DetRe"]["mean"] > paper["sequential"]["DetRe"]["mean"]
    assert "tiny+gt-masks" in (base / "sort" / "card.md").read_text()


@pytest.mark.parametrize("tracks, message", [('["paper", "masks"]', "detections must name distinct tracks"),
                                             ("[]", "detections must name distinct tracks"),
                                             ('["gt", "gt"]', "detections must name distinct tracks")])
def test_a_suite_with_unknown_detection_tracks_is_refused(tmp_path, tracks, message):
    from minksort.bench import SUITE_DIR

    src = (SUITE_DIR / "tiny.toml").read_text().replace('detections = ["paper", "gt"]', f"detections = {tracks}")
    path = tmp_path / "s.toml"
    path.write_text(src)
    with pytest.raises(ValueError, match=message):
        load_suite(str(path))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A finished `tiny` experiment (one CE network) whose networks and choices a card can take."""
    from minksort.experiments.config import get_preset

    out = tmp_path_factory.mktemp("tiny-run")
    Experiment(get_preset("tiny"), out, seed=0, workers=1, progress=False, log=lambda _: None).run()
    return out


def test_a_network_tracker_from_a_run_is_scored_with_that_run_s_network_lambda_and_gate(cards, tiny_run, tmp_path):
    """`--from-run RUN`: minksort-ce on the suite with RUN's network, lambda and tau; the card's
    numbers are those of the library's tracking of the suite's detections with that network's
    features (an independent path: track_sequence), and the card says where they came from."""
    from minksort.evaluation import evaluate_sequences
    from minksort.experiments.context import RunContext
    from minksort.io.detections import select_detections
    from minksort.pipeline.orders import frame_order
    from minksort.pipeline.tracking import embed_detections, renumber_gt, track_sequence

    _, cache, _ = cards
    assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", "minksort-ce", "--from-run", str(tiny_run),
                     "--out", str(tmp_path / "ce"), "--cache", str(cache)]) == 0
    card = load_card(tmp_path / "ce")
    run = json.loads((tiny_run / "results.json").read_text())
    prov = card["tracker"]["from_run"]
    lam, tau = run["chosen_lambda"]["ce"], run["feature_gates"]["ce"]
    assert prov["preset"] == "tiny" and prov["setup"]["lambda"] == lam and prov["setup"]["feature_gate"] == tau
    assert len(prov["models"]["ce"]["sha256"]) == 64
    suite = load_suite("tiny")
    cond = suite.conditions[0]
    ctx = RunContext(suite.experiment_config(cond), cache / "tiny-v1" / cond.name, suite.seed, progress=False)
    for order in suite.orders:
        theirs = []
        for s in range(suite.subsets):
            pairs, lengths = [], []
            for p, d in enumerate(ctx.plant_dirs("test")):
                inp = ctx.plant_inputs(d, "paper")
                dets = select_detections(inp.detections, inp.detections["score"] >= suite.threshold)
                feats, gate = embed_detections(dets, str(tiny_run / "models" / "ce.safetensors"))
                assert gate == tau
                proc = frame_order(inp.num_frames, order, suite.seed, subset=s, fraction=suite.subset_fraction,
                                   plant=p)
                rows = track_sequence(dets, proc, appearance_weight=lam, features=feats, feature_gate=gate)
                gt = renumber_gt(inp.gt_rows, proc)
                pairs.append((gt.reshape(-1, 12), rows.reshape(-1, 13)))
                lengths.append(len(proc))
            theirs.append(evaluate_sequences(pairs, seq_lengths=lengths)["COMBINED"]["HOTA"])
        assert card["conditions"][cond.name][order]["HOTA"]["subsets"] == theirs
    # without --from-run the same name is refused, saying how to run it
    assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", "minksort-ce", "--out", str(tmp_path / "no"),
                     "--cache", str(cache)]) == 1
    assert not (tmp_path / "no").exists()


def test_a_run_that_cannot_give_the_tracker_is_refused_before_anything_is_made(cards, tiny_run, tmp_path, capsys):
    from minksort.bench.from_run import check_plants_apart, tracker_from_run

    _, cache, _ = cards
    for spec, words in (("minksort-ce+triplet", "no network of loss 'ce+triplet'"),
                        ("3d-sort-tuned", "did not resolve '3d-sort-tuned'")):
        assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", spec, "--from-run", str(tiny_run),
                         "--out", str(tmp_path / spec), "--cache", str(tmp_path / "fresh-cache")]) == 1
        assert words in capsys.readouterr().err
        assert not (tmp_path / spec).exists() and not (tmp_path / "fresh-cache").exists()
    assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", "minksort-ce", "--from-run", str(tmp_path),
                     "--out", str(tmp_path / "x"), "--cache", str(cache)]) == 1
    assert "not a finished experiment run" in capsys.readouterr().err
    # a run trained on the suite's own test plant: refused (the same sequence.json is the same plant)
    session = tracker_from_run("minksort-ce", tiny_run)
    suite = load_suite("tiny")
    plant = cache / "tiny-v1" / suite.conditions[0].name / "data" / "test"
    check_plants_apart(session, sorted(plant.iterdir()))
    twin = session.training_plants[0]
    with pytest.raises(ValueError, match="is the suite's test plant"):
        check_plants_apart(session, [twin])


def test_a_hand_made_tracker_takes_the_run_s_recorded_setup_and_its_features(cards, tiny_run, tmp_path):
    import shutil

    from minksort import colour_histogram
    from minksort.bench.from_run import tracker_from_run
    from minksort.trackers import TrackerSetup

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    results = json.loads((run / "results.json").read_text())
    chosen = TrackerSetup("histogram", 0.4, 0.2, "off", ())
    results["tracker_choices"] = {"colour-histogram": {"setup": chosen.describe(), "choices": {"lambda": 0.4}}}
    (run / "results.json").write_text(json.dumps(results))
    session = tracker_from_run("colour-histogram", run)
    assert session.setup == chosen and session.net is None and session.provenance["models"] == {}
    dets = {"clouds": [np.random.default_rng(k).uniform(0, 1, (30, 6)).astype(np.float32) for k in range(3)],
            "mean": np.zeros((3, 3))}
    assert np.array_equal(session.features(dets), colour_histogram(dets["clouds"]))
    # without features, none are computed
    assert tracker_from_run("3d-sort", run).features(dets) is None


def test_suite_v2_is_the_paper_preset_s_bench_with_its_detector_and_r():
    from minksort.experiments.config import CALIBRATED_DETECTOR, get_preset

    suite = load_suite("v2")
    assert suite.detections == ("paper", "gt") and suite.detection_covariance == "training"
    paper = get_preset("paper")
    cond = {c.name: c for c in suite.conditions}["calibrated"]
    cfg = suite.experiment_config(cond)
    assert dict(cond.detector) == CALIBRATED_DETECTOR
    for field in ("sim_preset", "views", "width", "height", "min_pixels", "detector_overrides",
                  "detection_covariance", "train_plants", "test_plants", "sim_overrides"):
        assert getattr(cfg, field) == getattr(paper, field), field
    # the detection files keep what the experiment's keep: the same floor, so the same fits
    assert cfg.detection_floor() == paper.detection_floor() and cfg.main_threshold == paper.main_threshold
    assert suite.seed == 0  # the paper preset's test plants


@pytest.mark.parametrize("change, message", [
    ('detection_covariance = "training"\n', "set train_plants >= 1"),
    ('detection_covariance = "nearest"\ntrain_plants = 1\n', "detection_covariance must be one of"),
    ('[[condition]]\nname = "x"\nscene = "tiny"\ndetector = { bogus = 1 }\n', "unknown detector parameter 'bogus'"),
    ('[[condition]]\nname = "y"\nscene = "tiny"\ndetectors = { bias = 1 }\n', "unknown key(s) ['detectors']"),
])
def test_a_suite_with_a_bad_detector_or_r_is_refused_naming_it(tmp_path, change, message):
    from minksort.bench import SUITE_DIR

    text = (SUITE_DIR / "tiny.toml").read_text()
    top, _, conds = text.partition("[[condition]]")
    bad = tmp_path / "bad.toml"
    if change.startswith("[[condition]]"):
        bad.write_text(text + "\n" + change)
    else:
        bad.write_text(top + change + "\n[[condition]]" + conds)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        load_suite(str(bad))


def test_a_suite_estimates_r_on_its_training_plants_and_its_detections_carry_it(tmp_path):
    """`detection_covariance = "training"`: R from plants of the training seed (the experiment's
    covariance stage), in every detection of the test plants; the fingerprint moves with it."""
    from minksort.bench import SUITE_DIR, _contexts
    from minksort.io.detections import load_detections
    from minksort.perception.covariance import load_detection_covariance

    text = (SUITE_DIR / "tiny.toml").read_text()
    top, _, conds = text.partition("[[condition]]")
    path = tmp_path / "tiny-r.toml"
    path.write_text(top.replace('name = "tiny"', 'name = "tiny-r"') + 'detection_covariance = "training"\n'
                    "train_plants = 1\n\n[[condition]]" + conds)
    suite = load_suite(str(path))
    fp = prepare_suite(suite, tmp_path / "cache", log=lambda _: None)
    (_, ctx), = _contexts(suite, tmp_path / "cache")
    own = load_detection_covariance(str(ctx.layout.covariance_path()))["cov"]
    stored = load_detection_covariance()["cov"]
    assert not np.allclose(own, stored)
    for d in ctx.plant_dirs("test"):
        dets = load_detections(ctx.layout.detections_path(d, "paper"))
        assert len(dets["cov"]) and np.array_equal(dets["cov"], np.broadcast_to(own, dets["cov"].shape))
    assert [p.name for p in ctx.plant_dirs("train")] and not set(ctx.plant_dirs("train")) & set(ctx.plant_dirs("test"))
    assert fp == prepare_suite(suite, tmp_path / "cache", log=lambda _: None)


def test_a_plug_in_that_asks_for_features_gets_the_run_s_network_s(cards, tiny_run, tmp_path, capsys):
    """`wants = ("features",)` with `--from-run RUN`: each detection's feature by RUN's network
    (as the experiment embeds it), the same as a class and as a process; without a run, refused."""
    from minksort import FeatureNet
    from minksort.bench.from_run import run_features

    _, cache, c = cards
    got = {}
    for name, spec in (("class", "plugins.lookalike:Lookalike"),
                       ("cmd", f"cmd:{sys.executable} {HERE / 'plugins' / 'lookalike.py'}")):
        assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", spec, "--from-run", str(tiny_run),
                         "--features", "ce", "--out", str(tmp_path / name), "--cache", str(cache)]) == 0
        got[name] = load_card(tmp_path / name)
    assert got["class"]["conditions"] == got["cmd"]["conditions"]
    src = got["cmd"]["tracker"]["features_from"]
    assert src["loss"] == "ce" and len(src["models"]["ce"]["sha256"]) == 64
    # the features are the network's embedding of each cloud, centred on its sphere centre
    from minksort.experiments.context import RunContext

    suite = load_suite("tiny")
    cond = suite.conditions[0]
    ctx = RunContext(suite.experiment_config(cond), cache / "tiny-v1" / cond.name, suite.seed, progress=False)
    dets = ctx.plant_inputs(ctx.plant_dirs("test")[0], "paper").detections
    net = FeatureNet.load(str(tiny_run / "models" / "ce.safetensors"))
    assert len(dets["clouds"]) > 0
    assert np.array_equal(run_features(tiny_run).features(dets), net.embed(dets["clouds"], centres=dets["mean"]))
    # asked for without a run: refused, no card
    assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", "plugins.lookalike:Lookalike",
                     "--out", str(tmp_path / "none"), "--cache", str(cache)]) == 1
    assert "asks for features" in capsys.readouterr().err and not (tmp_path / "none").exists()
    assert cli_main(["bench", "run", "--suite", "tiny", "--tracker", "3d-sort", "--features", "ce",
                     "--out", str(tmp_path / "f"), "--cache", str(cache)]) == 1
    assert "--features LOSS needs --from-run" in capsys.readouterr().err


def test_the_experiment_s_minksort_rows_are_a_suite_run_of_the_built_in_with_the_run(tiny_run, tmp_path):
    """The paper's experiment as a suite run: a suite whose plants, views and detector are the
    `tiny` experiment's test plants gives, for minksort-ce from that run, the experiment's own
    MinkSORT (CE) numbers subset for subset (and 3d-sort its 3D-SORT numbers)."""
    from minksort.experiments.config import get_preset

    cfg = get_preset("tiny")
    path = tmp_path / "tiny-exp.toml"
    path.write_text(f'name = "tiny-exp"\nversion = 1\nseed = 0\nplants = {cfg.test_plants}\n'
                    f"views = {list(cfg.views)}\nwidth = {cfg.width}\nheight = {cfg.height}\n"
                    f"min_pixels = {cfg.min_pixels}\norders = {list(cfg.orders)}\nsubsets = {cfg.subsets}\n"
                    f'threshold = {cfg.main_threshold}\n\n[[condition]]\nname = "tiny"\nscene = "{cfg.sim_preset}"\n')
    run = json.loads((tiny_run / "results.json").read_text())
    for spec in ("minksort-ce", "3d-sort"):
        assert cli_main(["bench", "run", "--suite", str(path), "--tracker", spec, "--from-run", str(tiny_run),
                         "--out", str(tmp_path / spec), "--cache", str(tmp_path / "cache")]) == 0
        card = load_card(tmp_path / spec)
        for order in cfg.orders:
            theirs = sorted((r for r in run["runs"] if r["tracker"] == spec and r["order"] == order
                             and r["threshold"] == cfg.main_threshold), key=lambda r: r["subset"])
            assert len(theirs) == cfg.subsets
            for k in ("HOTA", "AssA", "IDSW", "DetRe"):
                assert card["conditions"]["tiny"][order][k]["subsets"] == [r["metrics"][k] for r in theirs], (spec, k)


def test_a_suite_keeps_detections_down_to_its_floor_and_its_cache_to_its_definition(tmp_path):
    from minksort.bench import SUITE_DIR

    text = (SUITE_DIR / "tiny.toml").read_text()
    top, _, conds = text.partition("[[condition]]")
    path = tmp_path / "floor.toml"
    path.write_text(top.replace('name = "tiny"', 'name = "floor"') + "detection_floor = 0.1\n\n[[condition]]" + conds)
    suite = load_suite(str(path))
    cfg = suite.experiment_config(suite.conditions[0])
    assert cfg.detection_floor() == 0.1 and cfg.main_threshold == 0.5
    bad = tmp_path / "bad.toml"
    bad.write_text(top + "detection_floor = 0.7\n\n[[condition]]" + conds)
    with pytest.raises(ValueError, match="detection_floor <= threshold"):
        load_suite(str(bad))
    # the cache folder is the definition's: another definition of the same name and version is refused
    prepare_suite(suite, tmp_path / "cache", log=lambda _: None)
    path.write_text(top.replace('name = "tiny"', 'name = "floor"') + "detection_floor = 0.2\n\n[[condition]]" + conds)
    with pytest.raises(ValueError, match="holds the data of another definition of suite floor v1"):
        prepare_suite(load_suite(str(path)), tmp_path / "cache", log=lambda _: None)
