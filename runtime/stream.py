"""Between asynchronous sensor topics and a fixed-rate command timer.

A robot's depth camera, odometry and goal arrive on their own schedules; the policy was
trained to act every ``dt_s`` (10 Hz) on the newest frame. :class:`StreamController` keeps
the newest of each and, on every :meth:`~StreamController.tick`, hands the newest frame (if
one came since the last tick), the odometry pose and the goal to :class:`runtime.Policy`.
The ROS 2 node (``runtime/ros2_node.py``) and the bag replay (``runtime/replay.py``) are thin
shells around it, so what the replay tests is what the node runs.

It commands a stop when it has no goal, no odometry, or odometry older than the policy's
``stale_after_s``, besides the policy's own stops (no frame, stale frame, goal reached).

A rig of cameras (``views`` > 1, one depth topic per view) is synchronised the simple way a
rig of identical cameras at one rate allows: a tick uses a new frame set only when every view
has sent a frame since the set before; it takes each view's newest, and the set's time is the
oldest of their stamps, so a camera that dies makes the policy stale (and stop) as a single
sensor's death does. Until then the last command is held.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from runtime.contract import Contract
from runtime.policy import Command, Policy, goal_in_robot_frame

VELOCITY_SOURCES = ("command", "odometry")


@dataclass
class Tick:
    """What one tick decided, for logs and the replay's CSV."""

    t_s: float
    command: Command
    status: str
    frame_age_s: float | None
    goal_distance_m: float | None
    goal_bearing_rad: float | None


class StreamController:
    """Newest-message bookkeeping for one robot.

    Args:
        policy: the robot's :class:`runtime.Policy`, or a function that makes it from the
            first depth frame (when the sensor's size is known only then).
        velocity_source: ``"command"`` (default: the policy's last command is its previous
            velocity, as in training) or ``"odometry"`` (the measured twist).
        views: the policy's camera views (``contract.views``; taken from ``policy`` when it
            is a :class:`Policy`). For a rig the function gets the first frame of every view,
            as a list in column order.
    """

    def __init__(self, policy: Policy | Callable[[np.ndarray], Policy],
                 velocity_source: str = "command", views: int | None = None):
        if velocity_source not in VELOCITY_SOURCES:
            raise ValueError(f"velocity_source={velocity_source!r}; allowed: "
                             f"{' | '.join(VELOCITY_SOURCES)}")
        self.policy: Policy | None = policy if isinstance(policy, Policy) else None
        self._make = None if isinstance(policy, Policy) else policy
        if self.policy is not None:
            if views not in (None, self.policy.contract.views):
                raise ValueError(f"views={views!r}, but the policy sees "
                                 f"{self.policy.contract.views} camera views")
            views = self.policy.contract.views
        if isinstance(views, bool) or not isinstance(views, int | None) or (views or 1) < 1:
            raise ValueError(f"views={views!r}; must be an int >= 1")
        self.views = views or 1
        self.velocity_source = velocity_source
        self._frames: list[np.ndarray | None] = [None] * self.views  # new since the last set
        self._stamps: list[float | None] = [None] * self.views
        self._first: list[np.ndarray | None] = [None] * self.views  # for the policy factory
        self._odom: tuple[float, float, float, float, float] | None = None
        self._odom_s: float | None = None
        self._goal: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget everything (a new run)."""
        if self.policy is not None:
            self.policy.reset()
        else:
            self._first = [None] * self.views
        self._odom = self._odom_s = self._goal = None
        self._frames = [None] * self.views
        self._stamps = [None] * self.views

    def on_depth(self, frame, stamp_s: float, view: int | None = None) -> None:
        """A depth frame taken at ``stamp_s`` by view ``view`` of a rig (0 = the leftmost;
        None: the only view, or for a rig a whole set, a list of one frame per view or the
        side-by-side image). Only a view's newest frame by stamp is used: one stamped no later
        than the view's last is dropped (a late message cannot displace a newer frame)."""
        if view is None and self.views > 1:
            frames = (np.split(frame, self.views, axis=1)
                      if isinstance(frame, np.ndarray) and frame.ndim == 2 else list(frame))
            if len(frames) != self.views:
                raise ValueError(f"a frame set of {len(frames)} frames; this controller has "
                                 f"{self.views} views")
            for v, f in enumerate(frames):
                self.on_depth(f, stamp_s, v)
            return
        view = 0 if view is None else view
        if isinstance(view, bool) or not isinstance(view, int) or not 0 <= view < self.views:
            raise ValueError(f"view={view!r}; this controller has {self.views} view(s), "
                             f"allowed 0..{self.views - 1}")
        stamp_s = float(stamp_s)
        last = self._stamps[view]
        if last is not None and stamp_s <= last:
            return
        if self.policy is None:
            self._first[view] = frame if self._first[view] is None else self._first[view]
            if all(f is not None for f in self._first):
                self.policy = self._make(self._first[0] if self.views == 1
                                         else list(self._first))
        self._frames[view], self._stamps[view] = frame, stamp_s

    @property
    def waiting_views(self) -> list[int]:
        """The views the next frame set still waits for: those with no frame since the last
        set (before the policy is made: those that have sent none yet). A camera that died
        stays in it."""
        pending = self._first if self.policy is None else self._frames
        return [v for v, f in enumerate(pending) if f is None]

    def _take(self) -> tuple[np.ndarray | list[np.ndarray] | None, float | None]:
        """The new frame (for a rig: frame set, stamped with its oldest frame) if there is one;
        a frame is used once."""
        if any(f is None for f in self._frames):
            return None, None  # nothing new, or not every view yet: hold
        frames, stamp = list(self._frames), min(self._stamps)
        self._frames = [None] * self.views
        return (frames[0] if self.views == 1 else frames), stamp

    def on_odometry(self, x: float, y: float, yaw: float, linear: float, angular: float,
                    stamp_s: float) -> None:
        """The robot's pose in the odometry frame and its twist (m/s, rad/s)."""
        self._odom = (float(x), float(y), float(yaw), float(linear), float(angular))
        self._odom_s = float(stamp_s)

    def on_goal(self, x: float, y: float) -> None:
        """A goal position in the odometry frame."""
        self._goal = (float(x), float(y))

    def tick(self, now_s: float) -> Tick:
        """The command for time ``now_s``."""
        p = self.policy
        if p is None:
            return Tick(now_s, Command(0.0, 0.0), "no_frame", None, None, None)
        frame, frame_s = self._take()
        if self._goal is None or self._odom is None:
            self._keep(frame, frame_s)  # the history goes on while we wait
            return self._stop(now_s, "no_goal" if self._goal is None else "no_odometry")
        x, y, yaw, lin, ang = self._odom
        dist, bearing = goal_in_robot_frame(self._goal, (x, y, yaw))
        if now_s - self._odom_s > p.stale_after_s:
            self._keep(frame, frame_s)
            return self._stop(now_s, "stale_odometry", dist, bearing)
        vel = (lin, ang) if self.velocity_source == "odometry" else None
        cmd = p.act(frame, vel, self._goal, pose=(x, y, yaw), stamp_s=frame_s, now_s=now_s)
        return Tick(now_s, cmd, p.status, self._age(now_s), dist, bearing)

    def _keep(self, frame: np.ndarray | None, frame_s: float | None) -> None:
        p = self.policy
        if frame is not None and (p.last_frame_s is None or frame_s > p.last_frame_s):
            p.push(frame, frame_s)

    def _age(self, now_s: float) -> float | None:
        last = self.policy.last_frame_s
        return None if last is None else now_s - last

    def _stop(self, now_s: float, why: str, dist: float | None = None,
              bearing: float | None = None) -> Tick:
        p = self.policy
        p.status = why
        p.last_command = Command(0.0, 0.0)
        return Tick(now_s, p.last_command, why, self._age(now_s), dist, bearing)


def topics_per_view(topics: Sequence[str], flag: str, contract: Contract, policy: str,
                    allow_one: bool) -> list[str]:
    """``topics`` checked against the policy's camera views: one per view, leftmost first (or,
    with ``allow_one``, one topic for every view, however often it is named). Returns one topic
    per view; raises ValueError naming ``flag``, the count and what the policy sees. Shared by
    ``runtime.replay`` and ``runtime/ros2_node.py``, so a bag and a robot take the same topics.
    """
    c, topics = contract, list(topics)
    if allow_one and len(set(topics)) == 1:
        topics = topics[:1]
    if len(set(topics)) != len(topics):
        raise ValueError(f"{flag} names a topic twice: {topics}")
    if len(topics) == c.views or (allow_one and len(topics) == 1):
        return topics * (c.views if len(topics) == 1 else 1)
    if c.views == 1:
        raise ValueError(f"{policy!r} sees one camera; give one {flag}, not {len(topics)}")
    raise ValueError(
        f"{policy!r} sees {c.views} camera views (yaws {list(c.view_yaws_deg)} deg from the "
        f"heading, {c.view_hfov_deg:g} deg each, leftmost first): give {flag} once per view, "
        f"in that order{' (or once for all)' if allow_one else ''}; got {len(topics)}")
