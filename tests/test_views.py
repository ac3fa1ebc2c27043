"""camera.views: a rig of pinhole depth cameras side by side, rendered for real."""

from __future__ import annotations

import math

import numpy as np
import pytest

import envsim
from learner.export import main as export_main
from learner.main import main as train

SCENE = envsim.ScenarioSpec("rig", robots=(
    envsim.RobotSpec((0.0, 0.0, 0.3), (3.0, 3.0)),
    envsim.RobotSpec((1.5, 1.2, 0.0), (-3.0, -3.0)),    # ahead and to the left
    envsim.RobotSpec((-1.0, 1.8, 0.0), (-3.0, 3.0)),    # behind, left: only a wide rig sees it
    envsim.RobotSpec((0.4, -2.0, 0.0), (3.0, -3.0))),   # to the right
    obstacles=(envsim.CylinderObstacle((2.0, -0.5), 0.3),))


def first_frame(views: int, hfov: float, width: int, heading: float) -> np.ndarray:
    spec = envsim.ScenarioSpec(SCENE.name, robots=(
        envsim.RobotSpec((0.0, 0.0, heading), (3.0, 3.0)), *SCENE.robots[1:]),
        obstacles=SCENE.obstacles)
    cam = envsim.CameraConfig(width=width, height=40, hfov_deg=hfov, views=views)
    env = envsim.SwarmEnv(spec, config=envsim.EnvConfig(camera=cam), seed=0)
    try:
        obs = env.reset(seed=0)
        assert obs.depth_mm.shape == (4, cam.history, 40, width)
        return obs.depth_mm[0, -1].copy()
    finally:
        env.close()


@pytest.mark.parametrize("views, hfov", [(2, 200.0), (3, 270.0)])
def test_each_view_is_the_single_camera_turned_by_its_yaw(views, hfov):
    w, per = 80, hfov / views
    rig = first_frame(views, hfov, views * w, 0.3)
    spec = envsim.CameraConfig(width=views * w, height=40, hfov_deg=hfov, views=views)
    assert spec.view_width == w and spec.view_hfov_deg == pytest.approx(per)
    assert spec.view_yaws_deg() == pytest.approx(
        [((views - 1) / 2 - v) * per for v in range(views)])
    for v, yaw in enumerate(spec.view_yaws_deg()):
        one = first_frame(1, per, w, 0.3 + math.radians(yaw))
        np.testing.assert_array_equal(rig[:, v * w:(v + 1) * w], one)
    # not a trivial picture: the rig sees near robots in more than one view
    near = [(rig[:, v * w:(v + 1) * w] < 3000).mean() for v in range(views)]
    assert sum(x > 0.01 for x in near) >= 2


def test_view_settings_that_do_not_tile_are_refused_by_name():
    for kw, needle in (({"width": 150, "views": 4}, "camera.width=150"),
                       ({"width": 160, "views": 2, "hfov_deg": 350.0}, "camera.hfov_deg=350"),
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
