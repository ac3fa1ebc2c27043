"""The observation contract an exported policy carries in its ONNX ``metadata_props``.

``python -m learner.export CKPT --onnx policy.onnx`` writes three metadata entries:

- ``depthswarm.format``: ``"depthswarm.policy.onnx"``;
- ``depthswarm.contract``: a JSON object, format version :data:`FORMAT_VERSION`, with the
  keys below (all numbers in SI units: metres, radians, seconds);
- ``depthswarm.config_toml``: the resolved training config of the source checkpoint (what
  ``evaluation`` needs to rebuild the training env; the runtime does not read it).

The contract (``docs/contracts.md`` has an example)::

    depth:   width, height, hfov_deg, vfov_deg, min_range_m, max_range_m, history,
             quantum_m, render_scale, no_return ("max_range_m"), order ("oldest first");
             a rig (format version 2): views, view_hfov_deg, view_yaws_deg
    inputs:  {"depth_m": [batch, history, height, width], "velocity": [batch, 2],
              "goal": [batch, 2]}          float32; velocity = previous [m/s, rad/s],
                                           goal = [distance m, bearing rad] in the robot frame
    outputs: ["action", "log_std"]         action = the Gaussian's mean, [m/s, rad/s]
    scaling: depth_divisor_m, velocity_divisor [2], goal_scale_m, goal_bearing ("sin, cos")
             (applied inside the graph: feed raw metres and radians)
    action:  low [2], high [2], names
    control: dt_s, goal_radius_m, goal_input ("goal" | "waypoint"; absent = "goal")
    policy:  encoder ("stacked" | "per_frame"), frame_features, learn_std; memory (M, with
             a recurrent core)
    memory:  (a recurrent core only) size M, input "memory_in", output "memory_out",
             initial "zeros": the graph also takes memory_in [batch, M] and gives
             memory_out [batch, M], the robot's state before and after the step
    source:  checkpoint, update, agent_steps, sha256
    camera_mount: height_m, forward_m

A policy trained with a rig of cameras (``env.camera.views`` > 1: ``views`` pinhole cameras at
one optical centre, each ``hfov_deg / views`` wide over ``width / views`` columns, side by
side in one image, the leftmost view in the leftmost columns) carries ``depth.views``,
``depth.view_hfov_deg`` and ``depth.view_yaws_deg`` (each view's yaw from the robot's heading,
counter-clockwise positive, in column order) and ``format_version`` 2; ``hfov_deg`` is then
the whole rig's and ``vfov_deg`` each view's. A one-camera export stays version 1, so a
runtime from before rigs reads it, and refuses a rig rather than misread it.

This module is numpy-free and reads the JSON only; :mod:`runtime.policy` gets the metadata
from onnxruntime.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

FORMAT = "depthswarm.policy.onnx"
FORMAT_VERSION = 2
READS_VERSIONS = (1, 2)  # 1: one camera; 2 adds depth.views (a rig)
MAX_VIEWS = 4
KEY_FORMAT = "depthswarm.format"
KEY_CONTRACT = "depthswarm.contract"
KEY_CONFIG = "depthswarm.config_toml"
INPUT_NAMES = ("depth_m", "velocity", "goal")
GOAL_INPUTS = ("goal", "waypoint")
OUTPUT_NAMES = ("action", "log_std")
MEMORY_IN, MEMORY_OUT = "memory_in", "memory_out"  # a recurrent core's state, in and out
MAX_MEMORY = 1024
ENCODERS = ("stacked", "per_frame")
MAX_NUMBER_CHARS = 40  # no contract value needs more digits; a longer literal is refused
MAX_DEPTH = 16  # nesting of the contract JSON (it uses 3)


def _number(v: Any) -> bool:
    """A real, finite JSON number (not a bool, not an int too large for a float)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _depth(node: Any, limit: int) -> int:
    """Nesting depth of a parsed JSON value, stopping past ``limit``."""
    if limit < 0 or not isinstance(node, dict | list):
        return 0
    items = node.values() if isinstance(node, dict) else node
    return 1 + max((_depth(v, limit - 1) for v in items), default=0)


def view_yaws_deg(hfov_deg: float, views: int) -> tuple[float, ...]:
    """Each view's yaw from the heading (counter-clockwise) for ``views`` centred pinholes of
    ``hfov_deg / views`` side by side, in column order (envsim's ``DepthSpec.view_yaws_deg``;
    the runtime cannot import envsim)."""
    per = hfov_deg / views
    return tuple(((views - 1) / 2.0 - v) * per for v in range(views))


class ContractError(ValueError):
    """An ONNX file has no (or a malformed) depthswarm observation contract."""


@dataclass(frozen=True)
class Contract:
    """What a policy expects: its depth image, history, ranges, action box and control rate."""

    width: int
    height: int
    hfov_deg: float
    min_range_m: float
    max_range_m: float
    history: int
    action_low: tuple[float, float]
    action_high: tuple[float, float]
    dt_s: float
    goal_radius_m: float
    encoder: str
    render_scale: int = 1
    source_checkpoint: str = ""
    source_update: int | None = None
    views: int = 1
    """Cameras of the rig, side by side in the image (1: one pinhole)."""
    goal_input: str = "goal"
    """What to pass as ``goal``: the goal itself, or (``"waypoint"``) the next waypoint of a
    global planner's path round the mapped walls and obstacles, as the policy trained."""
    memory: int = 0
    """The recurrent state size M (0: none): ``memory_in`` / ``memory_out`` of the graph."""
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def view_width(self) -> int:
        """Columns of one view (the whole width for one camera)."""
        return self.width // self.views

    @property
    def view_hfov_deg(self) -> float:
        """Horizontal field of view of one view's pinhole."""
        return self.hfov_deg / self.views

    @property
    def view_yaws_deg(self) -> tuple[float, ...]:
        """Each view's yaw from the heading (counter-clockwise), in column order."""
        return view_yaws_deg(self.hfov_deg, self.views)

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view of the policy's pinhole camera, or of each view of a rig
        (square pixels)."""
        half = math.radians(self.view_hfov_deg) / 2.0
        return math.degrees(2.0 * math.atan(math.tan(half) * self.height / self.view_width))

    @property
    def min_range_mm(self) -> int:
        return round(self.min_range_m * 1000)

    @property
    def max_range_mm(self) -> int:
        return round(self.max_range_m * 1000)

    @classmethod
    def from_metadata(cls, meta: dict[str, str], source: str = "<model>") -> Contract:
        """Parse and check the metadata map of an exported model; raises
        :class:`ContractError` naming ``source``, the key and what is expected."""
        how = ("export one with `python -m learner.export CKPT --onnx OUT.onnx`")
        if meta.get(KEY_FORMAT) != FORMAT or KEY_CONTRACT not in meta:
            raise ContractError(
                f"{source}: no depthswarm observation contract in the ONNX metadata "
                f"(metadata keys: {sorted(meta) or 'none'}; expected {KEY_FORMAT!r} = "
                f"{FORMAT!r} and {KEY_CONTRACT!r}); {how}")
        def number(text: str, kind: type) -> int | float:
            if len(text) > MAX_NUMBER_CHARS:
                raise ContractError(f"{source}: {KEY_CONTRACT} has a {len(text)}-character "
                                    f"number {text[:12]}...; allowed at most "
                                    f"{MAX_NUMBER_CHARS} characters")
            return kind(text)

        def constant(text: str) -> float:
            raise ContractError(f"{source}: {KEY_CONTRACT} has {text}; allowed finite numbers "
                                "only")

        try:
            raw = json.loads(meta[KEY_CONTRACT], parse_int=lambda t: number(t, int),
                             parse_float=lambda t: number(t, float), parse_constant=constant)
        except json.JSONDecodeError as e:
            raise ContractError(f"{source}: {KEY_CONTRACT} is not valid JSON: {e}") from None
        except RecursionError:
            raise ContractError(f"{source}: {KEY_CONTRACT} is nested too deeply; allowed "
                                f"{MAX_DEPTH} levels") from None
        if _depth(raw, MAX_DEPTH) > MAX_DEPTH:
            raise ContractError(f"{source}: {KEY_CONTRACT} is nested more than {MAX_DEPTH} "
                                "levels deep")
        return cls.from_dict(raw, source)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<model>") -> Contract:
        """The contract of a parsed ``depthswarm.contract`` JSON object."""
        def get(path: str, kind: type | tuple[type, ...], lo: float | None = None,
                hi: float | None = None) -> Any:
            node: Any = raw
            for part in path.split("."):
                if not isinstance(node, dict) or part not in node:
                    raise ContractError(f"{source}: the contract lacks {path!r}")
                node = node[part]
            if isinstance(node, bool) or not isinstance(node, kind):
                raise ContractError(f"{source}: contract {path}={_show(node)} has the wrong "
                                    f"type; expected {kind}")
            if isinstance(node, int | float) and not _number(node):
                raise ContractError(f"{source}: contract {path}={_show(node)} is not a finite "
                                    "number")
            if lo is not None and not (lo <= node <= hi):
                raise ContractError(f"{source}: contract {path}={_show(node)} is out of "
                                    f"range; allowed {lo}..{hi}")
            return node

        if not isinstance(raw, dict):
            raise ContractError(f"{source}: the contract must be a JSON object")
        version = raw.get("format_version")
        if isinstance(version, bool) or version not in READS_VERSIONS:
            raise ContractError(f"{source}: contract format_version {version!r}; this runtime "
                                f"reads {' and '.join(map(str, READS_VERSIONS))}")
        num = (int, float)
        width = get("depth.width", int, 8, 4096)
        height = get("depth.height", int, 8, 4096)
        depth = raw.get("depth") if isinstance(raw.get("depth"), dict) else {}
        rig_keys = [k for k in ("views", "view_hfov_deg", "view_yaws_deg") if k in depth]
        if version == 1 and rig_keys:
            raise ContractError(f"{source}: contract depth.{rig_keys[0]} needs format_version 2 "
                                "(a camera rig); got 1")
        # version 2 is written for rigs only: a missing depth.views is not "one camera"
        views = get("depth.views", int, 2, MAX_VIEWS) if version == 2 else 1
        if width % views:
            raise ContractError(f"{source}: contract depth.width={width} does not split into "
                                f"depth.views={views} equal views")
        hfov = float(get("depth.hfov_deg", num, 1.0, 179.0 if views == 1 else 360.0))
        if not 1.0 <= hfov / views <= 179.0:
            raise ContractError(f"{source}: contract depth.hfov_deg={hfov:g} over {views} views "
                                "is out of range; allowed 1..179 per view")
        if views > 1:
            # The runtime builds each view as a centred pinhole of hfov / views, side by side
            # in column order: the contract must say so.
            per, want = hfov / views, view_yaws_deg(hfov, views)
            got_per = get("depth.view_hfov_deg", num)
            if abs(got_per - per) > 1e-6:
                raise ContractError(f"{source}: contract depth.view_hfov_deg={got_per!r}; "
                                    f"expected hfov_deg / views = {per:g}")
            got = get("depth.view_yaws_deg", list)
            if len(got) != views or not all(_number(v) for v in got) or any(
                    abs(g - w) > 1e-6 for g, w in zip(got, want, strict=True)):
                raise ContractError(f"{source}: contract depth.view_yaws_deg={got!r}; expected "
                                    f"{views} yaws in column order, the leftmost first: "
                                    f"{[round(w, 6) for w in want]}")
        lo_m = float(get("depth.min_range_m", num, 0.0, 100.0))
        hi_m = float(get("depth.max_range_m", num, 0.0, 100.0))
        if not lo_m < hi_m:
            raise ContractError(f"{source}: contract depth range {lo_m}..{hi_m} m is empty")
        history = get("depth.history", int, 1, 64)
        low = get("action.low", list)
        high = get("action.high", list)
        if (len(low) != 2 or len(high) != 2 or not all(_number(v) for v in low + high)
                or not all(a < b for a, b in zip(low, high, strict=True))):
            raise ContractError(f"{source}: contract action box low={_show(low)} "
                                f"high={_show(high)}; expected two finite [linear, angular] "
                                "numbers (not booleans) each, with low < high")
        encoder = get("policy.encoder", str)
        if encoder not in ENCODERS:
            raise ContractError(f"{source}: contract policy.encoder={encoder!r}; allowed: "
                                f"{' | '.join(ENCODERS)}")
        memory = 0
        if "memory" in raw:
            memory = get("memory.size", int, 1, MAX_MEMORY)
            if get("policy.memory", int) != memory:
                raise ContractError(f"{source}: contract policy.memory="
                                    f"{_show(raw['policy']['memory'])} differs from "
                                    f"memory.size={memory}")
            outputs = raw.get("outputs")
            if not isinstance(outputs, list) or MEMORY_OUT not in outputs:
                raise ContractError(f"{source}: contract outputs {_show(outputs)} lack "
                                    f"{MEMORY_OUT!r} (memory.size={memory})")
        want = {"depth_m": [None, history, height, width], "velocity": [None, 2],
                "goal": [None, 2], **({MEMORY_IN: [None, memory]} if memory else {})}
        inputs = get("inputs", dict)
        if not memory and MEMORY_IN in inputs:
            raise ContractError(f"{source}: contract input {MEMORY_IN} needs a contract "
                                "memory entry (memory.size); it has none")
        for name, shape in want.items():
            got = inputs.get(name)
            if not isinstance(got, list) or len(got) != len(shape) or any(
                    s is not None and (isinstance(g, bool) or not isinstance(g, int) or g != s)
                    for g, s in zip(got, shape, strict=True)):
                raise ContractError(f"{source}: contract input {name} shape {_show(got)}; "
                                    f"expected {['batch', *shape[1:]]} (integer sizes)")
        src = raw.get("source", {}) if isinstance(raw.get("source"), dict) else {}
        update = src.get("update")
        control = raw.get("control", {}) if isinstance(raw.get("control"), dict) else {}
        goal_input = control.get("goal_input", "goal")  # absent before the option existed
        if not isinstance(goal_input, str) or goal_input not in GOAL_INPUTS:
            raise ContractError(f"{source}: contract control.goal_input={_show(goal_input)}; "
                                f"allowed: {' | '.join(GOAL_INPUTS)}")
        return cls(
            width=width, height=height, hfov_deg=hfov, min_range_m=lo_m, max_range_m=hi_m,
            history=history, action_low=(float(low[0]), float(low[1])),
            action_high=(float(high[0]), float(high[1])),
            dt_s=float(get("control.dt_s", num, 1e-3, 10.0)),
            goal_radius_m=float(get("control.goal_radius_m", num, 0.0, 100.0)),
            encoder=encoder, render_scale=get("depth.render_scale", int, 1, 64),
            source_checkpoint=str(src.get("checkpoint", "")),
            source_update=update if isinstance(update, int) else None,
            views=views, goal_input=goal_input, memory=memory, raw=raw)


def _show(v: Any, limit: int = 60) -> str:
    """``repr(v)`` cut to ``limit`` characters (an untrusted value can be huge)."""
    try:
        text = repr(v)
    except ValueError:  # an int past Python's digit limit for str()
        return f"<an integer of about {int(v.bit_length() * 0.30103)} digits>"
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"
