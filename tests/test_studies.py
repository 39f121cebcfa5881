"""Studies of a finished run (``minksort analyse NAME RUN``, minksort.studies): they read the run
through its layout, write only into their own folder of it (and the run's cache), track with
the protocol's own evaluation (their rows equal the run's for the same configuration), and
refuse what is not a finished run. ``--baselines`` works with a run of one network (the
``quick`` preset's shape, which once ended in a KeyError)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from synthetic_scene import write_sequence

from minksort.cli import main as cli_main
from minksort.experiments.context import RunContext
from minksort.experiments.stages.feature_diagnostics import diagnose
from minksort.io.dataset import SequenceReader
from minksort.studies import STUDIES
from minksort.studies.bench_statistics import dataset_statistics


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny run (one network) whose tables hold 3D-SORT with and without the public code's
    rules, finished with its --baselines stage."""
    out = tmp_path_factory.mktemp("studies") / "run"
    assert cli_main(["experiment", "--preset", "tiny", "--out", str(out), "--no-progress", "--baselines",
                     "--trackers", "3d-sort,minksort-ce,3d-sort+public-code"]) == 0
    return out


def _files(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in folder.rglob("*") if p.is_file()}


def test_baselines_ran_as_the_runs_last_stage(run):
    stages = json.loads((run / "stages.json").read_text())["stages"]
    assert stages[-1]["stage"] == "baselines" and stages[-1]["status"] == "done"
    res = json.loads((run / "baselines" / "baselines.json").read_text())
    assert "goal" not in res  # no research goal is checked by the library
    assert {r["configuration"] for r in res["rows"]} >= {"3D-SORT", "MinkSORT (CE)", "combination"}


@pytest.mark.parametrize("study", ["public-code", "feature-retrieval", "bench-statistics"])
def test_a_study_writes_only_into_its_folder(run, study):
    before = _files(run)
    assert cli_main(["analyse", study, str(run), "--workers", "1"]) == 0
    after = _files(run)
    mine = {k for k in after if k.startswith(study + os.sep) or k.startswith("cache" + os.sep)}
    assert {k: v for k, v in after.items() if k not in mine} == {k: v for k, v in before.items() if k not in mine}
    assert (run / study / f"{study}.json").exists() and (run / study / f"{study}.md").exists()


def test_the_public_code_study_is_the_protocols_evaluation(run):
    assert cli_main(["analyse", "public-code", str(run), "--rules", "paper", "public-code"]) == 0
    rows = json.loads((run / "public-code" / "public-code.json").read_text())
    results = json.loads((run / "results.json").read_text())
    thr = results["config"]["main_threshold"]
    for rule, tracker in (("paper", "3d-sort"), ("public-code", "3d-sort+public-code")):
        for order in results["config"]["orders"]:
            mine = next(r for r in rows if r["model"] == "3D-SORT" and r["rule"] == rule and r["order"] == order)
            theirs = sorted((r for r in results["runs"] if r["tracker"] == tracker and r["order"] == order
                             and r["threshold"] == thr), key=lambda r: r["subset"])
            assert mine["HOTA_per_subset"] == [round(r["metrics"]["HOTA"], 3) for r in theirs]
    # the public code's rules change the outcome on these plants (the study can fail to agree)
    assert any(r["rule"] == "public-code" for r in rows)


def test_feature_retrieval_of_the_network_is_the_runs_diagnostics(run):
    assert cli_main(["analyse", "feature-retrieval", str(run)]) == 0
    rows = {r["features"]: r for r in json.loads((run / "feature-retrieval" / "feature-retrieval.json").read_text())}
    assert set(rows) == {"colour histogram", "shape (D2) histogram", "colour + shape histogram", "network ce"}
    ctx = RunContext.open(run)
    diag = diagnose(ctx, ctx.plant_dirs("test"), "ce", ctx.results()["feature_gates"]["ce"])
    assert rows["network ce"]["total"] == diag["detections"]
    assert rows["network ce"]["nearest_is_same_tomato"] == pytest.approx(diag["nearest_is_same_tomato"])
    assert rows["colour histogram"]["dim"] == 64


def test_an_unfinished_run_and_an_unknown_study_are_refused(tmp_path, capsys):
    assert cli_main(["analyse", "public-code", str(tmp_path)]) != 0
    assert "not a readable experiment run" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["analyse", "nonsense", str(tmp_path)])
    assert set(STUDIES) == {"baselines", "public-code", "feature-retrieval", "bench-statistics"}


def test_dataset_statistics_on_an_analytic_sequence(tmp_path):
    """Five spheres seen in six views, all in every view: 5 tomatoes, every tomato in every
    view, 5 boxes per image, every box with depth; then tomato 5 loses its depth."""
    write_sequence(tmp_path / "plant-0000")
    gt = SequenceReader(tmp_path / "plant-0000").gt_rows()
    per_view = np.bincount(gt[:, 0].astype(int))[1:]
    s = dataset_statistics([tmp_path / "plant-0000"])
    assert s["tomatoes_per_plant"] == len(np.unique(gt[:, 1]))
    assert s["boxes_per_image"] == pytest.approx(per_view.mean())
    counts = np.bincount(gt[:, 1].astype(int))[1:]
    assert s["views_per_tomato"] == pytest.approx(np.mean(counts[counts > 0] / 6))
    assert s["gt_boxes_without_depth"] == 0.0 and s["mean_visible_fraction"] == 1.0
    # a tomato with no depth return anywhere (as inside the sensor's minimum range)
    real = SequenceReader.frame

    def frame(self, n):
        fr = real(self, n)
        fr["depth"] = np.where(fr["instances"] == 5, 0.0, fr["depth"]).astype(np.float32)
        return fr

    SequenceReader.frame = frame
    try:
        s2 = dataset_statistics([tmp_path / "plant-0000"])
    finally:
        SequenceReader.frame = real
    assert s2["gt_boxes_without_depth"] == pytest.approx(int(np.sum(gt[:, 1] == 5)) / len(gt))
