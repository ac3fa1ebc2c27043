"""envsim: multi-robot MuJoCo scenes with headless depth cameras, as PettingZoo envs.

Importing envsim sets ``MUJOCO_GL`` to ``egl`` (or ``osmesa`` when no EGL library is present)
if you have not set it, before MuJoCo is imported: import envsim before mujoco, or set
``MUJOCO_GL`` yourself.
"""

import os as _os
import sys as _sys
import warnings as _warnings

from envsim import gl as _gl

if "mujoco" in _sys.modules and not _os.environ.get("MUJOCO_GL"):
    _warnings.warn(
        "mujoco was imported before envsim without MUJOCO_GL set; headless rendering may fail. "
        "Import envsim first or set MUJOCO_GL=egl.", RuntimeWarning, stacklevel=2)
_gl.choose_default_backend()
_os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread per renderer

from envsim.constants import DEPTH_HISTORY  # noqa: E402
from envsim.depth import CameraConfig, DepthSpec, depth_mm_to_m  # noqa: E402
from envsim.generators import ALL_FAMILIES, FAMILIES, HARD_FAMILIES  # noqa: E402
from envsim.gl import GLBackendError  # noqa: E402
from envsim.mix import (  # noqa: E402
    Curriculum,
    MixEntry,
    SceneMix,
    Stage,
    build_source,
    builtin_mixes,
    load_curriculum,
    load_mix,
)
from envsim.parallel import SwarmParallelEnv, make_env  # noqa: E402
from envsim.reward import RewardConfig  # noqa: E402
from envsim.scenario import (  # noqa: E402
    BoxObstacle,
    CylinderObstacle,
    NoiseSpec,
    RandomLayout,
    RobotSpec,
    ScenarioError,
    ScenarioSpec,
    build_scenario,
    circle,
    dump_scenario,
    load_scenario,
    random_scene,
    square,
)
from envsim.swarm import BatchObs, EnvConfig, StepOut, SwarmEnv  # noqa: E402

__all__ = [
    "ALL_FAMILIES", "DEPTH_HISTORY", "FAMILIES", "HARD_FAMILIES", "BatchObs", "Curriculum",
    "MixEntry", "SceneMix", "Stage",
    "build_source", "builtin_mixes", "load_curriculum", "load_mix", "BoxObstacle",
    "CameraConfig", "CylinderObstacle", "DepthSpec",
    "EnvConfig", "GLBackendError", "NoiseSpec", "RandomLayout", "RewardConfig", "RobotSpec",
    "ScenarioError", "ScenarioSpec", "StepOut", "SwarmEnv", "SwarmParallelEnv",
    "build_scenario", "circle", "depth_mm_to_m", "dump_scenario", "load_scenario", "make_env",
    "random_scene", "square",
]
