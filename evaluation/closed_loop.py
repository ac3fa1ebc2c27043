"""Closed loop in simulation through the robot runtime: ``--policy policy.onnx [--sensor ...]``.

:func:`load_onnx_policy` turns an exported ``.onnx`` policy into an
:class:`evaluation.core.Policy` whose controller drives every robot through its own
:class:`runtime.Policy`: the runtime's preprocessing, history, goal conversion (from the env's
odometry-frame poses and goals), action box and stops, on the ONNX model. The evaluation env
is the one the policy was trained with (camera, reward and scenario from the
``depthswarm.config_toml`` metadata).

The controller renders its own frames from the env's MuJoCo state, one per robot per step,
with the robots' cameras (``"<agent>/depth"``) on a copy of the env's model whose field of
view and framebuffer are the sensor's: ``--sensor 640x480@57`` renders a Kinect-v1-like
640x480 frame at 57 degrees HFOV (square pixels), which the runtime crops or pads to the
policy's view and resamples. Without ``--sensor`` it renders the policy's own camera (80x64
at 60 degrees), the frames the env itself observes. A rig policy (``camera.views`` > 1) gets
one frame per view from the rig's cameras (``"<agent>/depth0"`` ..), each of the sensor's
geometry when ``--sensor`` is given (a sensor per view). Frames are clipped to the policy's range
and quantised to millimetres by envsim's renderer; when the training camera had noise
(``noise_scale``, ``dropout``), envsim's sensor model adds it to these frames too.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

import envsim
from envsim import constants as EC
from envsim.depth import DepthCameras, tile_grid
from envsim.sensor import SensorModel
from evaluation.core import EvaluationError, Policy, config_from_text, eval_env_config
from learner import checkpoint as ckpt

_SENSOR = re.compile(r"^\s*(\d+)\s*x\s*(\d+)\s*@\s*([0-9]*\.?[0-9]+)\s*$")


@dataclass(frozen=True)
class Sensor:
    """A simulated depth sensor: resolution and horizontal field of view (square pixels)."""

    width: int
    height: int
    hfov_deg: float

    def __str__(self) -> str:
        return f"{self.width}x{self.height}@{self.hfov_deg:g}"


def parse_sensor(text: str) -> Sensor:
    """``"640x480@57"`` -> ``Sensor(640, 480, 57.0)``; a clear error otherwise."""
    m = _SENSOR.match(str(text))
    if not m:
        raise ValueError(f"--sensor {text!r} must look like WIDTHxHEIGHT@HFOV_DEG, e.g. "
                         "640x480@57 (Kinect v1) or 512x424@70.6 (Kinect v2)")
    w, h, fov = int(m.group(1)), int(m.group(2)), float(m.group(3))
    if not (8 <= w <= 1024 and 8 <= h <= 1024 and 10.0 <= fov <= 170.0):
        raise ValueError(f"--sensor {text!r}: allowed 8..1024 x 8..1024 pixels (envsim's "
                         "camera limits) and 10..170 degrees")
    return Sensor(w, h, fov)


class RuntimeController:
    """Drives every robot of one env through a :class:`runtime.Policy` each (``reset(env)``,
    ``act(env)``: the controller interface of :mod:`evaluation.baselines`).

    Args:
        model: the loaded :class:`runtime.Model`.
        camera: the training camera (its range and noise settings); its size and FOV are
            replaced by ``sensor``'s.
        sensor: the simulated sensor, or None for the policy's own camera.
        seed: seeds the sensor noise (when the training camera had any).
        policy_kwargs: :class:`runtime.Policy` options (``method``, ``pad``).
    """

    def __init__(self, model: Any, camera: envsim.CameraConfig, sensor: Sensor | None,
                 seed: int = 0, **policy_kwargs: Any):
        import runtime

        c = model.contract
        s = sensor or Sensor(c.view_width, c.height, c.view_hfov_deg)
        self.sensor, self.views = s, c.views
        self.cfg = replace(camera, width=s.width, height=s.height, hfov_deg=s.hfov_deg,
                           views=1, render_scale=1, height_jitter_m=0.0, pitch_jitter_deg=0.0)
        cam = runtime.Camera.from_fov(s.width, s.height, s.hfov_deg)
        self.proto = runtime.Policy(model, cam if c.views == 1 else [cam] * c.views,
                                    **policy_kwargs)
        self.policies: list[Any] = []
        self._model_of: Any = None  # the env model the render copy was made from
        self._m: Any = None  # the render copy
        self._cams: DepthCameras | None = None
        self._noise = SensorModel(self.cfg, seed) if (self.cfg.noise_scale > 0
                                                      or self.cfg.dropout > 0) else None
        self._t = 0.0

    def reset(self, env: envsim.SwarmEnv) -> None:
        if env.model is not self._model_of:  # a new scene's model: a new render copy
            self.close()
            m = copy.deepcopy(env.model)
            fovy = EC.vertical_fov_deg(self.cfg.hfov_deg, self.cfg.width,
                                                     self.cfg.height)
            names = ["depth"] if self.views == 1 else [f"depth{v}" for v in range(self.views)]
            ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"{a}/{n}")
                   for a in env.agents for n in names]  # robot-major, views in column order
            if min(ids) < 0:
                raise ckpt.CheckpointError(
                    f"the env's model has no camera {names} for some of {env.agents}: the "
                    f"policy's contract ({self.views} views) and the env's camera disagree")
            m.cam_fovy[ids] = fovy
            cols, rows = tile_grid(len(ids), self.cfg.width, self.cfg.height)
            m.vis.global_.offwidth = max(m.vis.global_.offwidth, cols * self.cfg.width)
            m.vis.global_.offheight = max(m.vis.global_.offheight, rows * self.cfg.height)
            self._cams = DepthCameras(m, ids, self.cfg)
            self._m = m
            self._model_of = env.model
        self.policies = [self.proto.spawn() for _ in range(env.n_agents)]
        self._frames = np.zeros((env.n_agents * self.views, self.cfg.height, self.cfg.width),
                                np.uint16)
        self._t = 0.0

    def act(self, env: envsim.SwarmEnv) -> np.ndarray:
        alive = env.alive.copy()
        # The env's state as it rendered its own last observation; camera poses (with any
        # mounting jitter) come from the env's model.
        mujoco.mj_camlight(env.model, env.data)
        # which robots are drawn (parked ones are not) changes with the episode's robot count
        self._m.geom_group[:] = env.model.geom_group
        seen = np.repeat(alive, self.views)  # each robot's views
        self._cams.render_mm(env.data, out=self._frames, which=seen)
        if self._noise is not None:
            self._noise.corrupt(self._frames, seen)
        poses, targets = env.poses(), env.targets()  # targets: goals, or a planner's waypoints
        actions = np.zeros((env.n_agents, 2), dtype=np.float32)
        for i in np.flatnonzero(alive):
            v = self.views
            frame = self._frames[i] if v == 1 else list(self._frames[i * v:(i + 1) * v])
            cmd = self.policies[i].act(frame, None, targets[i], pose=poses[i],
                                       stamp_s=self._t, now_s=self._t)
            actions[i] = cmd
        self._t += env.dt
        return actions

    def close(self) -> None:
        if self._cams is not None:
            self._cams.close()
            self._cams = None


def load_onnx_policy(path: str | Path, sensor: Sensor | str | None = None,
                     **policy_kwargs: Any) -> Policy:
    """A :class:`~evaluation.core.Policy` that runs the exported ``path`` through the runtime.

    ``sensor``: a :class:`Sensor` or ``"WxH@HFOV"`` to render sensor-like frames; None renders
    the policy's own camera. Raises ``CheckpointError`` when the file is missing or is not an
    exported policy (naming the file and how to export one)."""
    import runtime

    try:
        model = runtime.Model(path)
    except (FileNotFoundError, runtime.ContractError) as e:
        raise ckpt.CheckpointError(str(e)) from None
    if isinstance(sensor, str):
        try:
            sensor = parse_sensor(sensor)
        except ValueError as e:
            raise EvaluationError(str(e)) from None
    cfg = config_from_text(model.config_toml, str(path)) if model.config_toml else None
    camera = eval_env_config(cfg, max_steps=1).camera
    c = model.contract
    if (camera.width, camera.height, camera.history, camera.views) != (
            c.width, c.height, c.history, c.views) or abs(camera.hfov_deg - c.hfov_deg) > 1e-9:
        raise ckpt.CheckpointError(
            f"{str(path)!r}: its saved config's camera {camera.width}x{camera.height}@"
            f"{camera.hfov_deg:g} (history {camera.history}, views {camera.views}) disagrees "
            f"with its contract {c.width}x{c.height}@{c.hfov_deg:g} (history {c.history}, "
            f"views {c.views})")
    seq = iter(range(1 << 30))
    label = f"{path} (runtime{', ' + str(sensor) if sensor else ''})"
    return Policy(label, controller=lambda: RuntimeController(
        model, camera, sensor, seed=next(seq), **policy_kwargs),
        train_config=cfg, update=c.source_update)
