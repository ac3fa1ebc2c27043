"""Load an exported policy and act on a robot's depth frames, velocity and goal.

::

    import runtime
    policy = runtime.load("policy.onnx", camera=runtime.Camera.from_fov(640, 480, 57.0))
    policy.reset()                                  # a new run: empty history
    v, w = policy.act(frame_mm, goal=(gx, gy), pose=(x, y, yaw))   # odometry-frame goal
    v, w = policy.act(frame_mm, goal=(dist, bearing))              # robot-frame goal

:class:`Policy` is one robot's state (its depth history and last command) over a shared
:class:`Model` (the onnxruntime session and the contract), so many robots can share one model
(``policy.spawn()``). Everything the trained network assumed and the simulator did for it is
done here: preprocessing (:mod:`runtime.preprocess`), the 10-frame history (at the first frame
after a reset the whole window is that frame, as the env's reset does), the previous velocity
(the last command, unless the caller passes a measured one), the goal's conversion from the
odometry frame to ``[distance, bearing]`` in the robot frame, and the action box. It stops
(``(0, 0)``) when it has no frame since the reset, when the newest frame is more than
``stale_after_s`` (0.5 s) older than the command's time, when the goal is within the
contract's goal radius (the episode's success in training) and when the network's output is
not finite; ``policy.status`` says which (``"ok"``, ``"held"``, ``"no_frame"``, ``"stale"``,
``"goal_reached"``, ``"bad_output"``).
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from runtime.contract import INPUT_NAMES, KEY_CONFIG, Contract, ContractError
from runtime.preprocess import Camera, FrameError, Resampler, check_frame

METHODS = ("auto", "point", "area")

STALE_AFTER_S = 0.5
PADDED_WARN = 0.1  # warn when the sensor leaves more than this share of the view's width padded


class Command(NamedTuple):
    """A velocity command: linear m/s (forward), angular rad/s (counter-clockwise)."""

    linear: float
    angular: float


def goal_in_robot_frame(goal_xy, pose) -> tuple[float, float]:
    """A goal ``(x, y)`` and the robot's ``pose (x, y, yaw)``, both in the odometry frame ->
    ``(distance m, bearing rad)`` from the robot's centre, bearing counter-clockwise from its
    heading in [-pi, pi) (envsim's ``BatchObs.goal``)."""
    gx, gy = (float(v) for v in goal_xy)
    x, y, yaw = (float(v) for v in pose)
    for name, v in (("goal x", gx), ("goal y", gy), ("pose x", x), ("pose y", y),
                    ("pose yaw", yaw)):
        if not math.isfinite(v):
            raise ValueError(f"{name}={v!r}; must be finite")
    dx, dy = gx - x, gy - y
    bearing = (math.atan2(dy, dx) - yaw + math.pi) % (2.0 * math.pi) - math.pi
    return math.hypot(dx, dy), bearing


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError:  # pragma: no cover - the distribution depends on it
        raise ImportError("runtime needs onnxruntime: pip install onnxruntime") from None
    return onnxruntime


class Model:
    """An exported policy: an onnxruntime session and its :class:`Contract`.

    Args:
        path: the ``.onnx`` file from ``python -m learner.export CKPT --onnx OUT``.
        threads: onnxruntime intra-op threads (1: the robot's other processes keep the rest).
    """

    def __init__(self, path: str | Path, threads: int = 1):
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"policy file {str(path)!r} does not exist (expected an "
                                    "exported .onnx policy)")
        if path.suffix == ".pt":
            raise ContractError(f"{str(path)!r} is a torch checkpoint; the runtime reads "
                                "ONNX: python -m learner.export CKPT --onnx policy.onnx")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads={threads!r}; allowed integers >= 1")
        ort = _onnxruntime()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own Fail / InvalidProtobuf types
            raise ContractError(f"{str(path)!r} is not a loadable ONNX model: "
                                f"{str(e).splitlines()[0] if str(e) else type(e).__name__}"
                                ) from None
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self.path = path
        self.contract = Contract.from_metadata(meta, str(path))
        self.config_toml: str | None = meta.get(KEY_CONFIG)
        names = [i.name for i in self.session.get_inputs()]
        if sorted(names) != sorted(INPUT_NAMES):
            raise ContractError(f"{str(path)!r}: model inputs {names}; expected "
                                f"{list(INPUT_NAMES)}")
        self.outputs = [o.name for o in self.session.get_outputs()]
        if "action" not in self.outputs:
            raise ContractError(f"{str(path)!r}: model outputs {self.outputs} lack 'action'")

    def run(self, depth_m: np.ndarray, velocity: np.ndarray, goal: np.ndarray
            ) -> dict[str, np.ndarray]:
        """One batched forward pass: ``depth_m (B, history, H, W)`` metres, ``velocity
        (B, 2)``, ``goal (B, 2)`` -> ``{"action": (B, 2), "log_std": (B, 2)}`` (the
        Gaussian's mean, unclipped, and its log-std)."""
        c = self.contract
        feeds = {"depth_m": np.ascontiguousarray(depth_m, dtype=np.float32),
                 "velocity": np.ascontiguousarray(velocity, dtype=np.float32),
                 "goal": np.ascontiguousarray(goal, dtype=np.float32)}
        want = {"depth_m": (c.history, c.height, c.width), "velocity": (2,), "goal": (2,)}
        b = feeds["depth_m"].shape[0] if feeds["depth_m"].ndim == 4 else None
        for k, tail in want.items():
            if feeds[k].shape[1:] != tail or feeds[k].shape[0] != b:
                raise ValueError(f"{k} must have shape (batch, {', '.join(map(str, tail))}) "
                                 f"with one batch size; got {feeds[k].shape}")
        return dict(zip(self.outputs, self.session.run(self.outputs, feeds), strict=True))


class Policy:
    """One robot's policy state over a shared :class:`Model` (see the module doc).

    Args:
        model: the loaded model.
        camera: the depth sensor's geometry; None = the policy's own camera (frames must then
            be exactly the contract's size, e.g. envsim's).
        method: ``"auto"`` (default: ``"area"`` when the contract's training camera
            averaged blocks, ``render_scale > 1``, else ``"point"``), ``"point"`` or
            ``"area"`` (:class:`runtime.preprocess.Resampler`).
        pad: ``"edge"`` (default) or ``"far"``, where the sensor sees less than the policy.
            A sensor that leaves more than 10 % of the view's width padded gets a
            ``RuntimeWarning`` (``policy.padded_fraction`` is the padded share of the image).
        stale_after_s: stop when the newest frame is older than this.
        stop_at_goal: stop within the contract's goal radius.
    """

    def __init__(self, model: Model, camera: Camera | None = None, *, method: str = "auto",
                 pad: str = "edge", stale_after_s: float = STALE_AFTER_S,
                 stop_at_goal: bool = True):
        c = model.contract
        self.model, self.contract = model, c
        self.target = Camera.from_fov(c.width, c.height, c.hfov_deg)
        self.camera = camera or self.target
        if method not in METHODS:
            raise ValueError(f"method={method!r}; allowed: {' | '.join(METHODS)}")
        if method == "auto":
            method = "area" if c.render_scale > 1 else "point"
        self.resampler = Resampler(self.camera, self.target, c.min_range_m, c.max_range_m,
                                   method=method, pad=pad)
        self.padded_fraction = self.resampler.padded_fraction
        if self.resampler.padded_width_fraction > PADDED_WARN:
            t, s = self.target, self.camera
            seen = 1.0 - self.resampler.padded_width_fraction
            warnings.warn(
                f"the sensor ({s.width}x{s.height} at {s.hfov_deg:.0f} deg) sees only {seen:.0%} "
                f"of the width of the policy's trained view ({t.width}x{t.height} at "
                f"{t.hfov_deg:.0f} deg); the rest is padded (pad={pad!r}) and the policy never "
                "trained blind there. Use a sensor at least as wide, or a policy trained for "
                "this camera (--set env.camera.hfov_deg=...)", RuntimeWarning, stacklevel=2)
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s={stale_after_s!r}; must be > 0 s")
        self.stale_after_s = float(stale_after_s)
        self.stop_at_goal = bool(stop_at_goal)
        self._low = np.asarray(c.action_low, dtype=np.float32)
        self._high = np.asarray(c.action_high, dtype=np.float32)
        self._hist = np.empty((1, c.history, c.height, c.width), dtype=np.float32)
        self.reset()

    def spawn(self) -> Policy:
        """Another robot's policy on the same model and settings, with a fresh state."""
        r = self.resampler
        return Policy(self.model, self.camera, method=r.method, pad=r.pad,
                      stale_after_s=self.stale_after_s, stop_at_goal=self.stop_at_goal)

    def reset(self) -> None:
        """Forget the history, the last frame's time and the last command (a new run)."""
        self.frames = 0  # frames pushed since the reset
        self.last_frame_s: float | None = None
        self.last_command = Command(0.0, 0.0)
        self.status = "no_frame"

    @property
    def history(self) -> np.ndarray:
        """A copy of the ``(history, H, W)`` metres window, oldest first (empty before the
        first frame)."""
        return self._hist[0].copy() if self.frames else self._hist[0, :0].copy()

    def preprocess(self, depth: np.ndarray) -> np.ndarray:
        """A sensor frame as the policy's ``(H, W)`` float32 depth image in metres."""
        return self.resampler(depth)

    def push(self, depth: np.ndarray, stamp_s: float) -> None:
        """Add a frame to the history (the first after a reset fills the window)."""
        img = self.preprocess(depth)
        if self.frames == 0:
            self._hist[0] = img
        else:
            self._hist[0, :-1] = self._hist[0, 1:]
            self._hist[0, -1] = img
        self.frames += 1
        self.last_frame_s = float(stamp_s)

    def act(self, depth: np.ndarray | None, velocity=None, goal=None, *, pose=None,
            stamp_s: float | None = None, now_s: float | None = None) -> Command:
        """One control step.

        Args:
            depth: the newest frame, ``(H, W)`` uint16 mm or float32 m (0 / NaN = no return),
                or None when no new frame came since the last step (the last command is
                held until the newest frame is stale).
            velocity: the robot's ``(linear m/s, angular rad/s)``, or None for the last
                command (what the simulator fed the policy in training).
            goal: with ``pose``: ``(x, y)`` in the odometry frame; without: ``(distance m,
                bearing rad)`` in the robot frame.
            pose: the robot's ``(x, y, yaw)`` in the odometry frame.
            stamp_s: when ``depth`` was taken (default: ``now_s``).
            now_s: the time the command is for (default: ``time.monotonic()``).

        Returns:
            The :class:`Command`, clamped to the contract's action box.
        """
        now = time.monotonic() if now_s is None else float(now_s)
        if depth is not None:
            t = now if stamp_s is None else float(stamp_s)
            if self.last_frame_s is None or t > self.last_frame_s:
                self.push(depth, t)
            else:  # an old or repeated frame is not news; still check what it is
                check_frame(depth, (self.camera.height, self.camera.width))
        if goal is None:
            raise ValueError("act() needs a goal: (x, y) with pose=(x, y, yaw) in the odometry "
                             "frame, or (distance m, bearing rad) in the robot frame")
        g = goal_in_robot_frame(goal, pose) if pose is not None else _pair(goal, "goal")
        if self.frames == 0:
            return self._stop("no_frame")
        if now - self.last_frame_s > self.stale_after_s:
            return self._stop("stale")
        if self.stop_at_goal and g[0] < self.contract.goal_radius_m:
            return self._stop("goal_reached")
        if depth is None:
            self.status = "held"
            return self.last_command
        vel = self.last_command if velocity is None else _pair(velocity, "velocity")
        out = self.model.run(self._hist, np.asarray([vel], np.float32),
                             np.asarray([g], np.float32))["action"][0]
        if not np.isfinite(out).all():
            return self._stop("bad_output")
        a = np.clip(out, self._low, self._high)
        self.last_command = Command(float(a[0]), float(a[1]))
        self.status = "ok"
        return self.last_command

    def _stop(self, why: str) -> Command:
        self.status = why
        self.last_command = Command(0.0, 0.0)
        return self.last_command


def _pair(v, name: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be two numbers; got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}={v!r}; must be finite")
    return a, b


def load(path: str | Path, camera: Camera | None = None, *, threads: int = 1,
         **kwargs) -> Policy:
    """Load an exported ``.onnx`` policy for one robot; ``camera`` is the depth sensor's
    geometry (None: frames come at the policy's own size and FOV); ``kwargs`` go to
    :class:`Policy` (``method``, ``pad``, ``stale_after_s``, ``stop_at_goal``)."""
    return Policy(Model(path, threads=threads), camera, **kwargs)


__all__ = ["Command", "FrameError", "Model", "Policy", "goal_in_robot_frame", "load"]
