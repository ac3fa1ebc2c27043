"""Shared fixtures. Tests run real MuJoCo with headless EGL rendering (set by envsim)."""

import os

os.environ.setdefault("LP_NUM_THREADS", "1")

import envsim  # noqa: E402,F401  (sets MUJOCO_GL before anything imports mujoco)
