"""camera.views: a rig of pinhole depth cameras side by side, rendered for real."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import envsim
from learner.export import main as export_main
from learner.main import main as train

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
def test_a_rig_policy_trains_evaluates_and_refuses_onnx_export(tiny_args, tmp_path, capsys):
    run = tmp_path / "run"
    assert train([*tiny_args, "--run-dir", str(run), "--total-steps", "32",
                  "--set", "env.camera.width=96", "--set", "env.camera.height=40",
                  "--set", "env.camera.hfov_deg=200.0", "--set", "env.camera.views=2"]) == 0
    from learner.evaluate import evaluate, load_policy
    pol = load_policy(run / "checkpoints" / "latest.pt")
    assert (pol.net.height, pol.net.width) == (40, 96)
    r = evaluate(pol, "square", 1, max_steps=5)
    assert r["env"]["camera"]["views"] == 2 and r["robot_episodes"] == 4
    capsys.readouterr()
    assert export_main([str(run / "checkpoints" / "latest.pt"), str(tmp_path / "p.pt"),
                        "--onnx", str(tmp_path / "p.onnx")]) != 0
    assert "camera.views = 2" in capsys.readouterr().err
    assert not (tmp_path / "p.onnx").exists()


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
