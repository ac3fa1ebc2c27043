"""What ``goal_input = "waypoint"`` costs per env step: the same scenes, seeds and actions with
the goal observation pointing at the goal (the baseline, measured in the same run) and at the
next waypoint of the route round the static obstacles (``envsim.route.Route``).

    python benchmarks/route_cost.py [--scenes bottleneck,obstacles6,crowd14 --steps 300]

Scenes are labels of the standard suite (obstacles6: 6 robots among 3-5 obstacles; crowd14:
14 among obstacles). Reports ms per env step (rendering included) and the ratio; appends a
row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import envsim  # noqa: E402  (first: sets MUJOCO_GL before mujoco is imported)
from _report import append_row, machine  # noqa: E402
from evaluation.suite import load_suite  # noqa: E402
# isort: on


def ms_per_step(scene: str, goal_input: str, steps: int) -> float:
    source = next(s.source for s in load_suite("standard").scenes if s.label == scene)
    cfg = envsim.EnvConfig(max_steps=100, collision_ends="agent", goal_input=goal_input)
    env = envsim.SwarmEnv(source, cfg, seed=0)
    rng = np.random.default_rng(0)
    try:
        env.reset(seed=0)
        total, episode = 0.0, 0
        for _ in range(steps):
            act = np.stack([rng.uniform(0.2, 1.0, env.n_agents),
                            rng.uniform(-0.5, 0.5, env.n_agents)], 1)
            t0 = time.perf_counter()
            env.step(act)
            if env.done:
                episode += 1
                env.reset(seed=episode)
            total += time.perf_counter() - t0
        return 1e3 * total / steps
    finally:
        env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default="bottleneck,obstacles6,crowd14")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--note", default="", help="e.g. 'loaded machine'")
    args = p.parse_args()
    for scene in args.scenes.split(","):
        base = ms_per_step(scene, "goal", args.steps)
        routed = ms_per_step(scene, "waypoint", args.steps)
        print(f"{scene}: goal {base:.2f} ms/step, waypoint {routed:.2f} ms/step, "
              f"x{routed / base:.2f}")
        append_row("Route cost (goal_input = waypoint)",
                   ["machine", "scene", "goal ms/step", "waypoint ms/step", "ratio", "note"],
                   [machine(), scene, f"{base:.2f}", f"{routed:.2f}", f"{routed / base:.2f}",
                    args.note],
                   "python benchmarks/route_cost.py --steps 300")


if __name__ == "__main__":
    main()
