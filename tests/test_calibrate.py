"""minksort calibrate: the targets hold no random-order value, the search reads no held-out file,
the design, the fit and the loss by hand, inputs shared only between equal configurations, and
the prediction's bootstrap point equal to the run's own table."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from minksort.cli import main as cli_main
from minksort.experiments.calibrate import (
    STATISTIC_WEIGHT,
    MechanismSet,
    Param,
    Targets,
    candidate_config,
    candidate_fit,
    design,
    load_spec,
    load_targets,
)

ROOT = Path(__file__).resolve().parent.parent
CAL = ROOT / "sim" / "minksort" / "experiments" / "calibration"
TINY = Path(__file__).resolve().parent / "fixtures" / "calibration" / "tiny.toml"


def test_the_shipped_targets_are_the_papers_sequential_values_only():
    t = load_targets(CAL / "paper-targets.toml")
    assert {r["order"] for r in t.trackers} == {"sequential"}
    rows = {(r["model"], r["threshold"]): r["metrics"] for r in t.trackers}
    # Table 2 / Table 1 (paper-notes): a few values read back
    assert rows[("3D-SORT", 0.5)] == {"HOTA": 42.8, "DetRe": 60.83, "DetPr": 82.33, "AssA": 32.55,
                                      "MOTA": 57.63, "IDSW": 172.8}
    assert rows[("MinkSORT (CE)", 0.9)]["IDSW"] == 88.4
    assert rows[("3D-SORT", 0.1)]["DetPr"] == 68.83
    assert set(rows) == {(m, th) for m in ("3D-SORT", "MinkSORT (CE)") for th in (0.1, 0.5, 0.9)} | {
        ("MinkSORT (CE+centre)", 0.5), ("MinkSORT (CE+triplet)", 0.5)}
    fitted = [r for r in t.trackers if r["fit"]]
    assert len(fitted) == 6 and sum(len(r["metrics"]) for r in fitted) == 36
    stats = {(s["name"], s["split"]): s["value"] for s in t.statistics}
    assert stats[("views_per_tomato", "train")] == 0.189
    assert stats[("boxes_per_image", "train")] == pytest.approx(1097 / 200)
    assert stats[("boxes_per_image", "test")] == pytest.approx(3137 / 500)
    # no random-order number of Table 1 appears anywhere in the targets file
    text = (CAL / "paper-targets.toml").read_text()
    for held_out in ("24.79", "29.6", "32.51", "31.16", "11.01", "876.8", "847.4"):
        assert held_out not in text


def test_a_targets_file_with_a_random_order_row_is_refused(tmp_path):
    src = (CAL / "paper-targets.toml").read_text()
    bad = tmp_path / "t.toml"
    bad.write_text(src.replace('model = "3D-SORT"\nthreshold = 0.1\n', 'model = "3D-SORT"\nthreshold = 0.1\norder = "random"\n', 1))
    with pytest.raises(ValueError, match="order 'random' may not be a target"):
        load_targets(bad)
    # the held-out file is read as such only when random rows are asked for
    with pytest.raises(ValueError, match="may not be a target"):
        load_targets(CAL / "paper-held-out.toml")
    held = load_targets(CAL / "paper-held-out.toml", orders=("random",))
    assert {r["model"]: r["metrics"]["HOTA"] for r in held.trackers}["3D-SORT"] == 24.79


def test_the_shipped_spec_loads_and_keeps_search_and_prediction_plants_apart():
    spec = load_spec(CAL / "bench-v1.toml")
    assert spec.search_seed == 1000 and spec.predict_seed == 0 and spec.primary == "B"
    assert [s.name for s in spec.sets] == ["A", "B", "C"]
    assert [s.extends for s in spec.sets] == [None, "A", "B"]
    cfg = candidate_config(spec, {}, "search")
    assert cfg.orders == ("sequential",) and cfg.thresholds == (0.1, 0.5, 0.9)
    pred = candidate_config(spec, {}, "predict")
    assert pred.orders == ("sequential", "random") and pred.test_plants == 5
    # the bench's fixed changes reach both protocols
    assert cfg.height == pred.height == 360 and pred.sim_overrides["fruit.size_model"] == "truss"


@pytest.mark.parametrize("edit, message", [
    (("primary = \"B\"", "primary = \"Z\""), "primary 'Z' names no set"),
    (("search_seed = 1000", "search_seed = 0"), "search_seed must differ from predict_seed"),
    (("extends = \"A\"", "extends = \"Q\""), "extends 'Q'"),
    (("range = [0.30, 0.34]", "range = [-0.30, 0.34]"), "views.radius"),
    (("samples = 2\n[set.params]\n\"blend", "samples = 0\n[set.params]\n\"blend"), "samples must be a positive"),
    (("[bench]", "bogus = 1\n[bench]"), "unknown key"),
    (("\"blend.level\" = { range", "\"blend.nope\" = { range"), "no \\[blend.nope\\]"),
])
def test_a_bad_calibration_file_is_refused_naming_what_is_wrong(tmp_path, edit, message):
    shutil.copytree(TINY.parent, tmp_path / "fx")
    path = tmp_path / "fx" / "tiny.toml"
    text = path.read_text().replace("../../../sim", str(ROOT / "sim"))
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ValueError, match=message):
        load_spec(path)


def test_param_values_and_the_latin_hypercube():
    lin = Param("sim.views.radius", 0.3, 0.45)
    log = Param("tracker.process_noise", 1e-5, 1e-2, "log")
    disc = Param("tracker.n_init", values=(0, 1))
    assert lin.at(0.0) == 0.3 and lin.at(0.5) == pytest.approx(0.375)
    assert log.at(0.0) == 1e-5 and log.at(0.5) == pytest.approx(10 ** -3.5, rel=1e-3)
    assert [disc.at(u) for u in (0.0, 0.49, 0.5, 0.999)] == [0, 0, 1, 1]
    s = MechanismSet("A", "", 8, [lin, log, disc])
    pts = design(s, 0)
    assert len(pts) == 8 and pts == design(s, 0)  # seeded
    assert pts != design(s, 1)
    # Latin: each parameter has one sample in each of the 8 strata of its range
    strata = sorted(int((p["sim.views.radius"] - 0.3) / 0.15 * 8) for p in pts)
    assert strata == list(range(8))
    assert sorted(p["tracker.n_init"] for p in pts) == [0] * 4 + [1] * 4


def test_a_blend_moves_every_key_linearly():
    spec = load_spec(TINY)
    lo = candidate_config(spec, {"blend.level": 0.0}, "search").sim_overrides["realism.hand_eye_translation"]
    mid = candidate_config(spec, {"blend.level": 0.5}, "search").sim_overrides["realism.hand_eye_translation"]
    hi = candidate_config(spec, {"blend.level": 1.0}, "search").sim_overrides["realism.hand_eye_translation"]
    assert (lo, mid, hi) == pytest.approx((0.002, 0.006, 0.01))
    with pytest.raises(ValueError, match="must be in \\[0, 1\\]"):
        candidate_config(spec, {"blend.level": 1.5}, "search")


def _targets() -> Targets:
    return Targets("t", [{"model": "3D-SORT", "threshold": 0.5, "order": "sequential", "fit": True,
                          "metrics": {"HOTA": 40.0, "IDSW": 100.0}},
                         {"model": "X", "threshold": 0.5, "order": "sequential", "fit": False,
                          "metrics": {"HOTA": 10.0}}],
                   [{"name": "views_per_tomato", "split": "train", "value": 0.2, "fit": True}],
                   {"HOTA": ("abs", 2.0), "IDSW": ("rel", 0.25), "views_per_tomato": ("rel", 0.15)}, 5)


def test_the_fit_and_loss_by_hand():
    results = {"summary": {"main": [{"model": "3D-SORT", "order": "sequential", "threshold": 0.5,
                                     "HOTA": 43.0, "IDSW": 30.0},
                                    {"model": "3D-SORT", "order": "random", "threshold": 0.5, "HOTA": 1.0, "IDSW": 1.0},
                                    {"model": "X", "order": "sequential", "threshold": 0.5, "HOTA": 11.0, "IDSW": 0.0}]}}
    stats = {"train": {"views_per_tomato": 0.23}, "test": {}, "min_reached": 0.95}
    fit = candidate_fit(_targets(), results, stats, test_plants=3)
    z = {(f["target"], f["metric"]): f["z"] for f in fit["fits"]}
    assert z[("3D-SORT @ 0.5", "HOTA")] == pytest.approx(1.5)
    # IDSW over 3 plants scaled to the paper's 5: 50 against 100, tolerance 25
    assert z[("3D-SORT @ 0.5", "IDSW")] == pytest.approx(-2.0)
    assert z[("views_per_tomato (train)", "views_per_tomato")] == pytest.approx(0.03 / 0.03)
    # the unfitted row is reported, not in the loss; the random row is never read
    assert z[("X @ 0.5", "HOTA")] == pytest.approx(0.5)
    want = (1.5 ** 2 + 2.0 ** 2 + STATISTIC_WEIGHT * 1.0) / (2 + STATISTIC_WEIGHT)
    assert fit["loss"] == pytest.approx(want)
    assert fit["eligible"]
    met = {(f["target"], f["metric"]): f["met"] for f in fit["fits"]}
    assert met[("views_per_tomato (train)", "views_per_tomato")] and not met[("3D-SORT @ 0.5", "IDSW")]
    assert not candidate_fit(_targets(), results, {**stats, "min_reached": 0.8}, 3)["eligible"]


def test_calibrate_end_to_end_on_tiny(tmp_path, monkeypatch):
    """Search and prediction on the tiny scene: the search never opens the held-out file, the
    chosen bench of each set is its least-loss candidate, and the prediction's bootstrap point
    for 3D-SORT in sequential order is the run's own main-table value."""
    shutil.copytree(TINY.parent, tmp_path / "fx")
    spec = tmp_path / "fx" / "tiny.toml"
    text = spec.read_text().replace("../../../sim", str(ROOT / "sim"))
    # the search must not need the held-out file: point it at one that does not exist
    spec.write_text(text.replace("paper-held-out.toml", "missing-held-out.toml"))
    out = tmp_path / "cal"
    assert cli_main(["calibrate", str(spec), "--out", str(out), "--no-progress"]) == 0
    rec = json.loads((out / "calibration.json").read_text())
    for name, s in rec["sets"].items():
        eligible = [c for c in s["candidates"] if c["eligible"]]
        assert s["chosen"]["candidate"] == min(eligible, key=lambda c: c["loss"])["name"]
    # a set that extends another starts from its chosen point (candidate 0)
    assert rec["sets"]["B"]["candidates"][0]["knobs"] == rec["sets"]["A"]["chosen"]["knobs"]
    assert sorted(p.name for p in (out / "chosen").iterdir()) == ["A.json", "B.json", "C-recording_time.json",
                                                                  "C-step.json"]
    # no search run has random order
    for r in (out / "search").rglob("results.json"):
        assert {row["order"] for row in json.loads(r.read_text())["summary"]["main"]} == {"sequential"}
    # the prediction needs the held-out file: a clear error, nothing written
    assert cli_main(["calibrate", str(spec), "--out", str(out), "--predict", "--no-progress"]) != 0
    assert not (out / "predict").exists()
    spec.write_text(text)
    assert cli_main(["calibrate", str(spec), "--out", str(out), "--predict", "--draws", "5", "--no-progress"]) == 0
    pred = json.loads((out / "prediction.json").read_text())
    assert set(pred["benches"]) == {"A", "B", "C-step", "C-recording_time"}
    run = json.loads((out / "predict" / "A" / "results.json").read_text())
    table = {(r["model"], r["order"]): r for r in run["summary"]["main"] if r["threshold"] == 0.5}
    got = pred["benches"]["A"]["trackers"]["3D-SORT"]
    for order in ("sequential", "random"):
        assert got[order]["HOTA"]["value"] == pytest.approx(table[("3D-SORT", order)]["HOTA"], abs=1e-9)
    assert "MinkSORT (CE), lambda = 1" in pred["benches"]["A"]["trackers"]
    md = (out / "prediction.md").read_text()
    assert "24.79" in md and "Bonferroni" in md
    assert pred["search"] == {n: s["chosen"]["candidate"] for n, s in rec["sets"].items()}
    # the prediction from the search record alone (as from a checked-in record) is the same bytes
    record = tmp_path / "record.json"
    shutil.copy(out / "calibration.json", record)
    again = tmp_path / "again"
    assert cli_main(["calibrate", str(spec), "--out", str(again), "--predict", "--draws", "5",
                     "--search-record", str(record), "--no-progress"]) == 0
    assert (again / "prediction.json").read_bytes() == (out / "prediction.json").read_bytes()


def test_predict_before_a_search_is_a_clear_error(tmp_path, capsys):
    assert cli_main(["calibrate", str(TINY), "--out", str(tmp_path / "none"), "--predict", "--no-progress"]) != 0
    assert "no finished search" in capsys.readouterr().err


@pytest.mark.parametrize("content, message", [
    ("{not json", "not a search record"),
    ('{"spec": "tiny.toml"}', "no 'sets' table"),
    ('{"spec": "bench-v1.toml", "sets": {}}', "is the search of 'bench-v1.toml'"),
])
def test_a_bad_search_record_is_a_clear_error_and_runs_nothing(tmp_path, capsys, content, message):
    record = tmp_path / "record.json"
    record.write_text(content)
    out = tmp_path / "out"
    assert cli_main(["calibrate", str(TINY), "--out", str(out), "--predict", "--search-record", str(record),
                     "--no-progress"]) != 0
    assert message in capsys.readouterr().err
    assert not (out / "predict").exists()


def test_search_record_without_predict_is_refused(tmp_path, capsys):
    assert cli_main(["calibrate", str(TINY), "--out", str(tmp_path / "o"), "--search-record", "x.json",
                     "--no-progress"]) != 0
    assert "only read by --predict" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_the_prediction_starts_from_the_values_the_search_saw():
    """Each chosen bench on the prediction protocol is the searched candidate on more plants
    and epochs: the same scene, detector, detection options, R and tracker, whatever the
    presets took on after the search (the calibrated detector of `paper` must not leak into
    set A, which never sets its correlation across views)."""
    spec = load_spec(CAL / "bench-v1.toml")
    record = json.loads((CAL / "bench-v1.result.json").read_text())
    for name, s in record["sets"].items():
        knobs = s["chosen"]["knobs"]
        search = candidate_config(spec, knobs, "search", name=name)
        predict = candidate_config(spec, knobs, "predict", name=name)
        for f in ("sim_preset", "sim_overrides", "detector_overrides", "detect_options", "detection_covariance",
                  "tracker_options", "width", "height", "min_pixels", "views", "net_options"):
            assert getattr(predict, f) == getattr(search, f), (name, f)
        assert predict.detector_overrides == {k.split(".", 1)[1]: v for k, v in knobs.items()
                                              if k.startswith("detector.")}, name
