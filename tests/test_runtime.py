"""The robot runtime: ONNX export and its contract, preprocessing against envsim's own depth,
history, goal frame, stops, bag replay, closed-loop evaluation and a torch-free install.

Real parts only: the kept 80x64 policy (release 4, its sensor noise off) and a release-1-format
stacked network, exported with torch's ONNX exporter, onnxruntime,
MuJoCo renders at sensor resolutions, rosbag2 files written and read with rosbags, and a
fresh virtual environment that pip-installs ``runtime/`` alone.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import venv
import warnings
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from bagfiles import T0_NS, write_bag  # tests/bagfiles.py
from built_policies import (  # tests/built_policies.py
    KEPT_80X64,
    quiet_80x64,
    random_checkpoint,
    stacked_checkpoint,
)

import envsim
import runtime
from evaluation import cli
from evaluation import core as E
from evaluation.closed_loop import RuntimeController, load_onnx_policy, parse_sensor
from evaluation.evaluate import evaluate
from learner import config as C
from learner.export import export_onnx
from runtime import Camera, Resampler
from runtime.contract import KEY_CONFIG, KEY_CONTRACT, KEY_FORMAT

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def square_ckpt(tmp_path_factory) -> Path:
    return quiet_80x64(tmp_path_factory.mktemp("pt") / "generalist_v4_quiet.pt")


@pytest.fixture(scope="module")
def square_onnx(tmp_path_factory, square_ckpt) -> dict:
    return export_onnx(square_ckpt, tmp_path_factory.mktemp("onnx") / "generalist_v4.onnx")


@pytest.fixture(scope="module")
def square_pt(square_ckpt) -> E.Policy:
    return E.load_policy(square_ckpt)


@pytest.fixture(scope="module")
def recorded(square_pt) -> dict:
    """>= 1,000 observations of the square driven by the torch policy, and robot_0's first
    episode step by step (its newest frame, pose, goal and action at every step)."""
    net = square_pt.net
    cfg = E.eval_env_config(square_pt.train_config, max_steps=400)
    env = envsim.SwarmEnv(E.resolve_scenario("square"), cfg, seed=3)
    obs_d, obs_v, obs_g = [], [], []
    track = {"frame_mm": [], "pose": [], "goal": [], "obs_goal": [], "velocity": [],
             "action": []}
    first = True
    o = env.reset(seed=11)
    while sum(len(v) for v in obs_v) < 1000:
        alive = env.alive.copy()
        act, _, _ = net.act(envsim.depth_mm_to_m(o.depth_mm[alive]), o.velocity[alive],
                            o.goal[alive], deterministic=True)
        actions = np.zeros((env.n_agents, 2), np.float32)
        actions[alive] = act.numpy()
        obs_d.append(o.depth_mm[alive])
        obs_v.append(o.velocity[alive])
        obs_g.append(o.goal[alive])
        if first and alive[0]:
            track["frame_mm"].append(o.depth_mm[0, -1].copy())
            track["pose"].append(env.poses()[0])
            track["goal"].append(env.goals[0].copy())
            track["obs_goal"].append(o.goal[0].copy())
            track["velocity"].append(o.velocity[0].copy())
            track["action"].append(env.check_actions(actions)[0])  # clipped to the box
        out = env.step(actions)
        o = out.obs
        if first and not env.alive[0]:
            first = False
        if env.done:
            o = env.reset()
    env.close()
    return {"depth_mm": np.concatenate(obs_d), "velocity": np.concatenate(obs_v),
            "goal": np.concatenate(obs_g), "track": {k: np.asarray(v) for k, v in
                                                      track.items()}}


# --------------------------------------------------------------------------- export


def test_onnx_matches_torch_on_1000_recorded_observations(square_onnx, square_pt, recorded):
    model = runtime.Model(square_onnx["path"])
    n = len(recorded["velocity"])
    assert n >= 1000
    worst = 0.0
    for s in range(0, n, 200):
        d = envsim.depth_mm_to_m(recorded["depth_mm"][s:s + 200])
        v, g = recorded["velocity"][s:s + 200], recorded["goal"][s:s + 200]
        got = model.run(d, v, g)
        with torch.no_grad():
            mean, log_std, _ = square_pt.net(torch.from_numpy(d), torch.from_numpy(v),
                                             torch.from_numpy(g))
        worst = max(worst, float(np.abs(got["action"] - mean.numpy()).max()))
        np.testing.assert_array_equal(got["log_std"], log_std.detach().numpy())
    print(f"ONNX vs torch on {n} recorded observations: max |diff| = {worst:.3g}")
    assert worst <= 1e-4
    assert square_onnx["max_abs_diff"] <= 1e-4


def test_exported_metadata_round_trip(square_onnx, square_pt, square_ckpt):
    # one camera: format version 1, no rig keys, so runtimes from before rigs read it
    assert square_onnx["contract"]["format_version"] == 1
    assert "views" not in square_onnx["contract"]["depth"]
    path = square_onnx["path"]
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert props[KEY_FORMAT] == "depthswarm.policy.onnx"
    raw = json.loads(props[KEY_CONTRACT])
    assert raw == square_onnx["contract"]
    c = runtime.Model(path).contract
    cam = E.eval_env_config(square_pt.train_config, 1).camera
    assert (c.width, c.height, c.hfov_deg, c.history) == (cam.width, cam.height, cam.hfov_deg,
                                                         cam.history) == (80, 64, 60.0, 10)
    assert (c.min_range_m, c.max_range_m) == (0.5, 4.5)
    assert c.action_low == (0.0, -math.pi / 2) and c.action_high == (1.0, math.pi / 2)
    assert c.encoder == "per_frame" and c.source_update == square_pt.update == 920
    assert c.goal_radius_m == 0.1 and c.dt_s == 0.1
    assert c.goal_input == raw["control"]["goal_input"] == "goal"
    # what to feed as the goal: a planner's waypoint for such a policy; absent = the goal
    for value, want in (("waypoint", "waypoint"), (None, "goal")):
        control = {k: v for k, v in raw["control"].items() if k != "goal_input"}
        if value is not None:
            control["goal_input"] = value
        assert runtime.Contract.from_dict({**raw, "control": control}).goal_input == want
    with pytest.raises(runtime.ContractError, match=r"control.goal_input='nope'; allowed: goal"):
        runtime.Contract.from_dict({**raw, "control": {**raw["control"], "goal_input": "nope"}})
    assert raw["scaling"] == {"depth_divisor_m": 4.5, "velocity_divisor": [1.0, math.pi / 2],
                              "goal_scale_m": 10.0, "goal_bearing": "sin, cos",
                              "inside_graph": True}
    assert raw["source"]["sha256"] == __import__("hashlib").sha256(
        square_ckpt.read_bytes()).hexdigest()
    assert C.loads(props[KEY_CONFIG]) == square_pt.train_config


def test_a_stacked_checkpoint_of_release_1s_format_exports_and_runs_as_torch(tmp_path):
    src = stacked_checkpoint(tmp_path / "release1.pt", release=1)
    r = export_onnx(src, tmp_path / "release1.onnx")
    c = runtime.Model(r["path"]).contract
    assert c.encoder == "stacked" and c.source_update == 90 and r["max_abs_diff"] <= 1e-4
    assert (c.width, c.height, c.hfov_deg, c.history) == (80, 64, 60.0, 10)
    assert r["contract"]["format_version"] == 1
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 4.5, (3, 10, 64, 80)).astype(np.float32)
    v = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
    g = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
    with torch.no_grad():
        mean, _, _ = E.load_policy(src).net(torch.from_numpy(d), torch.from_numpy(v),
                                            torch.from_numpy(g))
    got = runtime.Model(r["path"]).run(d, v, g)["action"]
    np.testing.assert_allclose(got, mean.numpy(), rtol=0, atol=1e-4)


def test_a_policy_with_another_camera_exports_its_own_contract(tmp_path):
    # A per-frame net trained (here: initialised) with a 96x72, 75 degree, 0.3-6 m camera.
    cfg = C.apply(C.preset("default"), {
        "env": {"camera": {"width": 96, "height": 72, "hfov_deg": 75.0, "min_range_m": 0.3,
                           "max_range_m": 6.0, "views": 1}},  # the default preset's is a rig
        "ppo": {"encoder": "per_frame"}})
    src = tmp_path / "wide.pt"
    net = random_checkpoint(cfg, src, update=7)
    r = export_onnx(src, tmp_path / "wide.onnx")
    # a 57-degree sensor leaves the sides of a 75-degree view blind: padded, with a warning
    with pytest.warns(RuntimeWarning, match=r"sees only 71% of the width .*96x72 at 75 deg"):
        pol = runtime.load(r["path"], Camera.from_fov(640, 480, 57.0))
    assert pol.padded_fraction > 0.29
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a sensor as wide as the view: no warning
        assert runtime.load(r["path"], Camera.from_fov(960, 720, 75.0)).padded_fraction < 1e-6
    c = pol.contract
    assert (c.width, c.height, c.hfov_deg, c.min_range_m, c.max_range_m) == (96, 72, 75.0, 0.3,
                                                                              6.0)
    assert c.encoder == "per_frame" and c.source_update == 7
    assert r["contract"]["policy"]["frame_features"] == net.frame_features > 0
    # The whole-history forward of the per-frame net agrees with torch.
    rng = np.random.default_rng(0)
    d = rng.uniform(0.3, 6.0, (16, 10, 72, 96)).astype(np.float32)
    v = rng.uniform(-1, 1, (16, 2)).astype(np.float32)
    g = rng.uniform(0, 5, (16, 2)).astype(np.float32)
    with torch.no_grad():
        mean = net(torch.from_numpy(d), torch.from_numpy(v), torch.from_numpy(g))[0].numpy()
    assert np.abs(pol.model.run(d, v, g)["action"] - mean).max() <= 1e-4
    frame = rng.integers(300, 6000, (480, 640)).astype(np.uint16)
    assert pol.preprocess(frame).shape == (72, 96)
    cmd = pol.act(frame, goal=(2.0, 0.3), now_s=0.0)
    assert pol.status == "ok" and 0 <= cmd.linear <= 1 and abs(cmd.angular) <= math.pi / 2


# --------------------------------------------------------------------------- preprocessing


def _frames(camera: envsim.CameraConfig, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Every robot's first frame (uint16 mm) in a scene with robots, a box and a pillar in
    view, and the robots' poses."""
    env = envsim.SwarmEnv(envsim.ScenarioSpec("pair", robots=(
        envsim.RobotSpec((-1.2, 0.0, 0.0), (3.0, 0.0)),
        envsim.RobotSpec((0.6, 0.35, math.pi), (-3.0, 0.0)),
        envsim.RobotSpec((-2.0, -2.5, 0.6), (3.0, 3.0)),
    ), obstacles=(envsim.BoxObstacle((-0.4, -1.6), half_size=(0.4, 0.2)),
                  envsim.CylinderObstacle((1.2, -2.0), radius_m=0.3))),
        envsim.EnvConfig(camera=camera), seed=seed)
    o = env.reset(seed=seed)
    poses = env.poses()
    env.close()
    return o.depth_mm[:, -1], poses


def test_preprocessing_matches_envsim_depth_for_the_same_scene():
    env80, p80 = _frames(envsim.CameraConfig())
    big, pbig = _frames(envsim.CameraConfig(width=800, height=640))
    paper, _ = _frames(envsim.CameraConfig(render_scale=10))
    np.testing.assert_array_equal(p80, pbig)
    want = envsim.depth_mm_to_m(env80)
    assert ((want > 0.5) & (want < 4.4)).mean() > 0.3  # objects and floor, not empty space
    target = Camera.from_fov(80, 64, 60.0)
    # Point sampling (the policy's training camera rendered at 80x64: render_scale=1).
    r = Resampler(Camera.from_fov(800, 640, 60.0), target, 0.5, 4.5, method="point")
    got = np.stack([r(f) for f in big])
    close = np.abs(got - want) <= 0.02
    print(f"point: {close.mean():.4%} of pixels within 2 cm of envsim's 80x64")
    assert close.mean() >= 0.99
    # The area mean of the same render is envsim's own render_scale=10 block mean (the
    # paper's path) to the millimetre; it differs from point sampling on the floor rows
    # near the far clip, where depth changes by metres per pixel.
    r = Resampler(Camera.from_fov(800, 640, 60.0), target, 0.5, 4.5, method="area")
    area = np.stack([r(f) for f in big])
    assert np.abs(area - envsim.depth_mm_to_m(paper)).max() <= 0.0011
    print(f"area vs envsim's 80x64: {(np.abs(area - want) <= 0.02).mean():.4%} within 2 cm")


@pytest.mark.parametrize("w,h,hfov,padded", [(512, 424, 70.6, False), (640, 480, 57.0, True)])
def test_fov_crop_and_pad_against_envsim(w, h, hfov, padded):
    """A Kinect v2 (wider: cropped) and a Kinect v1 (narrower: padded) frame of the same scene
    resampled to the policy's 60 degrees match envsim's 80x64 where the sensor sees."""
    env80, _ = _frames(envsim.CameraConfig())
    sens, _ = _frames(envsim.CameraConfig(width=w, height=h, hfov_deg=hfov))
    want = envsim.depth_mm_to_m(env80)
    r = Resampler(Camera.from_fov(w, h, hfov), Camera.from_fov(80, 64, 60.0), 0.5, 4.5)
    assert (r.padded_fraction > 0.1) == padded
    got = np.stack([r(f) for f in sens])
    # Policy pixels that lie wholly inside the sensor's view.
    ey, ex = r._ey, r._ex
    rows = (ey[:-1] >= 0) & (ey[1:] <= h)
    cols = (ex[:-1] >= 0) & (ex[1:] <= w)
    if padded:
        assert (~rows).sum() >= 6 and (~cols).sum() >= 2
    else:
        assert rows.all() and cols.all()
    inside = np.abs(got - want)[:, rows][:, :, cols] <= 0.02
    print(f"{w}x{h}@{hfov}: {inside.mean():.4%} within 2 cm, padded {r.padded_fraction:.1%}")
    assert inside.mean() >= 0.99


@pytest.mark.parametrize("method", ["point", "area"])
def test_padding_values(method):
    sensor, target = Camera.from_fov(640, 480, 57.0), Camera.from_fov(80, 64, 60.0)
    by_col = np.broadcast_to(1000 + np.arange(640, dtype=np.uint16), (480, 640)).copy()
    by_row = np.broadcast_to((600 + 5 * np.arange(480, dtype=np.uint16))[:, None],
                             (480, 640)).copy()
    edge = Resampler(sensor, target, 0.5, 4.5, method=method, pad="edge")
    far = Resampler(sensor, target, 0.5, 4.5, method=method, pad="far")
    outside_x = (edge._ex[1:] <= 0) | (edge._ex[:-1] >= 640)
    outside_y = (edge._ey[1:] <= 0) | (edge._ey[:-1] >= 480)
    assert outside_x.sum() == 4 and outside_y.sum() == 6  # 2 columns and 3 rows per side
    gx, gy = edge(by_col), edge(by_row)
    assert (gx[:, :2] == 1.0).all() and (gx[:, -2:] == np.float32(1.639)).all()
    assert (gy[:3] == 0.6).all() and (gy[-3:] == np.float32((600 + 5 * 479) / 1000)).all()
    fx, fy = far(by_col), far(by_row)
    assert (fx[:, outside_x] == 4.5).all() and (fy[outside_y] == 4.5).all()
    # Policy pixels wholly inside the sensor's view do not depend on the pad.
    whole_y = (edge._ey[:-1] >= 0) & (edge._ey[1:] <= 480)
    whole_x = (edge._ex[:-1] >= 0) & (edge._ex[1:] <= 640)
    np.testing.assert_array_equal(fx[whole_y][:, whole_x], gx[whole_y][:, whole_x])
    np.testing.assert_array_equal(fy[whole_y][:, whole_x], gy[whole_y][:, whole_x])
    assert not np.array_equal(fx, gx)


@pytest.mark.parametrize("method", ["point", "area"])
def test_invalid_pixels_and_clipping(method):
    cam = Camera.from_fov(160, 128, 60.0)
    r = Resampler(cam, Camera.from_fov(80, 64, 60.0), 0.5, 4.5, method=method)
    mm = np.full((128, 160), 2000, np.uint16)
    mm[:32, :32] = 0  # no return
    mm[:32, 32:64] = 200  # nearer than the minimum
    mm[:32, 64:96] = 9000  # beyond the maximum
    got = r(mm)
    assert (got[:16, :16] == 4.5).all()
    assert (got[:16, 16:32] == 0.5).all()
    assert (got[:16, 32:48] == 4.5).all()
    assert (got[16:] == 2.0).all()
    assert got.dtype == np.float32
    # The same frame in float metres, with every kind of float "no return".
    m = mm.astype(np.float32) / 1000
    m[0, :8] = np.nan
    m[1, :8] = np.inf
    m[2, :8] = -1.0
    np.testing.assert_array_equal(r(m), got)
    np.testing.assert_array_equal(r(m.astype(np.float64)), got)
    # A dropped pixel reads as the far bound before it is averaged or interpolated, as in
    # envsim (at 2x, both methods weigh the four sensor pixels under a policy pixel equally).
    mm2 = np.full((128, 160), 1000, np.uint16)
    mm2[100, 100] = 0
    assert r(mm2)[50, 50] == np.float32((3 * 1000 + 4500) / 4 / 1000)
    assert (np.delete(r(mm2).ravel(), 50 * 80 + 50) == 1.0).all()


def test_bad_inputs_raise_clear_errors(square_onnx, tmp_path):
    pol = runtime.load(square_onnx["path"])
    with pytest.raises(runtime.FrameError, match="dtype int32 is not supported; allowed: uint16"):
        pol.act(np.zeros((64, 80), np.int32), goal=(1, 0))
    with pytest.raises(runtime.FrameError, match=r"must be 2-D .* got ndim=3, shape \(64, 80, 3\)"):
        pol.act(np.zeros((64, 80, 3), np.uint16), goal=(1, 0))
    with pytest.raises(runtime.FrameError, match=r"shape \(480, 640\) does not match .*\(64, 80\)"):
        pol.act(np.zeros((480, 640), np.uint16), goal=(1, 0))
    with pytest.raises(runtime.FrameError, match="must be a numpy array; got list"):
        pol.preprocess([[1, 2]])
    with pytest.raises(ValueError, match="act\\(\\) needs a goal"):
        pol.act(np.zeros((64, 80), np.uint16))
    with pytest.raises(FileNotFoundError, match="policy file .*nope.onnx' does not exist"):
        runtime.load(tmp_path / "nope.onnx")
    with pytest.raises(runtime.ContractError, match="is a torch checkpoint"):
        runtime.load(KEPT_80X64)
    # A valid ONNX model without the contract: an identity graph.
    x = onnx.helper.make_tensor_value_info("depth_m", onnx.TensorProto.FLOAT, [1])
    y = onnx.helper.make_tensor_value_info("action", onnx.TensorProto.FLOAT, [1])
    g = onnx.helper.make_graph([onnx.helper.make_node("Identity", ["depth_m"], ["action"])],
                               "bare", [x], [y])
    bare = tmp_path / "bare.onnx"
    onnx.save(onnx.helper.make_model(g, opset_imports=[onnx.helper.make_opsetid("", 18)]), bare)
    with pytest.raises(runtime.ContractError,
                       match="no depthswarm observation contract .*learner.export"):
        runtime.load(bare)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(runtime.ContractError, match="is not a loadable ONNX model"):
        runtime.load(junk)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT@HFOV_DEG"):
        parse_sensor("640x480")
    assert parse_sensor("640x480@57") == parse_sensor(" 640 x 480 @ 57.0 ")


def test_evaluate_cli_errors(capsys, tmp_path):
    assert cli.main(["--policy", str(tmp_path / "missing.onnx"), "--quiet"]) == 2
    assert "missing.onnx' does not exist" in capsys.readouterr().err
    assert cli.main(["--policy", "straight", "--sensor", "640x480@57", "--quiet"]) == 2
    assert "needs an exported .onnx --policy" in capsys.readouterr().err
    assert cli.main(["--policy", "x.onnx", "--stochastic", "--quiet"]) == 2
    assert "--stochastic does not apply to an .onnx policy" in capsys.readouterr().err


# --------------------------------------------------------------------------- the policy state


def test_history_fills_shifts_and_resets(square_onnx):
    pol = runtime.load(square_onnx["path"])
    rng = np.random.default_rng(2)
    frames = [rng.integers(500, 4500, (64, 80)).astype(np.uint16) for _ in range(12)]
    m = [envsim.depth_mm_to_m(f) for f in frames]
    assert pol.history.shape == (0, 64, 80)
    assert pol.act(None, goal=(3.0, 0.1), now_s=0.0) == (0.0, 0.0) and pol.status == "no_frame"
    cmd = pol.act(frames[0], goal=(3.0, 0.1), now_s=0.0)
    np.testing.assert_array_equal(pol.history, np.stack([m[0]] * 10))  # the env's reset
    want = pol.model.run(np.stack([m[0]] * 10)[None], [[0.0, 0.0]], [[3.0, 0.1]])["action"][0]
    assert cmd == tuple(float(x) for x in want)
    for k in range(1, 12):
        prev = pol.last_command
        cmd = pol.act(frames[k], goal=(3.0, 0.1), now_s=0.1 * k)
    window = m[2:12]  # 12 frames pushed: the last 10, oldest first
    np.testing.assert_array_equal(pol.history, np.stack(window))
    want = pol.model.run(np.stack(window)[None], [prev], [[3.0, 0.1]])["action"][0]
    np.testing.assert_allclose(cmd, want, rtol=0, atol=0)
    # A measured velocity replaces the last command.
    a = pol.spawn()
    a.act(frames[0], velocity=(0.5, -0.2), goal=(3.0, 0.1), now_s=0.0)
    want = a.model.run(np.stack([m[0]] * 10)[None], [[0.5, -0.2]], [[3.0, 0.1]])["action"][0]
    np.testing.assert_allclose(a.last_command, want, atol=0)
    pol.reset()
    assert pol.history.shape[0] == 0 and pol.last_command == (0.0, 0.0)
    pol.act(frames[5], goal=(3.0, 0.1), now_s=5.0)
    np.testing.assert_array_equal(pol.history, np.stack([m[5]] * 10))


def test_goal_in_the_odometry_frame_becomes_the_robot_frame(recorded):
    gf = runtime.goal_in_robot_frame
    d, b = gf((1.0, 3.0), (1.0, 1.0, math.pi / 2))
    assert d == pytest.approx(2.0) and b == pytest.approx(0.0, abs=1e-12)
    assert gf((0.0, 1.0), (1.0, 1.0, math.pi / 2))[1] == pytest.approx(math.pi / 2)
    assert gf((2.0, 1.0), (1.0, 1.0, math.pi / 2))[1] == pytest.approx(-math.pi / 2)
    assert gf((0.0, 0.0), (1.0, 0.0, 0.0))[1] == pytest.approx(-math.pi)  # [-pi, pi)
    # Against what envsim observed along a recorded episode (robot_0 turns on its way).
    tr = recorded["track"]
    got = np.array([gf(g, p) for g, p in zip(tr["goal"], tr["pose"], strict=True)])
    assert got.shape[0] > 40 and np.ptp(tr["pose"][:, 2]) > 0.05
    np.testing.assert_allclose(got[:, 0], tr["obs_goal"][:, 0], atol=1e-5)
    dbearing = (got[:, 1] - tr["obs_goal"][:, 1] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(dbearing).max() < 1e-5
    with pytest.raises(ValueError, match="pose yaw=nan; must be finite"):
        gf((1, 1), (0, 0, float("nan")))


def test_stale_or_missing_frames_command_a_stop(square_onnx):
    pol = runtime.load(square_onnx["path"])
    f = np.full((64, 80), 4500, np.uint16)  # open space ahead: full speed
    goal = (3.0, 0.0)
    assert pol.act(None, goal=goal, now_s=100.0) == (0, 0) and pol.status == "no_frame"
    cmd = pol.act(f, goal=goal, stamp_s=100.0, now_s=100.0)
    assert pol.status == "ok" and cmd.linear > 0.5
    assert pol.act(None, goal=goal, now_s=100.3) == cmd and pol.status == "held"
    assert pol.act(None, goal=goal, now_s=100.49) == cmd
    assert pol.act(None, goal=goal, now_s=100.51) == (0, 0) and pol.status == "stale"
    # A frame that arrives late (taken 0.6 s ago) is no better.
    assert pol.act(f, goal=goal, stamp_s=100.2, now_s=100.8) == (0, 0) and pol.status == "stale"
    # The same old frame again is not news; a fresh one drives again.
    pol.act(f, goal=goal, stamp_s=100.2, now_s=100.9)
    assert pol.frames == 2 and pol.status == "stale"
    assert pol.act(f, goal=goal, stamp_s=101.0, now_s=101.0).linear > 0.5
    # Within the goal radius it stops; the output is always inside the action box.
    assert pol.act(f, goal=(0.05, 0.0), stamp_s=101.1, now_s=101.1) == (0, 0)
    assert pol.status == "goal_reached"


# --------------------------------------------------------------------------- bag replay


def test_bag_write_and_replay_reproduces_the_simulated_commands(square_onnx, recorded,
                                                                tmp_path):
    from rosbags.highlevel import AnyReader

    from runtime import replay

    track = recorded["track"]
    n = len(track["action"])
    bag = tmp_path / "episode_bag"
    write_bag(bag, track)
    out16, out32 = tmp_path / "r16", tmp_path / "r32"
    base = [str(bag), "--policy", str(square_onnx["path"]), "--odom-topic", "/odom",
            "--goal-topic", "/goal_pose"]
    assert replay.main([*base, "--depth-topic", "/camera/depth/image_raw", "--camera-info-topic",
                        "/camera/depth/camera_info", "--out", str(out16), "--twist-bag"]) == 0
    assert replay.main([*base, "--depth-topic", "/camera/depth/image_m", "--hfov", "60",
                        "--out", str(out32), "--no-plot"]) == 0
    rows16 = list(csv.DictReader(open(out16 / "commands.csv")))
    rows32 = list(csv.DictReader(open(out32 / "commands.csv")))
    assert len(rows16) == len(rows32) == n + 10
    got = np.array([[float(r["linear_m_s"]), float(r["angular_rad_s"])] for r in rows16])
    assert [r["status"] for r in rows16[:n]] == ["ok"] * n
    # Tick k saw frame k and odometry k: the commands are the torch policy's in the sim.
    err = np.abs(got[:n] - track["action"]).max()
    print(f"replay vs simulated torch actions over {n} steps: max |diff| = {err:.3g}")
    assert err <= 1e-4
    assert [(r["linear_m_s"], r["angular_rad_s"]) for r in rows32] == [
        (r["linear_m_s"], r["angular_rad_s"]) for r in rows16]
    assert float(rows16[0]["t_s"]) == pytest.approx(T0_NS * 1e-9)
    # Then the camera stops: the last command is held for 0.5 s, then a stop.
    tail = rows16[n:]
    ages = [float(r["frame_age_s"]) for r in tail]
    for r, age in zip(tail, ages, strict=True):
        if age < 0.45:
            assert r["status"] == "held" and float(r["linear_m_s"]) == got[n - 1, 0]
        elif age > 0.55:
            assert r["status"] == "stale" and float(r["linear_m_s"]) == 0.0
    assert tail[-1]["status"] == "stale"
    assert (out16 / "commands.png").stat().st_size > 10_000
    assert not (out32 / "commands.png").exists()
    with AnyReader([out16 / "cmd_vel_bag"]) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype) == ("/cmd_vel", "geometry_msgs/msg/Twist")
        tw = [(t, reader.deserialize(raw, conn.msgtype)) for _, t, raw in reader.messages()]
    assert len(tw) == len(rows16)
    assert tw[3][0] == T0_NS + 300_000_000
    assert [(m.linear.x, m.angular.z) for _, m in tw] == [tuple(x) for x in got]


def test_replay_errors(square_onnx, recorded, tmp_path, capsys):
    from runtime import replay

    bag = tmp_path / "b"
    write_bag(bag, {k: v[:3] for k, v in recorded["track"].items()}, gap_s=0.0)
    args = [str(bag), "--policy", str(square_onnx["path"]), "--odom-topic", "/odom",
            "--goal-topic", "/goal_pose", "--out", str(tmp_path / "o")]
    assert replay.main([*args, "--depth-topic", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "--depth-topic '/nope' is not in the bag; its topics: " in err
    assert "/camera/depth/image_raw (sensor_msgs/msg/Image)" in err
    assert replay.main([*args, "--depth-topic", "/odom"]) == 2
    assert "carries nav_msgs/msg/Odometry; expected sensor_msgs/msg/Image" in \
        capsys.readouterr().err
    assert replay.main([*args[:-2], "--depth-topic", "/camera/depth/image_raw", "--out",
                        str(tmp_path / "o2"), "--hfov", "60", "--camera-info-topic",
                        "/camera/depth/camera_info"]) == 2
    assert "not both" in capsys.readouterr().err


# --------------------------------------------------------------------------- closed loop


def test_evaluate_onnx_drives_the_sim_like_the_checkpoint(square_onnx, square_ckpt):
    onnx_r = evaluate(str(square_onnx["path"]), "square", 2, seed=4)
    pt_r = evaluate(square_ckpt, "square", 2, seed=4)
    assert onnx_r["policy"].endswith("(runtime)") and onnx_r["checkpoint_update"] == 920
    assert [e["outcomes"] for e in onnx_r["per_episode"]] == [
        e["outcomes"] for e in pt_r["per_episode"]]
    assert [e["steps"] for e in onnx_r["per_episode"]] == [e["steps"] for e in
                                                           pt_r["per_episode"]]
    assert onnx_r["mean_speed"] == pytest.approx(pt_r["mean_speed"], abs=1e-4)
    assert onnx_r["env"] == pt_r["env"]


def test_controller_renders_the_env_frames_and_a_sensor_view(square_onnx):
    pol = load_onnx_policy(square_onnx["path"])
    env = envsim.SwarmEnv(E.resolve_scenario("square"), E.eval_env_config(pol.train_config, 50),
                          seed=0)
    obs = env.reset(seed=0)
    ctl = pol.controller()
    ctl.reset(env)
    a = ctl.act(env)
    # Without --sensor the controller sees exactly what the env observes.
    np.testing.assert_array_equal(ctl._frames, obs.depth_mm[:, -1])
    assert a.shape == (4, 2) and (a[:, 0] > 0.3).all()
    out = env.step(a)
    ctl.act(env)
    np.testing.assert_array_equal(ctl._frames[out.active], out.obs.depth_mm[out.active, -1])
    # A 160x120 sensor at 57 degrees: its frames, resampled, agree with the env's 80x64.
    s = RuntimeController(runtime.Model(square_onnx["path"]), env.config.camera,
                          parse_sensor("160x120@57"))
    s.reset(env)
    s.act(env)
    pre = np.stack([s.policies[i].history[-1] for i in range(4)])
    inside = np.abs(pre - envsim.depth_mm_to_m(out.obs.depth_mm[:, -1]))[:, 6:-6, 4:-4]
    assert (inside <= 0.02).mean() >= 0.97
    ctl.close()
    s.close()
    env.close()


def test_controller_sees_the_robots_of_each_episode_of_a_mix(square_onnx):
    # A mix of circles of 2-5 robots keeps one model (same arena) and parks the unused
    # bodies where no camera draws them; the controller's render copy must follow which
    # robots are in each episode, so its frames stay the env's own.
    from envsim.mix import MixEntry, SceneMix

    pol = load_onnx_policy(square_onnx["path"])
    mix = SceneMix("c", (MixEntry("circle", 1.0, "circle",
                                  {"n_robots": (2, 5), "radius_m": 1.5}),))  # all in view
    env = envsim.SwarmEnv(mix, E.eval_env_config(pol.train_config, 50), seed=0)
    ctl = pol.controller()
    counts = []
    for ep in range(8):
        obs = env.reset(seed=ep)
        counts.append(env.n_robots)
        ctl.reset(env)
        ctl.act(env)
        live = env.alive
        np.testing.assert_array_equal(ctl._frames[live], obs.depth_mm[live, -1])
    # an episode with more robots than the first, on the first episode's model
    assert max(counts) > counts[0] and env.rebuilds == 0
    ctl.close()
    env.close()


def test_evaluate_cli_with_a_sensor(square_onnx, tmp_path):
    out = tmp_path / "r.json"
    assert cli.main(["--policy", str(square_onnx["path"]), "--sensor", "320x240@57",
                     "--scenario", "square", "--episodes", "1", "--max-steps", "15", "--quiet",
                     "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["policy"].endswith("(runtime, 320x240@57)")
    assert r["timeout_rate"] == 1.0 and r["mean_speed"] > 0.5  # 15 steps: still driving


# --------------------------------------------------------------------------- packaging


def test_runtime_imports_none_of_the_trainer():
    code = ("import sys, runtime, runtime.replay, runtime.stream, runtime.rosmsg;"
            "bad = [m for m in ('torch', 'mujoco', 'ray', 'learner', 'actors', 'envsim')"
            " if m in sys.modules]; print(bad); sys.exit(bool(bad))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
def test_runtime_installs_alone_in_a_fresh_venv(square_onnx, tmp_path):
    """``pip install ./runtime`` into a new venv (no system site-packages) brings numpy and
    onnxruntime only, and the exported policy runs there without torch, Ray or MuJoCo."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, system_site_packages=False).create(env_dir)
    py = env_dir / "bin" / "python"
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    # pip builds in the source tree (build/, *.egg-info): build a copy, not the checkout.
    src = shutil.copytree(ROOT / "runtime", tmp_path / "src",
                          ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", str(src)],
                       capture_output=True, text=True, timeout=600, env=clean)
    if r.returncode != 0 and any(s in r.stderr for s in ("No matching distribution",
                                                         "Could not find a version",
                                                         "Network is unreachable")):
        pytest.skip(f"the package index is unreachable: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    script = tmp_path / "use.py"
    script.write_text(
        "import importlib.util, json, sys\n"
        "import numpy as np, runtime\n"
        "absent = [m for m in ('torch', 'mujoco', 'ray', 'envsim', 'learner', 'actors')\n"
        "          if importlib.util.find_spec(m) is not None]\n"
        "p = runtime.load(sys.argv[1], runtime.Camera.from_fov(640, 480, 57.0))\n"
        "f = np.full((480, 640), 3000, np.uint16); f[200:300, 280:360] = 900\n"
        "c = p.act(f, goal=(4.0, 1.0), pose=(1.0, 1.0, 0.3), now_s=0.0)\n"
        "print(json.dumps({'file': runtime.__file__, 'importable': absent, 'cmd': list(c),"
        " 'status': p.status}))\n")
    r = subprocess.run([str(py), "-I", str(script), str(square_onnx["path"])], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120, env=clean)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["importable"] == [] and got["status"] == "ok"
    assert str(env_dir) in got["file"]
    here = runtime.load(square_onnx["path"], Camera.from_fov(640, 480, 57.0))
    f = np.full((480, 640), 3000, np.uint16)
    f[200:300, 280:360] = 900
    assert got["cmd"] == list(here.act(f, goal=(4.0, 1.0), pose=(1.0, 1.0, 0.3), now_s=0.0))
