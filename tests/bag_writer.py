"""Bags written with rosbags' own writers and typestores (ROS 1 or ROS 2), for the importer's
tests (tests/test_rosbag_import.py) and its fuzzing (tests/test_fuzz_readers.py)."""

import io

import numpy as np
from PIL import Image
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation


class BagWriter:
    """Writes one bag with rosbags' writer and typestore (ROS 1 or ROS 2)."""

    def __init__(self, path, ros2=False, storage=None, compression=None):
        """``path`` None: nothing is written, :meth:`write` records ``[topic, msgtype, msg,
        stamp]`` in ``self.recorded`` (for :meth:`replay` into a real bag after edits).
        ``compression``: ``"bz2"`` or ``"lz4"`` chunks (ROS 1)."""
        from rosbags.rosbag1 import Writer as W1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as W2

        self.ros2 = ros2
        self.ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
        if not ros2:  # rosbags' noetic store lacks tf2_msgs: registered from its definition
            from rosbags.typesys import get_types_from_msg

            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        self.recorded = [] if path is None else None
        self.conns = {}
        if path is None:
            return
        self.w = (W2(path, version=9, storage_plugin=storage or StoragePlugin.SQLITE3) if ros2 else W1(path))
        if compression:
            self.w.set_compression(W1.CompressionFormat[compression.upper()])
        self.w.open()

    def _header(self, stamp, frame):
        Time = self.ts.types["builtin_interfaces/msg/Time"]
        Header = self.ts.types["std_msgs/msg/Header"]
        t = Time(sec=int(stamp // 10**9), nanosec=int(stamp % 10**9))
        return Header(stamp=t, frame_id=frame) if self.ros2 else Header(seq=0, stamp=t, frame_id=frame)

    def serialize(self, msg, msgtype):
        return (self.ts.serialize_cdr if self.ros2 else self.ts.serialize_ros1)(msg, msgtype)

    def write(self, topic, msgtype, msg, stamp):
        if self.recorded is not None:
            self.recorded.append([topic, msgtype, msg, int(stamp)])
            return
        self.write_raw(topic, msgtype, self.serialize(msg, msgtype), stamp)

    def write_raw(self, topic, msgtype, data, stamp):
        """One already serialised message (``data`` bytes) on ``topic`` declared as ``msgtype``."""
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        self.w.write(self.conns[topic], int(stamp), data)

    def replay(self, recorded):
        """Write ``[topic, msgtype, msg or bytes, stamp]`` entries in order (a topic keeps the
        type of its first entry)."""
        for topic, msgtype, msg, stamp in recorded:
            data = msg if isinstance(msg, (bytes, bytearray)) else self.serialize(msg, msgtype)
            self.write_raw(topic, msgtype, bytes(data), stamp)

    def image(self, topic, stamp, frame, arr, encoding, bigendian=False, received=None):
        Image_ = self.ts.types["sensor_msgs/msg/Image"]
        a = np.ascontiguousarray(arr)
        if bigendian:
            a = a.astype(a.dtype.newbyteorder(">"))
        h, w = a.shape[:2]
        data = a.view(np.uint8).reshape(-1)
        msg = Image_(header=self._header(stamp, frame), height=h, width=w, encoding=encoding,
                     is_bigendian=int(bigendian), step=data.size // h, data=data)
        self.write(topic, "sensor_msgs/msg/Image", msg, stamp if received is None else received)

    def compressed(self, topic, stamp, frame, rgb, fmt="png"):
        C = self.ts.types["sensor_msgs/msg/CompressedImage"]
        buf = io.BytesIO()
        Image.fromarray(rgb).save(buf, format=fmt.upper())
        msg = C(header=self._header(stamp, frame), format=fmt, data=np.frombuffer(buf.getvalue(), np.uint8))
        self.write(topic, "sensor_msgs/msg/CompressedImage", msg, stamp)

    def info(self, topic, stamp, frame, intr, D=(0.0,) * 5, model="plumb_bob"):
        CI = self.ts.types["sensor_msgs/msg/CameraInfo"]
        ROI = self.ts.types["sensor_msgs/msg/RegionOfInterest"]
        K = np.array([intr["fx"], 0, intr["cx"], 0, intr["fy"], intr["cy"], 0, 0, 1], np.float64)
        P = np.array([intr["fx"], 0, intr["cx"], 0, 0, intr["fy"], intr["cy"], 0, 0, 0, 1, 0], np.float64)
        kw = dict(header=self._header(stamp, frame), height=intr["height"], width=intr["width"],
                  distortion_model=model, binning_x=0, binning_y=0,
                  roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        keys = ("d", "k", "r", "p") if self.ros2 else ("D", "K", "R", "P")
        vals = (np.asarray(D, np.float64), K, np.eye(3).ravel(), P)
        self.write(topic, "sensor_msgs/msg/CameraInfo", CI(**kw, **dict(zip(keys, vals))), stamp)

    def tf(self, links, stamp, static=False):
        TS = self.ts.types["geometry_msgs/msg/TransformStamped"]
        Tr = self.ts.types["geometry_msgs/msg/Transform"]
        V = self.ts.types["geometry_msgs/msg/Vector3"]
        Q = self.ts.types["geometry_msgs/msg/Quaternion"]
        TFM = self.ts.types["tf2_msgs/msg/TFMessage"]
        out = []
        for parent, child, T in links:
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            out.append(TS(header=self._header(stamp, parent), child_frame_id=child,
                          transform=Tr(translation=V(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                       rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))))
        self.write("/tf_static" if static else "/tf", "tf2_msgs/msg/TFMessage", TFM(transforms=out), stamp)

    def close(self):
        self.w.close()
