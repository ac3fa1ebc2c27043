"""The hard scene families (long walls, dead ends, cul-de-sacs) and the hard suite: parameters
drawn in range, starts and goals clear of the walls and of each other, a route round the walls
from every start to its goal, the long wall's gap out of the camera's range, dead ends that open
away from the goal, and privileged ORCA running every scene of evaluation/suites/hard.toml."""

from __future__ import annotations

import math

import numpy as np
import pytest

import envsim
from envsim import constants as EC
from envsim import generators as G
from envsim.mix import build_source
from envsim.route import Route, shape_gap
from envsim.scenario import BoxObstacle, obstacle_gap_m
from evaluation.suite import load_suite, run_suite

R = EC.ROBOT_RADIUS_M
SEEDS = range(25)
HARD = "evaluation/suites/hard.toml"
CASES = [
    ("long_wall", {}),
    ("long_wall", {"n_robots": 4, "gap_m": (1.0, 1.2), "arena_side_m": 10.0}),
    ("dead_end", {"u_fraction": 1.0}),
    ("dead_end", {"u_fraction": 0.0}),
    ("dead_end", {"n_robots": 2, "depth_m": (2.0, 2.2), "width_m": (1.2, 1.3)}),
    ("cul_de_sac", {}),
    ("cul_de_sac", {"n_robots": 2, "length_m": (4.0, 4.2), "opening_m": (1.6, 1.6)}),
    ("cul_de_sac", {"width_m": (2.0, 2.2), "opening_m": (1.0, 1.6), "arena_side_m": 10.0}),
]


def scenes(family: str, params: dict, seeds=SEEDS):
    """(spec, starts, goals) of one drawn episode per seed, as an env draws them."""
    for seed in seeds:
        rng = np.random.default_rng(seed)
        spec = G.ALL_FAMILIES[family](rng, **params)
        starts, goals = spec.sample(rng)
        yield spec, starts, goals


def route_lengths(spec, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Each robot's shortest path to its goal round the walls on the roadmap the env's route
    reward and privileged ORCA plan on (inf where there is none)."""
    rm = Route(spec.obstacles, spec.arena_side_m, goals).roadmap
    out = []
    for p, g in zip(starts[:, :2], goals, strict=True):
        seen = rm.visible_from(p[None], np.concatenate([g[None], rm.nodes])[None])[0]
        if seen[0]:
            out.append(math.dist(p, g))
            continue
        cost, _ = rm.cost_to(g)
        via = np.where(seen[1:], np.hypot(*(rm.nodes - p).T) + cost, np.inf)
        out.append(float(via.min()) if len(via) else math.inf)
    return np.array(out)


def crosses_a_wall(spec, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the straight segment a-b runs through an obstacle (sampled every ~2 cm)."""
    k = int(math.dist(a, b) / 0.02) + 2
    pts = a[None] + np.linspace(0.0, 1.0, k)[:, None] * (b - a)[None]
    return any(obstacle_gap_m(p, o) < 0 for o in spec.obstacles for p in pts)


def back_wall(spec, starts: np.ndarray, goals: np.ndarray) -> BoxObstacle:
    """The wall the first robot's straight line to its goal runs through."""
    a, b = starts[0, :2], goals[0]
    k = int(math.dist(a, b) / 0.02) + 2
    pts = a[None] + np.linspace(0.0, 1.0, k)[:, None] * (b - a)[None]
    (wall,) = [o for o in spec.obstacles if any(obstacle_gap_m(p, o) < 0 for p in pts)]
    return wall


def axes(o: BoxObstacle) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along a wall's length and across it."""
    c, s = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
    x, y = np.array([c, s]), np.array([-s, c])
    return (x, y) if o.half_size[0] > o.half_size[1] else (y, x)


def param_range(family: str, params: dict, key: str) -> tuple[float, float]:
    v = {**G.family_params(family), **params}[key]
    return (v[0], v[1]) if isinstance(v, tuple | list) else (v, v)


# --------------------------------------------------------------------------- building


def test_hard_families_are_registered_apart_from_the_core_ones():
    assert set(G.HARD_FAMILIES) == {"long_wall", "dead_end", "cul_de_sac"}
    assert set(envsim.FAMILIES).isdisjoint(G.HARD_FAMILIES)
    assert envsim.ALL_FAMILIES == {**envsim.FAMILIES, **envsim.HARD_FAMILIES}
    for fam in G.HARD_FAMILIES:  # by name, as a mix entry with ranges, as --scenario
        mix = build_source(fam, n_robots=[1, 2])
        assert isinstance(mix, envsim.SceneMix) and mix.max_robots == 2
        assert mix.sample(np.random.default_rng(0)).name == fam
    with pytest.raises(envsim.ScenarioError, match="unknown option"):
        build_source("dead_end", door_m=1.0)
    with pytest.raises(envsim.ScenarioError, match="lo <= hi"):
        build_source("long_wall", gap_m=[2.0, 1.0])


@pytest.mark.parametrize("family,params", CASES)
def test_every_family_draws_its_parameters_in_range(family, params):
    side_lo, side_hi = param_range(family, params, "arena_side_m")
    n_lo, n_hi = param_range(family, params, "n_robots")
    counts = set()
    for spec, starts, goals in scenes(family, params):
        assert spec.name == family
        assert side_lo - 1e-9 <= spec.arena_side_m <= side_hi + 1e-9
        assert n_lo <= spec.n_robots <= n_hi
        counts.add(spec.n_robots)
        walls = spec.obstacles
        assert all(isinstance(o, BoxObstacle) and min(o.half_size) == G.WALL_T / 2
                   for o in walls)
        if family == "long_wall":
            (wall,) = walls
            gap = spec.arena_side_m - 2 * max(wall.half_size)
            lo, hi = param_range(family, params, "gap_m")
            assert lo - 1e-6 <= gap <= hi + 1e-6
        elif family == "dead_end":
            u = {**G.family_params(family), **params}["u_fraction"]
            assert len(walls) in ((3,) if u == 1.0 else (2,) if u == 0.0 else (2, 3))
            back = back_wall(spec, starts, goals)
            width = 2 * max(back.half_size) - 2 * G.WALL_T
            lo, hi = param_range(family, params, "width_m")
            assert lo - 1e-6 <= width <= hi + 1e-6
            lo, hi = param_range(family, params, "depth_m")
            assert all(lo - 1e-6 <= 2 * max(o.half_size) <= hi + 1e-6
                       for o in walls if o is not back)
        else:  # cul_de_sac: the narrowest gap between two of its walls is the side opening
            assert len(walls) in (3, 4)
            gaps = [shape_gap(a, b)[0] for i, a in enumerate(walls) for b in walls[:i]]
            w_lo, _ = param_range(family, params, "width_m")
            lo, hi = param_range(family, params, "opening_m")
            if hi < w_lo:  # else the opening and the corridor's width may be alike
                assert lo - 1e-6 <= min(g for g in gaps if g > 0.05) <= hi + 1e-6
    assert counts == set(range(int(n_lo), int(n_hi) + 1))


@pytest.mark.parametrize("family,params", CASES)
def test_starts_and_goals_clear_the_walls_the_arena_and_each_other(family, params):
    for spec, starts, goals in scenes(family, params):
        half = spec.arena_side_m / 2.0 - R
        assert np.all(np.abs(starts[:, :2]) < half) and np.all(np.abs(goals) < half)
        for o in spec.obstacles:
            for p in (*starts[:, :2], *goals):
                assert obstacle_gap_m(p, o) > R + 0.05, (family, p, o)
        for pts in (starts[:, :2], goals):
            d = [math.dist(a, b) for i, a in enumerate(pts) for b in pts[:i]]
            assert not d or min(d) > 2 * R + 0.3
        # robots start facing their goals (up to the heading jitter)
        want = np.arctan2(*(goals - starts[:, :2]).T[::-1])
        err = np.abs(np.remainder(starts[:, 2] - want + np.pi, 2 * np.pi) - np.pi)
        assert np.all(err < 0.2)


@pytest.mark.parametrize("family,params", CASES)
def test_a_route_leads_round_the_walls_from_every_start_to_its_goal(family, params):
    for spec, starts, goals in scenes(family, params):
        length = route_lengths(spec, starts, goals)
        straight = np.hypot(*(goals - starts[:, :2]).T)
        assert np.all(np.isfinite(length)), (family, spec)
        # the wall is in the way: every robot's route is a detour
        assert np.all(length > straight + 0.3), (length, straight)


def test_the_env_pays_route_progress_and_orca_plans_on_every_hard_family():
    cfg = envsim.EnvConfig(max_steps=3, reward=envsim.RewardConfig(progress_distance="route"))
    for fam in G.HARD_FAMILIES:
        env = envsim.SwarmEnv(fam, cfg, seed=1)
        try:
            env.reset(seed=2)
            k = env.n_robots
            path = env._path_m[:k].copy()
            straight = np.hypot(*(env.goals[:k] - env.poses()[:k, :2]).T)
            assert np.all(np.isfinite(path)) and np.all(path > straight)
            out = env.step(np.zeros((env.n_agents, 2), np.float32))
            assert np.all(np.isfinite(out.reward))
        finally:
            env.close()


# --------------------------------------------------------------------------- the classes


@pytest.mark.parametrize("params", [{}, {"n_robots": 4, "arena_side_m": 10.0},
                                    {"gap_m": (2.0, 2.0), "arena_side_m": (10.0, 10.0)}])
def test_the_long_walls_gap_is_beyond_the_cameras_range_from_every_start(params):
    for spec, starts, goals in scenes("long_wall", params):
        (wall,) = spec.obstacles
        half = spec.arena_side_m / 2.0
        along, across = axes(wall)
        c = np.array(wall.center)
        # the end of the wall that does not meet the arena wall, and the gap beyond it
        ends = [c - max(wall.half_size) * along, c + max(wall.half_size) * along]
        touching, free = sorted(ends, key=lambda e: -np.abs(e).max())
        assert np.abs(touching).max() == pytest.approx(half)  # it meets the arena wall
        step = along if (free - c) @ along > 0 else -along
        length = half - free @ step  # walls are axis-aligned: the arena wall is half away
        gap = BoxObstacle(tuple(free + step * length / 2.0), (length / 2.0, G.WALL_T / 2.0),
                          math.atan2(step[1], step[0]))
        assert spec.arena_side_m - 2 * max(wall.half_size) == pytest.approx(length)
        heading = np.stack([np.cos(starts[:, 2]), np.sin(starts[:, 2])], 1)
        camera = starts[:, :2] + EC.CAMERA_FORWARD_M * heading
        for p in (*starts[:, :2], *camera):
            assert obstacle_gap_m(p, gap) > EC.DEPTH_MAX_RANGE_M
        # starts and goals on opposite sides; the straight line to each goal hits the wall
        side_s = np.sign((starts[:, :2] - c) @ across)
        side_g = np.sign((goals - c) @ across)
        assert len(set(side_s)) == 1 and np.all(side_s == -side_g)
        for a, b in zip(starts[:, :2], goals, strict=True):
            assert crosses_a_wall(spec, a, b)


@pytest.mark.parametrize("u_fraction", [1.0, 0.0])
def test_the_dead_end_opens_away_from_the_goal_with_the_robots_inside(u_fraction):
    for spec, starts, goals in scenes("dead_end", {"u_fraction": u_fraction}):
        back = back_wall(spec, starts, goals)
        along, across = axes(back)
        c = np.array(back.center)
        inward = across * np.sign((starts[0, :2] - c) @ across)  # toward the robots, the mouth
        sides = [o for o in spec.obstacles if o is not back]
        assert len(sides) == (2 if u_fraction == 1.0 else 1)
        depth = 2 * max(sides[0].half_size)
        rm = Route(spec.obstacles, spec.arena_side_m, goals).roadmap
        for p, g in zip(starts[:, :2], goals, strict=True):
            # the straight segment from start to goal crosses a wall (the back wall); the dead
            # end opens on the robots' side, away from the goals
            assert crosses_a_wall(spec, p, g)
            assert (p - c) @ inward > 0 > (g - c) @ inward
            # inside: walls on both sides (a U) or one (an L), none toward the mouth
            hits = [crosses_a_wall(spec, p, p + 2.3 * d) for d in (along, -along)]
            assert sum(hits) == len(sides)
            assert not crosses_a_wall(spec, p, p + depth * inward)
            assert crosses_a_wall(spec, p, p - depth * inward)
            cost, _ = rm.cost_to(g)
            k = rm.waypoint(p, g, cost, -1)
            assert k >= 0  # the goal is out of sight
            if u_fraction == 1.0:  # out of a U the way leads away from the goal first
                assert math.dist(rm.nodes[k], g) > math.dist(p, g)


def test_the_cul_de_sac_is_closed_ahead_and_open_through_its_side():
    for spec, starts, goals in scenes("cul_de_sac", {}):
        rm = Route(spec.obstacles, spec.arena_side_m, goals).roadmap
        for p, g in zip(starts[:, :2], goals, strict=True):
            assert crosses_a_wall(spec, p, g)  # the straight continuation is closed
            # the route does not go back out of the entrance: its first waypoint lies ahead
            cost, _ = rm.cost_to(g)
            k = rm.waypoint(p, g, cost, -1)
            assert k >= 0 and (rm.nodes[k] - p) @ (g - p) > 0


# --------------------------------------------------------------------------- suite and mix


def test_the_hard_suite_has_every_class_with_its_own_seeds():
    st = load_suite("hard")
    assert st.name == "hard" and st.validation_seed != st.test_seed
    by = {s.label: s for s in st.scenes}
    assert {"long_wall2", "dead_end_u", "dead_end_l", "cul_de_sac", "tight6", "door4"} <= set(by)
    assert all(s.episodes == 20 for s in st.scenes)
    assert set(G.HARD_FAMILIES) <= {s.generator for s in st.scenes}
    assert by["tight6"].generator == "circle" and by["tight6"].source.max_arena_side_m <= 7.0
    assert by["door4"].generator == "bottleneck" and by["door4"].source.max_robots == 4
    other = {load_suite(n).validation_seed for n in ("standard", "validation", "circle_sweep")}
    assert st.validation_seed not in other


def test_the_hard_training_mix_draws_every_hard_class():
    mix = build_source("generalist_hard")
    assert isinstance(mix, envsim.SceneMix) and mix.max_robots == 50  # the crowd circles
    labels = {e.label for e in mix.entries}
    assert {"long_wall", "dead_end", "cul_de_sac", "tight_circle", "tight_random",
            "crowd_circle"} <= labels
    rng = np.random.default_rng(0)
    names = {mix.sample(rng).name for _ in range(400)}
    assert set(G.HARD_FAMILIES) <= names


def test_orca_runs_every_scene_of_the_hard_suite():
    res = run_suite("orca", HARD, episodes=2, envs=2, max_steps=60, details=True)
    assert list(res["scenes"]) == [s.label for s in load_suite(HARD).scenes]
    for label, r in res["scenes"].items():
        assert r["episodes"] == 2
        assert r["robot_episodes"] == sum(len(e["outcomes"]) for e in r["per_episode"])
        assert r["collision_rate"] == 0.0, label  # privileged ORCA keeps clear of the walls
