"""The PettingZoo ``ParallelEnv`` view of :class:`envsim.SwarmEnv`.

Description
    N Turtlebot-2-sized robots (Kobuki base, 0.354 m diameter) in a walled square arena each
    drive to a goal using only their own depth camera, previous velocity and goal offset.
    The built-in ``square`` scene is the paper's: four robots crossing to the opposite walls.

Action Space
    ``Box([0, -pi/2], [1, pi/2], (2,), float32)``: linear velocity (m/s) and angular velocity
    (rad/s) of a unicycle. Out-of-range values are clipped; a wrong shape or NaN raises
    ``ValueError``.

Observation Space
    ``Dict(depth=Box(min_range, max_range, (10, 64, 80)), velocity=Box(action bounds),
    goal=Box([0, -pi], [d_max, pi]))``: the last 10 depth frames (metres along the optical
    axis, newest last, 1 mm resolution), the previous velocity command and the goal's
    [distance m, bearing rad] in the robot frame.

Rewards
    The paper's Equation 1, see ``envsim/reward.py``; ``infos[agent]`` carries
    ``reward_goal``, ``reward_collision``, ``reward_rotation`` (summing to the reward),
    ``reached_goal`` and ``collided``.

Starting State
    The scenario's starts and goals plus its jitter (``ScenarioSpec.sample``).

Episode End
    A robot terminates when it reaches its goal (within ``goal_radius_m``) or collides. With
    ``collision_ends="episode"`` (default, the paper) any collision truncates everyone else;
    with ``"agent"`` the others go on. All robots are truncated at ``max_steps``. Robots that
    ended leave ``agents`` and never come back before ``reset``.

Arguments
    ``make_env(scenario="square", seed=None, render_mode=None, **overrides)``: ``scenario`` is
    a built-in name or a TOML path; overrides are :class:`EnvConfig`, ``CameraConfig`` and
    ``RewardConfig`` field names (``max_steps``, ``collision_ends``, ``render_scale``,
    ``progress_weight``, ...) or scenario generator options (``n_robots``, ``jitter``).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envsim import constants as C
from envsim.scenario import ScenarioSpec
from envsim.swarm import ACTION_HIGH, ACTION_LOW, SwarmEnv, split_overrides


class SwarmParallelEnv(ParallelEnv):
    metadata = {"render_modes": ["rgb_array"], "name": "depthswarm_v0",
                "render_fps": round(1 / C.CONTROL_DT_S)}

    def __init__(self, swarm: SwarmEnv, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}; allowed None or 'rgb_array'")
        self.swarm = swarm
        self.render_mode = render_mode
        self.possible_agents = list(swarm.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        ds = swarm.depth_spec
        side = getattr(swarm.source, "max_arena_side_m", swarm.spec.arena_side_m)
        d_max = float(np.float32(side * math.sqrt(2) + 2.0))
        self._obs_space = spaces.Dict({
            "depth": spaces.Box(ds.min_range_m, ds.max_range_m,
                                (ds.history, ds.height, ds.width), np.float32),
            "velocity": spaces.Box(ACTION_LOW, ACTION_HIGH, (2,), np.float32),
            "goal": spaces.Box(np.array([0.0, -np.pi], np.float32),
                               np.array([d_max, np.pi], np.float32), (2,), np.float32),
        })
        self._act_space = spaces.Box(ACTION_LOW, ACTION_HIGH, (2,), np.float32)
        self._last_obs = None

    @functools.cache  # noqa: B019 - the same space object every call
    def observation_space(self, agent: str) -> spaces.Dict:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    @property
    def dt(self) -> float:
        return self.swarm.dt

    @property
    def model(self):
        return self.swarm.model

    @property
    def data(self):
        return self.swarm.data

    @property
    def depth_spec(self):
        return self.swarm.depth_spec

    def poses(self) -> np.ndarray:
        return self.swarm.poses()

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.swarm.reset(seed=seed)
        # A scene mix may place fewer robots than the model has room for.
        self.agents = [a for a in self.possible_agents if self.swarm.alive[self._index[a]]]
        return self._obs_dict(obs, self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called with no live agents; call reset() first")
        unknown = set(actions) - set(self.agents)
        missing = set(self.agents) - set(actions)
        if unknown or missing:
            raise ValueError(
                f"actions must have exactly the live agents {self.agents}; "
                f"unknown {sorted(unknown)}, missing {sorted(missing)}")
        arr = np.zeros((self.swarm.n_agents, 2), dtype=np.float32)
        for a, act in actions.items():
            act = np.asarray(act, dtype=np.float32)
            if act.shape != (2,):
                raise ValueError(f"action for {a} must have shape (2,); got {act.shape}")
            arr[self._index[a]] = act
        out = self.swarm.step(arr)
        live = self.agents
        obs = self._obs_dict(out.obs, live)
        rew = {a: float(out.reward[self._index[a]]) for a in live}
        term = {a: bool(out.terminated[self._index[a]]) for a in live}
        trunc = {a: bool(out.truncated[self._index[a]]) for a in live}
        infos = {}
        for a in live:
            i = self._index[a]
            info = {f"reward_{k}": float(v[i]) for k, v in out.terms.items()}
            info["reached_goal"] = bool(out.reached_goal[i])
            info["collided"] = bool(out.collided[i])
            infos[a] = info
        self.agents = [a for a in live if not (term[a] or trunc[a])]
        return obs, rew, term, trunc, infos

    def render(self):
        if self.render_mode is None:
            return None
        return self.swarm.render()

    def close(self) -> None:
        self.swarm.close()

    def _obs_dict(self, obs, agents):
        from envsim.depth import depth_mm_to_m

        depth = depth_mm_to_m(obs.depth_mm)
        return {a: {"depth": depth[self._index[a]], "velocity": obs.velocity[self._index[a]],
                    "goal": obs.goal[self._index[a]]} for a in agents}


def make_env(
    scenario: str | ScenarioSpec = "square",
    seed: int | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> SwarmParallelEnv:
    """A PettingZoo ``ParallelEnv`` of ``scenario`` (see the module docstring)."""
    cfg, rest = split_overrides(overrides)
    return SwarmParallelEnv(SwarmEnv(scenario, cfg, seed=seed, **rest), render_mode=render_mode)
