"""Agent-steps/s of ``SwarmEnv.step`` against the raw render loop of the same cameras.

The baseline is what rendering alone costs with MuJoCo's own ``mujoco.Renderer``: for every
robot, ``update_scene`` + ``render`` of its depth camera, in the same process, on the same
scene. Times are this process's CPU time (``time.process_time``, which includes llvmpipe's
render thread), so other load on a shared machine does not skew the ratio. The env does
physics, collisions, rewards, the 10-frame history and observations on top, so its ratio
to the baseline says how close stepping is to the rendering floor (the env draws all cameras
in one pass without lighting, so it can beat the per-camera loop).

    python benchmarks/env_throughput.py [--steps 400] [--no-append]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

# isort: off
import envsim  # noqa: E402  (first: sets MUJOCO_GL before mujoco is imported)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _report import append_row, machine  # noqa: E402
# isort: on


def raw_render_rate(env: envsim.SwarmEnv, steps: int) -> float:
    cam = env.config.camera
    r = mujoco.Renderer(env.model, cam.render_height, cam.render_width)
    r.enable_depth_rendering()
    names = [f"{a}/depth" for a in env.agents]
    env.reset(seed=0)
    mujoco.mj_forward(env.model, env.data)
    for n in names:  # warm-up
        r.update_scene(env.data, camera=n)
        r.render()
    t = time.process_time()
    for _ in range(steps):
        for n in names:
            r.update_scene(env.data, camera=n)
            depth = r.render()
            if cam.render_scale > 1:
                s = cam.render_scale
                depth.reshape(cam.height, s, cam.width, s).mean(axis=(1, 3))
    dt = time.process_time() - t
    r.close()
    return steps * len(names) / dt


def env_step_rate(env: envsim.SwarmEnv, steps: int) -> float:
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    done = 0
    t = time.process_time()
    agent_steps = 0
    for _ in range(steps):
        if env.done:
            env.reset()
            done += 1
        # Slow circles with noise: every robot keeps moving and rendering, nobody collides,
        # so each step renders all cameras, as the baseline does.
        act = np.array([0.3, 0.6]) + rng.uniform(-0.05, 0.05, size=(env.n_agents, 2))
        out = env.step(act)
        agent_steps += int(out.active.sum())
    return agent_steps / (time.process_time() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    args = ap.parse_args()
    for scale, label in ((1, "80x64"), (10, "800x640 -> 80x64")):
        steps = args.steps if scale == 1 else max(20, args.steps // 10)
        env = envsim.SwarmEnv.from_overrides("square", seed=0, render_scale=scale, jitter=True)
        # Interleave rounds so both sides see the same machine load; report medians.
        raws, steps_ = [], []
        for _ in range(args.rounds):
            raws.append(raw_render_rate(env, steps))
            steps_.append(env_step_rate(env, steps))
        raw, stepped = float(np.median(raws)), float(np.median(steps_))
        ratio = float(np.median(np.array(steps_) / np.array(raws)))
        print(f"{label:>18}: env.step {stepped:8.0f} agent-steps/s, raw render loop "
              f"{raw:8.0f} camera-renders/s, ratio {ratio:.2f} (median of {args.rounds})")
        if not args.no_append:
            append_row("Env step vs raw render loop (square, 4 robots)",
                       ["resolution", "env.step agent-steps/s", "raw render renders/s",
                        "ratio", "machine"],
                       [label, f"{stepped:.0f}", f"{raw:.0f}", f"{ratio:.2f}", machine()],
                       "python benchmarks/env_throughput.py")
        env.close()


if __name__ == "__main__":
    main()
