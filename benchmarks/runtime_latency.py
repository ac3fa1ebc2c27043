"""Robot runtime latency per control step on one core: a 640x480 uint16 frame in, a command out.

    python benchmarks/runtime_latency.py                     # exports policies/generalist_v4.pt
    python benchmarks/runtime_latency.py --policy policy.onnx --steps 3000

What one step is: ``runtime.Policy.act(frame, goal=(x, y), pose=(x, y, yaw))`` — validate the
frame, crop/pad and resample it to the policy's 80x64 (clip, no-return handling, mm
rounding), shift the 10-frame history, convert the goal to the robot frame, one onnxruntime
forward pass (1 intra-op thread), clamp. The process is pinned to one core
(``sched_setaffinity``) with every thread pool at 1. The frames are real: a sequence of
MuJoCo renders of the square at the sensor's resolution and FOV, cycled.

Measured in the same run, on the same core:

- the same step on the policy's own 80x64 / 60 degree frames (no resampling: the baseline
  the ratio is taken against),
- the ``area`` resampling instead of the policy's ``point`` sampling,
- the torch forward pass of the same network on one 80x64 history (``PolicyNet``, 1 thread),
  what ``evaluation`` runs per batch.

Both wall time (``perf_counter``) and this thread's CPU time (``thread_time``) are reported:
on a machine that is busy with other work the wall-clock tail measures the scheduler, and
the CPU time what the step costs. Appends one row per case to BENCHMARKS.md.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _report import append_row, machine  # noqa: E402

SECTION = "Robot runtime latency per step (one core, uint16 frame in, command out)"
HEADER = ["machine", "policy", "input", "method", "steps", "median ms", "p99 ms",
          "median CPU ms", "p99 CPU ms", "ratio (median CPU) vs 80x64 step", "command"]


def render_frames(width: int, height: int, hfov: float, n: int) -> list[np.ndarray]:
    """``n`` uint16 mm frames of robot_0 driving straight in the square (robots, walls,
    floor in view)."""
    import envsim

    cam = envsim.CameraConfig(width=width, height=height, hfov_deg=hfov)
    env = envsim.SwarmEnv("square", envsim.EnvConfig(camera=cam, collision_ends="agent"),
                          seed=0, jitter=True)
    o = env.reset(seed=0)
    frames = []
    for _ in range(n):
        frames.append(o.depth_mm[0, -1].copy())
        act = np.tile(np.array([[0.6, 0.05]], np.float32), (env.n_agents, 1))
        if env.done:
            o = env.reset()
            continue
        o = env.step(act).obs
    env.close()
    return frames


def time_steps(fn, frames: list[np.ndarray], steps: int, warmup: int = 100):
    """(wall ms, CPU ms) arrays of ``steps`` calls of ``fn(frame, k)``."""
    for k in range(warmup):
        fn(frames[k % len(frames)], k)
    wall = np.empty(steps)
    cpu = np.empty(steps)
    for k in range(steps):
        f = frames[k % len(frames)]
        w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        fn(f, k + warmup)
        cpu[k] = (time.thread_time_ns() - c0) / 1e6
        wall[k] = (time.perf_counter_ns() - w0) / 1e6
    return wall, cpu


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--policy", default=None,
                   help="an exported .onnx (default: export policies/generalist_v4.pt to a temp "
                        "file)")
    p.add_argument("--sensor", default="640x480@57", help="WxH@HFOV of the frames")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--core", type=int, default=None, help="CPU to pin to (default: the last)")
    p.add_argument("--no-append", action="store_true", help="print only")
    a = p.parse_args(argv)
    core = a.core if a.core is not None else max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    import torch

    torch.set_num_threads(1)
    import runtime
    from evaluation.closed_loop import parse_sensor
    from evaluation.core import load_policy

    src = ROOT / "policies" / "generalist_v4.pt"
    tmp = None
    if a.policy is None:
        from learner.export import export_onnx

        tmp = tempfile.TemporaryDirectory()
        a.policy = str(export_onnx(src, Path(tmp.name) / "generalist_v4.onnx")["path"])
    s = parse_sensor(a.sensor)
    model = runtime.Model(a.policy, threads=1)
    c = model.contract
    big = render_frames(s.width, s.height, s.hfov_deg, 60)
    small = render_frames(c.width, c.height, c.hfov_deg, 60)
    poses = [(0.1 * k, 0.0, 0.01 * k) for k in range(len(big))]

    def runtime_case(camera, method):
        pol = runtime.Policy(model, camera, method=method)

        def step(frame, k):
            pol.act(frame, goal=(4.0, 0.5), pose=poses[k % len(poses)], stamp_s=0.1 * k,
                    now_s=0.1 * k)
        return step

    cases = []
    sensor_cam = runtime.Camera.from_fov(s.width, s.height, s.hfov_deg)
    auto = "area" if c.render_scale > 1 else "point"
    base_w, base_c = time_steps(runtime_case(None, auto), small, a.steps)
    cases.append((f"{c.width}x{c.height}@{c.hfov_deg:g} (policy's own)", "none", base_w,
                  base_c))
    for method in (auto, "area" if auto == "point" else "point"):
        w, cpu = time_steps(runtime_case(sensor_cam, method), big, a.steps)
        cases.append((f"{s}", method, w, cpu))
    ckpt_path = Path(c.source_checkpoint)
    ckpt_path = ckpt_path if ckpt_path.is_absolute() else ROOT / ckpt_path
    if ckpt_path.is_file():  # the torch net the ONNX came from
        net = load_policy(ckpt_path).net
        hist = torch.rand(1, c.history, c.height, c.width) * 4 + 0.5
        v, g = torch.zeros(1, 2), torch.tensor([[4.0, 0.5]])

        def torch_step(frame, k):
            with torch.no_grad():
                net(hist, v, g)
        w, cpu = time_steps(torch_step, small, a.steps)
        cases.append((f"{c.width}x{c.height} history, torch forward only", "-", w, cpu))
    base = float(np.median(base_c))
    cmd = "python benchmarks/runtime_latency.py" + (f" --sensor {a.sensor}"
                                                    if a.sensor != "640x480@57" else "")
    for label, method, w, cpu in cases:
        row = [machine() + f", pinned to core {core}", Path(c.source_checkpoint).name, label,
               method, str(a.steps), f"{np.median(w):.2f}", f"{np.percentile(w, 99):.2f}",
               f"{np.median(cpu):.2f}", f"{np.percentile(cpu, 99):.2f}",
               f"{np.median(cpu) / base:.2f}x", f"`{cmd}`"]
        print(" | ".join(row))
        if not a.no_append:
            append_row(SECTION, HEADER, row, cmd)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
