"""The experiment end to end on a tiny scene (CI), its resume, and the regression benchmark.

The regression benchmark is the `regression` preset at seed 0: a small seeded synthetic
benchmark whose ground truth is exact. Its HOTA, AssA and IDSW for 3D-SORT and MinkSORT (CE),
per order, are recorded in tests/regression/experiment_regression.json. The test fails, naming
the metric, when a change makes one of them worse than the tolerance stated in that file.
Updating the file is a deliberate act: run with MINKSORT_UPDATE_REGRESSION=1 and give the
reason in the commit message.
"""

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from minksort import evaluate
from minksort.experiments.config import get_preset
from minksort.experiments.runner import Experiment
from minksort.experiments.stages.train import training_set_of
from minksort.io.dataset import SequenceReader

BASELINE_FILE = Path(__file__).parent / "regression" / "experiment_regression.json"
TRACKED = ("HOTA", "AssA", "IDSW")
TOLERANCE = {"HOTA": 1.0, "AssA": 1.0, "IDSW": 2.0}


def _run(preset, out, workers=0):
    exp = Experiment(get_preset(preset), out, seed=0, workers=workers, progress=False, log=lambda _: None)
    return exp.run()


DIGEST_PATTERNS = ("rgb.png", "depth.png", "gt.txt", "*.npz", "*.npy", "*.safetensors")
_FIXTURE_DIGESTS: dict = {}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp-tiny")
    # two worker processes: plants render and detect in parallel (the same-seed test below
    # runs everything in this process and compares)
    results = _run("tiny", out, workers=2)
    # the run's files as they came out (later tests change the model in this folder)
    _FIXTURE_DIGESTS[str(out)] = {p: _digests(out, p) for p in DIGEST_PATTERNS}
    return out, results


def main_table(results):
    """{model: {order: {metric: value}}} at the main detector threshold."""
    thr = results["config"]["main_threshold"]
    table = {}
    for e in results["summary"]["main"]:
        if e["threshold"] == thr:
            table.setdefault(e["model"], {})[e["order"]] = {m: e[m] for m in TRACKED}
    return table


def worse_than_baseline(table, baseline):
    """Every tracked metric that got worse than baseline by more than its tolerance."""
    tol = baseline["tolerance"]
    worse = []
    for model, orders in baseline["metrics"].items():
        for order, ms in orders.items():
            now = table[model][order]
            for m, ref in ms.items():
                if m == "IDSW":
                    if now[m] > ref + tol[m]:
                        worse.append(f"{model} {order} {m}: {now[m]:g} > {ref:g} + {tol[m]:g}")
                elif now[m] < ref - tol[m]:
                    worse.append(f"{model} {order} {m}: {now[m]:.3f} < {ref:.3f} - {tol[m]:g}")
    return worse


def test_outputs_exist(tiny_run):
    out, results = tiny_run
    for name in ("results.md", "results.json", "config.json", "stages.json"):
        assert (out / name).is_file(), name
    figs = {p.name for p in (out / "figures").iterdir()}
    assert {"fig5_training_curves.png", "fig6_lambda_sweep.png",
            "test_frame_tracks.png"} <= figs
    md = (out / "results.md").read_text()
    assert "| 3D-SORT |" in md and "MinkSORT (CE)" in md and "*paper*" in md
    saved = json.loads((out / "results.json").read_text())
    assert len(saved["runs"]) == 2 * 2 * 1 * 2  # models x orders x thresholds x subsets
    assert set(saved["chosen_lambda"]) == {"ce"}
    assert 0.0 < saved["feature_gates"]["ce"] <= 2.0


def test_the_report_digest_prints_the_same_tables_and_drops_the_per_subset_values(tiny_run):
    from minksort.experiments import report

    out, _ = tiny_run
    saved = json.loads((out / "results.json").read_text())
    small = report.digest(saved)
    md = report.report_markdown(saved)
    assert report.report_markdown(small) == md
    # the run's own results.md is that text and its figures
    assert (out / "results.md").read_text().startswith(md + "## Figures")
    entry = small["summary"]["main"][0]
    assert "HOTA" in entry and "HOTA_stars" in entry and "HOTA_subsets" not in entry
    assert "runs" not in small and len(json.dumps(small)) < len(json.dumps(saved)) / 3


def test_resume_skips_finished_stages(tiny_run):
    out, results = tiny_run
    again = _run("tiny", out)
    stages = json.loads((out / "stages.json").read_text())["stages"]
    assert stages and all(s["status"].startswith("skipped") for s in stages), stages
    assert main_table(again) == main_table(results)


def test_changed_model_reruns_embedding_and_tracking(tiny_run):
    # a model file that changed (here: trained with another seed) invalidates every stage
    # computed from the old one, while the unchanged stages before it are resumed
    from minksort.features import FeatureNet

    out, _ = tiny_run
    exp = Experiment(get_preset("tiny"), out, seed=0, progress=False, log=lambda _: None)
    clouds, labels, centres = training_set_of(exp.ctx)
    net = FeatureNet(seed=5)
    net.fit(clouds, labels, epochs=1, centres=centres)
    net.save(str(exp.layout.model_path("ce")))
    exp.run()
    status = {}
    for s in json.loads((out / "stages.json").read_text())["stages"]:
        status.setdefault(s["stage"], []).append(s["status"])
    assert status["train"] == ["skipped (outputs present)"]
    assert status["embed"] == ["done", "done"]
    for stage in ("sweep:train", "track+eval", "gt-masks", "feature-diagnostics"):
        assert status[stage] == ["done"], stage


def test_resume_refuses_other_configuration(tiny_run):
    out, _ = tiny_run
    with pytest.raises(ValueError, match="another configuration"):
        Experiment(get_preset("tiny"), out, seed=1, progress=False).run()


def _digests(root, pattern):
    def digest(p):
        if p.suffix != ".npz":
            return hashlib.sha256(p.read_bytes()).hexdigest()
        # detection files: every array (their meta names the run folder's absolute path)
        with np.load(p) as z:
            return {k: hashlib.sha256(z[k].tobytes()).hexdigest() for k in z.files if k != "meta"}
    return {str(p.relative_to(root)): digest(p) for p in sorted(Path(root).rglob(pattern))}


def test_same_seed_same_numbers(tiny_run, tmp_path):
    out, results = tiny_run
    # one process for everything against the fixture's two workers: same files, same numbers
    assert main_table(_run("tiny", tmp_path, workers=1)) == main_table(results)
    for pattern in DIGEST_PATTERNS:
        mine, theirs = _digests(tmp_path, pattern), _FIXTURE_DIGESTS[str(out)][pattern]
        assert mine and mine == theirs, pattern


def test_regression_check_names_the_metric_that_moved():
    base = {"tolerance": TOLERANCE,
            "metrics": {"3D-SORT": {"random": {"HOTA": 40.0, "AssA": 30.0, "IDSW": 10}}}}
    same = {"3D-SORT": {"random": {"HOTA": 39.5, "AssA": 31.0, "IDSW": 11}}}
    assert worse_than_baseline(same, base) == []
    moved = {"3D-SORT": {"random": {"HOTA": 38.0, "AssA": 30.0, "IDSW": 13}}}
    msgs = worse_than_baseline(moved, base)
    assert len(msgs) == 2 and "HOTA" in msgs[0] and "IDSW" in msgs[1]


def test_regression_benchmark(tmp_path):
    table = main_table(_run("regression", tmp_path))
    if os.environ.get("MINKSORT_UPDATE_REGRESSION") == "1":
        BASELINE_FILE.parent.mkdir(exist_ok=True)
        BASELINE_FILE.write_text(json.dumps({
            "preset": "regression", "seed": 0, "tolerance": TOLERANCE,
            "tolerance_note": "HOTA/AssA may fall by at most this many points, IDSW may rise "
                              "by at most this many switches (mean over subsets)",
            "metrics": table}, indent=1) + "\n")
    baseline = json.loads(BASELINE_FILE.read_text())
    worse = worse_than_baseline(table, baseline)
    assert not worse, "regression benchmark got worse: " + "; ".join(worse)


def test_track_command_reproduces_an_experiment_run(tiny_run, tmp_path):
    # `minksort track --order random --subset K --seed S` is exactly the experiment's run of
    # subset K in random order: same frames, same order, same metrics
    from minksort.cli import main as cli_main

    out, results = tiny_run
    plant = out / "data" / "test" / "plant-0000"
    dets = out / "detections" / "test" / "plant-0000.paper.npz"
    thr = results["config"]["main_threshold"]
    for order in ("sequential", "random"):
        for subset in (0, 1):
            tracks, gt = tmp_path / f"t-{order}-{subset}.txt", tmp_path / f"g-{order}-{subset}.txt"
            assert cli_main(["track", "--dataset", str(plant), "--detections", str(dets), "--threshold", str(thr),
                             "--order", order, "--subset", str(subset), "--seed", str(results["seed"]),
                             "--out", str(tracks), "--gt-out", str(gt)]) == 0
            n = int(round(results["config"]["subset_fraction"] * SequenceReader(plant).num_frames))
            mine = evaluate(str(gt), str(tracks), seq_length=n)
            run = next(r for r in results["runs"] if r["model"] == "3D-SORT" and r["order"] == order
                       and r["subset"] == subset and r["threshold"] == thr)
            for m in ("HOTA", "AssA", "IDSW", "DetRe"):
                assert mine[m] == pytest.approx(run["metrics"][m], abs=1e-9), (order, subset, m)
