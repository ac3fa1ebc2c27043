"""The paper's reward, Equation 1: goal term + collision term + rotation term.

- goal (Eq. 2): ``goal_reward`` on the step a robot comes within ``goal_radius_m`` of its goal,
  otherwise ``progress_weight`` times the distance gained toward the goal in this step (metres;
  negative when moving away). ``progress_distance`` says which distance: the straight line
  (the paper) or the shortest path round the scene's walls and obstacles (``"route"``, the
  geodesic distance of Habitat's PointNav reward), which pays for the detour to a door that
  the straight distance punishes. Either way it is a potential difference, so an episode's
  progress sums to the distance at the start minus the distance at the end.
- collision (Eq. 3): ``collision_reward`` on the step a robot touches another robot, a wall or
  an obstacle.
- rotation (Eq. 4): ``-rotation_weight * |omega|`` (rad/s), applied only when
  ``|omega| > rotation_threshold`` (0 reproduces the paper; Long et al. 2018 use 0.7).
- proximity (not in the paper; off by default): ``-proximity_weight * (1 - gap / radius)`` on
  every step a robot ends with less than ``proximity_radius_m`` of free space (body to body)
  to the nearest other robot, so near misses cost something before a collision does (the
  "uncomfortable distance" term of CADRL-style rewards, Chen et al. 2017). It is a dense
  signal for crowds where collisions alone are rare and late. With
  ``proximity_static_radius_m`` > 0 walls and obstacles count too: the closeness is the larger
  of ``1 - gap / proximity_radius_m`` to the nearest robot and ``1 - gap_static /
  proximity_static_radius_m`` to the nearest wall or obstacle surface (its own radius, set
  below what a robot centred in a door or corridor has, so that passing one costs nothing), at
  the same weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from envsim import constants as C

TERMS = ("goal", "collision", "rotation", "proximity")

PROGRESS_DISTANCES = ("auto", "straight", "route")


MAX_REWARD_MAGNITUDE = 1000.0  # |terminal rewards| and |weights|; a step's reward < 1e4


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights. The defaults are the paper's."""

    goal_reward: float = C.GOAL_REWARD
    goal_radius_m: float = C.GOAL_RADIUS_M
    progress_weight: float = 1.0
    collision_reward: float = C.COLLISION_REWARD
    rotation_weight: float = 1.0
    rotation_threshold: float = 0.0
    proximity_radius_m: float = 0.0
    proximity_weight: float = 0.0
    proximity_static_radius_m: float = 0.0
    """Free space to a wall or obstacle below which the proximity term applies too (0: robots
    only, as before)."""
    progress_distance: str = "auto"
    """The distance whose decrease the progress term pays: "straight" (the paper), "route" (the
    path round the static scene, :class:`envsim.route.Route`; the observation is unchanged),
    "auto": "route" where ``EnvConfig.goal_input = "waypoint"``, else "straight"."""

    def __post_init__(self) -> None:
        if self.progress_distance not in PROGRESS_DISTANCES:
            raise ValueError(f"reward.progress_distance={self.progress_distance!r}; allowed: "
                             + ", ".join(repr(p) for p in PROGRESS_DISTANCES))
        for f in fields(self):
            if f.name == "progress_distance":
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"reward.{f.name}={v!r} must be a finite number")
        for name in ("goal_reward", "collision_reward", "progress_weight", "rotation_weight",
                     "proximity_weight"):
            v = getattr(self, name)
            if abs(v) > MAX_REWARD_MAGNITUDE:
                raise ValueError(
                    f"reward.{name}={v!r} is out of range; allowed -{MAX_REWARD_MAGNITUDE:g}.."
                    f"{MAX_REWARD_MAGNITUDE:g} (per-step rewards must stay within the batch "
                    "decoder's physical bounds)")
        if not 0.01 <= self.goal_radius_m <= 2.0:
            raise ValueError(
                f"reward.goal_radius_m={self.goal_radius_m!r} is out of range; allowed 0.01..2 m")
        if self.rotation_threshold < 0:
            raise ValueError(
                f"reward.rotation_threshold={self.rotation_threshold!r} must be >= 0 rad/s")
        if not 0.0 <= self.proximity_radius_m <= 2.0:
            raise ValueError(
                f"reward.proximity_radius_m={self.proximity_radius_m!r} is out of range; "
                "allowed 0..2 m (0 turns the proximity term off)")
        if not 0.0 <= self.proximity_static_radius_m <= 2.0:
            raise ValueError(
                f"reward.proximity_static_radius_m={self.proximity_static_radius_m!r} is out of "
                "range; allowed 0..2 m (0 counts robots only)")
        if self.proximity_weight < 0:
            raise ValueError(
                f"reward.proximity_weight={self.proximity_weight!r} must be >= 0 (it is "
                "subtracted)")

    @property
    def uses_proximity(self) -> bool:
        return self.proximity_weight > 0 and (self.proximity_radius_m > 0
                                              or self.proximity_static_radius_m > 0)

    @property
    def uses_static_proximity(self) -> bool:
        return self.proximity_weight > 0 and self.proximity_static_radius_m > 0


def reward_terms(
    cfg: RewardConfig,
    progress_m: np.ndarray,
    reached: np.ndarray,
    collided: np.ndarray,
    omega: np.ndarray,
    gap_m: np.ndarray | None = None,
    static_gap_m: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Each term per robot, float32. ``reward = sum(terms.values())``. ``gap_m``: each robot's
    free space to the nearest other robot after the step (needed when the proximity term is
    on; inf where there is none); ``static_gap_m``: to the nearest wall or obstacle (needed
    when ``proximity_static_radius_m`` > 0)."""
    goal = np.where(reached, cfg.goal_reward, cfg.progress_weight * progress_m)
    collision = np.where(collided, cfg.collision_reward, 0.0)
    w = np.abs(omega)
    rotation = np.where(w > cfg.rotation_threshold, -cfg.rotation_weight * w, 0.0)
    proximity = np.zeros_like(w)
    if cfg.uses_proximity:
        closeness = np.zeros_like(w)
        if cfg.proximity_radius_m > 0:
            if gap_m is None:
                raise ValueError("reward_terms: the proximity term is on and needs gap_m")
            closeness = np.clip(1.0 - np.asarray(gap_m, np.float64) / cfg.proximity_radius_m,
                                0.0, 1.0)
        if cfg.uses_static_proximity:
            if static_gap_m is None:
                raise ValueError("reward_terms: proximity_static_radius_m > 0 needs static_gap_m")
            closeness = np.maximum(closeness, np.clip(
                1.0 - np.asarray(static_gap_m, np.float64) / cfg.proximity_static_radius_m,
                0.0, 1.0))
        proximity = -cfg.proximity_weight * closeness
    return {k: v.astype(np.float32) for k, v in
            (("goal", goal), ("collision", collision), ("rotation", rotation),
             ("proximity", proximity))}
