"""Between asynchronous sensor topics and a fixed-rate command timer.

A robot's depth camera, odometry and goal arrive on their own schedules; the policy was
trained to act every ``dt_s`` (10 Hz) on the newest frame. :class:`StreamController` keeps
the newest of each and, on every :meth:`~StreamController.tick`, hands the newest frame (if
one came since the last tick), the odometry pose and the goal to :class:`runtime.Policy`.
The ROS 2 node (``runtime/ros2_node.py``) and the bag replay (``runtime/replay.py``) are thin
shells around it, so what the replay tests is what the node runs.

It commands a stop when it has no goal, no odometry, or odometry older than the policy's
``stale_after_s``, besides the policy's own stops (no frame, stale frame, goal reached), and
while an input is bad:

- every stamp and ``now_s`` are seconds on one clock (the node's clock, the bag's time); a
  non-finite one is refused;
- a frame or odometry stamped more than the policy's ``future_tolerance_s`` (0.05 s by
  default) after ``now_s`` (the receive time given to ``on_depth`` / ``on_odometry``, else the
  next tick's) is refused and never becomes the newest: status ``"future_stamp"`` until that
  input sends a correctly stamped message (one tolerance: the controller checks with the
  policy's, so what the policy would refuse is counted here);
- a frame the sensor could not have made (its size differs from the camera's, or the policy
  factory cannot make a camera of it), non-finite odometry or a non-finite goal is refused:
  status ``"bad_input"`` until that input sends a good message
  (:meth:`StreamController.report` marks a message the caller could not even decode, e.g. an
  unknown image encoding, the same way).

Each refusal raises :class:`InputError` (a ``ValueError`` naming the value and what is
allowed) after it is counted in ``faults`` by kind; the good inputs go on being used (frames
still enter the history), so no fault loses data.

A policy whose contract says ``goal_input = "waypoint"`` is fed the next waypoint of a
planner's path (:meth:`StreamController.on_path`, in the odometry frame), never the raw goal;
the goal radius is tested against the path's last point (the goal), and ``Tick.goal_*`` is the
goal's distance and bearing (``Tick.waypoint_distance_m`` the waypoint's).

A rig of cameras (``views`` > 1, one depth topic per view) is synchronised the simple way a
rig of identical cameras at one rate allows: a tick uses a new frame set only when every view
has sent a frame since the set before; it takes each view's newest, and the set's time is the
oldest of their stamps, so a camera that dies makes the policy stale (and stop) as a single
sensor's death does. Until then the last command is held.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from runtime.contract import Contract
from runtime.policy import (
    STALE_AFTER_S,
    Command,
    FutureStampError,
    Policy,
    check_not_ahead,
    default_tolerance_s,
    finite_time,
    goal_in_robot_frame,
    is_ahead,
)
from runtime.preprocess import FrameError, check_frame

VELOCITY_SOURCES = ("command", "odometry")
# A path point nearer than this is passed: the waypoint is the first point after the nearest
# segment that is farther. An approximation: envsim's route (envsim/route.py) aims at the
# farthest roadmap node it can see, or the goal once in sight, which needs the obstacle map.
WAYPOINT_LOOKAHEAD_M = 0.5
FAULT_STATUSES = ("future_stamp", "bad_input")  # the stops of a refused input
MOVING = ("ok", "held")


class InputError(ValueError):
    """A message the controller refused; ``kind`` is the fault counter it went to, ``input``
    the input it came on."""

    def __init__(self, kind: str, message: str, input: str = ""):
        super().__init__(message)
        self.kind, self.input = kind, input


@dataclass
class Tick:
    """What one tick decided, for logs and the replay's CSV."""

    t_s: float
    command: Command
    status: str
    frame_age_s: float | None
    goal_distance_m: float | None
    goal_bearing_rad: float | None
    faults: int = 0
    """Input faults counted so far."""
    waypoint_distance_m: float | None = None
    """A waypoint policy's: the distance to the waypoint it was fed."""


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
        future_tolerance_s: how far a stamp may lie after now (clock jitter) before it is a
            ``"future_stamp"`` fault: the policy's own (a different value with a
            :class:`Policy` is an error); with a factory, the value until the policy is made
            (give its Policy the same; None: the default for ``STALE_AFTER_S``).
        waypoint_lookahead_m: a waypoint policy's look-ahead along the path
            (:data:`WAYPOINT_LOOKAHEAD_M`).
    """

    def __init__(self, policy: Policy | Callable[[np.ndarray], Policy],
                 velocity_source: str = "command", views: int | None = None, *,
                 future_tolerance_s: float | None = None,
                 waypoint_lookahead_m: float = WAYPOINT_LOOKAHEAD_M):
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
        if future_tolerance_s is not None and (
                isinstance(future_tolerance_s, bool)
                or not isinstance(future_tolerance_s, int | float)
                or not 0 <= future_tolerance_s < STALE_AFTER_S):
            raise ValueError(f"future_tolerance_s={future_tolerance_s!r}; allowed 0 <= s < "
                             f"{STALE_AFTER_S:g} s, or None (the policy's)")
        if self.policy is not None and future_tolerance_s not in (
                None, self.policy.future_tolerance_s):
            raise ValueError(f"future_tolerance_s={future_tolerance_s!r}, but the policy's is "
                             f"{self.policy.future_tolerance_s:g} s: give it to the Policy")
        self._tolerance_s = (default_tolerance_s(STALE_AFTER_S) if future_tolerance_s is None
                             else float(future_tolerance_s))
        if isinstance(waypoint_lookahead_m, bool) or not isinstance(
                waypoint_lookahead_m, int | float) or not 0 <= waypoint_lookahead_m < 1e3:
            raise ValueError(f"waypoint_lookahead_m={waypoint_lookahead_m!r}; allowed "
                             "0 <= m < 1000")
        self.waypoint_lookahead_m = float(waypoint_lookahead_m)
        self.views = views or 1
        self.velocity_source = velocity_source
        self.faults: dict[str, int] = {}  # refused messages by kind, since construction
        self.refused: dict[str, int] = {}  # refused messages by input, since construction
        self.last_refusal: dict[str, str] = {}  # input -> why its last refused message was
        self.bad: dict[str, tuple[str, str]] = {}  # input -> (status, why) while it is bad
        self._clear()

    def _clear(self) -> None:
        self._frames: list[np.ndarray | None] = [None] * self.views  # new since the last set
        self._stamps: list[float | None] = [None] * self.views  # each view's newest stamp
        self._used: list[float | None] = [None] * self.views  # the stamp of the last set's
        self._first: list[np.ndarray | None] = [None] * self.views  # for the policy factory
        self._odom: tuple[float, float, float, float, float] | None = None
        self._odom_s: float | None = None
        self._goal: tuple[float, float] | None = None
        self._path: np.ndarray | None = None
        self._segment = 0  # the path segment the robot was last nearest
        self.bad = {}

    @property
    def future_tolerance_s(self) -> float:
        """How far a stamp may lie after now: the policy's once it is made."""
        return self._tolerance_s if self.policy is None else self.policy.future_tolerance_s

    def reset(self) -> None:
        """Forget everything but the fault counts (a new run)."""
        if self.policy is not None:
            self.policy.reset()
        self._clear()

    def input_name(self, view: int) -> str:
        """The input a view's frames are counted under: "depth", or "depth<view>" for a rig."""
        return "depth" if self.views == 1 else f"depth{view}"

    def report(self, input: str, kind: str, error: Exception | str, stop: bool = True) -> None:
        """Count a refused message of ``input`` (e.g. ``"depth"``, ``"depth1"``,
        ``"odometry"``, ``"goal"``, ``"path"``) under ``kind``; with ``stop`` the robot
        stops until ``input`` sends a good message (status ``"future_stamp"`` for that kind,
        else ``"bad_input"``)."""
        self.faults[kind] = self.faults.get(kind, 0) + 1
        self.refused[input] = self.refused.get(input, 0) + 1
        self.last_refusal[input] = f"{input}: {error}"
        if stop:
            future, bad = FAULT_STATUSES
            self.bad[input] = (future if kind == "future_stamp" else bad, f"{input}: {error}")

    def accepted(self, input: str) -> None:
        """``input`` sent a good message: it no longer stops the robot."""
        self.bad.pop(input, None)

    @contextmanager
    def _input(self, input: str, kind: str) -> Iterator[None]:
        """Count, mark and re-raise as :class:`InputError` what the block refuses."""
        try:
            yield
        except FutureStampError as e:
            self.report(input, "future_stamp", e)
            raise InputError("future_stamp", f"{input}: {e}", input) from None
        except (FrameError, ValueError) as e:
            self.report(input, kind, e)
            raise InputError(kind, f"{input}: {e}", input) from None

    def _now(self, now_s: float | None) -> float | None:
        return None if now_s is None else finite_time(now_s, "now_s")

    def on_depth(self, frame, stamp_s: float, view: int | None = None, *,
                 now_s: float | None = None) -> None:
        """A depth frame taken at ``stamp_s`` by view ``view`` of a rig (0 = the leftmost;
        None: the only view, or for a rig a whole set, a list of one frame per view or the
        side-by-side image), received at ``now_s`` (the tick clock; None: checked at the next
        tick). Only a view's newest frame by stamp is used: one stamped no later than the
        view's last is dropped (a late message cannot displace a newer frame). Raises
        :class:`InputError` for a refused frame (see the module doc)."""
        if view is None and self.views > 1:
            frames = (np.split(frame, self.views, axis=1)
                      if isinstance(frame, np.ndarray) and frame.ndim == 2 else list(frame))
            if len(frames) != self.views:
                raise ValueError(f"a frame set of {len(frames)} frames; this controller has "
                                 f"{self.views} views")
            for v, f in enumerate(frames):
                self.on_depth(f, stamp_s, v, now_s=now_s)
            return
        view = 0 if view is None else view
        if isinstance(view, bool) or not isinstance(view, int) or not 0 <= view < self.views:
            raise ValueError(f"view={view!r}; this controller has {self.views} view(s), "
                             f"allowed 0..{self.views - 1}")
        name = self.input_name(view)
        with self._input(name, "bad_depth"):
            stamp_s = finite_time(stamp_s, "stamp_s")
            now = self._now(now_s)
            if now is not None:
                check_not_ahead(stamp_s, now, self.future_tolerance_s, "the depth frame")
            if self.policy is not None:
                self._check(frame, view)
            last = self._stamps[view]
            if last is not None and stamp_s <= last:
                return
        if self.policy is None:
            self._first[view] = frame if self._first[view] is None else self._first[view]
            if all(f is not None for f in self._first):
                with self._input(name, "bad_depth"):
                    self._make_policy()
                    self._check(frame, view)
                for v, f in enumerate(self._frames):  # the other views' first frames
                    if f is not None:
                        try:
                            self._check(f, v)
                        except FrameError as e:
                            self._frames[v] = None
                            self.report(self.input_name(v), "bad_depth", e)
        self._frames[view], self._stamps[view] = frame, stamp_s
        self.accepted(name)

    def _make_policy(self) -> None:
        """The policy from every view's first frame; a frame it cannot be made of (e.g. a
        side of 0 pixels) is refused and every view starts over with its next frame."""
        try:
            self.policy = self._make(self._first[0] if self.views == 1 else list(self._first))
        except (FrameError, ValueError):
            self._first = [None] * self.views
            raise

    def _check(self, frame, view: int) -> None:
        cam = self.policy.cameras[view]
        check_frame(frame, (cam.height, cam.width))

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
        self._used = list(self._stamps)
        self._frames = [None] * self.views
        return (frames[0] if self.views == 1 else frames), stamp

    def on_odometry(self, x: float, y: float, yaw: float, linear: float, angular: float,
                    stamp_s: float, *, now_s: float | None = None) -> None:
        """The robot's pose in the odometry frame and its twist (m/s, rad/s), stamped
        ``stamp_s`` and received at ``now_s`` (None: checked at the next tick)."""
        with self._input("odometry", "bad_odometry"):
            values = (x, y, yaw, linear, angular)
            _finite("odometry", zip(("x", "y", "yaw", "linear", "angular"), values,
                                    strict=True))
            stamp_s = finite_time(stamp_s, "stamp_s")
            now = self._now(now_s)
            if now is not None:
                check_not_ahead(stamp_s, now, self.future_tolerance_s, "the odometry")
        self._odom = tuple(float(v) for v in values)
        self._odom_s = stamp_s
        self.accepted("odometry")

    def on_goal(self, x: float, y: float) -> None:
        """A goal position in the odometry frame (a new one starts the policy's recurrent
        state afresh, as an episode does in training; one within the goal radius of the last
        is the same goal republished)."""
        with self._input("goal", "bad_goal"):
            _finite("goal", (("x", x), ("y", y)))
        goal = (float(x), float(y))
        self._goal_moved(self._goal, goal)
        self._goal = goal
        self.accepted("goal")

    def _goal_moved(self, old, new) -> None:
        """Reset the recurrent state when the goal moved beyond the contract's goal radius
        (a planner republishing the same goal with rounding or TF jitter keeps it)."""
        if self.policy is None:
            return
        if old is None or math.hypot(new[0] - old[0], new[1] - old[1]) > \
                self.policy.contract.goal_radius_m:
            self.policy.reset_memory()

    def on_path(self, points) -> None:
        """A planner's path to the goal, ``(x, y)`` points in the odometry frame from the
        robot to the goal (the last), whose next waypoint a ``goal_input = "waypoint"``
        policy is fed: the first point after the path segment nearest the robot that is more
        than ``waypoint_lookahead_m`` away (the goal itself at the end; see
        :data:`WAYPOINT_LOOKAHEAD_M`)."""
        with self._input("path", "bad_path"):
            try:
                pts = np.asarray(points, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"path must be (x, y) points; got {type(points).__name__}"
                                 ) from None
            if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
                raise ValueError(f"path must be a non-empty list of (x, y) points; got shape "
                                 f"{pts.shape}")
            if not np.isfinite(pts).all():
                raise ValueError("path has a non-finite point; every point must be finite")
        # the path's last point is the goal: new when it moved from the last path's, or from
        # the goal given with on_goal before the first path
        self._goal_moved(self._goal if self._path is None else tuple(self._path[-1]),
                         tuple(pts[-1]))
        self._path, self._segment = pts, 0
        self.accepted("path")

    def _waypoint(self, x: float, y: float) -> tuple[float, float]:
        pts, xy = self._path, np.array([x, y])
        if len(pts) == 1:
            return tuple(pts[0])
        a, b = pts[self._segment:-1], pts[self._segment + 1:]
        ab = b - a
        t = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        i = self._segment + int(np.argmin(np.hypot(*(a + t[:, None] * ab - xy).T)))
        self._segment = i
        j = i + 1
        while j < len(pts) - 1 and math.hypot(*(pts[j] - xy)) <= self.waypoint_lookahead_m:
            j += 1
        return float(pts[j, 0]), float(pts[j, 1])

    def _late_stamps(self, now: float) -> None:
        """Frames and odometry given without a receive time, checked at the tick."""
        tol = self.future_tolerance_s
        for v, f in enumerate(self._frames):
            s = self._stamps[v]
            if f is not None and is_ahead(s, now, tol):
                self._frames[v], self._stamps[v] = None, self._used[v]
                try:
                    check_not_ahead(s, now, tol, "the depth frame")
                except FutureStampError as e:
                    self.report(self.input_name(v), "future_stamp", e)
        if self._odom_s is not None and is_ahead(self._odom_s, now, tol):
            try:
                check_not_ahead(self._odom_s, now, tol, "the odometry")
            except FutureStampError as e:
                self.report("odometry", "future_stamp", e)
            self._odom = self._odom_s = None

    def tick(self, now_s: float) -> Tick:
        """The command for time ``now_s`` (the clock of every stamp)."""
        now_s = finite_time(now_s, "now_s")
        self._late_stamps(now_s)
        p = self.policy
        if p is None:
            return Tick(now_s, Command(0.0, 0.0), self._fault_status() or "no_frame", None,
                        None, None, self.fault_count)
        frame, frame_s = self._take()
        status = self._fault_status()
        if status is not None:
            self._keep(frame, frame_s)  # the good inputs' history goes on
            return self._stop(now_s, status)
        waypoints = p.contract.goal_input == "waypoint"
        if (self._path if waypoints else self._goal) is None or self._odom is None:
            self._keep(frame, frame_s)  # the history goes on while we wait
            return self._stop(now_s, "no_odometry" if (self._path if waypoints else self._goal)
                              is not None else "no_goal")
        x, y, yaw, lin, ang = self._odom
        goal = tuple(self._path[-1]) if waypoints else self._goal
        dist, bearing = goal_in_robot_frame(goal, (x, y, yaw))
        target, to_target = goal, None
        if waypoints:
            target = self._waypoint(x, y)
            to_target = goal_in_robot_frame(target, (x, y, yaw))[0]
        if now_s - self._odom_s > p.stale_after_s:
            self._keep(frame, frame_s)
            return self._stop(now_s, "stale_odometry", dist, bearing, to_target)
        vel = (lin, ang) if self.velocity_source == "odometry" else None
        cmd = p.act(frame, vel, target, pose=(x, y, yaw), stamp_s=frame_s, now_s=now_s,
                    goal_distance_m=dist)
        return Tick(now_s, cmd, p.status, self._age(now_s), dist, bearing, self.fault_count,
                    to_target)

    @property
    def fault_count(self) -> int:
        """Refused messages so far, of every kind."""
        return sum(self.faults.values())

    def _fault_status(self) -> str | None:
        """``"future_stamp"`` or ``"bad_input"`` while an input's last message was refused."""
        if not self.bad:
            return None
        statuses = {s for s, _ in self.bad.values()}
        future, bad = FAULT_STATUSES
        return future if future in statuses else bad

    def _keep(self, frame: np.ndarray | None, frame_s: float | None) -> None:
        p = self.policy
        if frame is not None and (p.last_frame_s is None or frame_s > p.last_frame_s):
            p.push(frame, frame_s)

    def _age(self, now_s: float) -> float | None:
        last = self.policy.last_frame_s
        return None if last is None else now_s - last

    def _stop(self, now_s: float, why: str, dist: float | None = None,
              bearing: float | None = None, to_target: float | None = None) -> Tick:
        p = self.policy
        p.status = why
        p.last_command = Command(0.0, 0.0)
        return Tick(now_s, p.last_command, why, self._age(now_s), dist, bearing,
                    self.fault_count, to_target)


def _finite(what: str, named) -> None:
    """Raise ValueError naming the first of ``named`` ``(name, value)`` that is not a finite
    number."""
    for n, v in named:
        if not isinstance(v, int | float | np.number) or not math.isfinite(v):
            raise ValueError(f"{what} {n}={v!r}; must be a finite number")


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
