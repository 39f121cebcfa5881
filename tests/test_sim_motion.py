"""Errors that change along the path (sim/motion.py): the robot-induced plant motion against the
closed-form damped oscillator, its state carried from view to view, the hand-eye drift's random
walk, the generator's contract (gt.txt = true centres, gt_objects.json = rest), and every knob
off = the bench as it was, byte for byte."""

import json
import math
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

generate = pytest.importorskip("minksort.sim.generate")
from scipy.spatial.transform import Rotation  # noqa: E402
from writer_interrupt import writer_dies_at_frame  # noqa: E402

from minksort.io.dataset import SequenceReader  # noqa: E402
from minksort.seeds import stream  # noqa: E402
from minksort.sim import motion  # noqa: E402
from minksort.sim.config import DEFAULTS, resolve_config  # noqa: E402
from minksort.sim.generate import PlantRun, _rotation, _turn_quat, generate_dataset  # noqa: E402
from minksort.sim.motion import MOTION_DEFAULTS, build_plant_dynamics, free_response, hand_eye_drift  # noqa: E402

ON = {"realism.plant_motion": True, "realism.hand_eye_drift": True}
Q_AWAY = np.array([math.pi, 0.0, 0.0, 0.0, 0.0, 0.0])  # the arm turned away from the plant


def _files(d):
    out = {}
    for root, _, names in os.walk(d):
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, d)] = open(p, "rb").read()
    return out


# --------------------------------------------------------------------------- analytic cases


def _plant():
    """One hand-made plant: a stem, one truss of three fruits, one leaf of three leaflets."""
    x0 = 0.67
    stem = [[x0, 0.0, z] for z in np.arange(-0.1, 0.8001, 0.05)]
    s = np.linspace(0.0, 1.0, 8)
    ped = np.column_stack([x0 + 0.03 + 0.1 * s, 0.01 * np.sin(3 * s), 0.4 - 0.12 * s ** 1.6])
    fruits = [{"id": k + 1, "centre": (ped[2 + 2 * k] + [0.0, 0.02 * (-1) ** k, -0.04]).tolist(), "radius": 0.025}
              for k in range(3)]
    rach = np.array([[x0, 0.0, 0.55], [x0 - 0.1, 0.05, 0.6], [x0 - 0.2, 0.1, 0.58], [x0 - 0.28, 0.14, 0.5]])
    leaflets = [{"base": rach[k].tolist(), "direction": [-0.6, 0.8 * (-1) ** k, -0.1], "length": 0.09,
                 "width": 0.045, "roll": 0.2} for k in (1, 2, 3)]
    return {"stem": {"points": stem, "radius": 0.0075},
            "trusses": [{"peduncle": ped.tolist(), "fruits": [1, 2, 3]}], "fruits": fruits,
            "leaves": [{"rachis": rach.tolist(), "leaflets": leaflets}]}


def _dynamics(**params):
    return build_plant_dynamics([_plant()], [], None, params, np.zeros((0, 3)), np.zeros((0, 4)))


@pytest.mark.parametrize("kind,params", [
    ("truss", {"stem": False, "leaves": False}),
    ("truss", {"stem": False, "leaves": False, "truss_frequency_hz": 3.0, "truss_damping_ratio": 0.02, "timestep": 0.001}),
    ("leaf", {"stem": False, "trusses": False}),
    ("stem", {"trusses": False, "leaves": False, "stem_damping_ratio": 0.3}),
])
def test_displaced_body_rings_down_as_the_closed_form_and_the_state_carries_over(kind, params):
    # a body displaced about each of its hinges in turn, the arm far away: at every capture its
    # angle is the closed-form damped oscillator at that time, i.e. each view starts from where
    # the last one left the plant; the other hinges stay still (principal axes)
    dyn = _dynamics(min_move_seconds=0.05, dwell_seconds=0.05, **params)
    p = dyn.params
    f, zeta = p[f"{kind}_frequency_hz"], p[f"{kind}_damping_ratio"]
    hinges = [j for j in dyn.joints if j["kind"] == kind]
    assert len(hinges) == (2 if kind == "stem" else 3) and len(dyn.joints) == len(hinges)
    for j in hinges:  # k = I w^2, c = 2 zeta w I about the hinge axis
        w = 2 * math.pi * f
        assert j["stiffness"] == pytest.approx(j["inertia"] * w * w) and j["damping"] == pytest.approx(2 * zeta * w * j["inertia"])
    n_views = int(3.0 / 0.1)
    for j in hinges:
        th0 = 0.05
        q0 = np.zeros(dyn.model.nq)
        q0[j["dof"]] = th0
        _, st = motion.simulate_path(dyn, Q_AWAY, [Q_AWAY] * n_views, np.zeros((0, 3)), np.zeros((0, 4)), initial_qpos=q0)
        assert st["contact_steps"] == 0
        t = np.array(st["capture_times"])
        np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-9)
        th = np.array([q[j["dof"]] for q in st["qpos"]])
        expected = free_response(th0, f, zeta, t)
        assert np.max(np.abs(th - expected)) < 0.015 * th0, (j["name"], np.max(np.abs(th - expected)) / th0)
        others = np.array([np.delete(q, j["dof"]) for q in st["qpos"]])
        assert np.max(np.abs(others)) < 1e-3 * th0


def test_free_response_closed_form():
    t = np.linspace(0.0, 5.0, 2001)
    for z in (0.05, 0.3, 1.0, 2.0):
        x = free_response(1.0, 1.5, z, t)
        w = 2 * math.pi * 1.5
        # satisfies x'' + 2 z w x' + w^2 x = 0 from rest at 1
        dx, ddx = np.gradient(x, t), np.gradient(np.gradient(x, t), t)
        assert np.max(np.abs((ddx + 2 * z * w * dx + w * w * x)[5:-5])) < 2e-2 * w * w
        assert x[0] == pytest.approx(1.0) and abs(dx[1]) < 0.05 * w
    # underdamped: peaks one damped period apart, logarithmic decrement 2 pi z / sqrt(1 - z^2)
    x = free_response(1.0, 1.0, 0.1, np.array([0.0, 1.0 / math.sqrt(1 - 0.01)]))
    assert math.log(x[0] / x[1]) == pytest.approx(2 * math.pi * 0.1 / math.sqrt(1 - 0.01))


def test_arm_pushes_a_leaf_in_its_way_and_it_springs_back():
    from minksort.sim.arm import ArmIK
    from minksort.sim.viewpoints import look_at_axis

    dyn = _dynamics(stem=False, trusses=False, dwell_seconds=3.0)
    ik = ArmIK(dyn.arm_model)
    # the camera driven into the leaf (which reaches 28 cm out towards the robot), held there, then
    # pulled back out of reach
    q_out = ik.solve(look_at_axis([0.2, 0.06, 0.57], [0.67, 0.06, 0.57])).q
    r = ik.solve(look_at_axis([0.47, 0.06, 0.57], [0.67, 0.06, 0.57]), q_out)
    assert r.reached
    _, st = motion.simulate_path(dyn, q_out, [r.q, q_out], np.zeros((0, 3)), np.zeros((0, 4)))
    assert st["contact_steps_per_frame"][0] > 0, "the arm did not reach the leaf"
    pushed = np.abs(st["qpos"][0]).max()
    assert pushed > 0.02  # rad, held aside by the arm at the first capture
    assert st["contact_steps_per_frame"][1] < st["contact_steps_per_frame"][0]
    assert np.abs(st["qpos"][1]).max() < 0.05 * pushed  # released: back near rest 3 s later (zeta 0.3, 2 Hz)


def test_moves_proven_contact_free_are_stepped_exactly_as_the_full_simulation():
    from minksort.sim.arm import ArmIK
    from minksort.sim.viewpoints import look_at_axis

    dyn = _dynamics(dwell_seconds=0.3)
    ik = ArmIK(dyn.arm_model)
    q_out = ik.solve(look_at_axis([0.2, 0.06, 0.57], [0.67, 0.06, 0.57])).q
    q_in = ik.solve(look_at_axis([0.47, 0.06, 0.57], [0.67, 0.06, 0.57]), q_out).q
    # far away (plant at rest), into the leaf, back out and waiting while the plant swings
    path = [Q_AWAY, q_out, q_in] + [q_out] * 6
    fast, sf = motion.simulate_path(dyn, Q_AWAY, path, np.zeros((0, 3)), np.zeros((0, 4)), fast=True)
    exact, se = motion.simulate_path(dyn, Q_AWAY, path, np.zeros((0, 3)), np.zeros((0, 4)), fast=False)
    assert se["free_moves"] == 0 and sf["contact_steps"] == se["contact_steps"] > 0
    for a, b in zip(sf["qpos"], se["qpos"]):
        np.testing.assert_array_equal(a, b)
    # moves were skipped while the plant was still swinging (the stem, slow to settle)
    assert sf["free_moves"] >= 3 and min(np.abs(q).max() for q in sf["qpos"][3:]) > 1e-6
    assert not dyn.contact_free(q_out, q_in, 0.0) and dyn.contact_free(Q_AWAY, Q_AWAY, 0.0)


# --------------------------------------------------------------------------- hand-eye drift


def test_hand_eye_drift_is_a_random_walk_whose_sd_grows_as_sqrt_n():
    n, paths, st, sr = 40, 600, 0.001, math.radians(0.1)
    D = np.array([hand_eye_drift(n, st, sr, stream(s, "drift-test")) for s in range(paths)])
    assert D.shape == (paths, n, 4, 4)
    np.testing.assert_array_equal(D[:, 0], np.tile(np.eye(4), (paths, 1, 1)))  # zero at the first viewpoint
    t = D[:, :, :3, 3]
    r = Rotation.from_matrix(D.reshape(-1, 4, 4)[:, :3, :3]).as_rotvec().reshape(paths, n, 3)
    k = np.arange(1, n)
    for x, sigma in ((t, st), (r, sr)):
        sd = x[:, 1:].std(axis=(0, 2))  # over paths and axes
        np.testing.assert_allclose(sd / (sigma * np.sqrt(k)), 1.0, atol=0.1)
        steps = np.diff(x, axis=1).reshape(-1, 3)
        assert abs(np.corrcoef(np.diff(x, axis=1)[:, :-1].ravel(), np.diff(x, axis=1)[:, 1:].ravel())[0, 1]) < 0.05
        assert steps.std() == pytest.approx(sigma, rel=0.05)
        # cov(x_n, x_m) = sigma^2 min(n, m)
        assert np.mean(x[:, 10] * x[:, 30]) == pytest.approx(10 * sigma * sigma, rel=0.2)
    np.testing.assert_array_equal(hand_eye_drift(n, st, sr, stream(3, "a")), hand_eye_drift(n, st, sr, stream(3, "a")))


def test_generator_moves_the_true_camera_by_the_drift_and_reports_the_nominal_pose():
    run_off = PlantRun(resolve_config("tiny"), 0, 0, 160, 120)
    run_on = PlantRun(resolve_config("tiny", {"realism.hand_eye_drift": True}), 0, 0, 160, 120)
    D = run_on.hand_eye_drift()
    assert D.shape == (len(run_on.viewpoints), 4, 4)
    moved = []
    for vp, q in run_on.reached:
        a, b = run_off.apply_view_state(vp["index"], q), run_on.apply_view_state(vp["index"], q)
        np.testing.assert_allclose(b["T_reported"], a["T_reported"], atol=1e-12)
        np.testing.assert_allclose(np.linalg.inv(a["T_true"]) @ b["T_true"], D[vp["index"]], atol=1e-9)
        moved.append(np.linalg.norm(D[vp["index"]][:3, 3]))
    assert moved[0] == 0.0 and max(moved) > 1e-4
    # the robot's calibration: the same walk whatever the plant looks like
    other = PlantRun(resolve_config("tiny", {"realism.hand_eye_drift": True, "plant.leaf_density": 0.3}), 0, 0, 160, 120)
    np.testing.assert_array_equal(other.hand_eye_drift(), D)


# --------------------------------------------------------------------------- the generator


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("motion")
    out = {}
    for name, ov in (("off", {}), ("on", ON), ("on2", ON), ("on_still", dict(ON, **{"realism.sway": False})),
                     ("off_other_params", {"motion.stem_frequency_hz": 3.0, "motion.leaves": False,
                                           "motion.timestep": 0.001, "realism.hand_eye_drift_translation": 0.01})):
        summaries = generate_dataset(base / name, preset="tiny", seed=0, progress=False, overrides=ov)
        out[name] = (base / name / "plant-0000", summaries[0])
    return out


def test_same_seed_same_bytes_with_motion_on(runs):
    a = {k: v for k, v in _files(runs["on"][0]).items() if k != "summary.json"}
    b = {k: v for k, v in _files(runs["on2"][0]).items() if k != "summary.json"}
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k] == b[k], k
    pm = runs["on"][1]["plant_motion"]
    assert pm["frames_with_contact"] >= 1, "the arm never touched the tiny plant"
    assert pm["fruit_displacement_mm_max"] > 0.5
    assert runs["on"][1]["plant_motion"]["physics_seconds"] > 0


def test_knob_off_ignores_the_motion_parameters_byte_for_byte(runs):
    a, b = _files(runs["off"][0]), _files(runs["off_other_params"][0])
    assert sorted(a) == sorted(b)
    for k in a:
        if k in ("summary.json", "sequence.json"):
            continue
        assert a[k] == b[k], k
    sa, sb = json.loads(a["sequence.json"]), json.loads(b["sequence.json"])
    sa["source"].pop("config"), sb["source"].pop("config")
    assert sa == sb
    assert "plant_motion" not in runs["off"][1]


def test_gt_holds_the_true_centres_and_gt_objects_the_rest_positions(runs):
    # no sway: the centres in gt.txt are exactly where the physics left each fruit at the capture
    seq, _ = runs["on_still"]
    r = SequenceReader(seq)
    run = PlantRun(resolve_config("tiny", dict(ON, **{"realism.sway": False})), 0, 0, 160, 120)
    states = run.plant_motion()["states"]
    rows = r.gt_rows()
    mocap = {f["id"]: run.scene.fruit_mocap[k] for k, f in enumerate(run.scene.fruits)}
    rest = {f["id"]: np.asarray(f["centre"]) for f in run.scene.fruits}
    moved = 0.0
    for n, (vp, q) in enumerate(run.reached, start=1):
        for row in rows[rows[:, 0] == n]:
            c = states[vp["index"]][0][mocap[int(row[1])]]
            np.testing.assert_allclose(row[9:12], c, atol=1.5e-6)
            moved = max(moved, float(np.linalg.norm(c - rest[int(row[1])])))
    assert moved > 1e-3  # the centres in gt.txt are not the rest positions
    objects = {o["id"]: o for o in r.gt_objects()["objects"]}
    for f in run.scene.fruits:
        np.testing.assert_allclose(objects[f["id"]]["centre"], f["centre"], atol=1e-6)


def test_state_at_a_view_depends_on_the_views_before_it():
    run = PlantRun(resolve_config("tiny", {"realism.plant_motion": True}), 0, 0, 160, 120)
    pm = run.plant_motion()
    dyn, sc = pm["dynamics"], run.scene
    fm = sc.fruit_mocap
    path = [run.true_joints(vp["index"], q) for vp, q in run.reached]
    disp = [np.abs(pm["states"][vp["index"]][0][fm] - sc.rest_pos[fm]).max() for vp, _ in run.reached]
    k = int(np.argmax(disp[:-1]))
    assert disp[k] > 1e-3, "the plant never moved on the tiny path"
    # the same moves from view k on, but starting with the plant at rest: view k+1 differs
    poses, _ = motion.simulate_path(dyn, path[k], path[k + 1:], sc.rest_pos, sc.rest_quat)
    vp_next = run.reached[k + 1][0]["index"]
    carried = pm["states"][vp_next][0][fm]
    assert np.abs(poses[0][0][fm] - carried).max() > 1e-4
    # and re-simulating the whole path gives the same states (deterministic)
    again, _ = motion.simulate_path(dyn, pm["stats"]["q_start"], path, sc.rest_pos, sc.rest_quat)
    for (vp, _), (pos, quat) in zip(run.reached, again):
        np.testing.assert_array_equal(pos, pm["states"][vp["index"]][0])
        np.testing.assert_array_equal(quat, pm["states"][vp["index"]][1])


def test_resume_resimulates_the_path_and_gives_identical_files(runs, tmp_path, monkeypatch):
    with writer_dies_at_frame(4), pytest.raises(KeyboardInterrupt):
        generate_dataset(tmp_path, preset="tiny", seed=0, progress=False, overrides=ON)
    generate_dataset(tmp_path, preset="tiny", seed=0, resume=True, progress=False, overrides=ON)
    a = {k: v for k, v in _files(runs["on"][0]).items() if k != "summary.json"}
    b = {k: v for k, v in _files(tmp_path / "plant-0000").items() if k != "summary.json"}
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k] == b[k], k


# --------------------------------------------------------------------------- knobs off = the bench as it was


def _apply_view_state_before_motion(self, view_index, q_reported):
    """PlantRun.apply_view_state as it was before the motion sources (commit aa3d2d0~1), verbatim."""
    from minksort.sim.render import camera_pose_opencv, update_kinematics

    sc, rz = self.scene, self.cfg["realism"]
    m, d = sc.model, sc.data
    g_joint = stream(self.seed, "view", view_index, "joints")
    g_sway = stream(self.seed, "view", view_index, "sway")
    g_light = stream(self.seed, "view", view_index, "light")
    q_true = np.array(q_reported, dtype=np.float64)
    if rz["joint_noise"]:
        q_true = q_true + g_joint.normal(0.0, math.radians(rz["joint_noise_deg"]), 6)
    d.qpos[self.ik.qadr] = q_true
    d.mocap_pos[:] = sc.rest_pos
    d.mocap_quat[:] = sc.rest_quat
    if rz["sway"] and len(sc.fruit_mocap):
        ntruss = int(sc.fruit_truss.max()) + 1
        t_off = g_sway.normal(0.0, rz["truss_sway"], (ntruss, 3)) * [1.0, 1.0, 1.0 / 3.0]
        f_off = g_sway.normal(0.0, rz["fruit_sway"], (len(sc.fruit_mocap), 3))
        d.mocap_pos[sc.fruit_mocap] += t_off[sc.fruit_truss] + f_off
    if rz["sway"] and len(sc.leaf_mocap):
        for li in sc.leaf_mocap:
            w = g_sway.normal(0.0, math.radians(rz["leaf_sway_deg"]), 3)
            d.mocap_quat[li] = _turn_quat(w, sc.rest_quat[li])
    s = self.cfg["scene"]
    base_dir = np.asarray(s["sun_dir"], dtype=np.float64)
    base_dir = base_dir / np.linalg.norm(base_dir)
    if rz["lighting"]:
        R = _rotation(g_light, math.radians(rz["light_dir_deg"]) / math.sqrt(3))
        m.light_dir[sc.sun_light] = R @ base_dir
        k = 1.0 + g_light.uniform(-rz["light_intensity"], rz["light_intensity"])
        m.light_diffuse[sc.sun_light] = [s["sun_diffuse"] * k] * 3
        k2 = 1.0 + g_light.uniform(-rz["light_intensity"], rz["light_intensity"])
        m.vis.headlight.ambient[:] = [s["headlight_ambient"] * k2] * 3
    else:
        m.light_dir[sc.sun_light] = base_dir
        m.light_diffuse[sc.sun_light] = [s["sun_diffuse"]] * 3
        m.vis.headlight.ambient[:] = [s["headlight_ambient"]] * 3
    update_kinematics(m, d)
    return {
        "T_true": camera_pose_opencv(m, d, sc.camera_id),
        "T_reported": self.ik.site_pose(q_reported),
        "q_true": q_true,
        "fruit_centres": d.mocap_pos[sc.fruit_mocap].copy(),
    }


def _state(run):
    m, d = run.scene.model, run.scene.data
    return [d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy(), d.xpos.copy(), d.cam_xpos.copy(),
            d.cam_xmat.copy(), m.cam_pos.copy(), m.cam_quat.copy(), m.light_dir.copy(), m.light_diffuse.copy(),
            np.array(m.vis.headlight.ambient)]


@pytest.mark.parametrize("preset", ["tiny", "realistic"])
def test_knobs_off_is_the_view_state_of_before_exactly(preset):
    cfg = resolve_config(preset, {"views.heights": 2, "views.angles": 3, "camera.width": 160, "camera.height": 120})
    cfg["realism"]["plant_motion"] = cfg["realism"]["hand_eye_drift"] = False
    new, old = PlantRun(cfg, 4, 0, 160, 120), PlantRun(cfg, 4, 0, 160, 120)
    # the scene is the static one: no stem or peduncle bodies, one mocap body per fruit and leaf
    assert not any(n.endswith("_stem") or "_truss" in n for n in new.scene.mocap_names)
    assert new.scene.model.nmocap == len(new.scene.fruit_mocap) + len(new.scene.leaf_mocap)
    for vp, q in new.reached + new.reached[:1]:
        a = new.apply_view_state(vp["index"], q)
        b = _apply_view_state_before_motion(old, vp["index"], q)
        for k in b:
            np.testing.assert_array_equal(a[k], b[k])
        for x, y in zip(_state(new), _state(old)):
            np.testing.assert_array_equal(x, y)


def test_knobs_off_never_touch_the_motion_module(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("motion module used with its knobs off")

    for name in ("build_plant_dynamics", "simulate_path", "hand_eye_drift", "approach_poses"):
        monkeypatch.setattr(motion, name, boom)
    generate_dataset(tmp_path, preset="tiny", seed=1, views=(1, 2), progress=False)


# --------------------------------------------------------------------------- configuration


def test_motion_knobs_in_the_presets():
    assert DEFAULTS["realism"]["plant_motion"] is False and DEFAULTS["realism"]["hand_eye_drift"] is False
    assert DEFAULTS["motion"] == MOTION_DEFAULTS
    real = resolve_config("realistic")
    assert real["realism"]["plant_motion"] and real["realism"]["hand_eye_drift"]
    assert 0 < real["realism"]["hand_eye_drift_translation"] * math.sqrt(99) < 0.01  # mm over a 100-view path
    for key, bad in (("motion.timestep", 0.0), ("motion.truss_damping_ratio", -0.1), ("motion.arm_speed", 0.0),
                     ("realism.hand_eye_drift_translation", -1e-3), ("motion.stem", 1)):
        with pytest.raises(ValueError, match=key.split(".")[1]):
            resolve_config("tiny", {key: bad})
