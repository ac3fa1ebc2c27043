"""Where robots are hit from: for every robot-robot collision of a policy on a scene, the
bearing of the other robot in the colliding robot's frame at the collision step, and
whether it lay inside the depth camera's field of view (+-hfov/2).

    python docs/collision_geometry.py --policy policies/default.pt --scenario circle \
        --n-robots 16 --episodes 20 [--json out.json]

A collision where neither robot had the other in view at that step is one the camera could
only have anticipated from earlier frames; the share of those bounds what a single forward
camera can do in a crowd.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import envsim  # noqa: E402  (first: sets MUJOCO_GL before mujoco is imported)
import numpy as np  # noqa: E402
import torch  # noqa: E402
from actors import FrameFeatureCache  # noqa: E402
from actors.acting import ActingNet  # noqa: E402
from envsim import constants as EC  # noqa: E402
from evaluation import core as E  # noqa: E402
# isort: on


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="policies/default.pt")
    p.add_argument("--scenario", default="circle")
    p.add_argument("--n-robots", type=int, default=16,
                   help="robots (0: the scenario's own, e.g. for a family like bottleneck)")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=2100)
    p.add_argument("--json")
    args = p.parse_args()
    pol = E.load_policy(args.policy)
    env_cfg = E.eval_env_config(pol.train_config, max_steps=400)
    env = envsim.SwarmEnv(args.scenario, config=env_cfg, seed=args.seed,
                          **({"n_robots": args.n_robots} if args.n_robots else {}))
    half_fov = math.radians(env.depth_spec.hfov_deg) / 2
    acting = ActingNet(pol.net)
    cache = FrameFeatureCache(acting, env.n_agents) if acting.per_frame else None
    gen = torch.Generator().manual_seed(args.seed)  # unused: deterministic actions
    hits, robots, collided_n = [], 0, 0
    for ep in range(args.episodes):
        obs = env.reset(seed=E.episode_seed(args.seed, ep))
        robots += env.n_robots
        restart = np.ones((1, env.n_agents), bool)
        while not env.done:
            # the evaluation's own acting step (feature cache restarted at the reset)
            (act,) = E.act_batched(acting, [env], [obs], True, gen,
                                   None if cache is None else (cache, [0], env.n_agents,
                                                               restart))
            active = env.alive.copy()
            out = env.step(act)
            obs = out.obs
            pose = env.poses()
            for i in np.flatnonzero(out.collided):
                collided_n += 1
                others = np.flatnonzero(active)
                others = others[others != i]
                if len(others) == 0:
                    continue
                d = np.hypot(*(pose[others, :2] - pose[i, :2]).T)
                j = others[int(np.argmin(d))]
                gap = float(d.min() - 2 * EC.ROBOT_RADIUS_M)
                if gap > 0.05:  # a wall or an obstacle
                    hits.append({"kind": "static"})
                    continue
                dx, dy = pose[j, :2] - pose[i, :2]
                bearing = math.atan2(math.sin(math.atan2(dy, dx) - pose[i, 2]),
                                     math.cos(math.atan2(dy, dx) - pose[i, 2]))
                back = math.atan2(math.sin(math.atan2(-dy, -dx) - pose[j, 2]),
                                  math.cos(math.atan2(-dy, -dx) - pose[j, 2]))
                hits.append({"kind": "robot", "bearing_deg": math.degrees(bearing),
                             "seen": abs(bearing) <= half_fov,
                             "partner_sees": abs(back) <= half_fov,
                             "speed": float(act[i, 0])})
    rr = [h for h in hits if h["kind"] == "robot"]
    seen = sum(h["seen"] for h in rr)
    neither = sum(not h["seen"] and not h["partner_sees"] for h in rr)
    summary = {
        "policy": args.policy, "scenario": args.scenario, "n_robots": args.n_robots,
        "episodes": args.episodes, "robot_episodes": robots, "collided": collided_n,
        "robot_robot": len(rr), "static": len(hits) - len(rr),
        "other_in_view": seen, "other_out_of_view": len(rr) - seen,
        "neither_in_view": neither,
        "bearing_hist_deg": np.histogram([abs(h["bearing_deg"]) for h in rr],
                                         bins=[0, 30, 60, 90, 120, 150, 180])[0].tolist(),
        "bearing_hist_10deg": np.histogram([abs(h["bearing_deg"]) for h in rr],
                                           bins=np.arange(0, 181, 10))[0].tolist(),
        "speed_median_m_s": float(np.median([h["speed"] for h in rr])) if rr else None,
    }
    print(json.dumps(summary, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps({**summary, "hits": hits}, indent=1))


if __name__ == "__main__":
    main()
