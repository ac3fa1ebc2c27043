"""A ROS 2 node that drives a robot with an exported policy: a thin rclpy shell.

NOT RUN HERE: rclpy cannot be installed in this project's environment, so this file has only
been linted. All its logic (preprocessing, history, goal frame, staleness, stops, fault
handling, the tick period, waypoints) is in :class:`runtime.StreamController` and
:class:`runtime.bridge.MessageBridge`, which the bag replay and its tests run. Source a ROS 2
install (Humble or newer) with this package on the path, then::

    python -m runtime.ros2_node --ros-args -p policy:=policy.onnx \\
        -p depth_topic:=/camera/depth/image_raw -p camera_info_topic:=/camera/depth/camera_info

Parameters: ``policy`` (path), ``depth_topic``, ``camera_info_topic`` (or ``hfov_deg``),
``odom_topic`` (``/odom``), ``goal_topic`` (``/goal_pose``, a PoseStamped in the odometry
frame), ``path_topic`` (a ``nav_msgs/Path`` in the odometry frame: required for a waypoint
policy, ``control.goal_input = "waypoint"``, refused for a goal policy), ``cmd_topic``
(``/cmd_vel``), ``rate_hz`` (0: the contract's ``1 / dt_s``; another rate is refused),
``velocity_from`` (``command``), ``future_tolerance_s`` (0.05: how far a header stamp may lie
after the node's clock before the message is a ``future_stamp`` fault; below 0.5 s, the
policy's ``stale_after_s``).

One clock: header stamps and the timer's ``now`` are both the node's clock (``use_sim_time``
for a bag or a simulator); a message it refuses is counted, logged at most once per 5 s per
kind of fault and input, and stops the robot while that input is bad (the README's "On a
robot" table).

A rig policy (``contract.views`` > 1) reads one depth topic per view, leftmost first:
``-p depth_topics:="['/cam_left/depth/image_raw', '/cam_right/depth/image_raw']"`` and
``camera_info_topics`` likewise (or ``hfov_deg`` for every view's sensor); frame sets are
formed as :class:`runtime.StreamController` says.
"""

from __future__ import annotations

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from runtime import FUTURE_TOLERANCE_S, Camera, Model, Policy, StreamController
from runtime.bridge import MessageBridge, plan_node


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("depthswarm_policy")
        p = {k: self.declare_parameter(k, v).value for k, v in (
            ("policy", "policy.onnx"), ("depth_topic", "/camera/depth/image_raw"),
            ("camera_info_topic", "/camera/depth/camera_info"), ("hfov_deg", 0.0),
            ("odom_topic", "/odom"), ("goal_topic", "/goal_pose"), ("path_topic", ""),
            ("cmd_topic", "/cmd_vel"), ("rate_hz", 0.0), ("velocity_from", "command"),
            ("depth_topics", [""]), ("camera_info_topics", [""]),
            ("future_tolerance_s", FUTURE_TOLERANCE_S))}
        self.model, self.hfov = Model(p["policy"]), p["hfov_deg"]
        self.tolerance_s = p["future_tolerance_s"]
        try:
            plan = plan_node(self.model.contract, p["policy"], depth_topic=p["depth_topic"],
                             depth_topics=p["depth_topics"],
                             camera_info_topic=p["camera_info_topic"],
                             camera_info_topics=p["camera_info_topics"], hfov_deg=self.hfov,
                             rate_hz=p["rate_hz"], path_topic=p["path_topic"])
        except ValueError as e:
            raise SystemExit(str(e)) from None
        try:  # one tolerance: the controller's until the policy is made, then the policy's
            ctl = StreamController(self.make_policy, p["velocity_from"],
                                   views=self.model.contract.views,
                                   future_tolerance_s=self.tolerance_s)
        except ValueError as e:
            raise SystemExit(str(e)) from None
        log = self.get_logger()
        self.bridge = MessageBridge(
            ctl, self.model.contract, wait_for_camera_info=self.hfov <= 0,
            log=lambda level, text: (log.error if level == "error" else log.warn)(text))
        self.pub = self.create_publisher(Twist, p["cmd_topic"], 10)
        b = self.bridge
        for v, (d, i) in enumerate(zip(plan.depth_topics, plan.camera_info_topics,
                                       strict=True)):
            self.create_subscription(CameraInfo, i,
                                     lambda m, v=v: b.on_camera_info(m, v, self.now_s()), 1)
            self.create_subscription(Image, d, lambda m, v=v: b.on_image(m, v, self.now_s()),
                                     qos_profile_sensor_data)
        self.create_subscription(Odometry, p["odom_topic"],
                                 lambda m: b.on_odometry(m, self.now_s()), 10)
        self.create_subscription(PoseStamped, p["goal_topic"],
                                 lambda m: b.on_goal(m, self.now_s()), 10)
        if plan.path_topic:
            self.create_subscription(Path, plan.path_topic,
                                     lambda m: b.on_path(m, self.now_s()), 10)
        self.create_timer(plan.period_s, self.on_timer)

    def now_s(self) -> float:
        """The node's clock: the clock of the header stamps (ROS time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def make_policy(self, frames) -> Policy:
        frames = [frames] if self.model.contract.views == 1 else frames
        cams = [c or Camera.from_fov(f.shape[1], f.shape[0], self.hfov)
                for c, f in zip(self.bridge.cameras, frames, strict=True)]
        return Policy(self.model, cams[0] if len(cams) == 1 else cams,
                      future_tolerance_s=self.tolerance_s)

    def on_timer(self) -> None:
        tick = self.bridge.tick(self.now_s())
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
