"""minksort's metrics against TrackEval 1.3 (PyPI) on the same MOTChallenge files.

TrackEval is run end to end exactly as a user runs it on MOTChallenge data: ``MotChallenge2DBox``
(benchmark MOT17, preprocessing on) reading gt/gt.txt and the tracker's <seq>.txt from a temporary
folder tree, with the sequence length given through SEQ_INFO (what seqinfo.ini would say), and the
HOTA, CLEAR and Identity metric classes. For the 3D centre similarity (which no TrackEval dataset
reads from MOTChallenge files) the same dataset class is used with its similarity replaced by
TrackEval's own ``_calculate_euclidean_similarity`` on the world x,y,z columns.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import minksort

trackeval = pytest.importorskip("trackeval")

TOL = 1e-9
HOTA_ARRAYS = ["HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "OWTA"]
CLEAR_PCT = ["MOTA", "MOTP", "MODA", "CLR_Re", "CLR_Pr", "CLR_F1", "sMOTA", "MOTAL", "MTR", "PTR", "MLR"]
CLEAR_INT = ["IDSW", "Frag", "MT", "PT", "ML", "CLR_TP", "CLR_FN", "CLR_FP", "CLR_Frames"]
ID_PCT = ["IDF1", "IDR", "IDP"]
ID_INT = ["IDTP", "IDFN", "IDFP"]


# ---- writing files -----------------------------------------------------------------------------

def fmt(x: float) -> str:
    return repr(float(x))


def write_gt(path: Path, rows: np.ndarray) -> None:
    """rows: (M, 12) frame,id,l,t,w,h,conf,class,vis,x,y,z."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fp:
        for r in rows:
            fp.write(f"{int(r[0])},{int(r[1])}," + ",".join(fmt(x) for x in r[2:6]) +
                     f",{int(r[6])},{int(r[7])},{fmt(r[8])}," + ",".join(fmt(x) for x in r[9:12]) + "\n")


def write_tracker(path: Path, rows: np.ndarray) -> None:
    """rows: (M, 13) frame,id,l,t,w,h,conf,-1,-1,-1,x,y,z."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fp:
        for r in rows:
            fp.write(f"{int(r[0])},{int(r[1])}," + ",".join(fmt(x) for x in r[2:7]) + ",-1,-1,-1," +
                     ",".join(fmt(x) for x in r[10:13]) + "\n")


# ---- synthetic sequences with realistic errors -------------------------------------------------

def make_sequence(seed: int, n_objects: int = 12, n_frames: int = 30, *, miss=0.1, fp=0.05, switch=0.02,
                  jitter=2.0, frag=0.0, reuse=0.0, size=(20, 60), area=(640, 480)):
    """Ground truth of objects moving on random walks, and a noisy tracker of it."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform([0, 0], area, size=(n_objects, 2))
    wh = rng.uniform(size[0], size[1], size=(n_objects, 2))
    world = rng.uniform(-0.5, 0.5, size=(n_objects, 3))
    vel = rng.normal(0, 3, size=(n_objects, 2))
    alive_from = rng.integers(1, max(2, n_frames // 3), size=n_objects)
    alive_to = rng.integers(max(2, 2 * n_frames // 3), n_frames + 1, size=n_objects)
    track_of = np.arange(n_objects) + 100  # tracker id per object
    next_id = 1000
    gaps = np.zeros(n_objects, dtype=int)
    gt, tr = [], []
    for f in range(1, n_frames + 1):
        pos += vel + rng.normal(0, 1, size=pos.shape)
        for o in range(n_objects):
            if not (alive_from[o] <= f <= alive_to[o]):
                continue
            l, t = pos[o]
            w, h = wh[o]
            x, y, z = world[o] + rng.normal(0, 0.002, 3)
            gt.append([f, o + 1, l, t, w, h, 1, 1, 1.0, x, y, z])
            if rng.random() < switch:
                track_of[o] = next_id
                next_id += 1
            if gaps[o] > 0:
                gaps[o] -= 1
                continue
            if rng.random() < frag:
                gaps[o] = int(rng.integers(1, 4))
                continue
            if rng.random() < miss:
                continue
            tid = track_of[o]
            if reuse and rng.random() < reuse:
                tid = 5000  # one id that jumps between objects (never twice in a frame: see below)
            e = rng.normal(0, jitter, 4)
            tr.append([f, tid, l + e[0], t + e[1], w + e[2], h + e[3], rng.uniform(0.3, 1),
                       -1, -1, -1, x + rng.normal(0, 0.01), y + rng.normal(0, 0.01), z + rng.normal(0, 0.01)])
        n_fp = rng.poisson(fp * n_objects)
        for _ in range(n_fp):
            l, t = rng.uniform([0, 0], area)
            w, h = rng.uniform(size[0], size[1], 2)
            tr.append([f, next_id, l, t, w, h, 0.3, -1, -1, -1, *rng.uniform(-0.5, 0.5, 3)])
            next_id += 1
    gt = np.array(gt, dtype=float).reshape(-1, 12)
    tr = np.array(tr, dtype=float).reshape(-1, 13)
    # The reused id may appear at most once per frame: keep its first row of each frame.
    if reuse and len(tr):
        seen = set()
        for i, r in enumerate(tr):
            if r[1] == 5000:
                if r[0] in seen:
                    tr[i, 1] = next_id
                    next_id += 1
                seen.add(r[0])
    return gt, tr


def lattice_ties(seed: int, n_frames: int = 12):
    """Boxes on a 10-px lattice (two widths, one height), so that many pairs share one IoU and
    a frame has several optimal matchings: which one SciPy takes decides CLEAR's switches,
    HOTA's association and which tracker boxes MOT17 preprocessing removes (some ground truth
    is a distractor class). Rows shuffled in half of the seeds: within a frame, TrackEval's
    matrices follow the file's row order, and so do SciPy's tie-breaks."""
    rng = np.random.default_rng(seed)
    n_gt, n_tr = rng.integers(2, 8), rng.integers(2, 9)
    gt, tr = [], []
    for f in range(1, n_frames + 1):
        for g in range(n_gt):
            if rng.random() < 0.75:
                cls = 1 if rng.random() < 0.85 else int(rng.choice([2, 7, 8, 12]))
                gt.append([f, g + 1, 10 * rng.integers(0, 4), 0, 10 * rng.integers(1, 3), 10, 1, cls, 1, 0, 0, 0])
        for t in range(n_tr):
            if rng.random() < 0.75:
                tr.append([f, 50 + t, 10 * rng.integers(0, 4), 0, 10 * rng.integers(1, 3), 10, 1,
                           -1, -1, -1, 0, 0, 0])
    gt, tr = np.array(gt, float).reshape(-1, 12), np.array(tr, float).reshape(-1, 13)
    if seed % 2:
        gt, tr = gt[rng.permutation(len(gt))], tr[rng.permutation(len(tr))]
    return gt, tr


# ---- TrackEval reference -------------------------------------------------------------------------

def _dataset_class(centre_d0):
    from trackeval.datasets import MotChallenge2DBox

    if centre_d0 is None:
        return MotChallenge2DBox

    class CentreMot(MotChallenge2DBox):
        """MotChallenge2DBox whose 'dets' are the world x,y,z columns, compared by TrackEval's
        euclidean similarity."""

        def _load_raw_file(self, tracker, seq, is_gt):
            raw = super()._load_raw_file(tracker, seq, is_gt)
            if is_gt:
                file = self.config["GT_LOC_FORMAT"].format(gt_folder=self.gt_fol, seq=seq)
                key, cols = "gt_dets", slice(9, 12)
            else:
                file = os.path.join(self.tracker_fol, tracker, self.tracker_sub_fol, seq + ".txt")
                key, cols = "tracker_dets", slice(10, 13)
            read_data, _ = self._load_simple_text_file(file)
            for t in range(raw["num_timesteps"]):
                rows = read_data.get(str(t + 1))
                raw[key][t] = np.asarray(rows, dtype=float)[:, cols] if rows else np.empty((0, 3))
            return raw

        def _calculate_similarities(self, gt_dets_t, tracker_dets_t):
            return self._calculate_euclidean_similarity(gt_dets_t, tracker_dets_t, zero_distance=centre_d0)

    return CentreMot


def trackeval_run(tmp: Path, seqs: dict, centre_d0=None):
    """seqs: {name: (gt_rows (M,12) or text, tracker_rows (M,13) or text, seq_length)}.
    Returns ({name: {metric: res}}, combined)."""
    gt_fol, tr_fol = tmp / "te_gt", tmp / "te_trackers"
    for name, (gt, tr, _) in seqs.items():
        gpath, tpath = gt_fol / name / "gt" / "gt.txt", tr_fol / "trk" / "data" / f"{name}.txt"
        for p, rows, writer in ((gpath, gt, write_gt), (tpath, tr, write_tracker)):
            if isinstance(rows, str):
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(rows)
            else:
                writer(p, rows)
    ds_config = {
        "GT_FOLDER": str(gt_fol), "TRACKERS_FOLDER": str(tr_fol), "TRACKERS_TO_EVAL": ["trk"],
        "BENCHMARK": "MOT17", "SPLIT_TO_EVAL": "train", "SKIP_SPLIT_FOL": True, "TRACKER_SUB_FOLDER": "data",
        "SEQ_INFO": {name: length for name, (_, _, length) in seqs.items()}, "PRINT_CONFIG": False,
    }
    ev_config = {"USE_PARALLEL": False, "PRINT_RESULTS": False, "PRINT_CONFIG": False, "TIME_PROGRESS": False,
                 "OUTPUT_SUMMARY": False, "OUTPUT_DETAILED": False, "PLOT_CURVES": False,
                 "DISPLAY_LESS_PROGRESS": True, "PRINT_ONLY_COMBINED": True}
    dataset = _dataset_class(centre_d0)(ds_config)
    metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
               trackeval.metrics.Identity({"PRINT_CONFIG": False})]
    evaluator = trackeval.Evaluator(ev_config)
    res, _ = evaluator.evaluate([dataset], metrics)
    out = res[dataset.get_name()]["trk"]
    per = {name: out[name]["pedestrian"] for name in seqs}
    return per, out["COMBINED_SEQ"]["pedestrian"]


def assert_same(ours: dict, te: dict, label: str = "") -> None:
    """Every metric of ours equals TrackEval's (percentages x100) to TOL."""
    h, c, i = te["HOTA"], te["CLEAR"], te["Identity"]
    problems = []

    def check(name, a, b):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if a.shape != b.shape or not np.all(np.abs(a - b) <= TOL):
            problems.append(f"{name}: ours {a} trackeval {b}")

    for k in HOTA_ARRAYS:
        check(k, ours[k], 100 * np.mean(h[k]))
        check(k + "_alpha", ours[k + "_alpha"], 100 * np.asarray(h[k]))
    for k in ["HOTA_TP", "HOTA_FN", "HOTA_FP"]:
        check(k, ours[k], h[k])
    check("HOTA(0)", ours["HOTA(0)"], 100 * h["HOTA(0)"])
    check("LocA(0)", ours["LocA(0)"], 100 * h["LocA(0)"])
    check("HOTALocA(0)", ours["HOTALocA(0)"], 100 * h["HOTALocA(0)"])
    for k in CLEAR_PCT:
        check(k, ours[k], 100 * c[k])
    check("FP_per_frame", ours["FP_per_frame"], c["FP_per_frame"])
    check("MOTP_sum", ours["MOTP_sum"], c["MOTP_sum"])
    for k in CLEAR_INT + ID_INT:
        src = c if k in CLEAR_INT else i
        if ours[k] != int(src[k]) or not isinstance(ours[k], int):
            problems.append(f"{k}: ours {ours[k]!r} trackeval {src[k]!r}")
    for k in ID_PCT:
        check(k, ours[k], 100 * i[k])
    assert not problems, label + "\n" + "\n".join(problems)


def run_both(tmp: Path, seqs: dict, similarity="iou", centre_d0=None, gt_ignore=None):
    """Write the files, evaluate with minksort and TrackEval, compare every sequence and COMBINED."""
    te_per, te_comb = trackeval_run(tmp, seqs, centre_d0=centre_d0)
    names = list(seqs)
    pairs = [(tmp / "te_gt" / n / "gt" / "gt.txt", tmp / "te_trackers" / "trk" / "data" / f"{n}.txt")
             for n in names]
    ours = minksort.evaluate_sequences(
        pairs, similarity=similarity, seq_lengths=[seqs[n][2] for n in names],
        centre_d0=centre_d0 if centre_d0 is not None else 0.05, gt_ignore=gt_ignore)
    for n, m in zip(names, ours["sequences"]):
        assert_same(m, te_per[n], label=n)
    assert_same(ours["COMBINED"], te_comb, label="COMBINED")
    return ours


# ---- the seeded cases ----------------------------------------------------------------------------

def boxes_case(rows_gt, rows_tr):
    gt = np.array([[f, i, l, t, w, h, 1, 1, 1, 0, 0, 0] for f, i, l, t, w, h in rows_gt], float).reshape(-1, 12)
    tr = np.array([[f, i, l, t, w, h, 1, -1, -1, -1, 0, 0, 0] for f, i, l, t, w, h in rows_tr],
                  float).reshape(-1, 13)
    return gt, tr


def perfect(seed):
    gt, _ = make_sequence(seed)
    tr = np.zeros((len(gt), 13))
    tr[:, :6] = gt[:, :6]
    tr[:, 1] += 40
    tr[:, 6] = 1
    tr[:, 7:10] = -1
    tr[:, 10:] = gt[:, 9:]
    return gt, tr


CASES = {
    "perfect": lambda s: perfect(s),
    "id_switches": lambda s: make_sequence(s, miss=0.0, fp=0.0, switch=0.08),
    "fragmentation": lambda s: make_sequence(s, miss=0.0, fp=0.0, switch=0.0, frag=0.1),
    "false_positives": lambda s: make_sequence(s, miss=0.0, fp=0.5, switch=0.0),
    "misses": lambda s: make_sequence(s, miss=0.4, fp=0.0, switch=0.0),
    "id_reused_over_time": lambda s: make_sequence(s, n_objects=6, miss=0.0, fp=0.0, switch=0.0, reuse=0.3),
    "mixed_realistic": lambda s: make_sequence(s, miss=0.15, fp=0.1, switch=0.03, frag=0.03, jitter=4.0),
    "crowded_overlaps": lambda s: make_sequence(s, n_objects=25, area=(200, 150), jitter=3.0),
    "large_200x100": lambda s: make_sequence(s, n_objects=200, n_frames=100, area=(1920, 1080), jitter=3.0),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_trackeval(tmp_path, name):
    seed = sorted(CASES).index(name) + 11
    gt, tr = CASES[name](seed)
    run_both(tmp_path, {"seq": (gt, tr, int(max(gt[:, 0].max(), tr[:, 0].max())))})


@pytest.mark.parametrize("seed", range(24))
def test_exact_ties_are_broken_as_scipy_breaks_them(tmp_path, seed):
    # before the matcher followed SciPy on ties, 17 of 30 such sequences differed in IDSW/MOTA
    gt, tr = lattice_ties(seed)
    run_both(tmp_path, {"seq": (gt, tr, 12)})


def test_shuffled_line_order(tmp_path):
    gt, tr = make_sequence(5, miss=0.1, fp=0.1, switch=0.05)
    rng = np.random.default_rng(5)
    gt, tr = gt[rng.permutation(len(gt))], tr[rng.permutation(len(tr))]
    ours = run_both(tmp_path, {"seq": (gt, tr, 30)})
    ordered = minksort.evaluate_arrays(gt[np.lexsort((gt[:, 1], gt[:, 0]))], tr[np.lexsort((tr[:, 1], tr[:, 0]))],
                                       seq_length=30)
    for k in ["HOTA", "MOTA", "IDF1", "IDSW", "Frag"]:
        assert abs(ours["sequences"][0][k] - ordered[k]) < TOL


def test_empty_frames_either_side_and_declared_length(tmp_path):
    gt, tr = make_sequence(8, n_frames=20)
    gt = gt[(gt[:, 0] < 5) | (gt[:, 0] > 8)]  # GT empty in frames 5-8
    tr = tr[(tr[:, 0] < 11) | (tr[:, 0] > 14)]  # tracker empty in frames 11-14 (CLEAR keeps state)
    run_both(tmp_path, {"seq": (gt, tr, 25)})  # frames 21-25 empty on both sides


def test_empty_files_and_combined(tmp_path):
    gt, tr = make_sequence(9)
    seqs = {
        "a_normal": (gt, tr, 30),
        "b_empty_tracker": (gt, "", 30),
        "c_empty_gt": ("", tr, 30),
        "d_both_empty": ("", "", 30),
    }
    ours = run_both(tmp_path, seqs)
    assert ours["sequences"][2]["MOTA"] == 0.0  # TrackEval's early return, not -FP
    assert ours["sequences"][2]["CLR_FP"] == len(tr)


def test_boxes_near_iou_one_half(tmp_path):
    # gt (0,0,10,10) vs tracker (0,0,10,20): IoU exactly 0.5 -> a match everywhere.
    # Widths that put the IoU a hair below 0.5 are matched by CLEAR/HOTA (>= 0.5 - eps) but not by
    # Identity (>= 0.5): this case catches both comparisons.
    rows_gt, rows_tr = [], []
    heights = [20.0, 20.0 + 1e-13, 20.0 - 1e-13, 20.000000000000004, 19.999999999999996, 20.1, 19.9]
    for f in range(1, 8):
        for k, hh in enumerate(heights):
            x = 30.0 * k + 0.1 * f
            rows_gt.append((f, k + 1, x, 7.3, 10.0, 10.0))
            rows_tr.append((f, 50 + k, x, 7.3, 10.0, hh))
    # and a shifted box whose IoU is 0.5 only up to rounding: intersection 0.1*10/... computed in floats
    for f in range(1, 8):
        rows_gt.append((f, 99, 500.3, 100.7, 0.3, 0.7))
        rows_tr.append((f, 199, 500.3 + 0.1, 100.7, 0.3, 0.7))  # IoU (0.2*0.7)/(0.4*0.7) = 0.5 in reals
    # Boxes whose IoU rounds to 0.49999999999999994 and 0.4999999999999998 (= 0.5 - eps): matches
    # for CLEAR and HOTA, not for Identity.
    below_half = [
        (91.27555772777217, 60.663577576717984, 36.745331488215925, 27.63762458180572, 55.27524916361145),
        (81.58535541215322, 0.2738500170148095, 43.0128095527909, 2.645693189967753, 5.291386379935507),
        (38.367755426188346, 99.7209935789211, 49.060931600035275, 34.59155723955404, 69.1831144791081),
    ]
    for f in range(1, 8):
        for k, (l, t, w, h, h2) in enumerate(below_half):
            rows_gt.append((f, 300 + k, l, t, w, h))
            rows_tr.append((f, 400 + k, l, t, w, h2))
    # IoUs exactly at the float-error alphas (0.15000000000000002, 0.6000000000000001, ...):
    # w / 20 gives the double nearest 0.15, 0.35, 0.6, ... which only passes with the eps slack.
    for f in range(1, 8):
        for k, w in enumerate([3, 7, 12, 13, 14, 15, 17, 18, 19]):
            rows_gt.append((f, 500 + k, 1000.0 + 100 * k, 500.0, 20.0, 10.0))
            rows_tr.append((f, 600 + k, 1000.0 + 100 * k, 500.0, float(w), 10.0))
    gt, tr = boxes_case(rows_gt, rows_tr)
    ours = run_both(tmp_path, {"seq": (gt, tr, 7)})["sequences"][0]
    # the below-half pairs: 3 per frame counted by CLEAR, none by Identity
    assert ours["CLR_TP"] - ours["IDTP"] >= 3 * 7


def test_motchallenge_preprocessing_zero_marked_classes_distractors(tmp_path):
    gt, tr = make_sequence(21, n_objects=15, miss=0.1, fp=0.1)
    rng = np.random.default_rng(21)
    objs = np.unique(gt[:, 1])
    gt[np.isin(gt[:, 1], objs[:2]), 6] = 0        # zero-marked: not evaluated, matches become FP
    gt[np.isin(gt[:, 1], objs[2:4]), 7] = 8       # distractor: matched tracker boxes removed
    gt[np.isin(gt[:, 1], objs[4:5]), 7] = 3       # car: not evaluated, tracker boxes kept (FP)
    gt[np.isin(gt[:, 1], objs[5:6]), 7] = 12      # reflection: distractor
    gt[rng.random(len(gt)) < 0.05, 7] = 7         # static_person rows
    run_both(tmp_path, {"seq": (gt, tr, 30)})


def test_gt_ignore_equals_trackeval_distractors(tmp_path):
    """gt_ignore on class-1 rows gives the numbers TrackEval gives when those rows are distractors."""
    gt, tr = make_sequence(33, n_objects=15, miss=0.1, fp=0.1, switch=0.03)
    rng = np.random.default_rng(33)
    mask = rng.random(len(gt)) < 0.25
    te_gt = gt.copy()
    te_gt[mask, 7] = 8
    te_per, te_comb = trackeval_run(tmp_path, {"seq": (te_gt, tr, 30)})
    write_gt(tmp_path / "plain_gt.txt", gt)
    write_tracker(tmp_path / "tr.txt", tr)
    by_mask = minksort.evaluate(tmp_path / "plain_gt.txt", tmp_path / "tr.txt", seq_length=30, gt_ignore=mask)
    assert_same(by_mask, te_per["seq"])
    by_callable = minksort.evaluate(tmp_path / "plain_gt.txt", tmp_path / "tr.txt", seq_length=30,
                                    gt_ignore=lambda rows: np.isin(np.arange(len(rows)), np.flatnonzero(mask)))
    assert by_callable == by_mask
    by_arrays = minksort.evaluate_arrays(gt, tr, seq_length=30, gt_ignore=mask)
    assert by_arrays == by_mask
    # and ignoring something changes the numbers
    assert minksort.evaluate_arrays(gt, tr, seq_length=30)["CLR_FN"] != by_mask["CLR_FN"]


def test_centre_similarity_matches_trackeval_euclidean(tmp_path):
    gt, tr = make_sequence(44, n_objects=20, miss=0.1, fp=0.1, switch=0.03)
    gt2, tr2 = make_sequence(45, n_objects=8)
    run_both(tmp_path, {"s1": (gt, tr, 30), "s2": (gt2, tr2, 30)}, similarity="centre", centre_d0=0.03)


def test_several_sequences_combined(tmp_path):
    seqs = {f"seq{k}": (*make_sequence(60 + k, miss=0.05 * k, fp=0.05 * k, switch=0.02 * k), 30) for k in range(4)}
    run_both(tmp_path, seqs)


def test_plain_motchallenge_9_and_10_columns_whitespace(tmp_path):
    gt, tr = make_sequence(71, miss=0.1, fp=0.1, switch=0.05)
    gt_text = "".join(f"{int(r[0])},{int(r[1])}," + ",".join(fmt(x) for x in r[2:6]) + ",1,1,1\n" for r in gt)
    tr_text = "".join(f"{int(r[0])} {int(r[1])} " + " ".join(fmt(x) for x in r[2:7]) + " -1 -1 -1\n" for r in tr)
    plain = run_both(tmp_path, {"seq": (gt_text, tr_text, 30)})["sequences"][0]
    assert plain == minksort.evaluate_arrays(gt, tr, seq_length=30)


@pytest.mark.parametrize("problem", ["duplicate_tracker_id", "duplicate_gt_id", "frame_past_end"])
def test_invalid_sequences_rejected_like_trackeval(tmp_path, problem):
    gt, tr = make_sequence(80, n_objects=5, n_frames=10, miss=0.0, fp=0.0)
    length = 10
    if problem == "duplicate_tracker_id":  # one tracker id on two objects at once
        tr[(tr[:, 0] == 4) & (tr[:, 1] == tr[1, 1])] = tr[1]
        tr[1, 0] = 4
        tr[tr[:, 0] == 4, 1] = 7
    elif problem == "duplicate_gt_id":
        gt[gt[:, 0] == 3, 1] = 2
    else:
        length = 8
    with pytest.raises(Exception) as te_err:
        trackeval_run(tmp_path, {"seq": (gt, tr, length)})
    assert "TrackEval" in type(te_err.value).__name__
    gpath, tpath = tmp_path / "te_gt/seq/gt/gt.txt", tmp_path / "te_trackers/trk/data/seq.txt"
    with pytest.raises(ValueError) as ours:
        minksort.evaluate(gpath, tpath, seq_length=length)
    msg = str(ours.value)
    if problem == "frame_past_end":
        assert "past the sequence length 8" in msg and "line" in msg
    else:
        assert "appears twice in frame" in msg and ("gt.txt" in msg if "gt" in problem else "seq.txt" in msg)
