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

The hard families (:data:`HARD_FAMILIES`; evaluated by ``evaluation/suites/hard.toml``, not by
the standard suite) are the scenes where the way needs memory or space is tight:

- ``long_wall``: a wall across the arena whose one gap lies at an end, beyond the depth
  camera's range from every start; robots on one side, goals on the other.
- ``dead_end``: a U-shaped (or, by ``u_fraction``, L-shaped) dead end that opens away from the
  goals, the robots starting inside it facing its back wall.
- ``cul_de_sac``: a corridor toward the goals whose far end is closed; the way round is a side
  opening in one of its walls.

Tight arenas (``circle`` or ``random`` with ``arena_side_m = [5, 7]``) and doors
(``bottleneck``, whose door width and position are drawn) need no family of their own.

Scenes built from walls (``bottleneck``, ``corridor`` and the hard families) are turned by a
random multiple of 90 degrees (the hard ones also mirrored at random); the others by any angle.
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
# long_wall: every start's centre this far from the gap, so that the camera (CAMERA_FORWARD_M
# ahead of it) is beyond its far range from the gap even after the start's jitter (0.14 m).
HIDDEN_M = C.DEPTH_MAX_RANGE_M + C.CAMERA_FORWARD_M + 0.3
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
"""The core families: every one has a scene in the standard and validation suites."""


# --------------------------------------------------------------------------- hard families


def long_wall(rng: np.random.Generator, arena_side_m: Any = (10.0, 12.0),
              gap_m: Any = (1.0, 2.0), n_robots: Any = (2, 4),
              hidden_m: Any = HIDDEN_M) -> ScenarioSpec:
    """A wall across the arena, from one arena wall to ``gap_m`` short of the opposite one:
    the only way past is that gap at its end. Robots start on one side, 1 m or more from the
    wall, with their centres at least ``hidden_m`` from the gap (default: far enough that the
    camera is 0.3 m beyond its far range from it, so no start sees it even after the
    jitter), facing their goals on the other side
    (1 m or more from the wall, and 1 m or more short of the gap's end of the arena, so that the
    straight line to every goal crosses the wall)."""
    side = draw(rng, arena_side_m)
    half = side / 2.0
    g = draw(rng, gap_m)
    n = draw(rng, n_robots, integer=True)
    hidden = draw(rng, hidden_m)
    sy = _sign(rng)  # which end the gap is at
    wall = BoxObstacle((0.0, -sy * g / 2.0), (WALL_T / 2.0, (side - g) / 2.0))
    gap = BoxObstacle((0.0, sy * (half - g / 2.0)), (WALL_T / 2.0, g / 2.0))
    reach = half - 0.8
    y_band = (-reach, half - g - 1.0) if sy > 0 else (-(half - g - 1.0), reach)
    starts = _scatter(rng, n, (-reach, -1.0), y_band,
                      lambda p: S.obstacle_gap_m(p, gap) >= hidden)
    goals = _scatter(rng, n, (1.0, reach), y_band)
    robots = tuple(_robot(a, b) for a, b in zip(starts, goals, strict=True))
    return _rotated("long_wall", robots, (wall,), side, _quarter(rng), SMALL_JITTER)


def dead_end(rng: np.random.Generator, arena_side_m: Any = 10.0, width_m: Any = (1.2, 2.0),
             depth_m: Any = (2.0, 4.0), n_robots: Any = (1, 2),
             goal_distance_m: Any = (1.5, 3.0), u_fraction: Any = 0.5) -> ScenarioSpec:
    """A dead end that opens away from the goals: a back wall across the straight line to
    them and, ``width_m`` apart, side walls ``depth_m`` long on both sides of it (a U) or,
    with probability ``1 - u_fraction``, on one side (an L). The robots start inside in single
    file, the first 0.5-0.9 m from the back wall, facing it (their goals lie straight behind
    it, ``goal_distance_m`` beyond); the way out is back through the mouth of the U, or past
    the open end of the L's back wall, and round. The whole lies anywhere in the arena with
    1 m of floor round it (``depth_m``, then ``goal_distance_m`` capped so that it fits)."""
    side = draw(rng, arena_side_m)
    w = draw(rng, width_m)
    depth = draw(rng, depth_m)
    n = draw(rng, n_robots, integer=True)
    e = draw(rng, goal_distance_m)
    is_u = bool(rng.uniform() < draw(rng, u_fraction))
    t = WALL_T
    depth = min(depth, side - t - 3.4)  # leaves 0.8 m for the goals at least
    if depth < 1.5:
        raise ScenarioError(f"dead_end: a dead end and its goals do not fit a {side:.2f} m "
                            "arena; enlarge arena_side_m")
    e = min(e, side - depth - t - 2.6)
    # Local frame: the back wall's inner face on x = 0, the mouth at x = -depth, goals at +x.
    walls = [BoxObstacle((t / 2.0, 0.0), (t / 2.0, w / 2.0 + t))]
    walls += [BoxObstacle((-depth / 2.0, s * (w / 2.0 + t / 2.0)), (depth / 2.0, t / 2.0))
              for s in ((-1, 1) if is_u else (1,))]  # an L's side: mirrored by _placed
    xs = _single_file(rng, n, -(depth - 0.3), -0.5, span=0.4)
    return _closed_lane("dead_end", rng, xs, w, t, e, depth, walls, side)


def cul_de_sac(rng: np.random.Generator, arena_side_m: Any = (10.0, 12.0),
               width_m: Any = (1.4, 2.2), length_m: Any = (4.0, 6.5),
               opening_m: Any = (1.0, 1.6), opening_offset_m: Any = (0.0, 1.5),
               n_robots: Any = (1, 2), goal_distance_m: Any = (1.0, 2.5)) -> ScenarioSpec:
    """A corridor ``length_m`` long and ``width_m`` wide toward the goals whose far end is
    closed by an end wall: the straight continuation is blocked, and the way round is an
    opening ``opening_m`` wide in one side wall, ``opening_offset_m`` before the end wall (an
    offset under 0.2 m opens it up to the end wall: the corridor turns a corner). The robots
    start in single file in the corridor, 0.7 m or more before the opening, facing their goals
    straight ahead ``goal_distance_m`` beyond the end wall. The whole lies anywhere in the arena
    with 1 m of floor round it (``length_m`` capped so that it fits, the offset so that the
    robots fit before the opening)."""
    side = draw(rng, arena_side_m)
    w = draw(rng, width_m)
    length = draw(rng, length_m)
    door = draw(rng, opening_m)
    offset = draw(rng, opening_offset_m)
    n = draw(rng, n_robots, integer=True)
    e = draw(rng, goal_distance_m)
    sy = 1  # the side wall with the opening (mirrored at random by _placed)
    t = WALL_T
    length = min(length, side - t - e - 2.6)
    offset = min(offset, length - door - 1.1 - 0.9 * (n - 1))
    if offset < 0.0:
        raise ScenarioError(f"cul_de_sac: {n} robots and an opening {door:.2f} m wide do not "
                            f"fit a corridor {length:.2f} m long in a {side:.2f} m arena; "
                            "enlarge length_m or arena_side_m, or lower opening_m or n_robots")
    if offset < 0.2:
        offset = 0.0
    # Local frame: the end wall's inner face on x = 0, the entrance at x = -length.
    x_b = -offset
    x_a = x_b - door
    yw = w / 2.0 + t / 2.0
    walls = [BoxObstacle((t / 2.0, 0.0), (t / 2.0, w / 2.0 + t)),
             BoxObstacle((-length / 2.0, -sy * yw), (length / 2.0, t / 2.0)),
             BoxObstacle(((-length + x_a) / 2.0, sy * yw), ((x_a + length) / 2.0, t / 2.0))]
    if offset > 0.0:
        walls.append(BoxObstacle((x_b / 2.0, sy * yw), (offset / 2.0, t / 2.0)))
    xs = _single_file(rng, n, -length + 0.4, x_a - 0.7)
    return _closed_lane("cul_de_sac", rng, xs, w, t, e, length, walls, side)


def _closed_lane(name: str, rng: np.random.Generator, xs: list[float], w: float, t: float,
                 e: float, reach: float, walls: list, side: float) -> ScenarioSpec:
    """Robots at ``xs`` in a lane ``w`` wide closed by a wall at x = 0..t, their goals ``e``
    beyond it: the scene of a dead end or a cul-de-sac, ``reach`` m deep."""
    lane = max(w / 2.0 - 0.45, 0.0)
    starts = [(x, float(rng.uniform(-lane, lane))) for x in xs]
    goals = _scatter(rng, len(xs), (t + e, t + e + 1.0), (-w / 2.0, w / 2.0))
    box = (-reach - 1.0, t + e + 1.6, -(w / 2.0 + t + 1.0), w / 2.0 + t + 1.0)
    return _placed(name, rng, starts, goals, walls, box, side,
                   NoiseSpec(start_xy_m=0.05, start_heading_rad=0.1, goal_xy_m=0.1))


HARD_FAMILIES: dict[str, Callable[..., ScenarioSpec]] = {
    "long_wall": long_wall, "dead_end": dead_end, "cul_de_sac": cul_de_sac,
}
"""Families whose way needs memory (the gap or the way out is out of the camera's view) or
space; ``evaluation/suites/hard.toml`` scores them. Kept apart from :data:`FAMILIES`, which
the standard and validation suites cover one for one."""

ALL_FAMILIES: dict[str, Callable[..., ScenarioSpec]] = {**FAMILIES, **HARD_FAMILIES}
"""Every family a mix entry, a suite scene or ``--scenario`` can name."""


def family_params(family: str) -> dict[str, Any]:
    """The parameters of ``family`` and their defaults."""
    sig = inspect.signature(ALL_FAMILIES[family])
    return {k: p.default for k, p in list(sig.parameters.items())[1:]}


def check_params(family: str, params: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Validate a family's parameters (names, ranges as ``[lo, hi]`` with ``lo <= hi``)."""
    if family not in ALL_FAMILIES:
        raise ScenarioError(f"{where}: generator = {family!r}; allowed: "
                            f"{', '.join(ALL_FAMILIES)}")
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
    if "n_robots" in p:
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


def _sign(rng: np.random.Generator) -> int:
    return 1 if rng.uniform() < 0.5 else -1


def _scatter(rng: np.random.Generator, n: int, x_band: tuple[float, float],
             y_band: tuple[float, float], ok: Callable[[tuple[float, float]], bool] | None = None,
             gap: float = 1.0) -> list[tuple[float, float]]:
    """``n`` points in the box ``x_band`` x ``y_band``, at least ``gap`` apart, each passing
    ``ok`` (all of them when it is None)."""
    for _ in range(200):
        pts: list[tuple[float, float]] = []
        for _i in range(n):
            for _try in range(200):
                p = (float(rng.uniform(*x_band)), float(rng.uniform(*y_band)))
                if (ok is None or ok(p)) and all(math.dist(p, q) >= gap for q in pts):
                    pts.append(p)
                    break
        if len(pts) == n:
            return pts
    raise ScenarioError(f"could not place {n} robots {gap} m apart in x {x_band}, y {y_band}"
                        + (" where the family allows" if ok is not None else ""))


def _single_file(rng: np.random.Generator, n: int, lo: float, hi: float,
                 span: float = math.inf) -> list[float]:
    """``n`` positions in ``[lo, hi]`` from the front one (within ``span`` of ``hi``) back
    toward ``lo``, 0.9-1.2 m apart (at least 0.9 m wherever ``hi - lo >= 0.9 (n - 1)``)."""
    first_lo = max(hi - span, lo + 0.9 * (n - 1))
    out = [float(rng.uniform(first_lo, hi)) if first_lo < hi else hi]
    for k in range(1, n):
        out.append(max(out[-1] - float(rng.uniform(0.9, 1.2)), lo + 0.9 * (n - 1 - k)))
    return out


def _placed(name: str, rng: np.random.Generator, starts: list[tuple[float, float]],
            goals: list[tuple[float, float]], walls: list[BoxObstacle],
            box: tuple[float, float, float, float], side: float,
            noise: NoiseSpec) -> ScenarioSpec:
    """A scene laid out in a local frame whose bounding ``box`` (x_lo, x_hi, y_lo, y_hi) holds
    it with its floor margins: moved to a random place where the box fits the arena, then
    turned by a random multiple of 90 degrees and mirrored at random."""
    half = side / 2.0
    x_lo, x_hi, y_lo, y_hi = box
    if x_hi - x_lo > side + 1e-9 or y_hi - y_lo > side + 1e-9:
        raise ScenarioError(f"{name}: the scene needs {x_hi - x_lo:.2f} x {y_hi - y_lo:.2f} m "
                            f"but the arena is {side:.2f} m; enlarge arena_side_m")
    lo_x, lo_y = -half - x_lo, -half - y_lo
    dx = float(rng.uniform(lo_x, max(half - x_hi, lo_x)))
    dy = float(rng.uniform(lo_y, max(half - y_hi, lo_y)))
    sy = _sign(rng)

    def at(p: tuple[float, float]) -> tuple[float, float]:
        return (p[0] + dx, sy * (p[1] + dy))

    robots = tuple(_robot(at(a), at(b)) for a, b in zip(starts, goals, strict=True))
    obstacles = tuple(BoxObstacle(at(o.center), o.half_size) for o in walls)
    return _rotated(name, robots, obstacles, side, _quarter(rng), noise)
