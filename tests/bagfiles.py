"""rosbag2 files of a simulated robot's run, written with rosbags, for the bag replay tests."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import envsim

T0_NS = 1_700_000_000_000_000_000  # bag times: a realistic epoch, so float seconds are tested


FAULTS = ("jump", "encoding", "size", "nan_odometry", "no_frame", "no_odometry")


def write_bag(path: Path, track: dict, gap_s: float = 1.0, views: int = 1,
              view_hfov_deg: float = 60.0, live_in_gap: tuple[int, ...] = (),
              faults: dict[int, str] | None = None, jump_s: float = 1000.0,
              path_xy: list[tuple[float, float]] | None = None) -> None:
    """A robot's episode (``track``: its newest frame, pose, goal and velocity per step) as a
    rosbag2: 16UC1 and 32FC1 depth, CameraInfo, odometry, a goal; then ``gap_s`` of odometry
    without frames (a camera that died; the views in ``live_in_gap`` go on repeating their
    last frame). One camera: ``/camera/depth/{image_raw,image_m,camera_info}``; a rig of
    ``views``: each frame split into its views' columns on ``/camera<v>/depth/...``.

    ``faults`` maps a step to what goes wrong there (:data:`FAULTS`): its frames stamped
    ``jump_s`` ahead of their log time, written as ``rgb8``, at half the width, its odometry
    NaN, or its frames or odometry left out. ``path_xy`` adds a ``nav_msgs/Path`` on ``/path``
    at the start (the points, in the odometry frame)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Image, Info = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CameraInfo"]
    Odom, PoseStamped = T["nav_msgs/msg/Odometry"], T["geometry_msgs/msg/PoseStamped"]
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Pose, PoseCov = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
    V3, Tw = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"]
    TwCov, ROI = T["geometry_msgs/msg/TwistWithCovariance"], T["sensor_msgs/msg/RegionOfInterest"]

    def header(t_ns: int, frame: str):
        return Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)

    frames = np.asarray(track["frame_mm"])
    h, w = frames.shape[1], frames.shape[2] // views
    fx = (w / 2.0) / math.tan(math.radians(view_hfov_deg) / 2.0)
    names = ["/camera/depth"] if views == 1 else [f"/camera{v}/depth" for v in range(views)]
    with Writer(path, version=9) as wr:
        c16 = [wr.add_connection(f"{n}/image_raw", Image.__msgtype__, typestore=ts)
               for n in names]
        c32 = [wr.add_connection(f"{n}/image_m", Image.__msgtype__, typestore=ts)
               for n in names]
        ci = [wr.add_connection(f"{n}/camera_info", Info.__msgtype__, typestore=ts)
              for n in names]
        co = wr.add_connection("/odom", Odom.__msgtype__, typestore=ts)
        cg = wr.add_connection("/goal_pose", PoseStamped.__msgtype__, typestore=ts)
        faults = faults or {}
        assert set(faults.values()) <= set(FAULTS), faults

        def put(conn, t_ns, msg):
            wr.write(conn, t_ns, ts.serialize_cdr(msg, msg.__msgtype__))

        gx, gy = track["goal"][0]
        put(cg, T0_NS, PoseStamped(header=header(T0_NS, "odom"), pose=Pose(
            position=P(x=gx, y=gy, z=0.0), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0))))
        if path_xy is not None:
            Path_ = T["nav_msgs/msg/Path"]
            cp = wr.add_connection("/path", Path_.__msgtype__, typestore=ts)
            put(cp, T0_NS, Path_(header=header(T0_NS, "odom"), poses=[
                PoseStamped(header=header(T0_NS, "odom"), pose=Pose(
                    position=P(x=float(x), y=float(y), z=0.0),
                    orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0))) for x, y in path_xy]))
        for v in range(views):
            put(ci[v], T0_NS, Info(
                header=header(T0_NS, f"camera{v}"), height=h, width=w,
                distortion_model="plumb_bob", d=np.zeros(5),
                k=np.array([fx, 0, (w - 1) / 2, 0, fx, (h - 1) / 2, 0, 0, 1.0]),
                r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
                roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)))
        n = len(frames)
        steps = n + round(gap_s * 10)
        for k in range(steps):
            t = T0_NS + k * 100_000_000
            fault = faults.get(k)
            stamp = t + round(jump_s * 1e9) if fault == "jump" else t
            for v in range(views):
                if k >= n and v not in live_in_gap or fault == "no_frame":
                    continue
                f = frames[min(k, n - 1)][:, v * w:(v + 1) * w]
                if fault == "size":
                    f = np.ascontiguousarray(f[:, ::2])
                fw = f.shape[1]
                enc16, enc32 = ("rgb8", "rgb8") if fault == "encoding" else ("16UC1", "32FC1")
                put(c16[v], t, Image(header=header(stamp, f"camera{v}"), height=h, width=fw,
                                     encoding=enc16, is_bigendian=0, step=2 * fw,
                                     data=f.astype("<u2").view(np.uint8).ravel()))
                m = envsim.depth_mm_to_m(f)
                put(c32[v], t, Image(header=header(stamp, f"camera{v}"), height=h, width=fw,
                                     encoding=enc32, is_bigendian=0, step=4 * fw,
                                     data=m.astype("<f4").view(np.uint8).ravel()))
            if fault == "no_odometry":
                continue
            x, y, yaw = track["pose"][min(k, n - 1)]
            if fault == "nan_odometry":
                x = float("nan")
            vel = track["velocity"][min(k, n - 1)]
            put(co, t, Odom(header=header(t, "odom"), child_frame_id="base_link",
                            pose=PoseCov(pose=Pose(position=P(x=x, y=y, z=0.0), orientation=Q(
                                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
                                covariance=np.zeros(36)),
                            twist=TwCov(twist=Tw(linear=V3(x=float(vel[0]), y=0.0, z=0.0),
                                                 angular=V3(x=0.0, y=0.0, z=float(vel[1]))),
                                        covariance=np.zeros(36))))
