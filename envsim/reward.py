"""The paper's reward, Equation 1: goal term + collision term + rotation term.

- goal (Eq. 2): ``goal_reward`` on the step a robot comes within ``goal_radius_m`` of its goal,
  otherwise ``progress_weight`` times the distance gained toward the goal in this step (metres;
  negative when moving away). ``progress_distance`` says which distance: the straight line
  (the paper) or the shortest path round the scene's walls and obstacles (``"route"``, the
  geodesic distance of Habitat's PointNav reward), which pays for the detour to a door that
  the straight distance punishes. Either way it is a potential difference, so an episode's
  progress sums to the distance at the start minus the distance at the end. ``step_reward``
  (not in the paper; 0 by default) is added to this term on every step before the goal:
  Habitat PointNav's "slack reward" (-0.01 there), a price on time that the potential
  difference alone does not put (only the discount does).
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
  the same weight. With ``proximity_ttc_s`` > 0 the closeness to other robots is also measured
  in time: ``1 - ttc / proximity_ttc_s``, ``ttc`` the time until the two bodies touch if both
  keep this step's velocities (inf when they move apart or miss), the larger closeness counting.
  A time horizon is what ORCA avoids collisions over (its ``tau``): it charges a head-on
  approach seconds before the gap is small, and not a close pass in a common flow, which a
  distance radius charges the same whatever the velocities. Set ``proximity_radius_m`` small
  (or 0) to let robots pass close in a flow; the horizon still charges closing in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from envsim import constants as C

TERMS = ("goal", "collision", "rotation", "proximity")

PROGRESS_DISTANCES = ("auto", "straight", "route")


MAX_REWARD_MAGNITUDE = 1000.0  # |terminal rewards| and |weights|; a step's reward < 1e4


def _field(default: float | str, help: str, **extra: object) -> float | str:
    """A config field with its one-line help (``learner.config`` shows it as ``env.reward.*``)."""
    return field(default=default, metadata={"help": help, **extra})


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights. The defaults are the paper's."""

    goal_reward: float = _field(C.GOAL_REWARD, "paid on the step a robot comes within "
                                "goal_radius_m of its goal (Eq. 2)")
    goal_radius_m: float = _field(C.GOAL_RADIUS_M, "distance to the goal that counts as reached, "
                                  "in metres")
    progress_weight: float = _field(1.0, "times the metres gained toward the goal each step "
                                    "(Eq. 2's dense term)")
    collision_reward: float = _field(C.COLLISION_REWARD, "paid on the step a robot touches "
                                     "another robot, a wall or an obstacle (Eq. 3)")
    rotation_weight: float = _field(1.0, "times |omega| (rad/s) subtracted each step, against "
                                    "spinning (Eq. 4)")
    rotation_threshold: float = _field(0.0, "|omega| (rad/s) below which turning is free (0: the "
                                       "paper; Long et al. 2018 use 0.7)")
    proximity_radius_m: float = _field(0.0, "free space to the nearest robot below which the "
                                       "near-miss penalty applies (0: off)")
    proximity_weight: float = _field(0.0, "the near-miss penalty at contact, scaled down "
                                     "linearly to 0 at the radius (0: off)")
    proximity_static_radius_m: float = _field(0.0, "free space to a wall or obstacle below which "
                                              "the near-miss penalty applies too (0: robots "
                                              "only)")
    proximity_ttc_s: float = _field(0.0, "time to collision with another robot, at this step's "
                                    "velocities, below which the near-miss penalty applies too "
                                    "(0: off)")
    step_reward: float = _field(0.0, "added on every step before the goal: a price on time "
                                "(<= 0; Habitat's slack reward; 0: off, the paper)")
    progress_distance: str = _field("auto", "the distance whose decrease progress pays: "
                                    "straight (the paper), route (round the static scene) or "
                                    "auto (route with goal_input = waypoint, else straight)",
                                    choices=PROGRESS_DISTANCES)
    """The route is :class:`envsim.route.Route`'s path round the static scene; the observation
    is the same with either distance."""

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
        if not 0.0 <= self.proximity_ttc_s <= 10.0:
            raise ValueError(
                f"reward.proximity_ttc_s={self.proximity_ttc_s!r} is out of range; allowed "
                "0..10 s (0 turns the time-to-collision closeness off)")
        if not -1.0 <= self.step_reward <= 0.0:
            raise ValueError(
                f"reward.step_reward={self.step_reward!r} is out of range; allowed -1..0 (a "
                "price per step; a positive one would pay robots to stay out)")
        if self.proximity_weight < 0:
            raise ValueError(
                f"reward.proximity_weight={self.proximity_weight!r} must be >= 0 (it is "
                "subtracted)")

    @property
    def uses_proximity(self) -> bool:
        return self.proximity_weight > 0 and (self.proximity_radius_m > 0
                                              or self.proximity_static_radius_m > 0
                                              or self.proximity_ttc_s > 0)

    @property
    def uses_static_proximity(self) -> bool:
        return self.proximity_weight > 0 and self.proximity_static_radius_m > 0

    @property
    def uses_ttc_proximity(self) -> bool:
        return self.proximity_weight > 0 and self.proximity_ttc_s > 0


def reward_terms(
    cfg: RewardConfig,
    progress_m: np.ndarray,
    reached: np.ndarray,
    collided: np.ndarray,
    omega: np.ndarray,
    gap_m: np.ndarray | None = None,
    static_gap_m: np.ndarray | None = None,
    ttc_s: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Each term per robot, float32. ``reward = sum(terms.values())``. ``gap_m``: each robot's
    free space to the nearest other robot after the step (needed when the proximity term is
    on; inf where there is none); ``static_gap_m``: to the nearest wall or obstacle (needed
    when ``proximity_static_radius_m`` > 0); ``ttc_s``: to the first touch of another robot
    (:func:`time_to_collision`; needed when ``proximity_ttc_s`` > 0)."""
    goal = np.where(reached, cfg.goal_reward, cfg.progress_weight * progress_m + cfg.step_reward)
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
        if cfg.uses_ttc_proximity:
            if ttc_s is None:
                raise ValueError("reward_terms: proximity_ttc_s > 0 needs ttc_s")
            closeness = np.maximum(closeness, np.clip(
                1.0 - np.asarray(ttc_s, np.float64) / cfg.proximity_ttc_s, 0.0, 1.0))
        proximity = -cfg.proximity_weight * closeness
    return {k: v.astype(np.float32) for k, v in
            (("goal", goal), ("collision", collision), ("rotation", rotation),
             ("proximity", proximity))}


def time_to_collision(xy: np.ndarray, vel: np.ndarray, radius_m: float,
                      which: np.ndarray | None = None) -> np.ndarray:
    """Each robot's time (s) until its disc of ``radius_m`` first touches another's, if all
    keep their velocities ``vel`` (n, 2) (world frame, m/s): 0 where two already touch, inf
    where none ever will. Only robots in ``which`` (default all) count, on either side."""
    xy, vel = np.asarray(xy, np.float64), np.asarray(vel, np.float64)
    n = len(xy)
    which = np.ones(n, dtype=bool) if which is None else np.asarray(which, dtype=bool)
    p = xy[None, :, :] - xy[:, None, :]  # (i, j): j's position relative to i
    u = vel[:, None, :] - vel[None, :, :]  # i's velocity relative to j
    pp = np.einsum("ijd,ijd->ij", p, p)
    pu = np.einsum("ijd,ijd->ij", p, u)
    uu = np.einsum("ijd,ijd->ij", u, u)
    c = pp - (2.0 * radius_m) ** 2
    disc = pu * pu - uu * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((pu > 0) & (disc >= 0) & (uu > 0), (pu - np.sqrt(np.maximum(disc, 0.0)))
                     / uu, np.inf)
    t = np.where(c <= 0, 0.0, t)
    t[~(which[:, None] & which[None, :])] = np.inf
    np.fill_diagonal(t, np.inf)
    return t.min(axis=1) if n else np.zeros(0)
