"""camera.views: a rig of pinhole depth cameras side by side, rendered for real."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
import torch
from built_policies import random_checkpoint  # tests/built_policies.py

import envsim
import runtime
from evaluation import core as E
from evaluation.closed_loop import load_onnx_policy
from learner import config as C
from learner.export import export_onnx
from learner.main import main as train
from runtime import Camera, Resampler
from runtime import contract as RC

OTHERS = (
    envsim.RobotSpec((1.5, 1.2, 0.0), (-3.0, -3.0)),    # ahead and to the left
    envsim.RobotSpec((-0.6, 1.8, 0.0), (-3.0, 3.0)),    # left, a little behind
    envsim.RobotSpec((0.4, -2.0, 0.0), (3.0, -3.0)))    # to the right
OBSTACLES = (envsim.CylinderObstacle((2.0, -0.5), 0.3),)
HEADING = 0.3


def first_frame(views: int, hfov: float, width: int, xy=(0.0, 0.0), heading=HEADING,
                obstacles=OBSTACLES) -> np.ndarray:
    spec = envsim.ScenarioSpec("rig", robots=(envsim.RobotSpec((*xy, heading), (3.0, 3.0)),
                                              *OTHERS), obstacles=obstacles)
    cam = envsim.CameraConfig(width=width, height=40, hfov_deg=hfov, views=views)
    env = envsim.SwarmEnv(spec, config=envsim.EnvConfig(camera=cam), seed=0)
    try:
        obs = env.reset(seed=0)
        assert obs.depth_mm.shape == (4, cam.history, 40, width)
        return obs.depth_mm[0, -1].copy()
    finally:
        env.close()


@pytest.mark.parametrize("views, hfov", [(2, 180.0), (2, 200.0), (3, 180.0)])
def test_each_view_is_a_single_camera_at_the_rigs_centre_turned_by_its_yaw(views, hfov):
    w, per = 80, hfov / views
    rig = first_frame(views, hfov, views * w)
    spec = envsim.CameraConfig(width=views * w, height=40, hfov_deg=hfov, views=views)
    assert spec.view_width == w and spec.view_hfov_deg == pytest.approx(per)
    assert spec.view_yaws_deg() == pytest.approx(
        [((views - 1) / 2 - v) * per for v in range(views)])
    f = envsim.constants.CAMERA_FORWARD_M
    for v, yaw in enumerate(spec.view_yaws_deg()):
        # a one-camera robot turned by the view's yaw, moved so its camera is the rig's
        a = HEADING + math.radians(yaw)
        xy = (f * (math.cos(HEADING) - math.cos(a)), f * (math.sin(HEADING) - math.sin(a)))
        one = first_frame(1, per, w, xy=xy, heading=a)
        np.testing.assert_array_equal(rig[:, v * w:(v + 1) * w], one)
    # not a trivial picture: near robots show in more than one view
    near = [(rig[:, v * w:(v + 1) * w] < 3000).mean() for v in range(views)]
    assert sum(x > 0.01 for x in near) >= 2


def test_no_blind_lane_at_the_seam():
    """A 10 cm pole dead ahead, where the two views of a 2-camera rig meet, is seen."""
    ahead = (2.0 * math.cos(HEADING), 2.0 * math.sin(HEADING))
    pole = (envsim.CylinderObstacle(ahead, 0.05),)
    rig = first_frame(2, 200.0, 160, obstacles=pole)
    seam = rig[15:25, 76:84]  # the rows near the horizon, four columns each side
    assert seam.min() < 2200, seam  # the pole at ~2 m, not the far wall


def test_view_settings_that_do_not_tile_are_refused_by_name():
    for kw, needle in (({"width": 150, "views": 4}, "camera.width=150"),
                       ({"width": 160, "views": 2, "hfov_deg": 240.0}, "at most 200"),
                       ({"width": 160, "views": 5}, "camera.views=5"),
                       ({"width": 160, "views": 1, "hfov_deg": 200.0}, "per view")):
        with pytest.raises(ValueError, match=needle):
            envsim.CameraConfig(height=40, **kw)


@pytest.mark.slow
def test_a_rig_policy_trains_and_evaluates(tiny_args, tmp_path):
    run = tmp_path / "run"
    assert train([*tiny_args, "--run-dir", str(run), "--total-steps", "32",
                  "--set", "env.camera.width=96", "--set", "env.camera.height=40",
                  "--set", "env.camera.hfov_deg=200.0", "--set", "env.camera.views=2"]) == 0
    from evaluation.core import load_policy
    from evaluation.evaluate import evaluate
    pol = load_policy(run / "checkpoints" / "latest.pt")
    assert (pol.net.height, pol.net.width) == (40, 96)
    r = evaluate(pol, "square", 1, max_steps=5)
    assert r["env"]["camera"]["views"] == 2 and r["robot_episodes"] == 4


# --------------------------------------------------------------------------- the robot runtime


@pytest.fixture(scope="module")
def rig_onnx(tmp_path_factory) -> dict:
    """A 2 x 100-degree rig policy (initialised, not trained: export and the runtime must
    agree with torch whatever the weights), noise-free so the runtime's frames are the env's."""
    tmp = tmp_path_factory.mktemp("rig")
    cfg = C.apply(C.preset("default"), {"env": {"camera": {
        "width": 96, "height": 40, "hfov_deg": 200.0, "views": 2, "noise_scale": 0.0,
        "dropout": 0.0, "height_jitter_m": 0.0, "pitch_jitter_deg": 0.0}}})
    src = tmp / "rig.pt"
    net = random_checkpoint(cfg, src)
    return {"src": src, "net": net, **export_onnx(src, tmp / "rig.onnx")}


def test_a_rig_exports_its_views_in_the_contract(rig_onnx):
    d = rig_onnx["contract"]["depth"]
    assert rig_onnx["contract"]["format_version"] == 2
    assert (d["width"], d["hfov_deg"], d["views"], d["view_hfov_deg"]) == (96, 200.0, 2, 100.0)
    assert d["view_yaws_deg"] == [50.0, -50.0]  # the left view first, as the columns are
    assert d["vfov_deg"] == pytest.approx(envsim.constants.vertical_fov_deg(100.0, 48, 40))
    c = runtime.load(rig_onnx["path"]).contract
    assert (c.views, c.view_width, c.view_hfov_deg, c.view_yaws_deg) == (2, 48, 100.0,
                                                                         (50.0, -50.0))
    assert c.vfov_deg == pytest.approx(d["vfov_deg"])
    assert rig_onnx["max_abs_diff"] <= 1e-4


def test_a_single_camera_export_stays_format_version_1(rig_onnx):
    one = RC.Contract.from_dict(_contract_without_views(rig_onnx["contract"]))
    assert (one.views, one.view_width, one.view_yaws_deg) == (1, 96, (0.0,))


def _contract_without_views(raw: dict) -> dict:
    raw = json.loads(json.dumps(raw))
    for k in ("views", "view_hfov_deg", "view_yaws_deg"):
        raw["depth"].pop(k)
    raw["format_version"], raw["depth"]["hfov_deg"] = 1, 120.0
    return raw


def test_a_contract_without_views_is_never_read_as_one_camera_by_mistake(rig_onnx):
    raw = json.loads(json.dumps(rig_onnx["contract"]))
    raw["depth"].pop("views")  # version 2 is a rig: views must be there
    with pytest.raises(RC.ContractError, match="lacks 'depth.views'"):
        RC.Contract.from_dict(raw)
    raw = _contract_without_views(rig_onnx["contract"])
    raw["depth"]["view_yaws_deg"] = [0.0]  # a rig's key in a version-1 contract
    with pytest.raises(RC.ContractError, match="view_yaws_deg needs format_version 2"):
        RC.Contract.from_dict(raw)


def test_bad_rig_contracts_and_inputs_are_refused_by_name(rig_onnx):
    good = rig_onnx["contract"]
    for change, needle in (
            ({"format_version": 1}, "depth.views needs format_version 2"),
            ({"depth": {"views": 5}}, r"depth.views=5 is out of range; allowed 2..4"),
            ({"depth": {"views": 1}}, r"depth.views=1 is out of range; allowed 2..4"),
            ({"depth": {"views": 4, "width": 95}}, "width=95 does not split into depth.views=4"),
            ({"depth": {"views": 3, "view_hfov_deg": 200 / 3}},
             r"view_yaws_deg=\[50.0, -50.0\]; expected 3 yaws"),
            ({"depth": {"view_yaws_deg": [50.0, "x"]}}, "view_yaws_deg"),
            ({"depth": {"view_yaws_deg": [-50.0, 50.0]}}, r"the leftmost first: \[50.0, -50.0\]"),
            ({"depth": {"view_hfov_deg": 30.0}}, "view_hfov_deg=30.0; expected .* 100"),
            ({"depth": {"hfov_deg": 400.0}}, "depth.hfov_deg=400.0 is out of range")):
        raw = json.loads(json.dumps(good))
        for k, v in change.items():
            if isinstance(v, dict):
                raw[k].update(v)
            else:
                raw[k] = v
        with pytest.raises(RC.ContractError, match=needle):
            RC.Contract.from_dict(raw, "rig.onnx")
    with pytest.raises(ValueError, match=r"sees 2 camera views .*one runtime.Camera per view"):
        runtime.load(rig_onnx["path"], Camera.from_fov(640, 480, 100.0))
    pol = runtime.load(rig_onnx["path"])
    with pytest.raises(runtime.FrameError, match=r"give one depth frame per view.*got 3 frames"):
        pol.act([np.zeros((40, 48), np.uint16)] * 3, goal=(1.0, 0.0), now_s=0.0)
    with pytest.raises(runtime.FrameError, match=r"shape \(40, 96\) does not match"):
        runtime.load(rig_onnx["path"], [Camera.from_fov(48, 40, 100.0)] * 2).act(
            [np.zeros((40, 96), np.uint16)] * 2, goal=(1.0, 0.0), now_s=0.0)


def test_the_runtime_feeds_each_view_into_its_columns(rig_onnx):
    rng = np.random.default_rng(1)
    left, right = (rng.integers(500, 4500, (40, 48)).astype(np.uint16) for _ in range(2))
    pol = runtime.load(rig_onnx["path"])
    both = pol.preprocess([left, right])
    assert both.shape == (40, 96)
    np.testing.assert_array_equal(both, pol.preprocess(np.hstack([left, right])))
    np.testing.assert_array_equal(both[:, :48], envsim.depth_mm_to_m(left))
    # Sensors of their own geometry: each is resampled into its own view's columns.
    big = [Camera.from_fov(480, 400, 100.0), Camera.from_fov(320, 240, 110.0)]
    with pytest.warns(RuntimeWarning, match="view 1's sensor"):
        runtime.load(rig_onnx["path"], [big[0], Camera.from_fov(320, 240, 70.0)])
    sensed = runtime.load(rig_onnx["path"], big)
    frames = [rng.integers(200, 9000, (k.height, k.width)).astype(np.uint16) for k in big]
    img = sensed.preprocess(frames)
    for v, (k, f) in enumerate(zip(big, frames, strict=True)):
        c = sensed.contract
        one = Resampler(k, sensed.target, c.min_range_m, c.max_range_m)  # view by view
        np.testing.assert_array_equal(img[:, v * 48:(v + 1) * 48], one(f))
    cmd = sensed.act(frames, goal=(2.0, 0.2), now_s=0.0)
    assert sensed.status == "ok" and np.isfinite(cmd).all()
    assert sensed.spawn().cameras == tuple(big)
    with torch.no_grad():
        want = rig_onnx["net"](torch.from_numpy(sensed.history[None]),
                               torch.zeros(1, 2), torch.tensor([[2.0, 0.2]]))[0][0].numpy()
    lo, hi = sensed.contract.action_low, sensed.contract.action_high
    assert np.abs(np.clip(want, lo, hi) - np.asarray(cmd)).max() <= 1e-4


def test_a_rig_drives_the_sim_through_the_runtime_like_the_checkpoint(rig_onnx):
    from evaluation.evaluate import evaluate
    pol = load_onnx_policy(rig_onnx["path"])
    env = envsim.SwarmEnv(E.resolve_scenario("square"), E.eval_env_config(pol.train_config, 50),
                          seed=0)
    obs = env.reset(seed=0)
    ctl = pol.controller()
    ctl.reset(env)
    ctl.act(env)
    # each robot's two views, side by side, are what the env observed, and what its
    # runtime policy was given
    frames = ctl._frames.reshape(4, 2, 40, 48).transpose(0, 2, 1, 3).reshape(4, 40, 96)
    np.testing.assert_array_equal(frames, obs.depth_mm[:, -1])
    for i in range(4):
        np.testing.assert_array_equal(ctl.policies[i].history[-1],
                                      envsim.depth_mm_to_m(obs.depth_mm[i, -1]))
    ctl.close()
    env.close()
    onnx_r = evaluate(str(rig_onnx["path"]), "square", 1, seed=4, max_steps=60)
    pt_r = evaluate(rig_onnx["src"], "square", 1, seed=4, max_steps=60)
    assert onnx_r["env"]["camera"]["views"] == 2
    assert [e["steps"] for e in onnx_r["per_episode"]] == [e["steps"] for e in
                                                           pt_r["per_episode"]]
    assert onnx_r["mean_speed"] == pytest.approx(pt_r["mean_speed"], abs=1e-4)
    assert onnx_r["mean_speed"] > 0.05  # the robots moved: a real comparison


def test_the_cameras_of_one_rig_jitter_together():
    cam = envsim.CameraConfig(width=160, height=40, hfov_deg=200.0, views=2,
                              height_jitter_m=0.02, pitch_jitter_deg=2.0)
    spec = envsim.ScenarioSpec("rig", robots=(envsim.RobotSpec((0.0, 0.0, 0.0), (3.0, 3.0)),
                                              *OTHERS))
    env = envsim.SwarmEnv(spec, config=envsim.EnvConfig(camera=cam), seed=0)
    try:
        env.reset(seed=3)
        m = env.model
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"robot_{i}/depth{v}")
               for i in range(4) for v in range(2)]
        z = m.cam_pos[ids, 2].reshape(4, 2)
        np.testing.assert_array_equal(z[:, 0], z[:, 1])  # one mount per robot
        assert len(set(z[:, 0].round(9))) == 4  # drawn per robot
        # the same pitch: the angle between each view's up axis and world z is the same
        up = np.array([envsim_up(m.cam_quat[k]) for k in ids]).reshape(4, 2)
        np.testing.assert_allclose(up[:, 0], up[:, 1], atol=1e-9)
        assert up.std() > 1e-4
    finally:
        env.close()


def envsim_up(quat: np.ndarray) -> float:
    """The z component of a camera's up axis (its y) in the body frame."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return float(mat.reshape(3, 3)[2, 1])


# --------------------------------------------------------------------------- bag replay


@pytest.fixture(scope="module")
def rig_track(rig_onnx) -> dict:
    """robot_0 of the square driven by the rig's torch net: newest frame, pose, goal, velocity
    and (clipped) action at every step until it leaves or 40 steps pass."""
    pol = E.load_policy(rig_onnx["src"])
    env = envsim.SwarmEnv(E.resolve_scenario("square"), E.eval_env_config(pol.train_config, 400),
                          seed=3)
    o = env.reset(seed=11)
    track = {k: [] for k in ("frame_mm", "pose", "goal", "velocity", "action")}
    while env.alive[0] and len(track["action"]) < 40:
        with torch.no_grad():
            act, _, _ = pol.net.act(envsim.depth_mm_to_m(o.depth_mm), o.velocity, o.goal,
                                    deterministic=True)
        track["frame_mm"].append(o.depth_mm[0, -1].copy())
        track["pose"].append(env.poses()[0])
        track["goal"].append(env.goals[0].copy())
        track["velocity"].append(o.velocity[0].copy())
        track["action"].append(env.check_actions(act.numpy())[0])
        o = env.step(act.numpy()).obs
    env.close()
    return {k: np.asarray(v) for k, v in track.items()}


def test_the_bag_replay_drives_a_rig_from_one_depth_topic_per_view(rig_onnx, rig_track,
                                                                   tmp_path, capsys):
    import csv

    from bagfiles import write_bag

    from runtime import replay

    n = len(rig_track["action"])
    assert n >= 20 and np.abs(rig_track["action"][:, 0]).max() > 0.05  # it drove somewhere
    bag = tmp_path / "rig_bag"
    # then view 1 dies while view 0 goes on: a rig with a dead camera must not drive
    write_bag(bag, rig_track, gap_s=1.0, views=2, view_hfov_deg=100.0, live_in_gap=(0,))
    base = [str(bag), "--policy", str(rig_onnx["path"]), "--odom-topic", "/odom",
            "--goal-topic", "/goal_pose", "--no-plot"]
    views = ["--depth-topic", "/camera0/depth/image_raw", "--depth-topic",
             "/camera1/depth/image_raw"]
    info = ["--camera-info-topic", "/camera0/depth/camera_info", "--camera-info-topic",
            "/camera1/depth/camera_info"]
    assert replay.main([*base, *views, *info, "--out", str(tmp_path / "a")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "a" / "commands.csv")))
    assert len(rows) == n + 10 and [r["status"] for r in rows[:n]] == ["ok"] * n
    got = np.array([[float(r["linear_m_s"]), float(r["angular_rad_s"])] for r in rows])
    err = np.abs(got[:n] - rig_track["action"]).max()
    print(f"rig replay vs simulated torch actions over {n} steps: max |diff| = {err:.3g}")
    assert err <= 1e-4
    tail = [(r["status"], float(r["frame_age_s"])) for r in rows[n:]]
    assert all(s == "held" for s, age in tail if age < 0.45)
    assert all(s == "stale" for s, age in tail if age > 0.55) and tail[-1][0] == "stale"
    # the policy's own view size needs no camera info; one sensor FOV for both views is alike
    assert replay.main([*base, *views, "--out", str(tmp_path / "b")]) == 0
    assert replay.main([*base, "--depth-topic", "/camera0/depth/image_m", "--depth-topic",
                        "/camera1/depth/image_m", "--hfov", "100", "--out",
                        str(tmp_path / "c")]) == 0
    one_info = ["--camera-info-topic", "/camera0/depth/camera_info"]  # one for both views
    assert replay.main([*base, *views, *one_info, "--out", str(tmp_path / "f")]) == 0
    assert replay.main([*base, *views, *one_info, *one_info, "--out", str(tmp_path / "g")]) == 0
    for other in ("b", "c", "f", "g"):
        again = list(csv.DictReader(open(tmp_path / other / "commands.csv")))
        assert [(r["linear_m_s"], r["status"]) for r in again] == [
            (r["linear_m_s"], r["status"]) for r in rows]
    # the views swapped: the replay runs, and drives otherwise (the order matters)
    assert replay.main([*base, *views[2:], *views[:2], "--out", str(tmp_path / "d")]) == 0
    swapped = list(csv.DictReader(open(tmp_path / "d" / "commands.csv")))
    assert [r["angular_rad_s"] for r in swapped[:n]] != [r["angular_rad_s"] for r in rows[:n]]
    capsys.readouterr()
    # one depth topic for two views, or a topic twice, is refused by name
    assert replay.main([*base, *views[:2], "--out", str(tmp_path / "e")]) == 2
    err_text = capsys.readouterr().err
    assert "sees 2 camera views (yaws [50.0, -50.0] deg" in err_text
    assert "give --depth-topic once per view" in err_text and "got 1" in err_text
    assert replay.main([*base, *views[:2], *views[:2], "--out", str(tmp_path / "e")]) == 2
    assert "names a topic twice" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_the_node_and_the_replay_take_topics_by_one_rule(rig_onnx):
    """``topics_per_view`` is the rule both ``runtime.replay`` and ``runtime/ros2_node.py`` use:
    one topic per view, leftmost first; camera info may be one topic for all."""
    from runtime.stream import topics_per_view
    c = runtime.load(rig_onnx["path"]).contract
    left, right = "/cam_left/depth", "/cam_right/depth"
    assert topics_per_view([left, right], "depth_topics", c, "rig.onnx", False) == [left, right]
    assert topics_per_view(["/info"], "camera_info_topics", c, "rig.onnx", True) == ["/info"] * 2
    assert topics_per_view(["/info"] * 2, "camera_info_topics", c, "rig.onnx", True) == [
        "/info"] * 2
    with pytest.raises(ValueError, match=r"give depth_topics once per view.*got 1"):
        topics_per_view([left], "depth_topics", c, "rig.onnx", False)
    with pytest.raises(ValueError, match="depth_topics names a topic twice"):
        topics_per_view([left, left], "depth_topics", c, "rig.onnx", False)
    with pytest.raises(ValueError, match="camera_info_topics names a topic twice"):
        topics_per_view(["/a", "/a", "/b"], "camera_info_topics", c, "rig.onnx", True)


def test_a_rig_stream_waits_for_every_view_and_refuses_a_view_it_lacks(rig_onnx):
    from runtime import StreamController

    frame = np.full((40, 48), 3000, np.uint16)
    made = []
    ctl = StreamController(lambda frames: made.append(frames) or runtime.load(
        rig_onnx["path"]), views=2)
    ctl.on_depth(frame + 7, 0.0, view=1)
    ctl.reset()  # a new run before the policy was made forgets that frame too
    assert ctl.waiting_views == [0, 1]
    ctl.on_goal(3.0, 0.0)
    ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ctl.on_depth(frame, 0.0, view=0)
    assert ctl.policy is None and ctl.waiting_views == [1]
    assert ctl.tick(0.05).status == "no_frame"
    ctl.on_depth(frame + 1, 0.02, view=1)  # the policy is made from each view's first frame
    assert len(made) == 1 and [int(f[0, 0]) for f in made[0]] == [3000, 3001]
    tick = ctl.tick(0.1)
    assert tick.status == "ok" and tick.frame_age_s == pytest.approx(0.1)  # the older stamp
    ctl.on_depth(frame, 0.12, view=0)  # only one view since: the last command is held
    assert ctl.tick(0.2).status == "held" and ctl.waiting_views == [1]
    # a late view-1 frame (stamped before its last) cannot complete the set; a newer one can,
    # with view 0's newest
    ctl.on_depth(frame + 2, 0.01, view=1)
    assert ctl.tick(0.25).status == "held"
    ctl.on_depth(frame + 3, 0.22, view=1)
    tick = ctl.tick(0.3)
    assert tick.status == "ok" and tick.frame_age_s == pytest.approx(0.3 - 0.12)
    np.testing.assert_array_equal(ctl.policy.history[-1][:, 48:],
                                  envsim.depth_mm_to_m(frame + 3))
    # then view 1 dies: held, then stale after 0.5 s, and it is the view waited for
    for k in range(1, 8):
        ctl.on_depth(frame, 0.3 + 0.1 * k, view=0)
        ctl.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.3 + 0.1 * k)
        status = ctl.tick(0.3 + 0.1 * k).status
    assert status == "stale" and ctl.waiting_views == [1]
    with pytest.raises(ValueError, match=r"view=2; this controller has 2 view\(s\), allowed 0..1"):
        ctl.on_depth(frame, 0.3, view=2)
    with pytest.raises(ValueError, match="the policy sees 2 camera views"):
        StreamController(runtime.load(rig_onnx["path"]), views=1)
    # a rig Policy given whole sets (a list per message, or the side-by-side image) as before
    whole = StreamController(runtime.load(rig_onnx["path"]))
    whole.on_goal(3.0, 0.0)
    whole.on_odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    whole.on_depth([frame, frame + 1], 0.0)
    assert whole.tick(0.1).status == "ok"
    whole.on_depth(np.hstack([frame + 4, frame + 5]), 0.1)
    assert whole.tick(0.2).status == "ok"
    np.testing.assert_array_equal(whole.policy.history[-1],
                                  envsim.depth_mm_to_m(np.hstack([frame + 4, frame + 5])))


def test_narrowing_the_default_rig_without_views_1_warns_by_name(capsys):
    assert train(["--print-config", "--set", "env.camera.hfov_deg=87"]) == 0
    err = capsys.readouterr().err
    assert "[warn] env.camera.hfov_deg=87 with views=2 trains a rig of 2 views of 43.5 deg" in err
    assert "--set env.camera.views=1" in err
    for flags in ([], ["--preset", "paper"]):  # the default rig, the paper's one camera
        assert train(["--print-config", *flags]) == 0
        assert "[warn]" not in capsys.readouterr().err
    assert train(["--print-config", "--set", "env.camera.hfov_deg=87", "--set",
                  "env.camera.views=1", "--set", "env.camera.width=120"]) == 0
    assert "[warn]" not in capsys.readouterr().err
