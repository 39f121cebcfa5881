"""``minksort import rosbag``: a ROS 1 / ROS 2 bag (realsense-ros, the RealSense viewer) ->
dataset format v1 (docs/real-data.md). The module is ``import_`` because ``import`` is a keyword."""

from __future__ import annotations


def _cmd_rosbag(args) -> int:
    from ..io.rosbag import import_rosbag

    s = import_rosbag(
        args.bag, args.out, rgb_topic=args.rgb_topic, depth_topic=args.depth_topic,
        info_topic=args.camera_info_topic, layout=args.layout, world_frame=args.world_frame,
        camera_frame=args.camera_frame, poses=args.poses, sync_tolerance=args.sync_tolerance,
        depth_scale=args.depth_scale, distortion_tolerance=args.distortion_tolerance,
        stationary=args.stationary, stationary_speed=args.stationary_speed,
        stationary_rate=args.stationary_rate, stationary_window=args.stationary_window,
        gt=args.gt, overwrite=args.overwrite, progress=not args.quiet)
    sk = s["skipped"]
    print(f"{s['frames']} frames ({s['colour_images']} colour, {s['depth_images']} depth images; skipped "
          f"{sk['unpaired']} unpaired, {sk['no_pose']} without pose, {sk['moving']} moving) -> {s['dir']}")
    return 0


def register_cli(subparsers) -> None:
    from ..io.rosbag import DEFAULT_SYNC_TOLERANCE, REALSENSE_ROS_TOPICS, REALSENSE_VIEWER

    p = subparsers.add_parser("import", help="import a real recording as a dataset (rosbag)",
                              description="Import real recordings into dataset format v1.")
    sub = p.add_subparsers(dest="source", metavar="SOURCE", required=True)
    r = sub.add_parser(
        "rosbag", help="a ROS 1 .bag (realsense-ros, RealSense viewer) or a ROS 2 bag folder",
        description="Reads colour, depth registered to colour, camera_info and the camera pose "
                    "(tf, or --poses) and writes one sequence folder exactly as the simulator "
                    "does. Distorted camera_info is refused (see --distortion-tolerance).")
    r.add_argument("bag", metavar="BAG", help="ROS 1 .bag file, or ROS 2 bag folder (or its .db3/.mcap)")
    r.add_argument("--out", required=True, metavar="SEQ_DIR")
    r.add_argument("--layout", choices=("realsense-ros", REALSENSE_VIEWER), default="realsense-ros",
                   help="topic naming: realsense-ros (the defaults below) or the RealSense viewer's "
                        "/device_0/sensor_N/... (found in the bag; depth scale from its Depth Units)")
    r.add_argument("--rgb-topic", default=None, help=f"default {REALSENSE_ROS_TOPICS['rgb']}")
    r.add_argument("--depth-topic", default=None,
                   help=f"depth registered to colour; default {REALSENSE_ROS_TOPICS['depth']}")
    r.add_argument("--camera-info-topic", default=None, help=f"default {REALSENSE_ROS_TOPICS['camera_info']}")
    r.add_argument("--world-frame", default=None,
                   help="tf frame of the world (robot base, e.g. base_link); default the tf tree's root")
    r.add_argument("--camera-frame", default=None,
                   help="tf frame of the camera (the optical frame); default the colour images' frame_id")
    r.add_argument("--poses", default=None, metavar="POSES.json",
                   help='camera poses over time instead of tf: {"poses": [{"stamp": s, "T_world_camera": 4x4}]}')
    r.add_argument("--sync-tolerance", type=float, default=DEFAULT_SYNC_TOLERANCE, metavar="S",
                   help=f"max colour-depth stamp difference in seconds (default {DEFAULT_SYNC_TOLERANCE}); "
                        "pairs further apart are skipped and counted")
    r.add_argument("--depth-scale", type=float, default=None, metavar="M",
                   help="metres per unit of 16-bit depth and of the written depth.png (default 0.001)")
    r.add_argument("--distortion-tolerance", type=float, default=0.0, metavar="PX",
                   help="accept a camera_info distortion that moves pixels by at most PX (nothing is "
                        "undistorted; default 0: any distortion is refused)")
    r.add_argument("--stationary", action="store_true",
                   help="only frames where the camera was still (from the pose's change over time)")
    r.add_argument("--stationary-speed", type=float, default=0.005, metavar="M/S")
    r.add_argument("--stationary-rate", type=float, default=0.02, metavar="RAD/S")
    r.add_argument("--stationary-window", type=float, default=0.2, metavar="S",
                   help="time window around each stamp over which the speed is measured")
    r.add_argument("--gt", default=None, metavar="GT.txt",
                   help="MOTChallenge ground truth of the imported frames, copied in as gt.txt")
    r.add_argument("--overwrite", action="store_true", help="replace SEQ_DIR if it exists")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_rosbag)
