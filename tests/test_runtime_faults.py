"""The robot runtime under bad input: one clock for stamps and now, future and non-finite
stamps, the node's tick period and goal input from the contract, bad messages counted and
stopped on (never raised out of a callback), untrusted contracts.

Real parts only: the kept 80x64 policy (release 4, its sensor noise off) and policies built
from configs, exported with torch's ONNX exporter; rosbag2 files written and read with rosbags,
and the rosbags message objects the replay hands the node's bridge.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import onnx
import pytest
import torch
from bagfiles import T0_NS, write_bag  # tests/bagfiles.py
from built_policies import quiet_80x64, random_checkpoint  # tests/built_policies.py

import envsim
import runtime
from evaluation import core as E
from learner import config as C
from learner.export import export_onnx
from runtime import replay
from runtime.contract import KEY_CONTRACT, KEY_FORMAT, Contract, ContractError

torch.set_num_threads(1)
OPEN = np.full((64, 80), 4500, np.uint16)  # open space ahead: full speed
NEAR = np.full((64, 80), 600, np.uint16)  # a wall 0.6 m ahead


@pytest.fixture(scope="module")
def square_onnx(tmp_path_factory) -> dict:
    src = quiet_80x64(tmp_path_factory.mktemp("pt") / "generalist_v4_quiet.pt")
    return export_onnx(src, tmp_path_factory.mktemp("onnx") / "generalist_v4.onnx")


@pytest.fixture(scope="module")
def waypoint_onnx(tmp_path_factory) -> dict:
    """A policy trained (here: initialised) on waypoints, its contract's control period set
    to 0.2 s (the training config has no key for it; every export says 0.1 s)."""
    tmp = tmp_path_factory.mktemp("wp")
    cfg = C.apply(C.preset("default"), {
        "env": {"camera": {"views": 1, "width": 80, "height": 64, "hfov_deg": 60.0},
                "goal_input": "waypoint"}})
    src = tmp / "wp.pt"
    random_checkpoint(cfg, src)
    r = export_onnx(src, tmp / "wp.onnx")
    edit_contract(r["path"], r["path"], lambda raw: raw["control"].update(dt_s=0.2))
    return r


def edit_contract(src, dst, edit) -> None:
    """``src``'s ONNX file at ``dst`` with its contract changed by ``edit(raw dict)``."""
    m = onnx.load(str(src))
    for p in m.metadata_props:
        if p.key == KEY_CONTRACT:
            raw = json.loads(p.value)
            edit(raw)
            p.value = json.dumps(raw)
    onnx.save(m, str(dst))


@pytest.fixture(scope="module")
def track(square_onnx) -> dict:
    """robot_0's first 30 steps on the square, driven by the exported policy."""
    model = runtime.Model(square_onnx["path"])
    cfg = E.eval_env_config(C.loads(model.config_toml), max_steps=400)
    env = envsim.SwarmEnv(E.resolve_scenario("square"), cfg, seed=3)
    o = env.reset(seed=11)
    out = {"frame_mm": [], "pose": [], "goal": [], "velocity": []}
    for _ in range(30):
        d = envsim.depth_mm_to_m(o.depth_mm)
        act = model.run(d, o.velocity, o.goal)["action"]
        out["frame_mm"].append(o.depth_mm[0, -1].copy())
        out["pose"].append(env.poses()[0])
        out["goal"].append(env.goals[0].copy())
        out["velocity"].append(o.velocity[0].copy())
        o = env.step(env.check_actions(act)).obs
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


def _replay(bag, onnx_path, out, *extra) -> list[dict]:
    args = [str(bag), "--policy", str(onnx_path), "--odom-topic", "/odom", "--goal-topic",
            "/goal_pose", "--depth-topic", "/camera/depth/image_raw", "--camera-info-topic",
            "/camera/depth/camera_info", "--velocity-from", "odometry", "--no-plot",
            "--out", str(out), *extra]
    assert replay.main(args) == 0
    return list(csv.DictReader(open(out / "commands.csv")))


def _cmd(rows) -> list[tuple[str, str, str]]:
    return [(r["status"], r["linear_m_s"], r["angular_rad_s"]) for r in rows]


# --------------------------------------------------------------------------- 1: one clock


def test_one_future_stamp_neither_disables_the_stale_stop_nor_freezes_the_history(square_onnx):
    pol = runtime.load(square_onnx["path"])
    goal = (3.0, 0.0)
    fast = pol.act(OPEN, goal=goal, stamp_s=100.0, now_s=100.0)
    assert pol.status == "ok" and fast.linear > 0.5
    # one frame stamped 1000 s ahead (a glitch): refused, counted, the robot stops
    assert pol.act(OPEN, goal=goal, stamp_s=1100.0, now_s=100.1) == (0, 0)
    assert pol.status == "future_stamp" and pol.faults["future_stamp"] == 1
    assert pol.last_frame_s == 100.0 and pol.frames == 1
    assert pol.act(None, goal=goal, now_s=100.15) == (0, 0) and pol.status == "future_stamp"
    # the next correctly stamped frame, of a near wall, enters the history and is acted on
    slow = pol.act(NEAR, goal=goal, stamp_s=100.2, now_s=100.2)
    np.testing.assert_array_equal(pol.history[-1], envsim.depth_mm_to_m(NEAR))
    want = pol.model.run(pol.history[None], [[0.0, 0.0]], [goal])["action"][0]
    assert pol.status == "ok" and slow == tuple(float(v) for v in want) and slow != fast
    # and a camera that dies then still stops the robot
    assert pol.act(None, goal=goal, now_s=100.6) == slow and pol.status == "held"
    assert pol.act(None, goal=goal, now_s=100.71) == (0, 0) and pol.status == "stale"
    # within the tolerance a stamp slightly ahead (clock jitter) is a frame like any
    pol.act(OPEN, goal=goal, stamp_s=100.83, now_s=100.8)
    assert pol.status == "ok" and pol.last_frame_s == 100.83
    # ROS time as stamp_s while now_s defaults to time.monotonic(): never a reference
    other = pol.spawn()
    assert other.act(OPEN, goal=goal, stamp_s=T0_NS * 1e-9) == (0, 0)
    assert other.status == "future_stamp" and other.frames == 0


def test_non_finite_times_are_refused(square_onnx):
    pol = runtime.load(square_onnx["path"])
    pol.act(OPEN, goal=(3.0, 0.0), stamp_s=1.0, now_s=1.0)
    for kw, name in (({"stamp_s": math.nan, "now_s": 1.1}, "stamp_s=nan"),
                     ({"stamp_s": 1.1, "now_s": math.inf}, "now_s=inf")):
        with pytest.raises(runtime.StampError, match=f"{name}; must be a finite time"):
            pol.act(NEAR, goal=(3.0, 0.0), **kw)
    with pytest.raises(ValueError, match="stamp_s=nan; must be a finite time"):
        pol.push(NEAR, math.nan)
    with pytest.raises(runtime.FutureStampError, match=r"ahead of now .*tolerance 0.05 s"):
        pol.push(NEAR, 50.0, now_s=1.2)
    assert pol.frames == 1 and pol.last_frame_s == 1.0  # nothing refused entered
    with pytest.raises(ValueError, match=r"future_tolerance_s=0.6; allowed 0 <= s < "):
        runtime.Policy(pol.model, future_tolerance_s=0.6)


def test_the_stream_refuses_a_future_frame_without_dropping_the_good_ones(square_onnx):
    ctl = runtime.StreamController(runtime.load(square_onnx["path"]))
    ctl.on_goal(3.0, 0.0)
    ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 10.0, now_s=10.0)
    ctl.on_depth(OPEN, 10.0, now_s=10.0)
    assert ctl.tick(10.0).status == "ok"
    with pytest.raises(runtime.InputError, match="depth: the depth frame stamped 1010"):
        ctl.on_depth(OPEN, 1010.0, now_s=10.05)
    ctl.on_depth(NEAR, 10.08, now_s=10.08)  # between the glitch and the tick: kept
    t = ctl.tick(10.1)
    assert t.status == "ok" and t.faults == 1 and ctl.faults == {"future_stamp": 1}
    np.testing.assert_array_equal(ctl.policy.history[-1], envsim.depth_mm_to_m(NEAR))
    # without a receive time the tick checks it: refused, and the view's reference is the
    # last good frame's, so the next good frame is used
    ctl.on_depth(OPEN, 2000.0)
    assert ctl.tick(10.2).status == "future_stamp" and ctl.faults["future_stamp"] == 2
    assert ctl.tick(10.3).command == (0, 0)
    ctl.on_depth(OPEN, 10.35, now_s=10.35)
    assert ctl.tick(10.4).status == "ok"
    # odometry stamped ahead cannot keep a dead odometry from going stale
    with pytest.raises(runtime.InputError, match="odometry: the odometry stamped"):
        ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 500.0, now_s=10.45)
    assert ctl.tick(10.5).status == "future_stamp"
    ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 10.55, now_s=10.55)
    ctl.on_depth(OPEN, 10.55, now_s=10.55)
    assert ctl.tick(10.6).status == "ok"
    assert ctl.tick(11.2).status == "stale_odometry"
    with pytest.raises(runtime.InputError, match="stamp_s=nan; must be a finite time"):
        ctl.on_depth(OPEN, math.nan, now_s=11.2)
    with pytest.raises(ValueError, match="now_s=nan"):
        ctl.tick(math.nan)


def test_replay_of_a_bag_with_a_jumped_stamp(square_onnx, track, tmp_path):
    k = 12
    write_bag(tmp_path / "clean", track, gap_s=0.6, faults={k: "no_frame"})
    write_bag(tmp_path / "jump", track, gap_s=0.6, faults={k: "jump"})
    clean = _replay(tmp_path / "clean", square_onnx["path"], tmp_path / "rc")
    jump = _replay(tmp_path / "jump", square_onnx["path"], tmp_path / "rj")
    n = len(track["pose"])
    assert len(jump) == len(clean) == n + 6
    # the jumped frame stops the robot at its tick; every later frame is used as if it had
    # not come (the history is not frozen on it), and the camera's death still stops it
    assert jump[k]["status"] == "future_stamp" and float(jump[k]["linear_m_s"]) == 0.0
    assert clean[k]["status"] == "held"
    assert _cmd(jump[:k]) == _cmd(clean[:k]) and _cmd(jump[k + 1:]) == _cmd(clean[k + 1:])
    assert [r["status"] for r in jump[k + 1:n]] == ["ok"] * (n - k - 1)
    assert [float(r["frame_age_s"]) for r in jump[k + 1:n]] == [0.0] * (n - k - 1)
    assert jump[-1]["status"] == "stale"
    assert [int(r["faults"]) for r in jump] == [0] * k + [1] * (n + 6 - k)


# --------------------------------------------------------------------------- 2: the contract


def test_the_node_ticks_at_the_contracts_period_and_refuses_another(square_onnx,
                                                                    waypoint_onnx):
    from runtime.bridge import plan_node, tick_period_s

    sq = runtime.Model(square_onnx["path"]).contract
    wp = runtime.Model(waypoint_onnx["path"]).contract
    assert (sq.dt_s, wp.dt_s, wp.goal_input) == (0.1, 0.2, "waypoint")
    assert tick_period_s(wp, 0.0) == tick_period_s(wp, None) == tick_period_s(wp, 5.0) == 0.2
    with pytest.raises(ValueError, match=r"rate_hz=10.0; the policy acts every "
                                         r"control.dt_s=0.2 s \(5 Hz\)"):
        tick_period_s(wp, 10.0)
    kw = {"depth_topic": "/d", "depth_topics": [""], "camera_info_topic": "/i",
          "camera_info_topics": [""], "hfov_deg": 0.0}
    plan = plan_node(sq, "sq.onnx", rate_hz=0.0, path_topic="", **kw)
    assert (plan.period_s, plan.depth_topics, plan.path_topic) == (0.1, ["/d"], None)
    assert plan_node(wp, "wp.onnx", rate_hz=0.0, path_topic="/plan", **kw).period_s == 0.2
    # a waypoint policy without a path source, a goal policy with one: refused by name
    with pytest.raises(ValueError, match=r"'wp.onnx' was trained on waypoints .*give "
                                         r"path_topic \(a nav_msgs/Path"):
        plan_node(wp, "wp.onnx", rate_hz=0.0, path_topic="", **kw)
    with pytest.raises(ValueError, match=r"takes the goal itself .*path_topic='/plan'"):
        plan_node(sq, "sq.onnx", rate_hz=0.0, path_topic="/plan", **kw)


def test_a_waypoint_policy_is_fed_the_paths_next_waypoint(waypoint_onnx, track, tmp_path,
                                                          capsys):
    bag = tmp_path / "wp_bag"
    x0, y0, _ = track["pose"][0]
    gx, gy = track["goal"][0]
    corner = (x0 + 1.0, y0 - 1.0)
    write_bag(bag, track, gap_s=0.0, path_xy=[(x0, y0), corner, (gx, gy)])
    args = [str(bag), "--policy", str(waypoint_onnx["path"]), "--odom-topic", "/odom",
            "--goal-topic", "/goal_pose", "--depth-topic", "/camera/depth/image_raw",
            "--hfov", "60", "--no-plot"]
    assert replay.main([*args, "--out", str(tmp_path / "a")]) == 2
    assert "trained on waypoints" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert replay.main([*args, "--path-topic", "/path", "--out", str(tmp_path / "b")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "b" / "commands.csv")))
    # every 0.2 s of bag time (the contract's dt_s), aimed at the corner, not the goal
    assert len(rows) == 15
    assert float(rows[1]["t_s"]) - float(rows[0]["t_s"]) == pytest.approx(0.2)
    x, y, _ = track["pose"][0]
    assert float(rows[0]["waypoint_distance_m"]) == pytest.approx(
        math.hypot(corner[0] - x, corner[1] - y), abs=1e-5)
    # goal_distance_m stays the goal's own
    assert float(rows[0]["goal_distance_m"]) == pytest.approx(math.hypot(gx - x, gy - y),
                                                              abs=1e-5)
    assert rows[0]["status"] == "ok"


def test_a_waypoint_policy_stops_at_the_goal_not_at_a_waypoint(waypoint_onnx, tmp_path):
    """With a goal radius (0.6 m) wider than the look-ahead (0.5 m), a waypoint 0.55 m ahead
    is within the radius: the robot drives on, and stops only within 0.6 m of the path's
    last point."""
    edit_contract(waypoint_onnx["path"], tmp_path / "wide.onnx",
                  lambda raw: raw["control"].update(goal_radius_m=0.6))
    pol = runtime.load(tmp_path / "wide.onnx")
    assert pol.contract.goal_radius_m == 0.6 and pol.contract.goal_input == "waypoint"
    ctl = runtime.StreamController(pol)
    ctl.on_path([(0.0, 0.0), (0.55, 0.0), (5.0, 0.0)])
    ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, now_s=1.0)
    ctl.on_depth(OPEN, 1.0, now_s=1.0)
    t = ctl.tick(1.0)
    assert t.status == "ok", t
    assert t.goal_distance_m == pytest.approx(5.0) and t.waypoint_distance_m == pytest.approx(
        0.55)
    ctl.on_odometry(4.5, 0.0, 0.0, 0.0, 0.0, 1.1, now_s=1.1)
    ctl.on_depth(OPEN, 1.1, now_s=1.1)
    t = ctl.tick(1.1)
    assert t.status == "goal_reached" and t.command == (0, 0)
    assert t.goal_distance_m == pytest.approx(0.5)
    # the look-ahead is a parameter: 1 m skips the near waypoint for the goal
    far = runtime.StreamController(pol.spawn(), waypoint_lookahead_m=1.0)
    far.on_path([(0.0, 0.0), (0.55, 0.0), (5.0, 0.0)])
    far.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, now_s=1.0)
    far.on_depth(OPEN, 1.0, now_s=1.0)
    assert far.tick(1.0).waypoint_distance_m == pytest.approx(5.0)


# --------------------------------------------------------------------------- 3: bad messages


def _messages():
    from rosbags.typesys import Stores, get_typestore

    T = get_typestore(Stores.ROS2_HUMBLE).types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Pose, V3, Tw = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Vector3"], \
        T["geometry_msgs/msg/Twist"]

    def header(t):
        return Header(stamp=Time(sec=int(t), nanosec=round((t % 1) * 1e9)), frame_id="odom")

    def image(f, t, encoding="16UC1"):
        return T["sensor_msgs/msg/Image"](
            header=header(t), height=f.shape[0], width=f.shape[1], encoding=encoding,
            is_bigendian=0, step=2 * f.shape[1], data=f.astype("<u2").view(np.uint8).ravel())

    def odom(x, t):
        return T["nav_msgs/msg/Odometry"](
            header=header(t), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=Pose(position=P(x=x, y=0.0, z=0.0), orientation=Q(x=0.0, y=0.0, z=0.0,
                                                                       w=1.0)),
                covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=Tw(linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36)))

    def goal(x, y, t):
        return T["geometry_msgs/msg/PoseStamped"](header=header(t), pose=Pose(
            position=P(x=x, y=y, z=0.0), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)))

    def info(w, h, fx, t):
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(t), height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
            k=np.array([fx, 0, (w - 1) / 2, 0, fx, (h - 1) / 2, 0, 0, 1.0]),
            r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                      width=0, do_rectify=False))

    return image, odom, goal, info


def test_a_bad_message_is_counted_logged_at_a_bounded_rate_and_stops_the_robot(square_onnx):
    from runtime.bridge import MessageBridge

    image, odom, goal, info = _messages()
    model = runtime.Model(square_onnx["path"])
    lines = []
    bridge = None

    def make(frame):
        return runtime.Policy(model, bridge.cameras[0])

    bridge = MessageBridge(runtime.StreamController(make), model.contract,
                           log=lambda level, text: lines.append((level, text)),
                           wait_for_camera_info=True)
    assert bridge.period_s == 0.1
    sensor = np.full((128, 160), 4500, np.uint16)
    bridge.on_image(image(sensor, 0.0), 0, 0.0)  # no CameraInfo yet: waits, says so once
    bridge.on_image(image(sensor, 0.01), 0, 0.01)
    assert [t for _, t in lines] == ["view 0: waiting for its CameraInfo (or set hfov_deg)"]
    bridge.on_camera_info(info(160, 128, 0.0, 0.0), 0, 0.02)  # no focal length: counted
    assert bridge.cameras[0] is None and bridge.ctl.faults == {"bad_camera_info": 1}
    assert bridge.tick(0.02).status == "bad_input"  # stopped until good intrinsics come
    bridge.on_camera_info(info(160, 128, 138.56, 0.0), 0, 0.03)
    assert bridge.tick(0.03).status == "no_frame"
    bridge.on_goal(goal(3.0, 0.0, 0.0), 0.03)
    t = 0.1
    bridge.on_odometry(odom(0.0, t), t)
    bridge.on_image(image(sensor, t), 0, t)
    assert bridge.tick(t).status == "ok"
    lines.clear()
    # 30 s of bad frames at 10 Hz: an encoding it does not take, then frames of another
    # size than the CameraInfo's; then NaN odometry. No exception leaves a callback.
    statuses = []
    for k in range(1, 301):
        t = 0.1 + 0.1 * k
        bridge.on_odometry(odom(math.nan if k > 200 else 0.0, t), t)
        bad = image(sensor, t, "rgb8") if k <= 100 else image(sensor[:, :80], t)
        bridge.on_image(bad if k <= 200 else image(sensor, t), 0, t)
        tick = bridge.tick(t)
        statuses.append((tick.status, tick.command))
    assert set(statuses) == {("bad_input", (0.0, 0.0))}
    assert bridge.ctl.faults == {"bad_camera_info": 1, "bad_depth": 200, "bad_odometry": 100}
    # one line per kind every 5 s (and the stops), each saying how many it left out
    warns = [t for lv, t in lines if lv == "warn"]
    depth = [t for t in warns if "bad_depth" in t]
    assert 4 <= len(depth) <= 6 and len([t for t in warns if "bad_odometry" in t]) == 2
    assert "encoding 'rgb8' is not supported; allowed: 16UC1" in depth[0]
    assert any("shape (128, 80) does not match the sensor's (128, 160)" in t for t in warns)
    assert "odometry x=nan; must be a finite number" in [
        t for t in warns if "bad_odometry" in t][0]
    assert "(49 more since the last such line)" in depth[1]
    assert len(lines) < 30
    # good inputs again: it drives on
    t += 0.1
    bridge.on_odometry(odom(0.0, t), t)
    bridge.on_image(image(sensor, t), 0, t)
    assert bridge.tick(t).status == "ok"


def test_replay_of_a_bag_with_bad_messages_goes_on(square_onnx, track, tmp_path, capsys):
    bad = {8: "encoding", 14: "size", 20: "nan_odometry"}
    write_bag(tmp_path / "bad", track, gap_s=0.3, faults=bad)
    # the same bag with those messages left out: what the replay should see of it
    write_bag(tmp_path / "clean", track, gap_s=0.3, faults={
        8: "no_frame", 14: "no_frame", 20: "no_odometry"})
    rows = _replay(tmp_path / "bad", square_onnx["path"], tmp_path / "rb")
    err = capsys.readouterr().err
    clean = _replay(tmp_path / "clean", square_onnx["path"], tmp_path / "rc")
    assert len(rows) == len(clean) == len(track["pose"]) + 3
    for k in bad:
        assert rows[k]["status"] == "bad_input" and float(rows[k]["linear_m_s"]) == 0.0
    others = [i for i in range(len(rows)) if i not in bad]
    assert [_cmd(rows)[i] for i in others] == [_cmd(clean)[i] for i in others]
    assert [rows[i]["status"] for i in others[:-3]] == ["ok"] * (len(others) - 3)
    assert rows[-1]["faults"] == "3"
    assert "encoding 'rgb8' is not supported" in err and "odometry x=nan" in err
    # the wrong size follows the wrong encoding on the same input within the log period: it is
    # refused and counted (above), its line left out
    assert err.count("bad_depth") == 1 and "shape (64, 40)" not in err


# --------------------------------------------------------------------------- 4: contracts


def _raw(square_onnx) -> dict:
    return json.loads(json.dumps(square_onnx["contract"]))


def _meta(text: str) -> dict:
    return {KEY_FORMAT: "depthswarm.policy.onnx", KEY_CONTRACT: text}


def test_an_untrusted_contract_is_a_contract_error(square_onnx):
    raw = _raw(square_onnx)
    text = json.dumps(raw)
    assert Contract.from_metadata(_meta(text)).width == 80
    deep = text[:-1] + ', "x": ' + "[" * 100_000 + "]" * 100_000 + "}"
    with pytest.raises(ContractError, match="nested"):
        Contract.from_metadata(_meta(deep))
    big = text.replace('"low": [0.0', '"low": [' + "9" * 400, 1)
    assert big != text
    with pytest.raises(ContractError, match="400-character number 999999999999"):
        Contract.from_metadata(_meta(big))
    wide = text.replace('"width": 80', '"width": ' + "8" * 5000, 1)
    with pytest.raises(ContractError, match="5000-character number"):
        Contract.from_metadata(_meta(wide))
    with pytest.raises(ContractError, match="has NaN; allowed finite numbers"):
        Contract.from_metadata(_meta(text.replace('"low": [0.0', '"low": [NaN', 1)))
    # parsed values given directly
    with pytest.raises(ContractError, match=r"action box low=\[1000.*not booleans"):
        Contract.from_dict({**raw, "action": {**raw["action"], "low": [10 ** 400, 0.0]}})
    with pytest.raises(ContractError, match=r"depth.width=<an integer of about 5000 digits>"):
        Contract.from_dict({**raw, "depth": {**raw["depth"], "width": 10 ** 5000}})
    with pytest.raises(ContractError, match=r"action box low=\[False, True\]"):
        Contract.from_dict({**raw, "action": {**raw["action"], "low": [False, True],
                                              "high": [True, 2.0]}})
    shape = [None, 10.0, 64, 80]
    with pytest.raises(ContractError, match=r"input depth_m shape \[None, 10.0, 64, 80\]; "
                                            r"expected \['batch', 10, 64, 80\] \(integer"):
        Contract.from_dict({**raw, "inputs": {**raw["inputs"], "depth_m": shape}})
    with pytest.raises(ContractError, match="input velocity shape"):
        Contract.from_dict({**raw, "inputs": {**raw["inputs"], "velocity": [None, True]}})


def _with_contract(square_onnx, raw_text: str, path):
    m = onnx.load(str(square_onnx["path"]))
    for p in m.metadata_props:
        if p.key == KEY_CONTRACT:
            p.value = raw_text
    onnx.save(m, str(path))
    return path


def test_a_graph_that_the_contract_does_not_describe_is_refused_at_load(square_onnx,
                                                                        tmp_path):
    raw = _raw(square_onnx)
    # the contract claims a 96x72 camera; the graph takes 80x64
    raw["depth"].update(width=96, height=72)
    raw["inputs"]["depth_m"] = [raw["inputs"]["depth_m"][0], 10, 72, 96]
    f = _with_contract(square_onnx, json.dumps(raw), tmp_path / "lying.onnx")
    with pytest.raises(ContractError, match=r"lying.onnx: the graph's input depth_m is "
                                            r"tensor\(float\) of shape \['.*', 10, 64, 80\]; "
                                            r"the contract says float32 \(batch, 10, 72, 96\)"):
        runtime.load(f)
    # and a deeply nested contract in a real file
    text = json.dumps(_raw(square_onnx))[:-1] + ', "x": ' + "[" * 50_000 + "]" * 50_000 + "}"
    with pytest.raises(ContractError, match="nested"):
        runtime.load(_with_contract(square_onnx, text, tmp_path / "deep.onnx"))


def test_replay_rate_zero_is_refused(square_onnx, track, tmp_path, capsys):
    bag = tmp_path / "b"
    write_bag(bag, {k: v[:3] for k, v in track.items()}, gap_s=0.0)
    base = [str(bag), "--policy", str(square_onnx["path"]), "--odom-topic", "/odom",
            "--goal-topic", "/goal_pose", "--depth-topic", "/camera/depth/image_raw",
            "--no-plot", "--out", str(tmp_path / "o")]
    for rate in ("0", "nan", "-5"):
        assert replay.main([*base, "--rate", rate]) == 2
        assert f"--rate {float(rate)!r}; allowed 0.1..1000 Hz" in capsys.readouterr().err


# --------------------------------------------------------------------------- 5: more faults


def test_a_frame_pushed_without_now_and_ahead_of_acts_now_is_a_clock_fault(square_onnx):
    pol = runtime.load(square_onnx["path"])
    goal = (3.0, 0.0)
    pol.act(OPEN, goal=goal, stamp_s=100.0, now_s=100.0)
    pol.push(OPEN, 1e6)  # no now_s: nothing to compare it with there
    assert pol.act(None, goal=goal, now_s=100.1) == (0, 0)
    assert pol.status == "future_stamp" and pol.faults["future_stamp"] == 1
    assert pol.frames == 0 and pol.last_frame_s is None  # the history holding it is gone
    assert pol.act(None, goal=goal, now_s=100.15) == (0, 0) and pol.status == "future_stamp"
    pol.act(NEAR, goal=goal, stamp_s=100.2, now_s=100.2)
    assert pol.status == "ok" and pol.last_frame_s == 100.2
    assert (pol.history == envsim.depth_mm_to_m(NEAR)).all()


def test_the_controller_refuses_by_the_policys_tolerance(square_onnx):
    model = runtime.Model(square_onnx["path"])
    pol = runtime.Policy(model, future_tolerance_s=0.2)
    ctl = runtime.StreamController(pol)
    assert ctl.future_tolerance_s == 0.2
    ctl.on_goal(3.0, 0.0)
    ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 10.0, now_s=10.0)
    ctl.on_depth(OPEN, 10.1, now_s=10.0)  # 0.1 s ahead: within the policy's 0.2 s
    assert ctl.tick(10.0).status == "ok" and ctl.faults == {}
    with pytest.raises(runtime.InputError, match="tolerance 0.2 s"):
        ctl.on_depth(OPEN, 10.45, now_s=10.2)
    assert ctl.faults == {"future_stamp": 1} and ctl.tick(10.2).status == "future_stamp"
    with pytest.raises(ValueError, match="but the policy's is 0.2 s: give it to the Policy"):
        runtime.StreamController(pol, future_tolerance_s=0.05)
    with pytest.raises(ValueError, match=r"future_tolerance_s=0.5; allowed 0 <= s < 0.5 s"):
        runtime.StreamController(lambda frame: pol, future_tolerance_s=0.5)
    # a short stale_after_s gets a tolerance below it
    assert runtime.Policy(model, stale_after_s=0.04).future_tolerance_s == 0.02
    assert runtime.Policy(model).future_tolerance_s == runtime.FUTURE_TOLERANCE_S


def test_a_first_frame_no_camera_can_be_made_of_is_refused_not_raised(square_onnx):
    """The node with hfov_deg makes its camera from the first frame's size: a first frame of
    0 rows, or wider than any camera, is counted and stops the robot; the next good frame
    makes the policy."""
    from runtime.bridge import MessageBridge
    from runtime.preprocess import MAX_SIDE_PX

    image, odom, goal, _ = _messages()
    model = runtime.Model(square_onnx["path"])

    def make(frame):
        return runtime.Policy(model, runtime.Camera.from_fov(frame.shape[1], frame.shape[0],
                                                             60.0))

    lines = []
    bridge = MessageBridge(runtime.StreamController(make), model.contract,
                           log=lambda level, text: lines.append(text))
    bridge.on_goal(goal(3.0, 0.0, 0.0), 0.0)
    bridge.on_odometry(odom(0.0, 0.1), 0.1)
    bridge.on_image(image(np.zeros((0, 80), np.uint16), 0.1), 0, 0.1)
    bridge.on_image(image(np.zeros((1, MAX_SIDE_PX + 1), np.uint16), 0.11), 0, 0.11)
    assert bridge.ctl.policy is None and bridge.ctl.faults == {"bad_depth": 2}
    assert "camera height=0; allowed integers 1..8192" in lines[0]
    assert bridge.tick(0.12).status == "bad_input"
    bridge.on_image(image(OPEN, 0.13), 0, 0.13)  # not made of the bad first frames
    assert bridge.ctl.policy is not None and bridge.ctl.policy.camera.height == 64
    assert bridge.tick(0.14).status == "ok"


def test_messages_that_differ_in_what_they_say_share_one_log_line(square_onnx):
    """The log throttle is per kind of fault and input, not per message text: 10 s of frames
    each with another unknown encoding give two lines, not a hundred."""
    from runtime.bridge import MessageBridge

    image, _, _, _ = _messages()
    model = runtime.Model(square_onnx["path"])
    lines = []
    bridge = MessageBridge(runtime.StreamController(runtime.Policy(model)), model.contract,
                           log=lambda level, text: lines.append(text))
    for k in range(100):
        bridge.on_image(image(OPEN, k / 10, "x" + chr(97 + k // 26) + chr(97 + k % 26)), 0,
                        k / 10)
    assert bridge.ctl.faults == {"bad_depth": 100}
    assert len(lines) == 2 and "(49 more since the last such line)" in lines[1], lines


def test_replay_of_a_bag_whose_every_frame_is_refused_says_why(square_onnx, track, tmp_path,
                                                                capsys):
    write_bag(tmp_path / "b", {k: v[:4] for k, v in track.items()}, gap_s=0.0,
              faults=dict.fromkeys(range(4), "encoding"))
    args = [str(tmp_path / "b"), "--policy", str(square_onnx["path"]), "--odom-topic", "/odom",
            "--goal-topic", "/goal_pose", "--depth-topic", "/camera/depth/image_raw",
            "--no-plot", "--out", str(tmp_path / "o")]
    assert replay.main(args) == 2
    err = capsys.readouterr().err
    assert ("--depth-topic '/camera/depth/image_raw': all 4 of its messages were refused; the "
            "last: depth: depth image encoding 'rgb8' is not supported") in err, err
