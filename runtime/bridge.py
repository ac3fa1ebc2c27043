"""ROS 2 messages into a :class:`runtime.StreamController`: the node's logic without rclpy.

The ROS 2 node (``runtime/ros2_node.py``) and the bag replay (``runtime/replay.py``) hand every
message to one :class:`MessageBridge`, so what the replay tests is what the node runs:

- the tick period is the contract's ``control.dt_s`` (:func:`tick_period_s` refuses another
  rate for the node);
- a policy trained on waypoints (``control.goal_input = "waypoint"``) takes a planner's path
  (``nav_msgs/Path``, in the odometry frame) and is fed its next waypoint; without a path
  source it is refused, and a goal policy refuses one (:func:`check_goal_source`);
- a message it cannot take (an image encoding or a frame size it does not take, a
  non-finite or future stamp, NaN odometry, a bad ``CameraInfo``) is counted, logged at a
  bounded rate (one line per kind of fault and input, e.g. ``bad_depth`` of ``depth``, every
  ``log_every_s`` of the clock it is given, with the count of those left out) and stops the
  robot while that input stays bad (a view whose ``CameraInfo`` is bad until a good one
  comes); nothing propagates out of a callback.

Every ``now_s`` is the tick clock (the node's ``get_clock()``, the bag's time), the clock of
the header stamps. A zero (unset) header stamp is read as the receive time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from runtime import rosmsg
from runtime.contract import Contract
from runtime.preprocess import Camera, FrameError
from runtime.stream import FAULT_STATUSES, InputError, StreamController, Tick, topics_per_view

LOG_EVERY_S = 5.0


def tick_period_s(contract: Contract, rate_hz: float | None, flag: str = "rate_hz") -> float:
    """The policy's control period, ``contract.dt_s``; ``rate_hz`` (None or 0: unset) must
    agree with it."""
    dt = contract.dt_s
    if rate_hz is None or (not isinstance(rate_hz, bool) and rate_hz == 0):
        return dt
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float) \
            or not abs(rate_hz * dt - 1.0) <= 1e-6:
        raise ValueError(f"{flag}={rate_hz!r}; the policy acts every control.dt_s={dt:g} s "
                         f"({1.0 / dt:g} Hz), as it trained: leave {flag} unset (0) or give "
                         f"{1.0 / dt:g}")
    return dt


def check_goal_source(contract: Contract, path_topic: str | None, policy: str,
                      flag: str = "path_topic") -> None:
    """Refuse a waypoint policy without a path source, and a path for a goal policy."""
    if contract.goal_input == "waypoint" and not path_topic:
        raise ValueError(
            f"{policy!r} was trained on waypoints (contract control.goal_input='waypoint'): it "
            f"must be fed a planner's next waypoint round the walls and obstacles, not the "
            f"goal; give {flag} (a nav_msgs/Path in the odometry frame, its last pose the "
            "goal), or use a policy trained with goal_input='goal'")
    if contract.goal_input == "goal" and path_topic:
        raise ValueError(f"{policy!r} takes the goal itself (contract control.goal_input="
                         f"'goal'); {flag}={path_topic!r} is for waypoint policies: leave it "
                         "unset")


class MessageBridge:
    """Message callbacks and the timer of one robot's node around ``ctl``.

    Args:
        ctl: the robot's controller.
        contract: the policy's contract (tick period, views, goal input).
        log: ``log(level, text)`` with level ``"warn"`` or ``"error"``; None: silent.
        log_every_s: at most one line per fault kind and input in this many seconds of
            ``now_s``.
        wait_for_camera_info: drop a view's frames until its ``CameraInfo`` came (the node
            without ``hfov_deg``); the replay reads the camera ahead and sets ``cameras``.
    """

    def __init__(self, ctl: StreamController, contract: Contract, *,
                 log: Callable[[str, str], None] | None = None,
                 log_every_s: float = LOG_EVERY_S, wait_for_camera_info: bool = False):
        if not log_every_s >= 0:
            raise ValueError(f"log_every_s={log_every_s!r}; must be >= 0 s")
        self.ctl, self.contract = ctl, contract
        self.period_s = contract.dt_s
        self.cameras: list[Camera | None] = [None] * contract.views
        self.wait_for_camera_info = wait_for_camera_info
        self._log_fn = log
        self.log_every_s = float(log_every_s)
        # line kind -> (last line's time, left out); a few fixed kinds and one per fault kind
        # and input, so it stays small whatever the messages say
        self._logged: dict[str, tuple[float, int]] = {}
        self._odom_frame: str | None = None

    def log(self, kind: str, text: str, now_s: float, level: str = "warn") -> bool:
        """One line for ``kind`` unless one was written less than ``log_every_s`` ago (then
        it is counted, and the next line says how many were left out). Returns whether it
        was written."""
        last = self._logged.get(kind)
        if last is not None and now_s - last[0] < self.log_every_s and now_s >= last[0]:
            self._logged[kind] = (last[0], last[1] + 1)
            return False
        left = last[1] if last is not None else 0
        if self._log_fn is not None:
            more = f" ({left} more since the last such line)" if left else ""
            self._log_fn(level, f"{text}{more}")
        self._logged[kind] = (now_s, 0)
        return True

    def _refused(self, e: InputError, now_s: float) -> None:
        total = self.ctl.faults.get(e.kind, 0)
        self.log(f"{e.kind}: {e.input}",
                 f"refused ({e.kind} #{total}, robot stopped while it lasts): {e}", now_s)

    def _report(self, input: str, kind: str, e: Exception, now_s: float) -> None:
        self.ctl.report(input, kind, e)
        self._refused(InputError(kind, f"{input}: {e}", input), now_s)

    def _stamp(self, header, now_s: float) -> float:
        return rosmsg.stamp_s(header) or now_s

    def on_camera_info(self, msg, view: int, now_s: float) -> Camera | None:
        """A ``sensor_msgs/CameraInfo`` of ``view``: its camera, kept from the first good
        one; a bad one before it is counted, logged and stops the robot until a good one
        comes (later ones are not read)."""
        if self.cameras[view] is not None:
            return self.cameras[view]
        input = f"camera_info{view}"
        try:
            self.cameras[view] = rosmsg.camera_from_info(msg)
        except (FrameError, ValueError, TypeError) as e:
            self._report(input, "bad_camera_info", e, now_s)
        else:
            self.ctl.accepted(input)
        return self.cameras[view]

    def on_image(self, msg, view: int, now_s: float) -> None:
        """A ``sensor_msgs/Image`` of ``view`` received at ``now_s``."""
        if self.wait_for_camera_info and self.cameras[view] is None:
            self.log("camera_info", f"view {view}: waiting for its CameraInfo (or set "
                     "hfov_deg)", now_s)
            return
        try:
            frame = rosmsg.image_to_array(msg)
            stamp = self._stamp(msg.header, now_s)
        except (FrameError, ValueError, TypeError) as e:
            self._report(self.ctl.input_name(view), "bad_depth", e, now_s)
            return
        try:
            self.ctl.on_depth(frame, stamp, view, now_s=now_s)
        except InputError as e:
            self._refused(e, now_s)

    def on_odometry(self, msg, now_s: float) -> None:
        """A ``nav_msgs/Odometry`` received at ``now_s``."""
        try:
            values = rosmsg.odometry(msg)
            stamp = self._stamp(msg.header, now_s)
            self._odom_frame = str(msg.header.frame_id)
        except (ValueError, TypeError, AttributeError) as e:
            self._report("odometry", "bad_odometry", e, now_s)
            return
        try:
            self.ctl.on_odometry(*values, stamp, now_s=now_s)
        except InputError as e:
            self._refused(e, now_s)

    def on_goal(self, msg, now_s: float) -> None:
        """A ``geometry_msgs/PoseStamped`` goal in the odometry frame."""
        try:
            xy = rosmsg.goal_xy(msg)
            frame_id = str(msg.header.frame_id)
        except (ValueError, TypeError, AttributeError) as e:
            self._report("goal", "bad_goal", e, now_s)
            return
        if self._odom_frame and frame_id and frame_id != self._odom_frame:
            self.log("goal_frame", f"goal frame {frame_id!r} is not the odometry frame "
                     f"{self._odom_frame!r}; using it as if it were", now_s)
        try:
            self.ctl.on_goal(*xy)
        except InputError as e:
            self._refused(e, now_s)

    def on_path(self, msg, now_s: float) -> None:
        """A ``nav_msgs/Path`` in the odometry frame: a waypoint policy's waypoints."""
        try:
            points = rosmsg.path_xy(msg)
        except (ValueError, TypeError, AttributeError) as e:
            self._report("path", "bad_path", e, now_s)
            return
        try:
            self.ctl.on_path(points)
        except InputError as e:
            self._refused(e, now_s)

    def tick(self, now_s: float) -> Tick:
        """The timer: the command for ``now_s``; a fault status is logged at the bounded
        rate with what is bad."""
        t = self.ctl.tick(now_s)
        if self.ctl.bad and t.status in FAULT_STATUSES:
            why = "; ".join(w for _, w in self.ctl.bad.values())
            self.log("stopped", f"stopped ({t.status}, {t.faults} faults so far): {why}",
                     now_s, level="error")
        return t


@dataclass(frozen=True)
class NodePlan:
    """What the node subscribes to and how often it ticks, checked against the contract."""

    depth_topics: list[str]
    camera_info_topics: list[str]
    period_s: float
    path_topic: str | None


def plan_node(contract: Contract, policy: str, *, depth_topic: str, depth_topics: list[str],
              camera_info_topic: str, camera_info_topics: list[str], hfov_deg: float,
              rate_hz: float, path_topic: str) -> NodePlan:
    """The node's parameters checked: one depth topic per view (``topics_per_view``), the
    contract's tick period, a path source exactly for a waypoint policy. Raises ValueError
    naming the parameter and what is allowed."""
    depth = [t for t in depth_topics if t] or [depth_topic]
    info = [t for t in camera_info_topics if t]
    if not info and len(depth) > 1 and hfov_deg <= 0:
        raise ValueError("depth_topics names several cameras: give camera_info_topics (one "
                         "per view, or one for all) or hfov_deg")
    depth = topics_per_view(depth, "depth_topics", contract, policy, allow_one=False)
    info = topics_per_view(info or [camera_info_topic], "camera_info_topics", contract, policy,
                           allow_one=True)
    period = tick_period_s(contract, rate_hz)
    check_goal_source(contract, path_topic, policy)
    return NodePlan(depth, info, period, path_topic or None)
