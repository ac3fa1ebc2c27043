"""Export a run's policy as a small, self-contained checkpoint for sharing and evaluation.

    python -m learner.export runs/<name> policies/default.pt      # newest good checkpoint
    python -m learner.export runs/<name>/checkpoints/ckpt_000120.pt out.pt
    python -m learner.export policies/default.pt --onnx default.onnx       # for the robot

The exported file is a regular checkpoint (same format, loads with
``torch.load(weights_only=True)`` and with ``python -m evaluation --policy FILE``) that
keeps only the policy weights, the update number, the training counters and the resolved
config: no optimizer state, no episode log, so it is about a third of a training checkpoint.
It cannot be resumed from.

``--onnx OUT.onnx`` writes the policy for the robot runtime (``runtime/``, numpy +
onnxruntime): the network's deterministic action (the Gaussian's mean, ``action``) and its
``log_std`` as functions of ``depth_m (batch, history, H, W)`` metres, ``velocity (batch, 2)``
and ``goal (batch, 2)`` (the scaling is inside the graph), exported with torch's dynamo ONNX
exporter, checked against torch on random inputs, and the observation contract of the
checkpoint's own camera in ``metadata_props`` (:func:`onnx_contract`; the format is in
``runtime/contract.py``). A per-frame net is exported as its whole-history forward, so the
runtime feeds every step's full window. A net with a recurrent core (``ppo.memory`` = M > 0)
also takes ``memory_in (batch, M)`` and gives ``memory_out (batch, M)`` (the robot's state
before and after the step; zeros at an episode start), and the contract says so in
``memory`` and ``policy.memory``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

from learner import checkpoint as ckpt

ONNX_OPSET = 18
ONNX_TOLERANCE = 1e-4  # max |onnx - torch| of the export self-check


def slim_state(state: dict[str, Any]) -> dict[str, Any]:
    """The policy-only checkpoint of a full training ``state``."""
    learner = state["learner"]
    net = {k: v.detach().clone().float() for k, v in ckpt.net_state(state, "<state>").items()}
    counters = state["trainer"].get("counters", {}) if isinstance(state["trainer"], dict) else {}
    return {
        "format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION,
        "update": int(state["update"]),
        "learner": {"net": net, "version": learner.get("version", state["update"]),
                    "agent_steps": learner.get("agent_steps", 0)},
        "trainer": {"counters": dict(counters), "wall_s": state["trainer"].get("wall_s", 0.0),
                    "exported": True},
        "config_toml": state["config_toml"],
    }


def export(src: str | Path, out: str | Path) -> Path:
    """Write the slim checkpoint of ``src`` (a run dir or a checkpoint file) to ``out``; the
    weights must load into the network of the checkpoint's own config (CheckpointError)."""
    from evaluation.core import load_policy

    state, path = ckpt.load_path(src)
    load_policy(path)  # the same checks evaluation makes: config, architecture, weights
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt.atomic_save(slim_state(state), out)
    return out


def onnx_contract(pol: Any, source: str | Path) -> dict[str, Any]:
    """The observation contract of a loaded policy (:class:`evaluation.core.Policy` of a
    checkpoint): its training camera, ranges, history, scaling, action box and source."""
    import torch

    from actors import policy as P
    from envsim import constants as EC
    from evaluation.core import eval_env_config
    from runtime import contract as RC

    env = eval_env_config(pol.train_config, max_steps=1)
    cam, net = env.camera, pol.net
    source = Path(source)
    digest = hashlib.sha256(source.read_bytes()).hexdigest() if source.is_file() else ""
    contract = {
        # one camera stays version 1, which runtimes from before rigs read
        "format": RC.FORMAT, "format_version": RC.FORMAT_VERSION if cam.views > 1 else 1,
        "inputs": {"depth_m": ["batch", net.history, net.height, net.width],
                   "velocity": ["batch", 2], "goal": ["batch", 2]},
        "outputs": list(RC.OUTPUT_NAMES),
        "meaning": {
            "depth_m": "float32 metres along the optical axis, oldest frame first, newest last",
            "velocity": "float32 previous [linear m/s, angular rad/s]",
            "goal": "float32 [distance m, bearing rad] from the robot centre, robot frame, "
                    "to the goal or (control.goal_input = waypoint) to the next waypoint of a "
                    "global planner's path round the mapped walls and obstacles",
            "action": "the Gaussian's mean [linear m/s, angular rad/s] (deterministic action)",
            "log_std": "the Gaussian's log standard deviation per action dimension"},
        "depth": {"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg,
                  "vfov_deg": EC.vertical_fov_deg(cam.view_hfov_deg, cam.view_width,
                                                  cam.height),
                  "min_range_m": cam.min_range_m, "max_range_m": cam.max_range_m,
                  "history": cam.history, "quantum_m": 0.001, "render_scale": cam.render_scale,
                  "no_return": "max_range_m", "order": "oldest first, newest last",
                  "training_noise": {k: getattr(cam, k) for k in (
                      "noise_scale", "dropout", "height_jitter_m", "pitch_jitter_deg")},
                  **({"views": cam.views, "view_hfov_deg": cam.view_hfov_deg,
                      "view_yaws_deg": cam.view_yaws_deg()} if cam.views > 1 else {})},
        "scaling": {"depth_divisor_m": net.max_range_m,
                    "velocity_divisor": [P.LINEAR_MAX, P.ANGULAR_MAX],
                    "goal_scale_m": P.GOAL_SCALE_M, "goal_bearing": "sin, cos",
                    "inside_graph": True},
        "action": {"low": [EC.LINEAR_VEL_MIN, -EC.ANGULAR_VEL_MAX],
                   "high": [EC.LINEAR_VEL_MAX, EC.ANGULAR_VEL_MAX],
                   "names": ["linear_m_s", "angular_rad_s"]},
        "control": {"dt_s": env.dt_s, "goal_radius_m": env.reward.goal_radius_m,
                    "goal_input": env.goal_input},
        "camera_mount": {"height_m": EC.CAMERA_HEIGHT_M, "forward_m": EC.CAMERA_FORWARD_M},
        "policy": {"encoder": net.encoder, "frame_features": net.frame_features,
                   "learn_std": net.learn_std},
        "source": {"checkpoint": str(source), "update": pol.update, "sha256": digest},
        "exported": {"torch": torch.__version__, "opset": ONNX_OPSET},
    }
    if net.memory:  # a recurrent core: its state goes in and out of every step
        contract["policy"]["memory"] = net.memory
        contract["inputs"][RC.MEMORY_IN] = ["batch", net.memory]
        contract["outputs"] = [*contract["outputs"], RC.MEMORY_OUT]
        contract["meaning"][RC.MEMORY_IN] = (
            "float32 the robot's recurrent state before this step: zeros at an episode (goal) "
            "start and after the depth history is dropped, else the previous memory_out")
        contract["meaning"][RC.MEMORY_OUT] = "float32 the state after this step"
        contract["memory"] = {"size": net.memory, "input": RC.MEMORY_IN,
                              "output": RC.MEMORY_OUT, "initial": "zeros",
                              "steps": "once per new depth frame (each control step)"}
    return contract


def export_onnx(src: str | Path, out: str | Path, check_batch: int = 8) -> dict[str, Any]:
    """Write the ONNX policy of ``src`` (a run dir or checkpoint) to ``out`` atomically, with
    its contract; returns ``{"path", "contract", "max_abs_diff"}`` (the self-check's largest
    action difference from torch on ``check_batch`` random observations)."""
    import onnx
    import torch

    from evaluation.core import load_policy
    from learner import config as C
    from runtime import contract as RC

    pol = load_policy(src)
    net = pol.net.eval()
    contract = onnx_contract(pol, src)
    RC.Contract.from_dict(contract, str(out))  # what the runtime will read, before exporting

    class Deterministic(torch.nn.Module):
        def __init__(self, net: torch.nn.Module):
            super().__init__()
            self.net = net

        def forward(self, depth_m, velocity, goal):
            mean, log_std, _ = self.net(depth_m, velocity, goal)
            return mean, log_std

    class Recurrent(Deterministic):
        def forward(self, depth_m, velocity, goal, memory_in):
            mean, log_std, _, memory_out = self.net.forward_memory(depth_m, velocity, goal,
                                                                   memory=memory_in)
            return mean, log_std, memory_out

    g = torch.Generator().manual_seed(0)
    lo, hi = contract["depth"]["min_range_m"], contract["depth"]["max_range_m"]

    def sample(b: int):
        d = lo + (hi - lo) * torch.rand(b, net.history, net.height, net.width, generator=g)
        v = torch.rand(b, 2, generator=g) * torch.tensor([1.0, math.pi]) - torch.tensor(
            [0.0, math.pi / 2])
        goal = torch.rand(b, 2, generator=g) * torch.tensor([12.0, 2 * math.pi]) - torch.tensor(
            [0.0, math.pi])
        if not net.memory:
            return d, v, goal
        return d, v, goal, torch.rand(b, net.memory, generator=g) * 2.0 - 1.0

    wrapper = (Recurrent if net.memory else Deterministic)(net).eval()
    inputs = [*RC.INPUT_NAMES, *([RC.MEMORY_IN] if net.memory else [])]
    outputs = [*RC.OUTPUT_NAMES, *([RC.MEMORY_OUT] if net.memory else [])]
    batch = torch.export.Dim("batch", min=1, max=65536)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    quiet = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo",
                                             "onnxscript")]
    levels = [q.level for q in quiet]
    try:
        for q in quiet:
            q.setLevel(logging.ERROR)
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                wrapper, sample(2), None, dynamo=True, opset_version=ONNX_OPSET,
                input_names=inputs, output_names=outputs,
                dynamic_shapes={k: {0: batch} for k in inputs}, optimize=True, verbose=False)
    finally:
        for q, lvl in zip(quiet, levels, strict=True):
            q.setLevel(lvl)
    model = program.model_proto
    del model.metadata_props[:]
    config_toml = C.dumps(pol.train_config) if pol.train_config is not None else ""
    for k, v in ((RC.KEY_FORMAT, RC.FORMAT), (RC.KEY_CONTRACT, json.dumps(contract)),
                 (RC.KEY_CONFIG, config_toml)):
        model.metadata_props.add(key=k, value=v)
    model.producer_name, model.doc_string = "depthswarm learner.export", (
        f"depthswarm policy from {src} (update {pol.update}); observation contract in the "
        f"{RC.KEY_CONTRACT} metadata")
    onnx.checker.check_model(model)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        onnx.save_model(model, tmp)
        max_diff = _check_onnx(tmp, wrapper, sample(check_batch), inputs, outputs)
        if not max_diff <= ONNX_TOLERANCE:
            raise ckpt.CheckpointError(f"the ONNX export of {str(src)!r} differs from torch by "
                                       f"{max_diff:.3g} (> {ONNX_TOLERANCE}); not written")
        os.replace(tmp, out)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return {"path": out, "contract": contract, "max_abs_diff": max_diff}


def _check_onnx(path: str, wrapper: Any, inputs: tuple, names: list[str],
                outputs: list[str]) -> float:
    """Largest |onnxruntime - torch| over the outputs (action, log_std, memory_out) of
    ``inputs``."""
    import numpy as np
    import onnxruntime as ort
    import torch

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        want = [w.numpy() for w in wrapper(*inputs)]
    feeds = dict(zip(names, (x.numpy() for x in inputs), strict=True))
    got = sess.run(outputs, feeds)
    return max(float(np.abs(a - b).max()) for a, b in zip(got, want, strict=True))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learner.export", description=__doc__.split("\n")[0])
    p.add_argument("src", help="a run directory or a checkpoint file")
    p.add_argument("out", nargs="?", default=None,
                   help="the policy file to write, e.g. policies/default.pt")
    p.add_argument("--onnx", metavar="OUT.onnx", default=None,
                   help="also (or only) write the ONNX policy for the robot runtime, with its "
                        "observation contract as metadata")
    args = p.parse_args(argv)
    if args.out is None and args.onnx is None:
        p.error("give OUT (a .pt policy file), --onnx OUT.onnx, or both")
    if args.onnx is not None and not args.onnx.endswith(".onnx"):
        p.error(f"--onnx {args.onnx!r} must end in .onnx")
    try:
        if args.out is not None:
            out = export(args.src, args.out)
            print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
        if args.onnx is not None:
            r = export_onnx(args.src, args.onnx)
            d = r["contract"]["depth"]
            print(f"wrote {r['path']} ({r['path'].stat().st_size / 1e6:.2f} MB; "
                  f"{r['contract']['policy']['encoder']} net, depth {d['width']}x{d['height']} "
                  f"at {d['hfov_deg']:g} deg, {d['min_range_m']:g}-{d['max_range_m']:g} m, "
                  f"history {d['history']}; max |onnx - torch| {r['max_abs_diff']:.2g})")
    except ckpt.CheckpointError as e:
        print(f"python -m learner.export: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
