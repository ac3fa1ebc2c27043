"""Scenario specification: the arena, the robots' starts and goals, obstacles and noise.

A :class:`ScenarioSpec` is plain, frozen data. It is built by one of the generators
(:func:`square`, :func:`circle`, :func:`random_scene`) or loaded from a TOML file with
:func:`load_scenario`; :func:`dump_scenario` writes the same format back. The arena is a square
centred on the origin, x and y in ``[-side/2, side/2]`` metres, headings in radians
counter-clockwise from +x.

Each episode draws its poses with :meth:`ScenarioSpec.sample`: fixed robots plus uniform jitter,
or, when ``random`` is set, a fresh random layout that respects the minimum spacing.
"""

from __future__ import annotations

import inspect
import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from envsim import constants as C

MAX_ROBOTS = 64


class ScenarioError(ValueError):
    """A scenario value is out of range or malformed; the message names the field."""


@dataclass(frozen=True)
class RobotSpec:
    """One robot: start pose ``(x_m, y_m, heading_rad)`` and goal ``(x_m, y_m)``."""

    start: tuple[float, float, float]
    goal: tuple[float, float]


@dataclass(frozen=True)
class BoxObstacle:
    """An upright box: centre ``(x_m, y_m)``, half extents ``(hx_m, hy_m)``, yaw in radians."""

    center: tuple[float, float]
    half_size: tuple[float, float]
    yaw_rad: float = 0.0
    height_m: float = C.WALL_HEIGHT_M


@dataclass(frozen=True)
class CylinderObstacle:
    """An upright cylinder: centre ``(x_m, y_m)`` and radius."""

    center: tuple[float, float]
    radius_m: float
    height_m: float = C.WALL_HEIGHT_M


Obstacle = BoxObstacle | CylinderObstacle


@dataclass(frozen=True)
class NoiseSpec:
    """Uniform jitter added to every episode's starts and goals (half-widths)."""

    start_xy_m: float = 0.0
    start_heading_rad: float = 0.0
    goal_xy_m: float = 0.0


@dataclass(frozen=True)
class RandomLayout:
    """Draw ``n_robots`` new starts and goals every episode.

    Starts are at least ``min_spacing_m`` apart, goals too, every start is at least
    ``min_travel_m`` from its goal, and everything keeps ``margin_m`` from the walls and
    obstacles. Robots start facing their goal.
    """

    n_robots: int
    min_spacing_m: float = 1.0
    min_travel_m: float = 3.0
    margin_m: float = 0.5


@dataclass(frozen=True)
class ScenarioSpec:
    """A scene: arena side, robots, static obstacles and per-episode noise."""

    name: str
    robots: tuple[RobotSpec, ...]
    arena_side_m: float = C.ARENA_SIDE_M
    obstacles: tuple[Obstacle, ...] = ()
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    random: RandomLayout | None = None

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def n_robots(self) -> int:
        return self.random.n_robots if self.random is not None else len(self.robots)

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Return one episode's ``starts`` (n, 3) and ``goals`` (n, 2), float64."""
        if self.random is not None:
            return _sample_random(self, rng)
        starts = np.array([r.start for r in self.robots], dtype=np.float64)
        goals = np.array([r.goal for r in self.robots], dtype=np.float64)
        n = len(self.robots)
        nz = self.noise
        if nz.start_xy_m > 0:
            starts[:, :2] += rng.uniform(-nz.start_xy_m, nz.start_xy_m, size=(n, 2))
        if nz.start_heading_rad > 0:
            starts[:, 2] += rng.uniform(-nz.start_heading_rad, nz.start_heading_rad, size=n)
        if nz.goal_xy_m > 0:
            goals += rng.uniform(-nz.goal_xy_m, nz.goal_xy_m, size=(n, 2))
        return starts, goals


# --------------------------------------------------------------------------- generators

JITTERED = NoiseSpec(start_xy_m=0.3, start_heading_rad=0.2, goal_xy_m=0.3)
"""The evaluation noise: +-0.3 m on starts and goals, +-0.2 rad on headings."""


def square(
    arena_side_m: float = C.ARENA_SIDE_M,
    inset_m: float = 1.0,
    jitter: bool | NoiseSpec = False,
) -> ScenarioSpec:
    """The paper's Figure 1: four robots near the midpoints of the sides of the square, each
    facing its goal near the centre of the opposite wall (``inset_m`` from the walls)."""
    h = arena_side_m / 2.0 - inset_m
    robots = tuple(
        RobotSpec(start=(h * math.cos(a), h * math.sin(a), _wrap(a + math.pi)),
                  goal=(-h * math.cos(a), -h * math.sin(a)))
        for a in (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)
    )
    return ScenarioSpec("square", _round_robots(robots), arena_side_m, noise=_noise(jitter))


def circle(
    n_robots: int = 6,
    radius_m: float = 4.0,
    arena_side_m: float = C.ARENA_SIDE_M,
    jitter: bool | NoiseSpec = False,
) -> ScenarioSpec:
    """``n_robots`` evenly spaced on a circle, each facing its antipodal goal."""
    if not 1 <= n_robots <= MAX_ROBOTS:
        raise ScenarioError(f"n_robots={n_robots!r} is out of range; allowed 1..{MAX_ROBOTS}")
    robots = tuple(
        RobotSpec(start=(radius_m * math.cos(a), radius_m * math.sin(a), _wrap(a + math.pi)),
                  goal=(-radius_m * math.cos(a), -radius_m * math.sin(a)))
        for a in (2 * math.pi * i / n_robots for i in range(n_robots))
    )
    return ScenarioSpec("circle", _round_robots(robots), arena_side_m, noise=_noise(jitter))


def random_scene(
    n_robots: int = 4,
    min_spacing_m: float = 1.0,
    min_travel_m: float = 3.0,
    arena_side_m: float = C.ARENA_SIDE_M,
    obstacles: tuple[Obstacle, ...] = (),
) -> ScenarioSpec:
    """``n_robots`` with fresh random starts and goals every episode."""
    layout = RandomLayout(n_robots, min_spacing_m, min_travel_m)
    return ScenarioSpec("random", (), arena_side_m, obstacles=tuple(obstacles), random=layout)


GENERATORS = {"square": square, "circle": circle, "random": random_scene}


def build_scenario(name_or_path: str | Path | ScenarioSpec, **kwargs: Any) -> ScenarioSpec:
    """A built-in scenario by name (with generator ``kwargs``), or a TOML file by path."""
    if isinstance(name_or_path, ScenarioSpec):
        if kwargs:
            raise ScenarioError(f"generator options {sorted(kwargs)} need a scenario name")
        return name_or_path
    name = str(name_or_path)
    if name in GENERATORS:
        params = inspect.signature(GENERATORS[name]).parameters
        for k, v in kwargs.items():
            default = params[k].default if k in params else None
            if isinstance(v, list | tuple):
                raise ScenarioError(
                    f"scenario {name!r}: {k} = {v!r} must be a single value; ranges [lo, hi] "
                    f"drawn per episode need a mix entry (generator = {name!r} in a [[scene]])")
            if isinstance(default, bool) and not isinstance(v, bool):
                raise ScenarioError(f"scenario {name!r}: {k} = {v!r} must be true or false")
            if (default is not None and not isinstance(default, bool)
                    and isinstance(v, bool)):
                raise ScenarioError(f"scenario {name!r}: {k} = {v!r} must be a number, not a "
                                    "boolean")
        try:
            return GENERATORS[name](**kwargs)
        except TypeError as e:
            raise ScenarioError(f"scenario {name!r}: {e}") from None
    if name.endswith(".toml") or Path(name).is_file():
        if kwargs:
            raise ScenarioError(f"generator options {sorted(kwargs)} do not apply to a TOML file")
        return load_scenario(name)
    raise ScenarioError(
        f"unknown scenario {name!r}; allowed: {', '.join(GENERATORS)} or a path to a .toml file"
    )


# --------------------------------------------------------------------------- TOML


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse the TOML file ``path``; a missing, non-UTF-8 or malformed file raises
    :class:`ScenarioError` naming it as ``what`` (scenario, mix, curriculum)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{what} file {str(path)!r} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{what} file {str(path)!r} is not valid TOML: {e}") from None


def load_scenario(path: str | Path) -> ScenarioSpec:
    """Load a :class:`ScenarioSpec` from a TOML file (format in the README)."""
    return scenario_from_dict(read_toml(path, "scenario"), source=str(path))


def dump_scenario(spec: ScenarioSpec, path: str | Path | None = None) -> str:
    """Write ``spec`` as TOML (to ``path`` if given) and return the text."""
    text = tomli_w.dumps(scenario_to_dict(spec))
    if path is not None:
        Path(path).write_text(text)
    return text


def scenario_to_dict(spec: ScenarioSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"name": spec.name, "arena_side_m": spec.arena_side_m}
    out["noise"] = asdict(spec.noise)
    if spec.random is not None:
        out["random"] = asdict(spec.random)
    out["robots"] = [{"start": list(r.start), "goal": list(r.goal)} for r in spec.robots]
    obs = []
    for o in spec.obstacles:
        d = asdict(o)
        d["type"] = "box" if isinstance(o, BoxObstacle) else "cylinder"
        obs.append({k: list(v) if isinstance(v, tuple) else v for k, v in d.items()})
    out["obstacles"] = obs
    if not out["robots"]:
        del out["robots"]
    if not out["obstacles"]:
        del out["obstacles"]
    return out


def scenario_from_dict(raw: Mapping[str, Any], source: str = "<dict>") -> ScenarioSpec:
    """Build a spec from parsed TOML, naming the offending field on any error."""
    top = {"name", "arena_side_m", "noise", "random", "robots", "obstacles"}
    _no_extra(raw, top, "", source)
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ScenarioError(f"{source}: name={name!r} must be a string")
    side = _num(raw.get("arena_side_m", C.ARENA_SIDE_M), "arena_side_m", source)
    noise = NoiseSpec(**_table(raw.get("noise", {}), NoiseSpec, "noise", source))
    random = None
    if "random" in raw:
        rnd = _table(raw["random"], RandomLayout, "random", source)
        if "n_robots" not in rnd:
            raise ScenarioError(f"{source}: random.n_robots is required")
        random = RandomLayout(**rnd)
    robots = []
    for i, r in enumerate(_list(raw.get("robots", []), "robots", source)):
        where = f"robots[{i}]"
        _no_extra(r, {"start", "goal"}, where + ".", source)
        for key in ("start", "goal"):
            if key not in r:
                raise ScenarioError(f"{source}: {where}.{key} is required")
        start = _vec(r["start"], 3, f"{where}.start", source)
        goal = _vec(r["goal"], 2, f"{where}.goal", source)
        robots.append(RobotSpec(start, goal))
    obstacles: list[Obstacle] = []
    for i, o in enumerate(_list(raw.get("obstacles", []), "obstacles", source)):
        where = f"obstacles[{i}]"
        kind = o.get("type") if isinstance(o, Mapping) else None
        if kind == "box":
            keys = {"type", "center", "half_size", "yaw_rad", "height_m"}
            _no_extra(o, keys, where + ".", source)
            obstacles.append(BoxObstacle(
                _vec(o.get("center"), 2, f"{where}.center", source),
                _vec(o.get("half_size"), 2, f"{where}.half_size", source),
                _num(o.get("yaw_rad", 0.0), f"{where}.yaw_rad", source),
                _num(o.get("height_m", C.WALL_HEIGHT_M), f"{where}.height_m", source)))
        elif kind == "cylinder":
            _no_extra(o, {"type", "center", "radius_m", "height_m"}, where + ".", source)
            obstacles.append(CylinderObstacle(
                _vec(o.get("center"), 2, f"{where}.center", source),
                _num(o.get("radius_m"), f"{where}.radius_m", source),
                _num(o.get("height_m", C.WALL_HEIGHT_M), f"{where}.height_m", source)))
        else:
            raise ScenarioError(f"{source}: {where}.type={kind!r}; allowed 'box' or 'cylinder'")
    try:
        return ScenarioSpec(name, tuple(robots), side, tuple(obstacles), noise, random)
    except ScenarioError as e:
        raise ScenarioError(f"{source}: {e}") from None


# --------------------------------------------------------------------------- validation


def _validate(s: ScenarioSpec) -> None:
    if not (isinstance(s.arena_side_m, int | float) and 2.0 <= s.arena_side_m <= 100.0):
        raise ScenarioError(f"arena_side_m={s.arena_side_m!r} is out of range; allowed 2..100")
    half = s.arena_side_m / 2.0
    r = C.ROBOT_RADIUS_M
    if s.random is None and not 1 <= len(s.robots) <= MAX_ROBOTS:
        raise ScenarioError(
            f"robots has {len(s.robots)} entries; allowed 1..{MAX_ROBOTS} (or set [random])")
    for i, rob in enumerate(s.robots):
        for key, pt in (("start", rob.start), ("goal", rob.goal)):
            for axis, v in zip("xy", pt[:2], strict=True):
                if not abs(v) <= half - r:
                    raise ScenarioError(
                        f"robots[{i}].{key}.{axis}={v!r} is outside the arena; allowed "
                        f"{-(half - r):.3f}..{half - r:.3f} m (arena side {s.arena_side_m} m "
                        f"minus the robot radius {r:.3f} m)")
        if not math.isfinite(rob.start[2]):
            raise ScenarioError(f"robots[{i}].start.heading={rob.start[2]!r} must be finite")
    starts = np.array([rob.start[:2] for rob in s.robots]).reshape(-1, 2)
    for i in range(len(starts)):
        for j in range(i):
            d = float(np.linalg.norm(starts[i] - starts[j]))
            if d <= 2 * r:
                raise ScenarioError(
                    f"robots[{i}].start and robots[{j}].start are {d:.3f} m apart; they must be "
                    f"more than {2 * r:.3f} m apart (two robot radii)")
    for name, v in asdict(s.noise).items():
        if not 0.0 <= v <= 2.0:
            raise ScenarioError(f"noise.{name}={v!r} is out of range; allowed 0..2")
    _validate_noise(s, starts)
    for i, o in enumerate(s.obstacles):
        for axis, v in zip("xy", o.center, strict=True):
            if not abs(v) <= half:
                raise ScenarioError(
                    f"obstacles[{i}].center.{axis}={v!r} is outside the arena; allowed "
                    f"{-half}..{half} m")
        sizes = o.half_size if isinstance(o, BoxObstacle) else (o.radius_m,)
        for v in (*sizes, o.height_m):
            if not 0.0 < v <= s.arena_side_m:
                raise ScenarioError(
                    f"obstacles[{i}] size {v!r} is out of range; allowed 0..{s.arena_side_m} m")
    for i, rob in enumerate(s.robots):
        for key, pt in (("start", rob.start[:2]), ("goal", rob.goal)):
            for j, o in enumerate(s.obstacles):
                gap = obstacle_gap_m(pt, o)
                if gap <= r:
                    raise ScenarioError(
                        f"robots[{i}].{key}={list(pt)} is inside or touching obstacles[{j}] "
                        f"(centre {gap:.3f} m from its surface); it must be more than the robot "
                        f"radius {r:.3f} m away")
    if s.random is not None:
        rl = s.random
        if not (isinstance(rl.n_robots, int) and 1 <= rl.n_robots <= MAX_ROBOTS):
            raise ScenarioError(f"random.n_robots={rl.n_robots!r}; allowed 1..{MAX_ROBOTS}")
        if not 2 * r < rl.min_spacing_m < s.arena_side_m:
            raise ScenarioError(
                f"random.min_spacing_m={rl.min_spacing_m!r}; allowed {2 * r:.3f}.."
                f"{s.arena_side_m} m")
        if not 0.0 <= rl.min_travel_m < s.arena_side_m:
            raise ScenarioError(
                f"random.min_travel_m={rl.min_travel_m!r}; allowed 0..{s.arena_side_m} m")
        if not r <= rl.margin_m < half:
            raise ScenarioError(f"random.margin_m={rl.margin_m!r}; allowed {r:.3f}..{half} m")
        # Disks of diameter min_spacing around every start must fit the usable floor (the
        # densest packing covers ~91 %): an impossible layout fails here, not after 16 s of
        # rejection sampling in every reset.
        usable = (2 * (half - rl.margin_m)) ** 2 - sum(
            4 * o.half_size[0] * o.half_size[1] if isinstance(o, BoxObstacle)
            else math.pi * o.radius_m ** 2 for o in s.obstacles)
        need = rl.n_robots * math.pi * (rl.min_spacing_m / 2) ** 2 / 0.9069
        if need > usable:
            raise ScenarioError(
                f"random layout of {rl.n_robots} robots {rl.min_spacing_m} m apart needs "
                f"{need:.1f} m^2 but the arena leaves {usable:.1f} m^2 inside the margin; "
                "lower random.n_robots or random.min_spacing_m, or enlarge arena_side_m")


def _validate_noise(s: ScenarioSpec, starts: np.ndarray) -> None:
    """The per-episode jitter must not be able to push a start or goal out of the arena, two
    starts into each other, or a start or goal into an obstacle (the worst case of the
    uniform per-axis jitter is checked, so no episode can draw an unusable scene)."""
    nz, r, half = s.noise, C.ROBOT_RADIUS_M, s.arena_side_m / 2.0
    for i, rob in enumerate(s.robots):
        for key, pt, n in (("start", rob.start[:2], nz.start_xy_m),
                           ("goal", rob.goal, nz.goal_xy_m)):
            if n == 0:
                continue
            reach = max(abs(v) for v in pt) + n
            if reach > half - r:
                raise ScenarioError(
                    f"noise.{key}_xy_m={n!r} can push robots[{i}].{key}={list(pt)} outside the "
                    f"arena ({reach:.3f} m from the centre, allowed {half - r:.3f}); lower the "
                    "noise or move the robot inward")
            for j, o in enumerate(s.obstacles):
                gap = obstacle_gap_m(pt, o) - math.sqrt(2.0) * n
                if gap <= r:
                    raise ScenarioError(
                        f"noise.{key}_xy_m={n!r} can push robots[{i}].{key}={list(pt)} into "
                        f"obstacles[{j}] (worst case {gap:.3f} m from its surface, need more "
                        f"than the robot radius {r:.3f} m)")
    n = nz.start_xy_m
    if n > 0:
        for i in range(len(starts)):
            for j in range(i):
                d = float(np.linalg.norm(starts[i] - starts[j])) - 2.0 * math.sqrt(2.0) * n
                if d <= 2 * r:
                    raise ScenarioError(
                        f"noise.start_xy_m={n!r} can push robots[{i}].start and robots[{j}]"
                        f".start into each other (worst case {d:.3f} m apart, need more than "
                        f"{2 * r:.3f} m)")


def obstacle_gap_m(p: Any, o: Obstacle) -> float:
    """Distance (m) from point ``p`` to the surface of obstacle ``o``; negative inside."""
    d = np.asarray(p, dtype=np.float64)[:2] - np.asarray(o.center)
    if isinstance(o, CylinderObstacle):
        return float(np.hypot(*d) - o.radius_m)
    c, sn = math.cos(-o.yaw_rad), math.sin(-o.yaw_rad)
    local = np.abs([c * d[0] - sn * d[1], sn * d[0] + c * d[1]]) - np.asarray(o.half_size)
    outside = float(np.hypot(*np.maximum(local, 0.0)))
    return outside if outside > 0 else float(local.max())


def _sample_random(s: ScenarioSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rl = s.random
    assert rl is not None
    lim = s.arena_side_m / 2.0 - rl.margin_m

    def free(p: np.ndarray) -> bool:
        return all(obstacle_gap_m(p, o) >= rl.margin_m for o in s.obstacles)

    for _ in range(200):
        starts: list[np.ndarray] = []
        goals: list[np.ndarray] = []
        for _i in range(rl.n_robots):
            for _try in range(500):
                a = rng.uniform(-lim, lim, 2)
                b = rng.uniform(-lim, lim, 2)
                if (np.hypot(*(a - b)) >= rl.min_travel_m and free(a) and free(b)
                        and all(np.hypot(*(a - q)) >= rl.min_spacing_m for q in starts)
                        and all(np.hypot(*(b - q)) >= rl.min_spacing_m for q in goals)):
                    starts.append(a)
                    goals.append(b)
                    break
            else:
                break
        if len(starts) == rl.n_robots:
            st, gl = np.array(starts), np.array(goals)
            heading = np.arctan2(gl[:, 1] - st[:, 1], gl[:, 0] - st[:, 0])
            return np.column_stack([st, heading]), gl
    raise ScenarioError(
        f"random layout: could not place {rl.n_robots} robots with min_spacing_m="
        f"{rl.min_spacing_m} and min_travel_m={rl.min_travel_m} in a {s.arena_side_m} m arena; "
        "lower n_robots or the spacings")


# --------------------------------------------------------------------------- helpers


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _round_robots(robots: tuple[RobotSpec, ...]) -> tuple[RobotSpec, ...]:
    # Removes 1e-16 noise from cos/sin so TOML round trips read cleanly.
    def rnd(v: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(round(x, 12) + 0.0 for x in v)

    return tuple(RobotSpec(rnd(r.start), rnd(r.goal)) for r in robots)  # type: ignore[arg-type]


def _noise(jitter: bool | NoiseSpec) -> NoiseSpec:
    if isinstance(jitter, NoiseSpec):
        return jitter
    return JITTERED if jitter else NoiseSpec()


def _no_extra(raw: Any, allowed: set[str], prefix: str, source: str) -> None:
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{source}: {prefix.rstrip('.') or 'top level'} must be a table")
    extra = set(raw) - allowed
    if extra:
        raise ScenarioError(
            f"{source}: unknown field(s) {', '.join(prefix + k for k in sorted(extra))}; "
            f"allowed: {', '.join(sorted(allowed))}")


def _num(v: Any, where: str, source: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(f"{source}: {where}={v!r} must be a finite number")
    return float(v)


def _vec(v: Any, n: int, where: str, source: str) -> tuple[float, ...]:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise ScenarioError(f"{source}: {where}={v!r} must be a list of {n} numbers")
    return tuple(_num(x, f"{where}[{i}]", source) for i, x in enumerate(v))


def _list(v: Any, where: str, source: str) -> list[Any]:
    if not isinstance(v, list):
        raise ScenarioError(f"{source}: {where} must be an array of tables ([[{where}]])")
    return v


def _table(v: Any, cls: type, where: str, source: str) -> dict[str, Any]:
    names = set(cls.__dataclass_fields__)
    _no_extra(v, names, where + ".", source)
    out: dict[str, Any] = {}
    for k, x in v.items():
        if k == "n_robots":
            if isinstance(x, bool) or not isinstance(x, int):
                raise ScenarioError(f"{source}: {where}.n_robots={x!r} must be an integer")
            out[k] = x
        else:
            out[k] = _num(x, f"{where}.{k}", source)
    return out
