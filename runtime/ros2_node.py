"""A ROS 2 node that drives a robot with an exported policy: a thin rclpy shell.

NOT RUN HERE: rclpy cannot be installed in this project's environment, so this file has only
been linted. All its logic (preprocessing, history, goal frame, staleness, stops) is in
:class:`runtime.StreamController`, which the bag replay and its tests run. Source a ROS 2
install (Humble or newer) with this package on the path, then::

    python -m runtime.ros2_node --ros-args -p policy:=policy.onnx \\
        -p depth_topic:=/camera/depth/image_raw -p camera_info_topic:=/camera/depth/camera_info

Parameters: ``policy`` (path), ``depth_topic``, ``camera_info_topic`` (or ``hfov_deg``),
``odom_topic`` (``/odom``), ``goal_topic`` (``/goal_pose``, a PoseStamped in the odometry
frame), ``cmd_topic`` (``/cmd_vel``), ``rate_hz`` (10), ``velocity_from`` (``command``).

A rig policy (``contract.views`` > 1) reads one depth topic per view, leftmost first:
``-p depth_topics:="['/cam_left/depth/image_raw', '/cam_right/depth/image_raw']"`` and
``camera_info_topics`` likewise (or ``hfov_deg`` for every view's sensor); frame sets are
formed as :class:`runtime.StreamController` says.
"""

from __future__ import annotations

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from runtime import Camera, Model, Policy, StreamController, rosmsg
from runtime.stream import topics_per_view


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("depthswarm_policy")
        p = {k: self.declare_parameter(k, v).value for k, v in (
            ("policy", "policy.onnx"), ("depth_topic", "/camera/depth/image_raw"),
            ("camera_info_topic", "/camera/depth/camera_info"), ("hfov_deg", 0.0),
            ("odom_topic", "/odom"), ("goal_topic", "/goal_pose"), ("cmd_topic", "/cmd_vel"),
            ("rate_hz", 10.0), ("velocity_from", "command"), ("depth_topics", [""]),
            ("camera_info_topics", [""]))}
        self.model, self.hfov = Model(p["policy"]), p["hfov_deg"]
        views = self.model.contract.views
        depth = [t for t in p["depth_topics"] if t] or [p["depth_topic"]]
        info = [t for t in p["camera_info_topics"] if t]
        if not info and len(depth) > 1 and self.hfov <= 0:
            raise SystemExit("depth_topics names several cameras: give camera_info_topics (one "
                             "per view, or one for all) or hfov_deg")
        try:
            depth = topics_per_view(depth, "depth_topics", self.model.contract, p["policy"],
                                    allow_one=False)
            info = topics_per_view(info or [p["camera_info_topic"]], "camera_info_topics",
                                   self.model.contract, p["policy"], allow_one=True)
        except ValueError as e:
            raise SystemExit(str(e)) from None
        self.cameras: list[Camera | None] = [None] * views
        self.ctl = StreamController(self.make_policy, p["velocity_from"], views=views)
        self.pub = self.create_publisher(Twist, p["cmd_topic"], 10)
        for v, (d, i) in enumerate(zip(depth, info, strict=True)):
            self.create_subscription(CameraInfo, i, lambda m, v=v: self.on_info(m, v), 1)
            self.create_subscription(Image, d, lambda m, v=v: self.on_depth(m, v),
                                     qos_profile_sensor_data)
        self.create_subscription(Odometry, p["odom_topic"], self.on_odom, 10)
        self.create_subscription(PoseStamped, p["goal_topic"], self.on_goal, 10)
        self.create_timer(1.0 / p["rate_hz"], self.on_timer)

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_info(self, msg: CameraInfo, view: int) -> None:
        self.cameras[view] = self.cameras[view] or rosmsg.camera_from_info(msg)

    def make_policy(self, frames) -> Policy:
        frames = [frames] if len(self.cameras) == 1 else frames
        cams = [c or Camera.from_fov(f.shape[1], f.shape[0], self.hfov)
                for c, f in zip(self.cameras, frames, strict=True)]
        return Policy(self.model, cams[0] if len(cams) == 1 else cams)

    def on_depth(self, msg: Image, view: int) -> None:
        if self.cameras[view] is None and self.hfov <= 0:
            self.get_logger().warn(f"view {view}: waiting for its CameraInfo (or set hfov_deg)",
                                   throttle_duration_sec=5.0)
            return
        self.ctl.on_depth(rosmsg.image_to_array(msg), rosmsg.stamp_s(msg.header), view)

    def on_odom(self, msg: Odometry) -> None:
        self.ctl.on_odometry(*rosmsg.odometry(msg), rosmsg.stamp_s(msg.header))

    def on_goal(self, msg: PoseStamped) -> None:
        self.ctl.on_goal(*rosmsg.goal_xy(msg))

    def on_timer(self) -> None:
        tick = self.ctl.tick(self.now_s())
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = tick.command.linear, tick.command.angular
        self.pub.publish(cmd)


def main() -> None:
    rclpy.init()
    node = PolicyNode()
    try:
        rclpy.spin(node)
    finally:
        node.pub.publish(Twist())
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
