"""Env agent-steps/s with 32-sided cylinders (the default) against 128-sided ones.

Every robot is a cylinder and every camera draws every robot, so the triangles drawn per
step grow with the square of the robot count; llvmpipe pays for each. The baseline is the
same env built with ``envsim.world.CYLINDER_SLICES = 128`` (what the project used before),
measured in the same run with process CPU time (robust to other load). 32 sides keep the
polygon within 0.9 mm of the true radius, under the 1 mm depth quantum.

    python benchmarks/render_slices.py [--steps 200] [--no-append]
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
import numpy as np  # noqa: E402
from envsim import world  # noqa: E402
from _report import append_row, machine  # noqa: E402
# isort: on

SECTION = "Cylinder slices: env agent-steps/s, 32 vs 128 sides"
HEADER = ["machine", "scene", "robots", "32 sides agent-steps/s", "128 sides agent-steps/s",
          "ratio", "command"]


def rate(scenario: str, slices: int, steps: int, **kw) -> tuple[float, int]:
    world.CYLINDER_SLICES = slices
    env = envsim.SwarmEnv(scenario, seed=0, **kw)
    act = np.tile([0.3, 0.2], (env.n_agents, 1)).astype(np.float32)
    env.reset(seed=0)
    done, t = 0, time.process_time()
    for _ in range(steps):
        if env.done:
            env.reset()
        done += int(env.step(act).active.sum())
    dt = time.process_time() - t
    n = env.n_agents
    env.close()
    return done / dt, n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args(argv)
    cmd = ("python benchmarks/render_slices.py " + " ".join(argv or sys.argv[1:])).strip()
    for scenario, kw in (("square", {}), ("circle", {"n_robots": 12})):
        fast, n = rate(scenario, 32, args.steps, **kw)
        slow, _ = rate(scenario, 128, args.steps, **kw)
        print(f"{scenario} ({n} robots): 32 sides {fast:.0f}, 128 sides {slow:.0f} "
              f"agent-steps/s, ratio {fast / slow:.2f}")
        if not args.no_append:
            append_row(SECTION, HEADER, [machine(), scenario, str(n), f"{fast:.0f}",
                                         f"{slow:.0f}", f"{fast / slow:.2f}", f"`{cmd}`"], cmd)
    world.CYLINDER_SLICES = 32
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
