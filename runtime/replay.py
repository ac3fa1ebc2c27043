"""``python -m runtime.replay BAG``: run a policy over a recorded ROS 2 bag, offline.

::

    python -m runtime.replay run1_bag --policy policy.onnx \\
        --depth-topic /camera/depth/image_raw --odom-topic /odom --goal-topic /goal_pose \\
        --camera-info-topic /camera/depth/camera_info --out replay/ --twist-bag

It reads the bag with ``rosbags`` (pure Python; no ROS install), feeds every depth image
(``sensor_msgs/Image``, ``16UC1`` / ``mono16`` millimetres or ``32FC1`` metres), odometry
(``nav_msgs/Odometry``) and goal (``geometry_msgs/PoseStamped``, in the odometry frame) to a
:class:`runtime.StreamController` in the bag's time order, and ticks it at ``--rate`` Hz
(default: the policy's own, ``1 / dt_s``) from the first message on: a tick at time ``t``
sees every message logged at or before ``t``, as the node's timer would. The sensor's geometry
comes from ``--camera-info-topic`` (the first ``CameraInfo``) or ``--hfov`` [``--vfov``].

Every message goes through the node's own :class:`runtime.bridge.MessageBridge`, on the bag's
clock (the log time is ``now``, the header stamp the message's time): a message it refuses (a
frame stamped ahead of its log time, an unknown encoding, a frame of the wrong size, NaN
odometry) is counted, logged to stderr at a bounded rate and stops the robot while that input
is bad, and the replay goes on. A waypoint policy (``control.goal_input = "waypoint"``) needs
``--path-topic`` (``nav_msgs/Path``).

A policy trained with a rig of cameras (``contract.views`` > 1) takes one ``--depth-topic``
per view, in the rig's column order (the leftmost view first; the contract's
``view_yaws_deg`` says where each camera must look), and one ``--camera-info-topic`` per view
(or one for all, or ``--hfov`` for every view). Frame sets are formed as
:class:`runtime.StreamController` says.

Writes to ``--out``: ``commands.csv`` (``t_s``, bag time in seconds; ``linear_m_s``,
``angular_rad_s``, ``status``, ``frame_age_s``, ``goal_distance_m``, ``goal_bearing_rad``
(the goal's, also for a waypoint policy), ``faults``, the refused messages so far, and
``waypoint_distance_m``, a waypoint policy's distance to the waypoint it was fed),
``commands.png`` (both velocities against time, stops shaded) and with ``--twist-bag`` a
rosbag2 ``cmd_vel_bag/`` of ``geometry_msgs/Twist`` on ``--cmd-topic`` at the tick times.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

from runtime import rosmsg
from runtime.bridge import MessageBridge, check_goal_source
from runtime.contract import ContractError
from runtime.policy import METHODS, Model, Policy
from runtime.preprocess import PADS, Camera, FrameError
from runtime.stream import MOVING, VELOCITY_SOURCES, StreamController, Tick, topics_per_view

IMAGE = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"
ODOM = "nav_msgs/msg/Odometry"
POSE = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
TWIST = "geometry_msgs/msg/Twist"
CSV_FIELDS = ("t_s", "linear_m_s", "angular_rad_s", "status", "frame_age_s",
              "goal_distance_m", "goal_bearing_rad", "faults", "waypoint_distance_m")


class ReplayError(ValueError):
    """A bag or an option cannot be replayed; the message says what and what is allowed."""


class _Abort(Exception):
    """A :class:`ReplayError` out of the policy factory: not a bad frame (which the controller
    refuses and goes on) but the replay's options, so it ends the replay."""


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ReplayError("the replay needs rosbags: pip install 'depthswarm-runtime[replay]' "
                          "(or pip install rosbags)") from None
    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def _connection(reader, topic: str, types: tuple[str, ...], flag: str):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        raise ReplayError(f"{flag} {topic!r} is not in the bag; its topics: {', '.join(have)}")
    bad = [c.msgtype for c in conns if c.msgtype not in types]
    if bad:
        raise ReplayError(f"{flag} {topic!r} carries {bad[0]}; expected {' or '.join(types)}")
    return conns


def replay(bag: str | Path, policy: str | Path, depth_topic: str | Sequence[str],
           odom_topic: str, goal_topic: str, out: str | Path, *,
           camera_info_topic: str | Sequence[str] | None = None,
           hfov_deg: float | None = None, vfov_deg: float | None = None,
           rate_hz: float | None = None, velocity_source: str = "command",
           method: str = "auto", pad: str = "edge", twist_bag: bool = False,
           cmd_topic: str = "/cmd_vel", plot: bool = True, path_topic: str | None = None,
           log=None) -> list[Tick]:
    """Replay ``bag`` through ``policy``; returns the ticks (also written under ``out``).
    ``depth_topic`` and ``camera_info_topic``: one per camera view of a rig; ``path_topic``:
    a waypoint policy's ``nav_msgs/Path``; ``log(level, text)`` gets the refused messages
    (default: stderr)."""
    AnyReader, typestore = _rosbags()
    bag = Path(bag)
    if not bag.exists():
        raise ReplayError(f"bag {str(bag)!r} does not exist (expected a rosbag2 directory)")
    model = Model(policy)
    c = model.contract
    depth_topics = _per_view([depth_topic] if isinstance(depth_topic, str) else depth_topic,
                             "--depth-topic", c, str(policy), allow_one=False)
    info_topics = None if camera_info_topic is None else _per_view(
        [camera_info_topic] if isinstance(camera_info_topic, str) else camera_info_topic,
        "--camera-info-topic", c, str(policy), allow_one=True)
    if rate_hz is not None and (isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float)
                                or not 0.1 <= rate_hz <= 1000):
        raise ReplayError(f"--rate {rate_hz!r}; allowed 0.1..1000 Hz")
    period_ns = round(1e9 * (model.contract.dt_s if rate_hz is None else 1.0 / rate_hz))
    try:
        check_goal_source(c, path_topic, str(policy), "--path-topic")
    except ValueError as e:
        raise ReplayError(str(e)) from None
    if log is None:
        def log(level: str, text: str) -> None:
            print(f"runtime.replay: {level}: {text}", file=sys.stderr)
    ticks: list[Tick] = []
    tick_ns: list[int] = []  # exact tick times; Tick.t_s is a float

    def tick(t_ns: int) -> None:
        ticks.append(bridge.tick(t_ns * 1e-9))
        tick_ns.append(t_ns)

    with AnyReader([bag], default_typestore=typestore) as reader:
        depth_c = [x for t in depth_topics
                   for x in _connection(reader, t, (IMAGE,), "--depth-topic")]
        view_of = {t: v for v, t in enumerate(depth_topics)}
        odom_c = _connection(reader, odom_topic, (ODOM,), "--odom-topic")
        goal_c = _connection(reader, goal_topic, (POSE,), "--goal-topic")
        path_c = [] if path_topic is None else _connection(reader, path_topic, (PATH,),
                                                           "--path-topic")
        make_cameras = _cameras(reader, info_topics, hfov_deg, vfov_deg, c.views)

        def make_policy(frames):
            try:
                cams = make_cameras([frames] if c.views == 1 else frames, model)
            except ReplayError as e:
                raise _Abort(e) from None
            return Policy(model, cams[0] if c.views == 1 else cams, method=method, pad=pad)

        ctl = StreamController(make_policy, velocity_source, views=c.views)
        bridge = MessageBridge(ctl, c, log=log)
        next_tick: int | None = None
        end = reader.end_time
        for conn, t_ns, raw in reader.messages(connections=[*depth_c, *odom_c, *goal_c,
                                                            *path_c]):
            if next_tick is None:
                next_tick = t_ns
            while next_tick < t_ns:
                tick(next_tick)
                next_tick += period_ns
            msg = reader.deserialize(raw, conn.msgtype)
            now = t_ns * 1e-9
            if conn.topic in view_of:
                try:
                    bridge.on_image(msg, view_of[conn.topic], now)
                except _Abort as e:
                    raise e.args[0] from None
            elif conn.topic == odom_topic:
                bridge.on_odometry(msg, now)
            elif conn.topic == path_topic:
                bridge.on_path(msg, now)
            else:
                bridge.on_goal(msg, now)
        if ctl.policy is None:
            view = ctl.waiting_views[0]
            topic, name = depth_topics[view], ctl.input_name(view)
            if ctl.refused.get(name):
                raise ReplayError(f"--depth-topic {topic!r}: all {ctl.refused[name]} of its "
                                  f"messages were refused; the last: {ctl.last_refusal[name]}")
            raise ReplayError(f"--depth-topic {topic!r} has no messages")
        while next_tick <= end:
            tick(next_tick)
            next_tick += period_ns
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(ticks, tick_ns, out / "commands.csv")
    if plot:
        write_plot(ticks, out / "commands.png", title=f"{bag.name} through {Path(policy).name}")
    if twist_bag:
        write_twist_bag(ticks, tick_ns, out / "cmd_vel_bag", cmd_topic, typestore)
    return ticks


def _per_view(topics: Sequence[str], flag: str, c, policy: str, allow_one: bool) -> list[str]:
    try:
        return topics_per_view(topics, flag, c, policy, allow_one)
    except ValueError as e:
        raise ReplayError(str(e)) from None


def _cameras(reader, topics: list[str] | None, hfov: float | None, vfov: float | None,
             views: int):
    """A function of the first frame of every view that gives each view's :class:`Camera`."""
    if topics is not None:
        if hfov is not None or vfov is not None:
            raise ReplayError("give either --camera-info-topic or --hfov/--vfov, not both")
        infos = {}
        for topic in dict.fromkeys(topics):
            conns = _connection(reader, topic, (INFO,), "--camera-info-topic")
            for conn, _, raw in reader.messages(connections=conns):
                infos[topic] = rosmsg.camera_from_info(reader.deserialize(raw, conn.msgtype))
                break
            if topic not in infos:
                raise ReplayError(f"--camera-info-topic {topic!r} has no messages")
        return lambda frames, model: [infos[t] for t in topics]
    if hfov is not None:
        return lambda frames, model: [Camera.from_fov(f.shape[1], f.shape[0], hfov, vfov)
                                      for f in frames]
    if vfov is not None:
        raise ReplayError("--vfov needs --hfov")
    return lambda frames, model: [_default_camera(f, model) for f in frames]


def _default_camera(frame, model: Model) -> Camera:
    c = model.contract
    if frame.shape == (c.height, c.view_width):
        return Camera.from_fov(c.view_width, c.height, c.view_hfov_deg)
    each = " each view's" if c.views > 1 else ""
    raise ReplayError(f"depth frames are {frame.shape[1]}x{frame.shape[0]}, not the "
                      f"policy's{each} {c.view_width}x{c.height}: give the sensor's --hfov (and "
                      "--vfov) or --camera-info-topic")


def write_csv(ticks: list[Tick], tick_ns: list[int], path: Path) -> None:
    """One row per tick; ``t_s`` printed exactly from the tick's nanoseconds."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for t, ns in zip(ticks, tick_ns, strict=True):
            w.writerow([f"{ns // 10**9}.{ns % 10**9:09d}", repr(t.command.linear),
                        repr(t.command.angular),
                        t.status, "" if t.frame_age_s is None else f"{t.frame_age_s:.6f}",
                        "" if t.goal_distance_m is None else f"{t.goal_distance_m:.6f}",
                        "" if t.goal_bearing_rad is None else f"{t.goal_bearing_rad:.6f}",
                        t.faults, "" if t.waypoint_distance_m is None
                        else f"{t.waypoint_distance_m:.6f}"])


def write_plot(ticks: list[Tick], path: Path, title: str = "") -> None:
    """Linear and angular velocity against time; ticks that stopped shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = ticks[0].t_s if ticks else 0.0
    t = [x.t_s - t0 for x in ticks]
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for ax, values, label in ((axes[0], [x.command.linear for x in ticks], "linear (m/s)"),
                              (axes[1], [x.command.angular for x in ticks],
                               "angular (rad/s)")):
        ax.step(t, values, where="post")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        for x, tt in zip(ticks, t, strict=True):
            if x.status not in MOVING:
                ax.axvspan(tt, tt + (t[1] - t[0] if len(t) > 1 else 0.1), color="red",
                           alpha=0.15, lw=0)
    axes[1].set_xlabel("time since the first tick (s); red: stopped (no frame, stale, goal, "
                       "bad input)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_twist_bag(ticks: list[Tick], tick_ns: list[int], path: Path, topic: str,
                    typestore) -> None:
    """The commands as ``geometry_msgs/Twist`` messages in a new rosbag2 at ``path``."""
    from rosbags.rosbag2 import Writer

    if path.exists():
        raise ReplayError(f"{str(path)!r} exists already; rosbag2 writers never overwrite")
    Twist = typestore.types[TWIST]
    Vector3 = typestore.types["geometry_msgs/msg/Vector3"]
    with Writer(path, version=9) as w:
        conn = w.add_connection(topic, TWIST, typestore=typestore)
        for t, ns in zip(ticks, tick_ns, strict=True):
            msg = Twist(linear=Vector3(x=t.command.linear, y=0.0, z=0.0),
                        angular=Vector3(x=0.0, y=0.0, z=t.command.angular))
            w.write(conn, ns, typestore.serialize_cdr(msg, TWIST))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m runtime.replay",
                                description="Run an exported policy over a recorded ROS 2 "
                                            "bag, offline (no ROS install).",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="a rosbag2 directory")
    p.add_argument("--policy", required=True, help="an exported .onnx policy")
    p.add_argument("--depth-topic", required=True, action="append",
                   help="sensor_msgs/Image (16UC1 or 32FC1); for a rig policy once per view, "
                        "leftmost first")
    p.add_argument("--odom-topic", required=True, help="nav_msgs/Odometry")
    p.add_argument("--goal-topic", required=True,
                   help="geometry_msgs/PoseStamped in the odometry frame")
    p.add_argument("--path-topic", default=None,
                   help="nav_msgs/Path in the odometry frame: a waypoint policy's waypoints "
                        "(needed for control.goal_input='waypoint', refused otherwise)")
    p.add_argument("--camera-info-topic", default=None, action="append",
                   help="sensor_msgs/CameraInfo; for a rig once per view (or once for all)")
    p.add_argument("--hfov", type=float, default=None,
                   help="the sensor's horizontal FOV (deg; for a rig, every view's sensor's)")
    p.add_argument("--vfov", type=float, default=None,
                   help="its vertical FOV (deg; default: square pixels)")
    p.add_argument("--rate", type=float, default=None,
                   help="command rate in Hz (default: the policy's, 1 / dt_s)")
    p.add_argument("--velocity-from", choices=VELOCITY_SOURCES, default="command",
                   help="the policy's previous velocity: its last command (as in training; "
                        "default) or the odometry's twist")
    p.add_argument("--resample", choices=METHODS, default="auto",
                   help="point | area sampling (default auto: as the policy's training "
                        "camera made its depth, from the contract's render_scale)")
    p.add_argument("--pad", choices=PADS, default="edge")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--twist-bag", action="store_true",
                   help="also write OUT/cmd_vel_bag (geometry_msgs/Twist)")
    p.add_argument("--cmd-topic", default="/cmd_vel", help="the Twist topic of --twist-bag")
    p.add_argument("--no-plot", action="store_true", help="skip commands.png")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    try:
        ticks = replay(a.bag, a.policy, a.depth_topic, a.odom_topic, a.goal_topic, a.out,
                       camera_info_topic=a.camera_info_topic, hfov_deg=a.hfov, vfov_deg=a.vfov,
                       rate_hz=a.rate, velocity_source=a.velocity_from, method=a.resample,
                       pad=a.pad, twist_bag=a.twist_bag, cmd_topic=a.cmd_topic,
                       plot=not a.no_plot, path_topic=a.path_topic)
    except (ReplayError, ContractError, FrameError, FileNotFoundError, ValueError) as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 2
    moving = sum(t.status in MOVING for t in ticks)
    faults = ticks[-1].faults if ticks else 0
    print(f"{len(ticks)} ticks ({moving} moving, {faults} refused messages) -> "
          f"{Path(a.out) / 'commands.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
