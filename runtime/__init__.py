"""depthswarm's robot runtime: an exported policy on a real robot, without the trainer.

Imports numpy and (when a model is loaded) onnxruntime only: never ``learner``, ``actors``,
``envsim``, Ray, MuJoCo or torch, so it installs alone (``pip install ./runtime``, the
``depthswarm-runtime`` distribution; ``[replay]`` adds rosbags and matplotlib).

::

    import runtime
    policy = runtime.load("policy.onnx", camera=runtime.Camera.from_fov(640, 480, 57.0))
    v, w = policy.act(depth_mm, goal=(gx, gy), pose=(x, y, yaw))   # (m/s, rad/s)

- :func:`load` / :class:`Policy` (``runtime/policy.py``): preprocessing, history, goal
  conversion, action box, stops;
- :class:`Camera`, :class:`Resampler` (``runtime/preprocess.py``): the sensor frame to the
  policy's image, as envsim makes its depth (point samples at the pixel centres, or the
  area mean of the clipped frame for a policy trained on ``render_scale > 1``);
- :class:`Contract` (``runtime/contract.py``): what the ONNX metadata says;
- :class:`StreamController` (``runtime/stream.py``): asynchronous topics to a command every
  ``dt_s``, refusing bad and future-stamped inputs; :class:`runtime.bridge.MessageBridge`: ROS 2
  messages into it with fault counting and bounded-rate logs, shared by ``python -m
  runtime.replay`` (ROS 2 bags) and ``runtime/ros2_node.py``.
"""

from runtime.contract import Contract, ContractError
from runtime.policy import (
    FUTURE_TOLERANCE_S,
    STALE_AFTER_S,
    Command,
    FutureStampError,
    Model,
    Policy,
    StampError,
    goal_in_robot_frame,
    load,
)
from runtime.preprocess import Camera, FrameError, Resampler
from runtime.stream import InputError, StreamController, Tick

__version__ = "0.1.0"

__all__ = [
    "FUTURE_TOLERANCE_S",
    "STALE_AFTER_S",
    "Camera",
    "Command",
    "Contract",
    "ContractError",
    "FrameError",
    "FutureStampError",
    "InputError",
    "Model",
    "Policy",
    "Resampler",
    "StampError",
    "StreamController",
    "Tick",
    "goal_in_robot_frame",
    "load",
]
