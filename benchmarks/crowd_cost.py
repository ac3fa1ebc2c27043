"""What a crowd costs on one core: env step (physics + depth rendering of every camera) and
the policy's acting step, per env step and per robot, for circles of 10 to 50 robots.

Every circle is on the same 8 m radius in an 18 m arena (Long et al.'s 30- and 50-robot
circles), with the default preset's camera rig (two 80 x 40 views per robot, one tiled
render pass for all cameras) and its per-frame policy acting through onnxruntime, one thread
(a rollout actor's or an evaluation worker's setting). Robots creep forward (0.05 m/s) so
nobody reaches a goal or collides and every step renders every camera. Times are this
process's CPU time (``time.process_time``, llvmpipe's render thread included), so other load
on a shared machine skews them little; the ratio column is the cost per robot against the
first (smallest) circle's, measured in the same run. Resident memory is the process's after
the env and the policy are built and stepped.

    python benchmarks/crowd_cost.py [--robots 10 20 30 50] [--steps 60] [--no-append]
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
import torch  # noqa: E402
from _report import append_row, machine  # noqa: E402
# isort: on


def measure(n: int, steps: int) -> dict[str, float]:
    from actors import PolicyConfig
    from actors.acting import act_on_new_frames, make_acting
    from actors.memory import rss_mb
    from actors.policy import FrameFeatureCache
    from learner import config as C

    cfg = C.default()
    env_cfg, _ = C.build_env(cfg.env)
    spec = envsim.circle(n_robots=n, radius_m=8.0, arena_side_m=18.0)
    env = envsim.SwarmEnv(spec, env_cfg, seed=0)
    net = PolicyConfig(**C.policy_options(cfg.ppo)).build(env.depth_spec)
    acting = make_acting(net, "onnxruntime")
    cache = FrameFeatureCache(acting, env.n_agents)
    slots = np.arange(env.n_agents)
    obs = env.reset(seed=0)
    act = np.tile(np.array([0.05, 0.0], np.float32), (env.n_agents, 1))
    env_s = policy_s = 0.0
    restart = np.ones(env.n_agents, bool)
    agent_steps = 0
    for k in range(steps + 5):  # the first 5 steps warm caches and are not timed
        t0 = time.process_time()
        frames = envsim.depth_mm_to_m(obs.depth_mm[:, -1])
        act_on_new_frames(acting, cache, slots, frames, restart, obs.velocity, obs.goal,
                          deterministic=True)
        t1 = time.process_time()
        out = env.step(act)
        t2 = time.process_time()
        obs, restart = out.obs, np.zeros(env.n_agents, bool)
        if k >= 5:
            policy_s += t1 - t0
            env_s += t2 - t1
            agent_steps += int(out.active.sum())
    rss = rss_mb()
    env.close()
    return {"robots": n, "env_ms": 1e3 * env_s / steps, "policy_ms": 1e3 * policy_s / steps,
            "per_robot_ms": 1e3 * (env_s + policy_s) / max(agent_steps, 1), "rss_mb": rss}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[10, 20, 30, 50])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = [measure(n, a.steps) for n in a.robots]
    base = rows[0]["per_robot_ms"]
    for r in rows:
        ratio = r["per_robot_ms"] / base
        print(f"{r['robots']:>3} robots: env step {r['env_ms']:7.1f} ms, policy "
              f"{r['policy_ms']:6.1f} ms per env step; {r['per_robot_ms']:.2f} ms per robot "
              f"({ratio:.2f}x the {rows[0]['robots']}-robot circle's); RSS {r['rss_mb']:.0f} MiB")
        if not a.no_append:
            append_row("Crowds: CPU per env step and per robot, circles of 10-50 (one core)",
                       ["robots", "env step ms", "policy step ms", "ms per robot-step",
                        f"ratio to {rows[0]['robots']} robots", "RSS MiB", "machine"],
                       [str(r["robots"]), f"{r['env_ms']:.1f}", f"{r['policy_ms']:.1f}",
                        f"{r['per_robot_ms']:.2f}", f"{ratio:.2f}", f"{r['rss_mb']:.0f}",
                        machine()],
                       ("python benchmarks/crowd_cost.py " + " ".join(sys.argv[1:])).strip())


if __name__ == "__main__":
    main()
