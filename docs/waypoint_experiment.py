"""Experiment, not a product feature yet: the shipped policy with its goal input replaced by
the next waypoint of a visibility-graph path round the static obstacles (ORCA's ``Roadmap``),
as a global planner on a map would feed a local policy on a robot. Success still counts the
true goal. It patches ``learner.evaluate._act_batched`` for this process only.

    python docs/waypoint_experiment.py bottleneck,obstacles6 20 out.json waypoints   # on
    python docs/waypoint_experiment.py bottleneck,obstacles6 20 out.json             # off
"""
import dataclasses
import json
import sys

import numpy as np

import envsim  # noqa: F401
import learner.evaluate as E
from envsim import constants as EC
from learner.orca import Roadmap
from learner.suite import run_suite

R = EC.ROBOT_RADIUS_M + 0.08
_maps: dict = {}
_orig = E._act_batched


def _goal_obs(env, obs):
    key = id(env)
    st = _maps.get(key)
    spec = env.spec
    if st is None or not st["rm"].matches(spec) or not np.array_equal(st["goals"], env.goals):
        rm = Roadmap(spec.obstacles, spec.arena_side_m, node_clearance_m=R + 0.15,
                     check_clearance_m=R + 0.03)
        st = {"rm": rm, "goals": env.goals.copy(), "cost": [rm.cost_to(g) for g in env.goals],
              "prev": np.full(len(env.goals), -1)}
        _maps[key] = st
    rm, pose = st["rm"], env.poses()
    goal = obs.goal.copy()
    for i in np.flatnonzero(env.alive):
        if not len(rm.nodes):
            break
        k = rm.waypoint(pose[i, :2], env.goals[i], st["cost"][i][0], int(st["prev"][i]))
        st["prev"][i] = k
        if k >= 0:
            d = rm.nodes[k] - pose[i, :2]
            b = np.arctan2(d[1], d[0]) - pose[i, 2]
            goal[i] = [np.hypot(*d), (b + np.pi) % (2 * np.pi) - np.pi]
    return dataclasses.replace(obs, goal=goal.astype(np.float32))


def patched(net, envs, obs, deterministic, gen, cached=None):
    obs = [_goal_obs(e, o) for e, o in zip(envs, obs, strict=True)]
    return _orig(net, envs, obs, deterministic, gen, cached)


if __name__ == "__main__":
    scenes, episodes, out = sys.argv[1].split(","), int(sys.argv[2]), sys.argv[3]
    if len(sys.argv) > 4 and sys.argv[4] == "waypoints":
        E._act_batched = patched
    r = run_suite("policies/default.pt", "standard", split="test", episodes=episodes, envs=8,
                  scenes=scenes)
    json.dump(r, open(out, "w"), indent=1, default=str)
    for k, s in r["scenes"].items():
        print(k, f"{100 * s['success_rate']:.1f} / {100 * s['collision_rate']:.1f} / "
              f"timeout {100 * s['timeout_rate']:.1f}")
