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
contract's goal radius (the episode's success in training; a waypoint policy is given the
final goal's distance as ``goal_distance_m``) and when the network's output is not finite;
``policy.status`` says which (``"ok"``, ``"held"``, ``"no_frame"``, ``"stale"``,
``"goal_reached"``, ``"bad_output"``, ``"future_stamp"``).

One clock: ``stamp_s`` (when a frame was taken) and ``now_s`` (the time a command is for) must
be on the same clock (``time.monotonic()`` when ``now_s`` is left out). A non-finite time is
refused (``ValueError``). A frame stamped more than ``future_tolerance_s`` (0.05 s, at most
half of ``stale_after_s``) after ``now_s`` is a fault, counted in
``policy.faults["future_stamp"]``: it never enters the history nor becomes the newest frame's
time, and the robot stops (status ``"future_stamp"``) until a correctly stamped frame comes. A
frame :meth:`Policy.push` took without ``now_s`` that turns out ahead of ``act``'s now is the
same fault: the history (which holds it) is dropped.

A policy with a recurrent core (``contract.memory`` = M > 0) also keeps the robot's state
(``policy.memory``, ``(M,)``): zeros after :meth:`Policy.reset` (a new run; the stream
controller resets it at a new goal too) and whenever the history is dropped after a fault,
or the network's output was not finite; each run of the network steps it (once per new frame,
as in training).

A policy trained with a rig of cameras (``contract.views`` > 1, e.g. two 100-degree views
back to back for 200 degrees) takes one frame per view, in the rig's column order (leftmost
view first; ``contract.view_yaws_deg`` says where each camera looks), and one
:class:`Camera` per view; each frame is resampled into its view's columns as a single sensor's
is. With no cameras given it also takes the policy's own side-by-side image (envsim's)::

    policy = runtime.load("rig.onnx", camera=[left_cam, right_cam])
    v, w = policy.act([left_mm, right_mm], goal=(gx, gy), pose=(x, y, yaw))
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from runtime.contract import (
    INPUT_NAMES,
    KEY_CONFIG,
    MEMORY_IN,
    MEMORY_OUT,
    Contract,
    ContractError,
)
from runtime.preprocess import Camera, FrameError, Resampler, check_frame

METHODS = ("auto", "point", "area")

STALE_AFTER_S = 0.5
FUTURE_TOLERANCE_S = 0.05  # a frame stamped later than now by more than this is a clock fault
PADDED_WARN = 0.1  # warn when the sensor leaves more than this share of the view's width padded


class StampError(ValueError):
    """A time that is not finite, or a stamp ahead of the clock it is compared with."""


class FutureStampError(StampError):
    """A stamp more than the tolerance ahead of now: a clock fault, never a new reference."""


def finite_time(value, name: str) -> float:
    """``value`` as float seconds, or a :class:`StampError` naming ``name`` and the value."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise StampError(f"{name}={value!r}; must be a time in seconds (a finite number)"
                         ) from None
    if not math.isfinite(t):
        raise StampError(f"{name}={value!r}; must be a finite time in seconds")
    return t


def default_tolerance_s(stale_after_s: float) -> float:
    """The future-stamp tolerance of a policy that stops at ``stale_after_s``: 0.05 s, or half
    of a shorter ``stale_after_s``."""
    return min(FUTURE_TOLERANCE_S, stale_after_s / 2.0)


def is_ahead(stamp_s: float, now_s: float, tolerance_s: float) -> bool:
    """Whether ``stamp_s`` lies more than ``tolerance_s`` after ``now_s`` (one clock)."""
    return stamp_s > now_s + tolerance_s


def check_not_ahead(stamp_s: float, now_s: float, tolerance_s: float, what: str) -> None:
    """Raise :class:`FutureStampError` when ``stamp_s`` is more than ``tolerance_s`` after
    ``now_s`` (both on one clock)."""
    if is_ahead(stamp_s, now_s, tolerance_s):
        raise FutureStampError(
            f"{what} stamped {stamp_s:.6f} s is {stamp_s - now_s:.6f} s ahead of now "
            f"({now_s:.6f} s; tolerance {tolerance_s:g} s): refused; stamps and now must be on "
            "one clock")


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
        self.inputs = (*INPUT_NAMES, *((MEMORY_IN,) if self.contract.memory else ()))
        if sorted(names) != sorted(self.inputs):
            raise ContractError(f"{str(path)!r}: model inputs {names}; expected "
                                f"{list(self.inputs)}")
        self.outputs = [o.name for o in self.session.get_outputs()]
        needs = ["action", *([MEMORY_OUT] if self.contract.memory else [])]
        if any(k not in self.outputs for k in needs):
            raise ContractError(f"{str(path)!r}: model outputs {self.outputs} lack one of "
                                f"{needs}")
        self._shapes = tensor_shapes(self.contract)
        _check_graph(self.session, self._shapes, str(path))

    def run(self, depth_m: np.ndarray, velocity: np.ndarray, goal: np.ndarray,
            memory: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """One batched forward pass: ``depth_m (B, history, H, W)`` metres, ``velocity
        (B, 2)``, ``goal (B, 2)`` -> ``{"action": (B, 2), "log_std": (B, 2)}`` (the
        Gaussian's mean, unclipped, and its log-std). A recurrent model also takes the
        robots' states ``memory (B, M)`` (None: zeros, an episode start) and gives the new
        ones as ``"memory_out"``."""
        feeds = {"depth_m": np.ascontiguousarray(depth_m, dtype=np.float32),
                 "velocity": np.ascontiguousarray(velocity, dtype=np.float32),
                 "goal": np.ascontiguousarray(goal, dtype=np.float32)}
        b = feeds["depth_m"].shape[0] if feeds["depth_m"].ndim == 4 else None
        m = self.contract.memory
        if m:
            feeds[MEMORY_IN] = (np.zeros((b or 0, m), np.float32) if memory is None
                                else np.ascontiguousarray(memory, dtype=np.float32))
        elif memory is not None:
            raise ValueError(f"memory= needs a recurrent policy; {str(self.path)!r} has none")
        for k in self.inputs:
            tail = self._shapes[k]
            if feeds[k].shape[1:] != tail or feeds[k].shape[0] != b:
                raise ValueError(f"{k} must have shape (batch, {', '.join(map(str, tail))}) "
                                 f"with one batch size; got {feeds[k].shape}")
        return dict(zip(self.outputs, self.session.run(self.outputs, feeds), strict=True))


def tensor_shapes(c: Contract) -> dict[str, tuple[int, ...]]:
    """Each model input's and output's shape after the batch dimension, from the contract."""
    memory = {MEMORY_IN: (c.memory,), MEMORY_OUT: (c.memory,)} if c.memory else {}
    return {"depth_m": (c.history, c.height, c.width), "velocity": (2,), "goal": (2,),
            "action": (2,), "log_std": (2,), **memory}


def _check_graph(session, want: dict[str, tuple[int, ...]], source: str) -> None:
    """The graph's own input and output shapes and types against the contract's
    (:func:`tensor_shapes`), so a model whose metadata does not describe it is refused at
    load, not at the first act."""
    for kind, args in (("input", session.get_inputs()), ("output", session.get_outputs())):
        for a in args:
            if a.name not in want:
                continue
            dims = list(a.shape)
            tail = want[a.name]
            # a symbolic (named or unknown) dimension takes any size
            ok = len(dims) == len(tail) + 1 and all(
                not isinstance(d, int) or d == w for d, w in zip(dims[1:], tail, strict=True))
            if not ok or a.type != "tensor(float)":
                raise ContractError(
                    f"{source}: the graph's {kind} {a.name} is {a.type} of shape {dims}; the "
                    f"contract says float32 (batch, {', '.join(map(str, tail))})")


class Policy:
    """One robot's policy state over a shared :class:`Model` (see the module doc).

    Args:
        model: the loaded model.
        camera: the depth sensor's geometry; None = the policy's own camera (frames must then
            be exactly the contract's size, e.g. envsim's). For a rig (``contract.views`` >
            1): one :class:`Camera` per view, in column order, or None.
        method: ``"auto"`` (default: ``"area"`` when the contract's training camera
            averaged blocks, ``render_scale > 1``, else ``"point"``), ``"point"`` or
            ``"area"`` (:class:`runtime.preprocess.Resampler`).
        pad: ``"edge"`` (default) or ``"far"``, where the sensor sees less than the policy.
            A sensor that leaves more than 10 % of the view's width padded gets a
            ``RuntimeWarning`` (``policy.padded_fraction`` is the padded share of the image).
        stale_after_s: stop when the newest frame is older than this.
        stop_at_goal: stop within the contract's goal radius.
        future_tolerance_s: how far (s) a frame's stamp may lie after ``now_s`` (clock
            jitter); a later one is a ``"future_stamp"`` fault. None: 0.05 s, or half of a
            shorter ``stale_after_s`` (:func:`default_tolerance_s`).
    """

    def __init__(self, model: Model, camera: Camera | Sequence[Camera] | None = None, *,
                 method: str = "auto", pad: str = "edge", stale_after_s: float = STALE_AFTER_S,
                 stop_at_goal: bool = True, future_tolerance_s: float | None = None):
        c = model.contract
        self.model, self.contract = model, c
        # the policy's pinhole (for a rig: each view's, the same for all views)
        self.target = Camera.from_fov(c.view_width, c.height, c.view_hfov_deg)
        self.own_camera = camera is None
        self.cameras: tuple[Camera, ...] = _cameras(camera, c, self.target)
        if method not in METHODS:
            raise ValueError(f"method={method!r}; allowed: {' | '.join(METHODS)}")
        if method == "auto":
            method = "area" if c.render_scale > 1 else "point"
        self.resamplers = [Resampler(cam, self.target, c.min_range_m, c.max_range_m,
                                     method=method, pad=pad) for cam in self.cameras]
        self.resampler = self.resamplers[0]
        self.padded_fraction = float(np.mean([r.padded_fraction for r in self.resamplers]))
        for v, (r, s) in enumerate(zip(self.resamplers, self.cameras, strict=True)):
            if r.padded_width_fraction > PADDED_WARN:
                t = self.target
                seen = 1.0 - r.padded_width_fraction
                which = f"view {v}'s sensor" if c.views > 1 else "the sensor"
                warnings.warn(
                    f"{which} ({s.width}x{s.height} at {s.hfov_deg:.0f} deg) sees only "
                    f"{seen:.0%} of the width of the policy's trained view ({t.width}x{t.height} "
                    f"at {t.hfov_deg:.0f} deg); the rest is padded (pad={pad!r}) and the policy "
                    "never trained blind there. Use a sensor at least as wide, or a policy "
                    "trained for this camera (--set env.camera.hfov_deg=..., for a rig the "
                    "whole rig's: views x each view's)", RuntimeWarning,
                    stacklevel=2)
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s={stale_after_s!r}; must be > 0 s")
        self.stale_after_s = float(stale_after_s)
        if future_tolerance_s is None:
            future_tolerance_s = default_tolerance_s(self.stale_after_s)
        if isinstance(future_tolerance_s, bool) or not isinstance(future_tolerance_s, int | float) \
                or not 0 <= future_tolerance_s < self.stale_after_s:
            raise ValueError(f"future_tolerance_s={future_tolerance_s!r}; allowed 0 <= s < "
                             f"stale_after_s ({self.stale_after_s:g} s)")
        self.future_tolerance_s = float(future_tolerance_s)
        self.faults: dict[str, int] = {"future_stamp": 0}  # counted since the policy was made
        self.stop_at_goal = bool(stop_at_goal)
        self._low = np.asarray(c.action_low, dtype=np.float32)
        self._high = np.asarray(c.action_high, dtype=np.float32)
        self._hist = np.empty((1, c.history, c.height, c.width), dtype=np.float32)
        self._memory = np.zeros((1, c.memory), np.float32)
        self._memory_in = np.zeros((1, c.memory), np.float32)  # what the newest frame acted from
        self.reset()

    @property
    def camera(self) -> Camera | tuple[Camera, ...]:
        """The sensor's geometry; for a rig, the tuple of each view's."""
        return self.cameras if self.contract.views > 1 else self.cameras[0]

    def spawn(self) -> Policy:
        """Another robot's policy on the same model and settings, with a fresh state."""
        r = self.resampler
        return Policy(self.model, None if self.own_camera else self.camera, method=r.method,
                      pad=r.pad,
                      stale_after_s=self.stale_after_s, stop_at_goal=self.stop_at_goal,
                      future_tolerance_s=self.future_tolerance_s)

    def reset(self) -> None:
        """Forget the history, the last frame's time, the last command and the recurrent
        state (a new run)."""
        self.frames = 0  # frames pushed since the reset
        self.last_frame_s: float | None = None
        self.last_command = Command(0.0, 0.0)
        self.status = "no_frame"
        self.clock_fault: str | None = None  # set by a future-stamped frame until a good one
        self.reset_memory()

    def reset_memory(self) -> None:
        """Zero the recurrent state (an episode start: a new goal, a dropped history)."""
        self._memory[:] = 0.0
        self._memory_in[:] = 0.0

    @property
    def memory(self) -> np.ndarray:
        """A copy of the ``(M,)`` recurrent state (``(0,)`` without a core)."""
        return self._memory[0].copy()

    @property
    def history(self) -> np.ndarray:
        """A copy of the ``(history, H, W)`` metres window, oldest first (empty before the
        first frame)."""
        return self._hist[0].copy() if self.frames else self._hist[0, :0].copy()

    def preprocess(self, depth) -> np.ndarray:
        """A sensor frame (for a rig: one per view) as the policy's ``(H, W)`` float32 depth
        image in metres."""
        if self.contract.views == 1:
            return self.resampler(depth)
        return np.concatenate([r(f) for r, f in zip(self.resamplers, self._views(depth),
                                                      strict=True)], axis=1)

    def _views(self, depth) -> list[np.ndarray]:
        """A rig's frames, one per view: a sequence (or ``(views, H, W)`` array) of them, or
        with the policy's own cameras its side-by-side ``(H, width)`` image."""
        c = self.contract
        if (self.own_camera and isinstance(depth, np.ndarray) and depth.ndim == 2
                and depth.shape == (c.height, c.width)):
            return np.split(depth, c.views, axis=1)
        if isinstance(depth, np.ndarray) and depth.ndim == 3 and depth.shape[-1] != 1:
            depth = list(depth)
        if not isinstance(depth, Sequence) or len(depth) != c.views:
            got = (f"an array of shape {depth.shape}" if isinstance(depth, np.ndarray)
                   else f"{len(depth)} frames" if isinstance(depth, Sequence)
                   else type(depth).__name__)
            raise FrameError(
                f"the policy sees {c.views} camera views (yaws {list(c.view_yaws_deg)} deg, "
                f"{c.view_hfov_deg:g} deg each): give one depth frame per view, in column "
                f"order (a list of {c.views} (height, width) frames); got {got}")
        return [check_frame(f, (cam.height, cam.width))
                for f, cam in zip(depth, self.cameras, strict=True)]

    def check(self, depth) -> None:
        """Raise :class:`FrameError` unless ``depth`` is a frame (for a rig: frames) this
        policy's sensor could have made."""
        if self.contract.views == 1:
            check_frame(depth, (self.cameras[0].height, self.cameras[0].width))
        else:
            self._views(depth)

    def push(self, depth, stamp_s: float, now_s: float | None = None) -> None:
        """Add a frame taken at ``stamp_s`` to the history (the first after a reset fills the
        window). A non-finite stamp, or (given ``now_s``, on the same clock) one more than
        ``future_tolerance_s`` ahead of it, raises :class:`StampError` and adds nothing."""
        stamp_s = finite_time(stamp_s, "stamp_s")
        if now_s is not None:
            check_not_ahead(stamp_s, finite_time(now_s, "now_s"), self.future_tolerance_s,
                            "the depth frame")
        img = self.preprocess(depth)
        if self.frames == 0:
            self._hist[0] = img
        else:
            self._hist[0, :-1] = self._hist[0, 1:]
            self._hist[0, -1] = img
        self.frames += 1
        self.last_frame_s = stamp_s
        self.clock_fault = None

    def act(self, depth: np.ndarray | None, velocity=None, goal=None, *, pose=None,
            stamp_s: float | None = None, now_s: float | None = None,
            goal_distance_m: float | None = None) -> Command:
        """One control step.

        Args:
            depth: the newest frame, ``(H, W)`` uint16 mm or float32 m (0 / NaN = no return)
                (for a rig: a list of one frame per view), or None when no new frame came
                since the last step (the last command is held until the newest frame is
                stale).
            velocity: the robot's ``(linear m/s, angular rad/s)``, or None for the last
                command (what the simulator fed the policy in training).
            goal: with ``pose``: ``(x, y)`` in the odometry frame; without: ``(distance m,
                bearing rad)`` in the robot frame.
            pose: the robot's ``(x, y, yaw)`` in the odometry frame.
            stamp_s: when ``depth`` was taken (default: ``now_s``), on ``now_s``'s clock.
            now_s: the time the command is for (default: ``time.monotonic()``; pass both
                from one clock, e.g. a ROS node's ``get_clock().now()`` and header stamps).
            goal_distance_m: the final goal's distance when ``goal`` is a waypoint on the way
                to it (the goal radius is tested on it; default: ``goal``'s own distance).

        Returns:
            The :class:`Command`, clamped to the contract's action box.

        Raises:
            StampError: ``stamp_s`` or ``now_s`` is not finite.
        """
        now = time.monotonic() if now_s is None else finite_time(now_s, "now_s")
        tol = self.future_tolerance_s
        if self.last_frame_s is not None and is_ahead(self.last_frame_s, now, tol):
            # pushed without now_s, ahead of this clock: a clock fault, and the history that
            # holds it is dropped so a correctly stamped frame can be the newest again
            self.faults["future_stamp"] += 1
            self.frames, self.last_frame_s = 0, None
            self.reset_memory()  # what it remembered came with those frames
            self.clock_fault = "future_stamp"
        fresh = False  # this call pushed a new frame: the recurrent core steps once per frame
        if depth is not None:
            t = now if stamp_s is None else finite_time(stamp_s, "stamp_s")
            if is_ahead(t, now, tol):  # a clock fault: never the newest frame
                self.check(depth)
                self.faults["future_stamp"] += 1
                self.clock_fault = "future_stamp"
            elif self.last_frame_s is None or t > self.last_frame_s:
                self.push(depth, t)
                fresh = True
            else:  # an old or repeated frame is not news; still check what it is
                self.check(depth)
        if goal is None:
            raise ValueError("act() needs a goal: (x, y) with pose=(x, y, yaw) in the odometry "
                             "frame, or (distance m, bearing rad) in the robot frame")
        g = goal_in_robot_frame(goal, pose) if pose is not None else _pair(goal, "goal")
        to_goal = g[0] if goal_distance_m is None else float(goal_distance_m)
        if self.clock_fault is not None:
            return self._stop(self.clock_fault)
        if self.frames == 0:
            return self._stop("no_frame")
        if now - self.last_frame_s > self.stale_after_s:
            return self._stop("stale")
        if self.stop_at_goal and to_goal < self.contract.goal_radius_m:
            return self._stop("goal_reached")
        if depth is None:
            self.status = "held"
            return self.last_command
        vel = self.last_command if velocity is None else _pair(velocity, "velocity")
        if fresh:
            self._memory_in[:] = self._memory
        # an old or repeated frame acts again from the state its frame acted from, and the
        # state does not move: training steps the core once per new frame
        res = self.model.run(self._hist, np.asarray([vel], np.float32),
                             np.asarray([g], np.float32),
                             self._memory_in if self.contract.memory else None)
        out = res["action"][0]
        if not np.isfinite(out).all():
            self.reset_memory()
            return self._stop("bad_output")
        if self.contract.memory and fresh:  # within [-1, 1] (float32 tanh may overshoot)
            self._memory[:] = np.clip(res[MEMORY_OUT], -1.0, 1.0)
        a = np.clip(out, self._low, self._high)
        self.last_command = Command(float(a[0]), float(a[1]))
        self.status = "ok"
        return self.last_command

    def _stop(self, why: str) -> Command:
        self.status = why
        self.last_command = Command(0.0, 0.0)
        return self.last_command


def _cameras(camera, c: Contract, own: Camera) -> tuple[Camera, ...]:
    """One sensor camera per view of ``c``: ``camera`` checked against the rig's views."""
    if camera is None:
        return (own,) * c.views
    if c.views == 1:
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a runtime.Camera (or None); got "
                             f"{type(camera).__name__}")
        return (camera,)
    if isinstance(camera, Camera) or not isinstance(camera, Sequence) or len(camera) != c.views \
            or not all(isinstance(k, Camera) for k in camera):
        got = ("one Camera" if isinstance(camera, Camera) else
               f"{len(camera)} items" if isinstance(camera, Sequence) else type(camera).__name__)
        raise ValueError(
            f"the policy sees {c.views} camera views (yaws {list(c.view_yaws_deg)} deg from the "
            f"heading, {c.view_hfov_deg:g} deg each, one optical centre): give one "
            f"runtime.Camera per view, in column order (leftmost view first), or None for "
            f"the policy's own; got {got}")
    return tuple(camera)


def _pair(v, name: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be two numbers; got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}={v!r}; must be finite")
    return a, b


def load(path: str | Path, camera: Camera | Sequence[Camera] | None = None, *, threads: int = 1,
         **kwargs) -> Policy:
    """Load an exported ``.onnx`` policy for one robot; ``camera`` is the depth sensor's
    geometry (None: frames come at the policy's own size and FOV; for a rig one per view);
    ``kwargs`` go to :class:`Policy` (``method``, ``pad``, ``stale_after_s``, ``stop_at_goal``,
    ``future_tolerance_s``)."""
    return Policy(Model(path, threads=threads), camera, **kwargs)


__all__ = ["Command", "FrameError", "FutureStampError", "Model", "Policy", "StampError",
           "goal_in_robot_frame", "load"]
