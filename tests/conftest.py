"""Shared fixtures. Tests run real MuJoCo with headless EGL rendering (set by envsim)."""

import os

os.environ.setdefault("LP_NUM_THREADS", "1")

import math  # noqa: E402

import pytest  # noqa: E402

import envsim  # noqa: E402,F401  (sets MUJOCO_GL before anything imports mujoco)


@pytest.fixture(scope="session")
def staged_scene() -> envsim.ScenarioSpec:
    """Robots that end at different steps when driven straight ahead at ~1 m/s: robot_0
    reaches its goal (step 4), robot_1 hits the east wall (step 6), robots 2 and 3 run until
    the ``max_steps`` truncation, so a short fragment has every kind of row ending."""
    return envsim.ScenarioSpec("staged", robots=(
        envsim.RobotSpec((0.0, 0.0, 0.0), (0.45, 0.0)),
        envsim.RobotSpec((4.3, 3.0, 0.0), (-3.0, 3.0)),
        envsim.RobotSpec((-3.0, -3.0, math.pi / 2), (-3.0, 3.0)),
        envsim.RobotSpec((3.0, -3.0, math.pi / 2), (3.0, 3.0)),
    ))
