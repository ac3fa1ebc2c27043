"""Scene families: procedural generators whose parameters are ranges drawn every episode.

A family turns a random generator and its parameters into one concrete
:class:`~envsim.scenario.ScenarioSpec`. Each parameter is either a value or a range written as a
two-element list ``[lo, hi]``: counts (``n_robots``, ``n_obstacles``, ...) are drawn as
integers in ``lo..hi`` inclusive, lengths uniformly in ``[lo, hi]``. A :class:`~envsim.mix.
SceneMix` entry names a family and its parameters; the same names work as ``--scenario``.

Families (every one keeps starts and goals off the obstacles and inside the arena):

- ``square``: the paper's four robots crossing to the opposite walls, jittered.
- ``circle``: ``n_robots`` on a circle of ``radius_m`` (randomly rotated), goals antipodal.
- ``random``: ``n_robots`` with random starts and goals, and ``n_obstacles`` random boxes and
  cylinders placed first (never on a start or goal; robots keep ``margin_m`` from them).
- ``swap``: two robots swap places past an obstacle on the line between them.
- ``bottleneck``: a wall across the arena with a door; robots on both sides cross through it.
- ``corridor``: two parallel walls; robots enter from both ends and meet inside.
- ``crossing``: two perpendicular flows of robots crossing in the middle.

Scenes built from walls (``bottleneck``, ``corridor``) are turned by a random multiple of 90
degrees; the others by any angle.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from envsim import constants as C
from envsim import scenario as S
from envsim.scenario import (
    BoxObstacle,
    CylinderObstacle,
    NoiseSpec,
    Obstacle,
    RandomLayout,
    RobotSpec,
    ScenarioError,
    ScenarioSpec,
)

R = C.ROBOT_RADIUS_M
WALL_T = 0.2  # thickness of the inner walls of bottlenecks and corridors, m
SMALL_JITTER = NoiseSpec(start_xy_m=0.1, start_heading_rad=0.1, goal_xy_m=0.1)
INTEGER_PARAMS = {"n_robots", "n_obstacles", "n_per_side", "n_per_flow"}


def draw(rng: np.random.Generator, value: Any, integer: bool = False) -> Any:
    """``value`` itself, or a draw from the range ``[lo, hi]``."""
    if isinstance(value, list | tuple):
        lo, hi = value
        if integer:
            return int(rng.integers(int(lo), int(hi) + 1))
        return float(rng.uniform(lo, hi))
    return value


def upper(value: Any) -> Any:
    """The largest value a parameter can take."""
    return value[1] if isinstance(value, list | tuple) else value


# --------------------------------------------------------------------------- families


def square(rng: np.random.Generator, arena_side_m: Any = 10.0, inset_m: Any = 1.0,
           jitter: bool = True) -> ScenarioSpec:
    return S.square(draw(rng, arena_side_m), draw(rng, inset_m), jitter=jitter)


def circle(rng: np.random.Generator, n_robots: Any = (4, 12), radius_m: Any = (3.0, 4.0),
           arena_side_m: Any = 10.0, jitter: bool = True) -> ScenarioSpec:
    side = draw(rng, arena_side_m)
    n = draw(rng, n_robots, integer=True)
    r = min(draw(rng, radius_m), side / 2.0 - 0.6)
    phase = rng.uniform(0, 2 * math.pi)
    robots = []
    for i in range(n):
        a = phase + 2 * math.pi * i / n
        p = (r * math.cos(a), r * math.sin(a))
        robots.append(_robot(p, (-p[0], -p[1])))
    return ScenarioSpec("circle", tuple(robots), side,
                        noise=SMALL_JITTER if jitter else NoiseSpec())


def random(rng: np.random.Generator, n_robots: Any = (2, 10), arena_side_m: Any = 10.0,
           n_obstacles: Any = 0, obstacle_size_m: Any = (0.2, 0.8), box_fraction: float = 0.5,
           min_spacing_m: float = 1.0, min_travel_m: float = 3.0,
           margin_m: float = 0.5) -> ScenarioSpec:
    """Random starts and goals; obstacles are placed first, at least 1 m apart and 1 m from
    the walls, boxes with random yaw and aspect."""
    side = draw(rng, arena_side_m)
    n = draw(rng, n_robots, integer=True)
    layout = RandomLayout(n, min_spacing_m, min_travel_m, margin_m)
    k = draw(rng, n_obstacles, integer=True)
    for _ in range(50):
        obstacles = _random_obstacles(rng, k, side, obstacle_size_m, box_fraction)
        spec = ScenarioSpec("random", (), side, obstacles=obstacles, random=layout)
        try:
            spec.sample(np.random.default_rng(rng.integers(2**63)))
        except ScenarioError:  # too crowded for this layout: place the obstacles again
            continue
        return spec
    raise ScenarioError(
        f"random: could not place {n} robots around {k} obstacles in a {side} m arena; lower "
        "n_robots, n_obstacles or obstacle_size_m")


def swap(rng: np.random.Generator, arena_side_m: Any = 10.0, distance_m: Any = (4.0, 7.0),
         obstacle_size_m: Any = (0.3, 0.8), offset_m: Any = (-0.3, 0.3),
         box_fraction: float = 0.5) -> ScenarioSpec:
    """Two robots face each other ``distance_m`` apart with an obstacle half-way, shifted
    sideways by ``offset_m``."""
    side = draw(rng, arena_side_m)
    d = min(draw(rng, distance_m), side - 2.0) / 2.0
    size = draw(rng, obstacle_size_m)
    off = draw(rng, offset_m)
    obstacle: Obstacle
    if rng.uniform() < box_fraction:
        obstacle = BoxObstacle((0.0, off), (size * rng.uniform(0.5, 1.0), size),
                               float(rng.uniform(-0.5, 0.5)))
    else:
        obstacle = CylinderObstacle((0.0, off), size)
    robots = (_robot((-d, 0.0), (d, 0.0)), _robot((d, 0.0), (-d, 0.0)))
    return _rotated("swap", robots, (obstacle,), side, rng.uniform(0, 2 * math.pi),
                    SMALL_JITTER)


def bottleneck(rng: np.random.Generator, arena_side_m: Any = 10.0, door_m: Any = (1.2, 2.0),
               door_offset_m: Any = (-1.5, 1.5), n_per_side: Any = (1, 3)) -> ScenarioSpec:
    """A wall along x = 0 with a door of width ``door_m``; ``n_per_side`` robots on each side
    start 1.5-4 m from the wall and have their goals as far on the other side."""
    side = draw(rng, arena_side_m)
    half = side / 2.0
    door = draw(rng, door_m)
    y0 = float(np.clip(draw(rng, door_offset_m), -half + door / 2 + 0.5, half - door / 2 - 0.5))
    lo, hi = y0 - door / 2.0, y0 + door / 2.0
    walls = (
        BoxObstacle((0.0, (-half + lo) / 2.0), (WALL_T / 2.0, (lo + half) / 2.0)),
        BoxObstacle((0.0, (hi + half) / 2.0), (WALL_T / 2.0, (half - hi) / 2.0)),
    )
    n = draw(rng, n_per_side, integer=True)
    depth = (1.5, half - 0.8)
    left = _spread(rng, n, depth, half - 0.8)
    right = _spread(rng, n, depth, half - 0.8)
    goals_l = _spread(rng, n, depth, half - 0.8)
    goals_r = _spread(rng, n, depth, half - 0.8)
    robots = [_robot((-x, y), (gx, gy)) for (x, y), (gx, gy) in zip(left, goals_r, strict=True)]
    robots += [_robot((x, y), (-gx, gy)) for (x, y), (gx, gy) in zip(right, goals_l, strict=True)]
    return _rotated("bottleneck", tuple(robots), walls, side, _quarter(rng), SMALL_JITTER)


def corridor(rng: np.random.Generator, arena_side_m: Any = 10.0, width_m: Any = (1.6, 2.5),
             length_m: Any = (3.0, 6.0), n_per_side: Any = (1, 2)) -> ScenarioSpec:
    """Two walls along x, ``width_m`` apart and ``length_m`` long; robots start beyond one end
    and have their goals beyond the other, from both ends."""
    side = draw(rng, arena_side_m)
    half = side / 2.0
    length = min(draw(rng, length_m), side - 4.0)
    w = draw(rng, width_m)
    hw = (w + WALL_T) / 2.0
    walls = tuple(BoxObstacle((0.0, s * hw), (length / 2.0, WALL_T / 2.0)) for s in (-1, 1))
    n = draw(rng, n_per_side, integer=True)
    x_band = (length / 2.0 + 0.6, half - 0.6)
    ys = [float(y) for y in np.linspace(-w / 4.0, w / 4.0, n)] if n > 1 else [0.0]
    robots = []
    for s in (-1, 1):
        xs = sorted(rng.uniform(*x_band, size=n)) if n > 1 else [rng.uniform(*x_band)]
        xs = _spaced(xs, 0.9, x_band)
        gx = rng.uniform(*x_band, size=n)
        for x, y, g in zip(xs, ys, gx, strict=True):
            robots.append(_robot((s * x, s * y), (-s * g, s * y)))
    return _rotated("corridor", tuple(robots), walls, side, _quarter(rng),
                    NoiseSpec(start_xy_m=0.05, start_heading_rad=0.1, goal_xy_m=0.05))


def crossing(rng: np.random.Generator, arena_side_m: Any = 10.0, n_per_flow: Any = (2, 4),
             spacing_m: Any = (1.0, 1.4)) -> ScenarioSpec:
    """One flow drives west to east, the other south to north, both in lines ``spacing_m``
    apart, meeting in the middle."""
    side = draw(rng, arena_side_m)
    half = side / 2.0
    n = draw(rng, n_per_flow, integer=True)
    gap = draw(rng, spacing_m)
    offsets = (np.arange(n) - (n - 1) / 2.0) * gap
    reach = half - 1.0
    robots = [_robot((-reach, float(o)), (reach, float(o))) for o in offsets]
    robots += [_robot((float(o), -reach), (float(o), reach)) for o in offsets]
    return _rotated("crossing", tuple(robots), (), side, _quarter(rng), SMALL_JITTER)


FAMILIES: dict[str, Callable[..., ScenarioSpec]] = {
    "square": square, "circle": circle, "random": random, "swap": swap,
    "bottleneck": bottleneck, "corridor": corridor, "crossing": crossing,
}


def family_params(family: str) -> dict[str, Any]:
    """The parameters of ``family`` and their defaults."""
    sig = inspect.signature(FAMILIES[family])
    return {k: p.default for k, p in list(sig.parameters.items())[1:]}


def check_params(family: str, params: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Validate a family's parameters (names, ranges as ``[lo, hi]`` with ``lo <= hi``)."""
    if family not in FAMILIES:
        raise ScenarioError(f"{where}: generator = {family!r}; allowed: {', '.join(FAMILIES)}")
    allowed = family_params(family)
    extra = set(params) - set(allowed)
    if extra:
        raise ScenarioError(f"{where}: unknown option(s) {sorted(extra)} for generator "
                            f"{family!r}; allowed: {', '.join(allowed)}")
    out = {}
    for k, v in params.items():
        if isinstance(allowed[k], bool):
            if not isinstance(v, bool):
                raise ScenarioError(f"{where}: {k} = {v!r} must be true or false")
        elif isinstance(v, bool) or (isinstance(v, list | tuple)
                                     and any(isinstance(x, bool) for x in v)):
            raise ScenarioError(f"{where}: {k} = {v!r} must be a number or a range [lo, hi], "
                                "not a boolean")
        elif isinstance(v, list | tuple):
            ok = (len(v) == 2 and all(_is_num(x) for x in v) and v[0] <= v[1]
                  and (k not in INTEGER_PARAMS or all(float(x).is_integer() for x in v)))
            if not ok:
                raise ScenarioError(f"{where}: {k} = {v!r} must be a number or a range "
                                    "[lo, hi] with lo <= hi" +
                                    (" (integers)" if k in INTEGER_PARAMS else ""))
            v = tuple(v)
        elif not _is_num(v) or (k in INTEGER_PARAMS and not float(v).is_integer()):
            raise ScenarioError(f"{where}: {k} = {v!r} must be a number or a range [lo, hi]")
        out[k] = v
    return out


def max_robots(family: str, params: Mapping[str, Any]) -> int:
    """The most robots ``family`` can place with ``params``."""
    p = {**family_params(family), **params}
    if family == "square":
        return 4
    if family == "swap":
        return 2
    if family in ("circle", "random"):
        return int(upper(p["n_robots"]))
    key = "n_per_side" if family in ("bottleneck", "corridor") else "n_per_flow"
    return 2 * int(upper(p[key]))


def max_arena(family: str, params: Mapping[str, Any]) -> float:
    return float(upper({**family_params(family), **params}["arena_side_m"]))


# --------------------------------------------------------------------------- helpers


def _is_num(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def _robot(start: tuple[float, float], goal: tuple[float, float]) -> RobotSpec:
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    return RobotSpec((float(start[0]), float(start[1]), heading), (float(goal[0]), float(goal[1])))


def _quarter(rng: np.random.Generator) -> float:
    return float(rng.integers(4)) * math.pi / 2.0


def _rot(p: tuple[float, float], c: float, s: float) -> tuple[float, float]:
    return (round(c * p[0] - s * p[1], 9) + 0.0, round(s * p[0] + c * p[1], 9) + 0.0)


def _rotated(name: str, robots: tuple[RobotSpec, ...], obstacles: tuple[Obstacle, ...],
             side: float, angle: float, noise: NoiseSpec) -> ScenarioSpec:
    """The scene turned by ``angle`` about the arena centre."""
    c, s = math.cos(angle), math.sin(angle)
    rob = tuple(RobotSpec((*_rot(r.start[:2], c, s), S._wrap(r.start[2] + angle)),
                          _rot(r.goal, c, s)) for r in robots)
    obs: list[Obstacle] = []
    for o in obstacles:
        if isinstance(o, BoxObstacle):
            obs.append(BoxObstacle(_rot(o.center, c, s), o.half_size,
                                   S._wrap(o.yaw_rad + angle), o.height_m))
        else:
            obs.append(CylinderObstacle(_rot(o.center, c, s), o.radius_m, o.height_m))
    return ScenarioSpec(name, rob, side, tuple(obs), noise)


def _spread(rng: np.random.Generator, n: int, x_band: tuple[float, float],
            y_lim: float) -> list[tuple[float, float]]:
    """``n`` points with x in ``x_band`` and |y| <= ``y_lim``, at least 1 m apart."""
    for _ in range(200):
        pts: list[tuple[float, float]] = []
        for _i in range(n):
            for _try in range(200):
                p = (float(rng.uniform(*x_band)), float(rng.uniform(-y_lim, y_lim)))
                if all(math.dist(p, q) >= 1.0 for q in pts):
                    pts.append(p)
                    break
        if len(pts) == n:
            return pts
    raise ScenarioError(f"could not place {n} robots 1 m apart in x {x_band}, |y| <= {y_lim}")


def _spaced(xs: list[float], gap: float, band: tuple[float, float]) -> list[float]:
    """Sorted ``xs`` pushed apart to at least ``gap`` (robots in one lane of a corridor)."""
    out = []
    for x in xs:
        out.append(max(x, out[-1] + gap) if out else x)
    shift = max(0.0, out[-1] - band[1]) if out else 0.0
    return [x - shift for x in out]


def _random_obstacles(rng: np.random.Generator, k: int, side: float, size_m: Any,
                      box_fraction: float) -> tuple[Obstacle, ...]:
    half = side / 2.0 - 1.0
    placed: list[tuple[np.ndarray, float, Obstacle]] = []
    for _ in range(k):
        for _try in range(100):
            size = draw(rng, size_m)
            c = rng.uniform(-half, half, 2)
            if rng.uniform() < box_fraction:
                hs = (size, size * rng.uniform(0.3, 1.0))
                o: Obstacle = BoxObstacle((float(c[0]), float(c[1])), hs,
                                          float(rng.uniform(-math.pi, math.pi)))
                extent = math.hypot(*hs)
            else:
                o = CylinderObstacle((float(c[0]), float(c[1])), size)
                extent = size
            # 1 m of free floor between obstacles, so a robot fits between any two.
            if all(np.hypot(*(c - q)) >= extent + e + 1.0 for q, e, _ in placed):
                placed.append((c, extent, o))
                break
    return tuple(o for _, _, o in placed)
