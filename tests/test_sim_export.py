"""``sim export-mesh`` (GLB via trimesh) and ``sim export-scene`` (MJCF via MjSpec) on the tiny
preset: the files load back (trimesh, mujoco.MjModel.from_xml_path) with the plant's fruits,
the scene's bodies and camera, and the exported MJCF renders what the bench renders."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

import minksort.sim.export as export_mod  # noqa: E402
from minksort.cli import main as cli_main  # noqa: E402
from minksort.sim.export import export_mesh, export_scene, plant_run  # noqa: E402
from minksort.sim.scene import GROUP_FRUIT  # noqa: E402


@pytest.fixture(scope="module")
def tiny_run():
    return plant_run("tiny", seed=0)


def files_of(d):
    return {os.path.relpath(os.path.join(r, n), d): open(os.path.join(r, n), "rb").read()
            for r, _, names in os.walk(d) for n in names}


def test_glb_has_the_plants_fruits(tiny_run, tmp_path):
    out = tmp_path / "plant.glb"
    assert cli_main(["sim", "export-mesh", "--preset", "tiny", "--seed", "0", "--out", str(out)]) == 0
    scene = trimesh.load(str(out))
    names = set(scene.geometry)
    fruits = {f["id"]: f for f in tiny_run.plants[0]["fruits"]}
    assert {n for n in names if n.startswith("fruit") and not n.endswith("_calyx")} == {f"fruit{i}" for i in fruits}
    assert any(n.startswith("p0_leaf") for n in names) and "p0_stem" in names
    assert not any(n.startswith("arm/") for n in names)
    for i, f in fruits.items():  # each fruit mesh sits at its fruit's centre, at its size
        g = scene.geometry[f"fruit{i}"]
        T = scene.graph.get(f"fruit{i}")[0]
        v = trimesh.transform_points(g.vertices, T)
        assert np.linalg.norm(v.mean(axis=0) - np.asarray(f["centre"])) < 0.3 * f["radius"]
        assert abs(np.linalg.norm(v - np.asarray(f["centre"]), axis=1).max() - f["radius"]) < 0.4 * f["radius"]
    # fruit colours come from their skin textures: ripe ones are red, not the default grey
    rgba = [scene.geometry[f"fruit{i}"].visual.material.baseColorFactor for i in fruits]
    assert all(c[0] > c[2] for c in rgba)


def test_glb_with_the_arm_and_same_bytes(tmp_path):
    a, b, c = tmp_path / "a.glb", tmp_path / "b.glb", tmp_path / "c.glb"
    info = export_mesh(str(a), "tiny", seed=0, arm_view=0)
    export_mesh(str(b), "tiny", seed=0, arm_view=0)
    export_mesh(str(c), "tiny", seed=1)
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    names = set(trimesh.load(str(a)).geometry)
    assert sum(n.startswith("arm/") for n in names) >= 6 and info["fruits"] > 0
    with pytest.raises(ValueError, match="not a reachable viewpoint"):
        export_mesh(str(tmp_path / "d.glb"), "tiny", seed=0, arm_view=999)
    with pytest.raises(ValueError, match=r"\.glb"):
        export_mesh(str(tmp_path / "d.obj"), "tiny", seed=0)
    assert not (tmp_path / "d.glb").exists()


def _render(model, data, w=160, h=120):
    with mujoco.Renderer(model, h, w) as r:
        r.update_scene(data, camera="wrist")
        return r.render()


def test_mjcf_loads_back_and_renders_the_same(tiny_run, tmp_path):
    out = tmp_path / "scene"
    assert cli_main(["sim", "export-scene", "--preset", "tiny", "--seed", "0", "--out", str(out)]) == 0
    assert (out / "scene.xml").exists() and any(p.endswith(".obj") for p in os.listdir(out / "assets"))
    m = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    m0 = tiny_run.scene.model
    assert (m.nbody, m.ngeom, m.nmesh, m.ntex, m.ncam) == (m0.nbody, m0.ngeom, m0.nmesh, m0.ntex, m0.ncam)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "wrist") >= 0
    body_names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)}
    assert {"link1", "flange"} | {f"fruit{f['id']}" for f in tiny_run.scene.fruits} <= body_names
    fruit_geoms = [g for g in range(m.ngeom) if m.geom_group[g] == GROUP_FRUIT]
    assert len(fruit_geoms) == len(tiny_run.scene.fruits) == len(tiny_run.plants[0]["fruits"])
    # meshes and textures come back (MjSpec writes 6 significant digits)
    assert m.nmeshvert == m0.nmeshvert and np.abs(m.mesh_vert - m0.mesh_vert).max() < 1e-6
    np.testing.assert_array_equal(m.mesh_texcoord, m0.mesh_texcoord)
    np.testing.assert_array_equal(m.tex_data, m0.tex_data)
    np.testing.assert_allclose(m.body_mass, m0.body_mass)
    # a keyframe per reachable viewpoint: the arm where the generator put it
    assert m.nkey == len(tiny_run.reached)
    d, d0 = mujoco.MjData(m), mujoco.MjData(m0)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d0.qpos[tiny_run.ik.qadr] = tiny_run.reached[0][1]
    d0.mocap_pos[:], d0.mocap_quat[:] = tiny_run.scene.rest_pos, tiny_run.scene.rest_quat
    mujoco.mj_forward(m, d)
    mujoco.mj_forward(m0, d0)
    np.testing.assert_allclose(d.cam_xpos, d0.cam_xpos, atol=1e-5)
    a, b = _render(m0, d0).astype(int), _render(m, d).astype(int)
    assert a.std() > 5  # the view shows something
    assert np.mean(np.abs(a - b) > 8) < 0.002, np.abs(a - b).max()


def test_mjcf_same_bytes_and_refuses_foreign_folders(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    export_scene(str(a), "tiny", seed=0)
    export_scene(str(b), "tiny", seed=0)
    assert files_of(a) == files_of(b)
    export_scene(str(a), "tiny", seed=0)  # an earlier export is replaced
    assert files_of(a) == files_of(b)
    # a replacement interrupted half-way leaves no scene.xml over the new assets, and a finished
    # one holds no file of the earlier export
    (a / "assets" / "left-over.obj").write_text("o earlier\n")
    real = export_mod.atomic_write_text

    def dies_after_some(path, text, *args, **kw):
        if len(os.listdir(a / "assets")) >= 5:
            raise KeyboardInterrupt
        return real(path, text, *args, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(export_mod, "atomic_write_text", dies_after_some)
        with pytest.raises(KeyboardInterrupt):
            export_scene(str(a), "tiny", seed=1)
    assert not (a / "scene.xml").exists()
    export_scene(str(a), "tiny", seed=0)
    assert files_of(a) == files_of(b)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="holds no scene.xml"):
        export_scene(str(foreign), "tiny", seed=0)
    assert os.listdir(foreign) == ["notes.txt"]
