"""`minksort import rosbag`: bags written with rosbags' own writers from a simulated sequence
(ROS 1 with realsense-ros topics and tf, ROS 2 with a custom layout, a RealSense-viewer-style
bag) import back to the same dataset; bad bags fail with errors naming bag, topic, message."""

import json
import os

import numpy as np
import pytest

pytest.importorskip("rosbags")

from pathlib import Path  # noqa: E402

from bag_writer import BagWriter  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from minksort.cli import _parser_for  # noqa: E402
from minksort.cli import main as cli_main  # noqa: E402
from minksort.io.dataset import SequenceReader, SequenceWriter  # noqa: E402
from minksort.io.rosbag import PoseTrajectory, import_rosbag, read_stamped_poses  # noqa: E402
from minksort.sim.generate import generate_dataset  # noqa: E402

T0 = 1_700_000_000 * 10**9  # a ROS epoch stamp: beyond float64's exact integers in ns
VIEW_GAP = 2 * 10**9        # the robot moves for 2 s between views and stops at each


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    generate_dataset(out, preset="tiny", plants=1, seed=0, progress=False)
    return out / "plant-0000"


def _T(x):  # translation + rotation -> 4x4
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", x[3:]).as_matrix()
    T[:3, 3] = x[:3]
    return T


# mount: tool0 -> camera_link (static), camera_link -> optical frame (realsense-ros's rotation)
T_TOOL_LINK = _T([0.03, -0.01, 0.05, 0.1, -0.2, 0.05])
T_LINK_OPT = _T([0.0, 0.015, 0.0, -np.pi / 2, 0.0, -np.pi / 2])


def frame_stamp(n):
    return T0 + (n - 1) * VIEW_GAP


def write_realsense_ros_bag(seq_dir, path, *, depth_offset_ns=0, moving_frames=True, tf=True,
                            colour_encoding="rgb8", D=(0.0,) * 5, skip=()):
    """realsense-ros topic names, 16UC1 depth in mm, /tf (base_link -> tool0) + /tf_static
    (tool0 -> camera_link -> camera_color_optical_frame). With ``moving_frames`` an extra
    image pair is recorded half-way between views, while the arm moves."""
    r = SequenceReader(seq_dir)
    b = BagWriter(Path(path))
    opt = "camera_color_optical_frame"
    mount = T_TOOL_LINK @ T_LINK_OPT
    if tf:
        b.tf([("tool0", "camera_link", T_TOOL_LINK), ("camera_link", opt, T_LINK_OPT)], T0 - 10**9, static=True)
    for n in range(1, r.num_frames + 1):
        f = r.frame(n)
        s = frame_stamp(n)
        T_base_tool = f["T_world_camera"] @ np.linalg.inv(mount)
        if tf:  # stopped from 0.4 s before to 0.4 s after the picture
            for dt in (-400_000_000, 0, 400_000_000):
                b.tf([("base_link", "tool0", T_base_tool)], s + dt)
        b.info("/camera/color/camera_info", s, opt, r.intrinsics, D=D)
        if n not in skip:
            rgb = f["rgb"] if colour_encoding == "rgb8" else f["rgb"][:, :, ::-1]
            b.image("/camera/color/image_raw", s, opt, rgb, colour_encoding)
        raw = np.rint(f["depth"].astype(np.float64) / r.depth_scale).astype(np.uint16)
        b.image("/camera/aligned_depth_to_color/image_raw", s + depth_offset_ns, opt, raw, "16UC1")
        if moving_frames and n < r.num_frames:
            m = s + VIEW_GAP // 2
            b.image("/camera/color/image_raw", m, opt, f["rgb"], "rgb8")
            b.image("/camera/aligned_depth_to_color/image_raw", m, opt, raw, "16UC1")
    b.close()
    return path


def assert_same_dataset(orig, imported, depth_exact=True):
    a, b = SequenceReader(orig), SequenceReader(imported)
    assert b.is_complete() and a.num_frames == b.num_frames
    assert a.intrinsics == b.intrinsics and a.depth_scale == b.depth_scale
    for n in range(1, a.num_frames + 1):
        fa, fb = a.frame(n), b.frame(n)
        np.testing.assert_array_equal(fa["rgb"], fb["rgb"])
        if depth_exact:
            np.testing.assert_array_equal(fa["depth"], fb["depth"])
        else:
            assert np.max(np.abs(fa["depth"] - fb["depth"])) <= a.depth_scale / 2 + 1e-7
        np.testing.assert_allclose(fb["T_world_camera"], fa["T_world_camera"], rtol=0, atol=1e-9)
        assert fb["instances"] is None
    assert b.gt_objects() is None


def test_realsense_ros_bag_round_trip_and_same_metrics(sim, tmp_path):
    bag = write_realsense_ros_bag(sim, tmp_path / "rs.bag", depth_offset_ns=1_000_000)
    out = tmp_path / "imported"
    s = import_rosbag(bag, out, world_frame="base_link", stationary=True, gt=sim / "gt.txt")
    # the half-way pairs were taken while the arm moved: dropped by --stationary, counted
    assert s["frames"] == 6 and s["skipped"] == {"unpaired": 0, "no_pose": 0, "moving": 5}
    assert s["camera_frame"] == "camera_color_optical_frame"
    assert_same_dataset(sim, out)
    r = SequenceReader(out)
    assert r.source["stamps_ns"] == [frame_stamp(n) for n in range(1, 7)]
    assert r.source["bag"] == "rs.bag" and r.source["topics"]["rgb"] == "/camera/color/image_raw"
    np.testing.assert_array_equal(r.gt_rows(), SequenceReader(sim).gt_rows())

    # detect (an external detector's COCO masks of the GT), track, eval: identical metrics
    coco = pytest.importorskip("pycocotools")
    assert coco
    ann = tmp_path / "ann.json"
    assert cli_main(["export", "coco", "--dataset", str(sim), "--out", str(ann)]) == 0
    metrics = []
    for d in (sim, out):
        dets, tr, gt = tmp_path / f"{d.name}.npz", tmp_path / f"{d.name}.txt", tmp_path / f"{d.name}-gt.txt"
        assert cli_main(["detect", "--dataset", str(d), "--detector", "coco", "--coco-json", str(ann),
                         "--image-map", str(ann), "--out", str(dets), "--quiet"]) == 0
        assert cli_main(["track", "--dataset", str(d), "--detections", str(dets), "--out", str(tr),
                         "--gt-out", str(gt)]) == 0
        import minksort

        metrics.append(minksort.evaluate(str(gt), str(tr)))
    assert metrics[0]["HOTA"] > 0
    assert metrics[0] == metrics[1]

    # without --stationary the moving pairs come in too, and their poses are interpolated
    out2 = tmp_path / "all"
    s2 = import_rosbag(bag, out2, world_frame="base_link")
    assert s2["frames"] == 11 and s2["skipped"]["moving"] == 0
    r2, r0 = SequenceReader(out2), SequenceReader(sim)
    np.testing.assert_allclose(r2.frame(3)["T_world_camera"], r0.frame(2)["T_world_camera"], atol=1e-9)
    mid = r2.frame(2)["T_world_camera"]
    A, B = r0.frame(1)["T_world_camera"], r0.frame(2)["T_world_camera"]
    assert not np.allclose(mid, A, atol=1e-3) and not np.allclose(mid, B, atol=1e-3)
    # half-way in time between the tool's last sample at view 1 and its first at view 2: the
    # dynamic link (base_link -> tool0) is interpolated, translation linear, rotation SLERP, and
    # the static mount applied after it (not the camera pose interpolated)
    from scipy.spatial.transform import Slerp

    mount = T_TOOL_LINK @ T_LINK_OPT
    tool_a, tool_b = A @ np.linalg.inv(mount), B @ np.linalg.inv(mount)
    tool_mid = np.eye(4)
    tool_mid[:3, :3] = Slerp([0, 1], Rotation.from_matrix([tool_a[:3, :3], tool_b[:3, :3]]))([0.5]).as_matrix()[0]
    tool_mid[:3, 3] = (tool_a[:3, 3] + tool_b[:3, 3]) / 2
    np.testing.assert_allclose(mid, tool_mid @ mount, rtol=0, atol=1e-9)


def test_import_cli_and_lazy_command(sim, tmp_path):
    bag = write_realsense_ros_bag(sim, tmp_path / "rs.bag", moving_frames=False)
    parser = _parser_for(["import", "rosbag", str(bag), "--out", "x"])
    sub = next(a for a in parser._actions if a.dest == "command")
    assert list(sub.choices) == ["import"]  # one module loaded, the keyword-named one
    out = tmp_path / "cli"
    assert cli_main(["import", "rosbag", str(bag), "--out", str(out), "--world-frame", "base_link",
                     "--quiet"]) == 0
    assert_same_dataset(sim, out)
    # a second import into the same folder is refused, --overwrite replaces it
    assert cli_main(["import", "rosbag", str(bag), "--out", str(out), "--quiet"]) == 1
    assert cli_main(["import", "rosbag", str(bag), "--out", str(out), "--overwrite", "--quiet",
                     "--world-frame", "base_link"]) == 0
    assert_same_dataset(sim, out)


def test_ros2_custom_layout_float_depth_compressed_colour(sim, tmp_path):
    from rosbags.rosbag2 import StoragePlugin

    r = SequenceReader(sim)
    for storage in (StoragePlugin.SQLITE3, StoragePlugin.MCAP):
        bag = tmp_path / f"ros2-{storage.name.lower()}"
        b = BagWriter(bag, ros2=True, storage=storage)
        b.tf([("flange", "wrist_cam", T_TOOL_LINK)], T0, static=True)
        for n in range(1, r.num_frames + 1):
            f, s = r.frame(n), frame_stamp(n)
            # the pose samples bracket the stamp but are not at it: interpolated, robot still
            T_w_flange = f["T_world_camera"] @ np.linalg.inv(T_TOOL_LINK)
            b.tf([("world", "flange", T_w_flange)], s - 7_000_000)
            b.tf([("world", "flange", T_w_flange)], s + 3_000_000)
            b.info("/wrist/info", s, "wrist_cam", r.intrinsics)
            b.compressed("/wrist/rgb/compressed", s, "wrist_cam", f["rgb"], "png")
            b.image("/wrist/depth", s + 2_000_000, "wrist_cam", f["depth"].astype(np.float32), "32FC1",
                    bigendian=(n % 2 == 0))
        b.close()
        out = tmp_path / f"imp-{storage.name.lower()}"
        s = import_rosbag(bag, out, rgb_topic="/wrist/rgb/compressed", depth_topic="/wrist/depth",
                          info_topic="/wrist/info", world_frame="world", camera_frame="wrist_cam",
                          sync_tolerance=0.003)
        assert s["frames"] == 6 and s["skipped"]["unpaired"] == 0
        assert_same_dataset(sim, out, depth_exact=False)
    # the storage file stands for its bag folder; a tighter tolerance drops every pair
    db3 = next((tmp_path / "ros2-sqlite3").glob("*.db3"))
    with pytest.raises(ValueError, match=r"no frame left.*'unpaired': 6"):
        import_rosbag(db3, tmp_path / "tight", rgb_topic="/wrist/rgb/compressed", depth_topic="/wrist/depth",
                      info_topic="/wrist/info", world_frame="world", sync_tolerance=0.001)
    assert not (tmp_path / "tight").exists()


def test_realsense_viewer_bag_with_poses_file(sim, tmp_path):
    r = SequenceReader(sim)
    bag = tmp_path / "viewer.bag"
    b = BagWriter(bag)
    F32 = b.ts.types["std_msgs/msg/Float32"]
    b.write("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32", F32(data=0.001), T0)
    poses = []
    for n in range(1, r.num_frames + 1):
        f, s = r.frame(n), frame_stamp(n)
        for dt in (-10**8, 10**8):  # the robot log: stopped around each picture
            poses.append({"stamp_ns": s + dt, "T_world_camera": f["T_world_camera"].tolist()})
        b.info("/device_0/sensor_1/Color_0/info/camera_info", s, "", r.intrinsics)
        b.info("/device_0/sensor_0/Depth_0/info/camera_info", s, "", r.intrinsics)
        b.image("/device_0/sensor_1/Color_0/image/data", s, "", f["rgb"][:, :, ::-1], "bgr8")
        raw = np.rint(f["depth"].astype(np.float64) / r.depth_scale).astype(np.uint16)
        b.image("/device_0/sensor_0/Depth_0/image/data", s, "", raw, "16UC1")
    b.close()
    pj = tmp_path / "poses.json"
    pj.write_text(json.dumps({"poses": poses}))
    out = tmp_path / "viewer"
    s = import_rosbag(bag, out, layout="realsense-viewer", poses=pj, stationary=True)
    assert s["frames"] == 6 and s["depth_scale"] == 0.001
    assert s["topics"]["rgb"] == "/device_0/sensor_1/Color_0/image/data"
    assert_same_dataset(sim, out)
    # a viewer bag of the default layout: its topics are listed in the error
    with pytest.raises(ValueError, match=r"missing topic.*/camera/color/image_raw.*the bag has: "
                                         r".*/device_0/sensor_1/Color_0/image/data"):
        import_rosbag(bag, tmp_path / "x", poses=pj)


def test_depth_not_registered_to_colour_is_refused(sim, tmp_path):
    r = SequenceReader(sim)
    bag = tmp_path / "viewer.bag"
    b = BagWriter(bag)
    f = r.frame(1)
    other = dict(r.intrinsics, fx=r.intrinsics["fx"] * 0.9)
    b.info("/device_0/sensor_1/Color_0/info/camera_info", T0, "", r.intrinsics)
    b.info("/device_0/sensor_0/Depth_0/info/camera_info", T0, "", other)
    b.image("/device_0/sensor_1/Color_0/image/data", T0, "", f["rgb"], "rgb8")
    b.image("/device_0/sensor_0/Depth_0/image/data", T0, "", np.zeros((120, 160), np.uint16), "16UC1")
    b.close()
    pj = tmp_path / "poses.json"
    pj.write_text(json.dumps({"poses": [{"stamp_ns": T0, "T_world_camera": np.eye(4).tolist()}]}))
    with pytest.raises(ValueError, match="not registered to colour"):
        import_rosbag(bag, tmp_path / "x", layout="realsense-viewer", poses=pj)


def test_bad_bags_fail_cleanly(sim, tmp_path):
    good = write_realsense_ros_bag(sim, tmp_path / "good.bag", moving_frames=False)
    data = good.read_bytes()
    cut = tmp_path / "truncated.bag"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(ValueError, match=r"truncated.bag: cannot read the bag"):
        import_rosbag(cut, tmp_path / "o1")
    notf = write_realsense_ros_bag(sim, tmp_path / "notf.bag", moving_frames=False, tf=False)
    with pytest.raises(ValueError, match=r"notf.bag: missing topic\(s\) tf .*the bag has: "
                                         r"/camera/aligned_depth_to_color/image_raw \(sensor_msgs/msg/Image, 6\)"):
        import_rosbag(notf, tmp_path / "o2")
    with pytest.raises(ValueError, match=r"missing topic\(s\) colour /nope"):
        import_rosbag(good, tmp_path / "o3", rgb_topic="/nope")
    yuv = write_realsense_ros_bag(sim, tmp_path / "yuv.bag", moving_frames=False, colour_encoding="yuv422")
    with pytest.raises(ValueError, match=r"yuv.bag: /camera/color/image_raw message 0: unknown colour encoding 'yuv422'"):
        import_rosbag(yuv, tmp_path / "o4")
    with pytest.raises(ValueError, match=r"does not connect 'map' and 'camera_color_optical_frame'"):
        _unconnected(sim, tmp_path)
    with pytest.raises(ValueError, match=r"world frame 'odom' is not in the tf tree"):
        import_rosbag(good, tmp_path / "o6", world_frame="odom")
    dist = write_realsense_ros_bag(sim, tmp_path / "dist.bag", moving_frames=False, D=(0.1, -0.05, 0, 0, 0))
    with pytest.raises(ValueError, match=r"/camera/color/camera_info message 0: distortion model 'plumb_bob'.*"
                                         r"does not undistort"):
        import_rosbag(dist, tmp_path / "o7")
    assert import_rosbag(dist, tmp_path / "o7", distortion_tolerance=50.0)["frames"] == 6
    # colour stamps out of order: message index 3 goes back in time
    r = SequenceReader(sim)
    b = BagWriter(tmp_path / "order.bag")
    b.tf([("base_link", "cam", np.eye(4))], T0, static=True)
    b.info("/camera/color/camera_info", T0, "cam", r.intrinsics)
    for k, n in enumerate([1, 2, 3, 2]):  # received in order, the 4th header stamp goes back
        b.image("/camera/color/image_raw", frame_stamp(n), "cam", r.frame(1)["rgb"], "rgb8",
                received=frame_stamp(k + 1) + 1000)
        b.image("/camera/aligned_depth_to_color/image_raw", frame_stamp(k + 1), "cam",
                np.zeros((120, 160), np.uint16), "16UC1")
    b.close()
    with pytest.raises(ValueError, match=r"order.bag: /camera/color/image_raw message 3: header stamps out of order"):
        import_rosbag(tmp_path / "order.bag", tmp_path / "o8")
    # /tf of another message type: named, not an AttributeError on its first message
    b = BagWriter(tmp_path / "tftype.bag")
    b.write("/tf", "std_msgs/msg/String", b.ts.types["std_msgs/msg/String"](data="x"), T0)
    b.info("/camera/color/camera_info", T0, "cam", r.intrinsics)
    b.image("/camera/color/image_raw", T0, "cam", r.frame(1)["rgb"], "rgb8")
    b.image("/camera/aligned_depth_to_color/image_raw", T0, "cam", np.zeros((120, 160), np.uint16), "16UC1")
    b.close()
    with pytest.raises(ValueError, match=r"tftype.bag: tf topic /tf has type std_msgs/msg/String, expected one of "
                                         r"\['tf2_msgs/msg/TFMessage'"):
        import_rosbag(tmp_path / "tftype.bag", tmp_path / "o9")
    for k in range(1, 10):
        assert not (tmp_path / f"o{k}").exists() or k == 7
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]


def _unconnected(sim, tmp_path):
    r = SequenceReader(sim)
    b = BagWriter(tmp_path / "apart.bag")
    b.tf([("map", "odom", np.eye(4)), ("camera_link", "camera_color_optical_frame", T_LINK_OPT)], T0, static=True)
    f = r.frame(1)
    b.info("/camera/color/camera_info", T0, "camera_color_optical_frame", r.intrinsics)
    b.image("/camera/color/image_raw", T0, "camera_color_optical_frame", f["rgb"], "rgb8")
    b.image("/camera/aligned_depth_to_color/image_raw", T0, "camera_color_optical_frame",
            np.zeros((120, 160), np.uint16), "16UC1")
    b.close()
    import_rosbag(tmp_path / "apart.bag", tmp_path / "o5", world_frame="map")


def test_interrupted_import_leaves_nothing(sim, tmp_path, monkeypatch):
    bag = write_realsense_ros_bag(sim, tmp_path / "rs.bag", moving_frames=False)
    calls = []
    real = SequenceWriter.write_frame

    def flaky(self, n, *a, **k):
        calls.append(n)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, n, *a, **k)

    monkeypatch.setattr(SequenceWriter, "write_frame", flaky)
    with pytest.raises(KeyboardInterrupt):
        import_rosbag(bag, tmp_path / "out", world_frame="base_link")
    assert sorted(os.listdir(tmp_path)) == ["rs.bag"]


def test_trajectory_interpolates_with_slerp_and_never_extrapolates():
    A = _T([0, 0, 0, 0, 0, 0])
    B = _T([1.0, 2.0, -1.0, 0.0, 0.0, 1.2])
    tr = PoseTrajectory.from_matrices([T0, T0 + 10**9], [A, B])
    T, ok = tr.at([T0 - 1, T0, T0 + 250_000_000, T0 + 10**9, T0 + 10**9 + 1])
    assert ok.tolist() == [False, True, True, True, False]
    np.testing.assert_allclose(T[2][:3, 3], [0.25, 0.5, -0.25], atol=1e-12)
    np.testing.assert_allclose(T[2][:3, :3], Rotation.from_euler("z", 0.3).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[1], A, atol=1e-12)
    np.testing.assert_allclose(T[3], B, atol=1e-12)


def test_bad_poses_files_name_file_and_entry(tmp_path):
    p = tmp_path / "poses.json"
    with pytest.raises(OSError, match=r"poses.json: file missing"):
        read_stamped_poses(p)
    eye = np.eye(4).tolist()
    for text, message in (("{", r"invalid JSON"),
                          (json.dumps({"poses": []}), r"expected \{\"poses\""),
                          (json.dumps({"poses": [{"stamp": 1.0}]}), r"poses\[0\]: needs T_world_camera"),
                          (json.dumps({"poses": [{"stamp_ns": 1.5, "T_world_camera": eye}]}),
                           r"poses\[0\]: stamp_ns must be an integer"),
                          (json.dumps({"poses": [{"stamp": 2.0, "T_world_camera": eye},
                                                 {"stamp": 1.0, "T_world_camera": eye}]}),
                           r"poses\[1\]: stamps out of order"),
                          (json.dumps({"poses": [{"stamp": 2.0, "T_world_camera": [[1, 0], [0, 1]]}]}),
                           r"poses\[0\]: T_world_camera")):
        p.write_text(text)
        with pytest.raises(ValueError, match=r"poses.json: " + message):
            read_stamped_poses(p)
    p.write_text(json.dumps({"poses": [{"stamp": 1.5, "T_world_camera": eye}]}))
    assert read_stamped_poses(p).range == (1_500_000_000, 1_500_000_000)


def test_missing_extra_is_named(sim, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # as if not installed
    with pytest.raises(ValueError, match=r"pip install 'minksort\[rosbag\]'"):
        import_rosbag(sim / "sequence.json", tmp_path / "o")
    monkeypatch.setitem(sys.modules, "pycocotools", None)
    from minksort.io.coco import export_coco

    with pytest.raises(ValueError, match=r"pip install 'minksort\[coco\]'"):
        export_coco([sim], str(tmp_path / "a.json"))
