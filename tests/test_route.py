"""``goal_input = "waypoint"``: the goal observation follows the shortest path round the static
walls and obstacles (what a global planner on a map gives a local policy), and the progress
reward follows that path; success is still the goal."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import envsim
from envsim.route import Route
from learner import config as C

# A wall along x = 0 from the bottom of a 10 m arena up to y = 0.5, open above (the "door"):
# robot 0 has the wall between it and its goal; robot 1 sees its goal across the open part.
WALL = envsim.BoxObstacle((0.0, -2.25), (0.05, 2.75))
SPEC = envsim.ScenarioSpec(
    "wall", (envsim.RobotSpec((-1.0, -2.0, math.pi / 2), (1.0, -2.0)),
             envsim.RobotSpec((-1.0, 3.0, 0.0), (1.0, 3.0))),
    arena_side_m=10.0, obstacles=(WALL,))


def make(goal_input: str) -> envsim.SwarmEnv:
    cfg = envsim.EnvConfig(max_steps=20, collision_ends="agent", goal_input=goal_input)
    return envsim.SwarmEnv(SPEC, cfg, seed=0)


def test_route_goes_round_the_wall_and_straight_where_the_goal_is_in_sight():
    route = Route(SPEC.obstacles, SPEC.arena_side_m, np.array([[1.0, -2.0], [1.0, 3.0]]))
    xy = np.array([[-1.0, -2.0], [-1.0, 3.0]])
    target, length = route.plan(xy, np.array([True, True]))
    # robot 0 aims at a corner above the wall's end, beside the wall
    assert target[0, 1] > 0.5 and abs(target[0, 0]) < 0.6
    straight = 2.0
    # round the wall's end past its two corners, grown by the robot radius and margins
    grow = envsim.constants.ROBOT_RADIUS_M + 0.08 + 0.15  # the corners' clearance
    cx, cy = 0.05 + grow, 0.5 + grow  # the grown corners at (+-cx, cy)
    round_the_end = 2 * math.hypot(1.0 - cx, cy + 2.0) + 2 * cx
    assert length[0] == pytest.approx(round_the_end, abs=0.05)
    # robot 1 sees its goal: the goal itself, at the straight distance
    np.testing.assert_allclose(target[1], [1.0, 3.0])
    assert length[1] == pytest.approx(straight)
    # a robot not asked about keeps its goal
    t2, l2 = route.plan(xy, np.array([False, True]))
    np.testing.assert_allclose(t2[0], [1.0, -2.0])
    assert l2[0] == pytest.approx(straight)


def test_waypoint_observation_and_progress_follow_the_path():
    plain, routed = make("goal"), make("waypoint")
    try:
        o_plain, o_routed = plain.reset(seed=1), routed.reset(seed=1)
        np.testing.assert_array_equal(plain.poses(), routed.poses())
        # the blocked robot is sent up the wall, the other one straight at its goal
        tg = routed.targets()
        assert tg[0, 1] > 0.5
        np.testing.assert_allclose(tg[1], routed.goals[1])
        np.testing.assert_allclose(plain.targets(), plain.goals)
        pose = routed.poses()
        d = tg[0] - pose[0, :2]
        want = [math.hypot(*d), math.remainder(math.atan2(d[1], d[0]) - pose[0, 2], 2 * math.pi)]
        np.testing.assert_allclose(o_routed.goal[0], want, atol=1e-5)
        np.testing.assert_allclose(o_routed.goal[1], o_plain.goal[1], atol=1e-6)
        assert abs(o_routed.goal[0, 1]) < 0.6 < abs(o_plain.goal[0, 1])  # ahead vs to the side
        # robot 0 drives north along the wall (away from its goal's straight line): the
        # straight-line progress is negative, the path's is positive
        act = np.array([[0.5, 0.0], [0.0, 0.0]], np.float32)
        p_plain, p_routed = plain.step(act), routed.step(act)
        assert p_plain.terms["goal"][0] < 0 < p_routed.terms["goal"][0]
        # the robot that stood still made no progress either way
        assert p_plain.terms["goal"][1] == pytest.approx(0.0, abs=1e-9)
        assert p_routed.terms["goal"][1] == pytest.approx(0.0, abs=1e-9)
        # the rendered world is the same: only the goal input and the progress differ
        np.testing.assert_array_equal(p_plain.obs.depth_mm, p_routed.obs.depth_mm)
    finally:
        plain.close()
        routed.close()


def make_progress(progress: str, goal_input: str = "goal") -> envsim.SwarmEnv:
    cfg = envsim.EnvConfig(max_steps=20, collision_ends="agent", goal_input=goal_input,
                           reward=envsim.RewardConfig(progress_distance=progress))
    return envsim.SwarmEnv(SPEC, cfg, seed=0)


def test_route_progress_pays_the_path_with_the_goal_observation_unchanged():
    """``reward.progress_distance = "route"``: the geodesic reward of Habitat's PointNav on the
    goal input of the paper; "auto" follows the goal input."""
    act = np.array([[0.5, 0.0], [0.5, 0.0]], np.float32)
    envs = {p: make_progress(p) for p in ("straight", "route", "auto")}
    wp = make_progress("auto", "waypoint")
    route = Route(SPEC.obstacles, SPEC.arena_side_m, np.array([[1.0, -2.0], [1.0, 3.0]]))
    try:
        obs = {p: e.reset(seed=1) for p, e in envs.items()}
        o_wp = wp.reset(seed=1)
        for p in ("route", "auto"):  # the observation is the goal's, as without the route
            np.testing.assert_array_equal(obs[p].goal, obs["straight"].goal)
            np.testing.assert_allclose(envs[p].targets(), envs[p].goals)
        xy0 = envs["route"].poses()[:, :2]
        _, before = route.plan(xy0, np.array([True, True]))
        out = {p: e.step(act) for p, e in envs.items()}
        out_wp = wp.step(act)
        xy1 = envs["route"].poses()[:, :2]
        _, after = route.plan(xy1, np.array([True, True]))
        w = envsim.RewardConfig().progress_weight
        # robot 0 drives north along the wall: the path shortens, the straight line grows
        np.testing.assert_allclose(out["route"].terms["goal"], w * (before - after), atol=1e-5)
        straight = np.hypot(*(envs["route"].goals - xy0).T) - np.hypot(
            *(envs["route"].goals - xy1).T)
        np.testing.assert_allclose(out["straight"].terms["goal"], w * straight, atol=1e-5)
        assert out["straight"].terms["goal"][0] < 0 < out["route"].terms["goal"][0]
        # robot 1 sees its goal: both distances agree
        assert out["route"].terms["goal"][1] == pytest.approx(out["straight"].terms["goal"][1])
        # "auto" is the straight line with the goal input and the path with waypoints
        np.testing.assert_array_equal(out["auto"].terms["goal"], out["straight"].terms["goal"])
        np.testing.assert_allclose(out_wp.terms["goal"], out["route"].terms["goal"], atol=1e-6)
        assert abs(o_wp.goal[0, 1]) < 0.6 < abs(obs["route"].goal[0, 1])
    finally:
        for e in (*envs.values(), wp):
            e.close()


def test_switching_the_progress_distance_mid_episode_measures_from_the_switch():
    """A curriculum stage may switch ``progress_distance``; the next step's progress is the
    new distance's change over that step, not the jump between the two distances."""
    env = make_progress("straight")
    route = Route(SPEC.obstacles, SPEC.arena_side_m, np.array([[1.0, -2.0], [1.0, 3.0]]))
    act = np.array([[0.5, 0.0], [0.5, 0.0]], np.float32)
    try:
        env.reset(seed=1)
        env.step(act)
        env.set_reward(envsim.RewardConfig(progress_distance="route"))
        _, before = route.plan(env.poses()[:, :2], np.array([True, True]))
        out = env.step(act)
        _, after = route.plan(env.poses()[:, :2], np.array([True, True]))
        w = envsim.RewardConfig().progress_weight
        np.testing.assert_allclose(out.terms["goal"], w * (before - after), atol=1e-5)
        assert 0 < out.terms["goal"][0] < w * 0.5 * env.dt + 1e-6
    finally:
        env.close()


def test_progress_distance_is_a_reward_value_with_a_clear_error():
    cfg, _ = C.build_env(C.apply(C.default(), C.parse_assignment(
        'env.reward.progress_distance="route"')).env)
    assert cfg.reward.progress_distance == "route"
    assert C.build_env(C.default().env)[0].reward.progress_distance == "route"
    assert C.build_env(C.paper().env)[0].reward.progress_distance == "auto"  # = straight
    with pytest.raises(C.ConfigError, match="progress_distance='geodesic'; allowed: 'auto', "
                                            "'straight', 'route'"):
        C.build_env(C.apply(C.default(), C.parse_assignment(
            'env.reward.progress_distance="geodesic"')).env)
    with pytest.raises(ValueError, match="must be a finite number"):
        envsim.RewardConfig(progress_weight="route")


def test_goal_input_is_a_config_value_with_a_clear_error():
    cfg, _ = C.build_env(C.apply(C.default(), C.parse_assignment('env.goal_input="waypoint"')).env)
    assert cfg.goal_input == "waypoint"
    assert C.build_env(C.default().env)[0].goal_input == "goal"
    assert C.loads(C.dumps(C.default())).env.goal_input == "goal"
    with pytest.raises(C.ConfigError, match=r"env.goal_input.*allowed: goal \| waypoint"):
        C.apply(C.default(), C.parse_assignment('env.goal_input="map"'))
    with pytest.raises(ValueError, match="goal_input='map'; allowed 'goal' or 'waypoint'"):
        envsim.EnvConfig(goal_input="map")


def test_route_plans_all_robots_as_the_roadmap_plans_each():
    """The vectorised plan makes Roadmap.plan's choice (hysteresis included) for every robot,
    over a walk through a random scene with obstacles."""
    from evaluation.suite import load_suite

    src = next(s.source for s in load_suite("standard").scenes if s.label == "obstacles6")
    rng = np.random.default_rng(3)
    for _ in range(4):  # episodes
        spec = src.sample(rng) if isinstance(src, envsim.SceneMix) else src
        starts, goals = spec.sample(rng)
        route = Route(spec.obstacles, spec.arena_side_m, goals)
        rm, prev = route.roadmap, np.full(len(goals), -1)
        costs = [rm.cost_to(g)[0] for g in goals]
        xy = starts[:, :2].copy()
        for _step in range(15):
            target, length = route.plan(xy, np.ones(len(goals), bool))
            for i in range(len(goals)):
                k, want = rm.plan(xy[i], goals[i], costs[i], int(prev[i]))
                prev[i] = k
                np.testing.assert_allclose(target[i], goals[i] if k < 0 else rm.nodes[k])
                assert length[i] == pytest.approx(want)
            xy += rng.normal(0.0, 0.3, xy.shape)  # wander, through obstacles or not
            xy = np.clip(xy, -spec.arena_side_m / 2 + 0.3, spec.arena_side_m / 2 - 0.3)


def test_evaluation_takes_the_goal_input_from_the_checkpoint_or_the_caller(tmp_path):
    from evaluation.core import EvaluationError, load_policy
    from evaluation.evaluate import evaluate

    pol = load_policy(Path(__file__).resolve().parents[1] / "policies" / "generalist_v6.pt")
    assert pol.train_config.env.goal_input == "goal"  # trained before the option existed
    r = evaluate(pol, SPEC, episodes=1, max_steps=5)
    assert r["settings"]["goal_input"] == "goal"
    r = evaluate(pol, SPEC, episodes=1, max_steps=5, goal_input="waypoint")
    assert r["settings"]["goal_input"] == "waypoint"
    with pytest.raises(EvaluationError, match="--goal-input 'map' is invalid; allowed: goal"):
        evaluate(pol, SPEC, episodes=1, max_steps=5, goal_input="map")
