"""Detection on MuJoCo-rendered plants (the simulator's `tiny` preset: seconds, not minutes)."""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

generate = pytest.importorskip("minksort.sim.generate")
from scipy import ndimage  # noqa: E402

from minksort.io.dataset import SequenceReader  # noqa: E402
from minksort.perception.localise import detect_frame, detect_sequence  # noqa: E402
from minksort.pipeline.sweep import detection_sweep  # noqa: E402
from minksort.sim.detector import SimulatedDetector  # noqa: E402
from minksort.sim.mask_model import front_of  # noqa: E402

# pose errors off: this measures the detection geometry, not the robot's calibration
NO_POSE_ERROR = {"realism.hand_eye": False, "realism.joint_noise": False, "realism.sway": False}


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("rendered"))
    generate.generate_dataset(out, preset="tiny", plants=1, seed=7, width=320, height=240,
                              overrides=NO_POSE_ERROR, progress=False)
    return os.path.join(out, "plant-0000")


def errors(seq, dets):
    gt = SequenceReader(seq).gt_rows()
    truth = {(int(f), int(i)): row[9:12] for f, i, row in zip(gt[:, 0], gt[:, 1], gt)}
    return np.array([np.linalg.norm(m - truth[(int(f), int(g))])
                     for f, g, m in zip(dets["frame"], dets["gt_id"], dets["mean"]) if (int(f), int(g)) in truth])


def test_gt_masks_on_rendered_plant_within_3mm(rendered):
    dets = detect_sequence(rendered, "gt", threshold=0.0)
    e = errors(rendered, dets)
    assert len(e) >= 15
    assert np.median(e) < 0.003
    # the naive centroid of the visible surface is far off (the reason for the sphere fit)
    cen = dets.copy()
    cen["mean"] = np.array([c[:, :3].mean(0) for c in dets["clouds"]])
    assert np.median(errors(rendered, cen)) > 0.01


def test_paper_detector_thresholds_trade_recall_for_precision(rendered):
    res = detection_sweep([rendered], "paper", thresholds=(0.1, 0.5, 0.9), seed=0)
    re = [res[t]["DetRe"] for t in (0.1, 0.5, 0.9)]
    pr = [res[t]["DetPr"] for t in (0.1, 0.5, 0.9)]
    assert re[0] >= re[1] >= re[2] and re[0] > re[2]
    assert pr[0] <= pr[1] <= pr[2] and pr[0] < pr[2]
    # true positives are mostly sphere fits near the truth even with bled masks
    dets = detect_sequence(rendered, "paper", threshold=0.5, seed=0)
    assert np.median(errors(rendered, dets)) < 0.005


# ----------------------------------------------------------------------------- the mask model
def only_masks(**kw):
    """The paper preset's mask model alone: no merges, splits, false positives or misses."""
    args = dict(fp_rate=0.0, site_count=0, site_row_count=0, merge_prob=0.0, split_prob=0.0, miss_rate=0.0)
    args.update(kw)
    return SimulatedDetector("paper", seed=0, **args)


def frames_of(seq):
    r = SequenceReader(seq)
    return [dict(r.frame(n), _fx=r.intrinsics["fx"], _intrinsics=r.intrinsics) for n in range(1, r.num_frames + 1)]


def full_mask(m, shape):
    out = np.zeros(shape, bool)
    out[m.top:m.top + m.mask.shape[0], m.left:m.left + m.mask.shape[1]] = m.mask
    return out


def test_boundary_errors_of_the_paper_masks_on_a_rendered_plant(rendered):
    """Every pixel where a paper mask differs from the ground truth lies within boundary_max px
    of the true boundary, plus the RoI head's bin (box side / 28) and one pixel; most masks grow
    (the preset's 0.6 / 0.15 grow / shrink split); grown pixels land on occluders in front as
    well as on what lies behind and on neighbouring fruit."""
    det = only_masks()
    p = det.params
    bands, grew, shrank, n_masks = [], 0, 0, 0
    for fr in frames_of(rendered):
        inst = fr["instances"]
        for m, _, g in det.masks(fr):
            gt = inst == g
            got = full_mask(m, inst.shape)
            box = max(m.mask.shape)
            dist = np.where(gt, ndimage.distance_transform_edt(gt), ndimage.distance_transform_edt(~gt))
            diff = got ^ gt
            if diff.any():
                assert dist[diff].max() <= p["boundary_max"] + box / p["roi_size"] + 1.0, (fr["frame"], g)
                bands.append(np.percentile(dist[diff], 90))
            n_masks += 1
            grew += got.sum() > gt.sum()
            shrank += got.sum() < gt.sum()
    assert n_masks >= 15
    assert 0.4 < grew / n_masks < 0.9 and 0.03 < shrank / n_masks < 0.4
    assert 1.0 <= np.median(bands) <= 3.0


def test_grown_pixels_spill_in_front_only_when_allowed(rendered):
    """With spill = all (the paper preset) part of the pixels a mask gains lie on an occluder in
    front of the fruit (a leaf or fruit nearer than it); with spill = behind none do."""
    share = {}
    for mode in ("all", "behind"):
        det = only_masks(roi_size=0, boundary_grow=1.0, boundary_shrink=0.0, spill=mode)
        gained = front = 0
        for fr in frames_of(rendered):
            inst = fr["instances"]
            for m, _, g in det.masks(fr):
                gt = inst == g
                new = full_mask(m, inst.shape) & ~gt
                gained += new.sum()
                front += (new & front_of(gt, fr["depth"], det.params["front_margin"])).sum()
        assert gained > 100
        share[mode] = front / gained
    assert share["all"] > 0.02
    assert share["behind"] == 0.0


def test_recurring_sites_on_a_rendered_plant(rendered):
    """Stem-node and neighbouring-row sites: each visible one gives a false positive whose
    back-projected centroid is within 6 cm of the site (the mask is the surface within site_tol
    of the site's depth, up to a tomato radius around it) in several views."""
    det = SimulatedDetector("paper", seed=4, site_count=12, site_row_count=6, site_fire=1.0, site_bias=2.0,
                            fp_rate=0.0, merge_prob=0.0, split_prob=0.0)
    r = SequenceReader(rendered)
    S = det.sites()
    seen: dict = {}
    for fr in frames_of(rendered):
        d = detect_frame(r.frame(fr["frame"]), r.intrinsics, det, threshold=0.0)
        for i, px in enumerate(det.site_pixels(fr)):
            if px is None:
                continue
            v, u, _ = px
            hits = [k for k, b in enumerate(d["box"]) if d["gt_id"][k] == 0
                    and b[0] <= u < b[0] + b[2] and b[1] <= v < b[1] + b[3]]
            if hits:
                cen = d["clouds"][hits[0]][:, :3].astype(float).mean(0)
                seen.setdefault(i, []).append(np.linalg.norm(cen - S["centre"][i]))
    recurring = {i: e for i, e in seen.items() if len(e) >= 2}
    assert len(recurring) >= 2
    errs = np.concatenate([e for e in recurring.values()])
    assert np.median(errs) < 0.04 and errs.max() < 0.06


def test_detections_do_not_depend_on_frame_order(rendered):
    n = SequenceReader(rendered).num_frames
    fwd = detect_sequence(rendered, "paper", threshold=0.0, seed=2)
    rev = detect_sequence(rendered, "paper", threshold=0.0, seed=2, frames=list(range(n, 0, -1)))
    one = detect_sequence(rendered, "paper", threshold=0.0, seed=2, frames=[n // 2])
    for k in ("box", "score", "mean", "gt_id"):
        for f in range(1, n + 1):
            np.testing.assert_array_equal(fwd[k][fwd["frame"] == f], rev[k][rev["frame"] == f])
        np.testing.assert_array_equal(fwd[k][fwd["frame"] == n // 2], one[k])
    assert (fwd["gt_id"] == 0).any()     # false positives (one-off and recurring) are part of it


# ----------------------------------------------------------------------------- Table 2
#: The paper's Table 2, 3D-SORT: threshold -> (DetRe, DetPr)
PAPER_TABLE2 = {0.1: (67.76, 68.83), 0.5: (60.83, 82.33), 0.9: (46.71, 88.07)}


@pytest.fixture(scope="module")
def realistic_small(tmp_path_factory):
    """Two training-style plants of the `realistic-v0` preset (the bench the `paper` detector
    preset was calibrated on, before the pre-registered calibration; seed 5100: disjoint from the test
    plants' seed 0, the training plants' 1000 and the calibration plants' 5000), 3 x 4 views at
    the paper's 640 x 480. ~5-10 s."""
    out = str(tmp_path_factory.mktemp("realistic"))
    generate.generate_dataset(out, preset="realistic-v0", plants=2, seed=5100, views=(3, 4), progress=False)
    return [os.path.join(out, f"plant-{i:04d}") for i in range(2)]


def test_paper_detector_follows_table2_on_a_small_realistic_set(realistic_small):
    """3D-SORT's DetRe / DetPr with the `paper` detector, mean over three detector seeds (each
    plant its own seed, as the experiments give), within 4 points of Table 2 at 0.1 / 0.5 / 0.9,
    and the recall drop and precision rise from 0.1 to 0.9 within 4 points of the paper's
    (21.05 and 19.24).

    The preset is calibrated on 5 x 100 views (docs/results.md: every detector seed within 2.5
    points there, and on 5 held-out plants). This set has ~250 ground-truth rows from 24 views
    whose height/angle mix differs from the 10 x 10 path, so it is noisier: over seven such
    sets (seeds 5100-5700) the worst deviation from Table 2 ranged 1.6-6.3 points (median 3.5);
    seed 5100 sits at 1.7. The detector before this calibration gives 4.7 here (DetPr 64.1 at
    0.1) and a precision rise of 26.0: the test fails on it. A change of the simulator that moves
    these numbers means the calibration must be re-run (docs/results.md has the command)."""
    acc = []
    for ds in range(3):
        dets = [detect_sequence(sd, SimulatedDetector("paper", seed=100 * ds + i), threshold=0.1,
                                seed=100 * ds + i, keep_clouds=False) for i, sd in enumerate(realistic_small)]
        r = detection_sweep(realistic_small, "paper", thresholds=tuple(PAPER_TABLE2), detections=dets)
        acc.append([[r[t]["DetRe"], r[t]["DetPr"]] for t in PAPER_TABLE2])
    got = np.mean(acc, axis=0)
    want = np.array(list(PAPER_TABLE2.values()))
    assert np.abs(got - want).max() <= 4.0, (got.round(2).tolist(), want.tolist())
    assert abs((got[0, 0] - got[2, 0]) - (want[0, 0] - want[2, 0])) <= 4.0
    assert abs((got[2, 1] - got[0, 1]) - (want[2, 1] - want[0, 1])) <= 4.0
