"""Scenario generators, TOML round trips and the errors that name the bad field."""

import math

import numpy as np
import pytest

import envsim
from envsim.constants import ROBOT_RADIUS_M
from envsim.scenario import scenario_from_dict

EXAMPLE = """
name = "corridor"
arena_side_m = 8.0

[noise]
start_xy_m = 0.2
goal_xy_m = 0.1

[[robots]]
start = [-3.0, 0.0, 0.0]
goal = [3.0, 0.0]

[[robots]]
start = [3.0, 0.5, 3.14159]
goal = [-3.0, 0.5]

[[obstacles]]
type = "box"
center = [0.0, 2.0]
half_size = [2.0, 0.3]

[[obstacles]]
type = "cylinder"
center = [0.0, -2.0]
radius_m = 0.4
"""


def test_square_is_the_papers_figure_1():
    s = envsim.square()
    assert s.n_robots == 4 and s.arena_side_m == 10.0
    for r in s.robots:
        start, goal = np.array(r.start[:2]), np.array(r.goal)
        np.testing.assert_allclose(goal, -start)  # the goal is across, at the opposite wall
        assert math.isclose(np.abs(start).max(), 4.0)  # near the midpoint of a side
        heading = math.atan2(*(goal - start)[::-1])
        assert math.isclose(math.cos(heading - r.start[2]), 1.0)  # facing the goal


def test_circle_and_random_generators():
    c = envsim.circle(n_robots=7, radius_m=3.5)
    assert c.n_robots == 7
    for r in c.robots:
        assert math.isclose(math.hypot(*r.start[:2]), 3.5)
        np.testing.assert_allclose(r.goal, -np.array(r.start[:2]), atol=1e-9)
    rs = envsim.random_scene(n_robots=6, min_spacing_m=1.2, min_travel_m=4.0)
    rng = np.random.default_rng(0)
    a, b = rs.sample(rng), rs.sample(rng)
    assert not np.allclose(a[0], b[0])  # a fresh layout each episode
    for starts, goals in (a, b):
        for pts in (starts[:, :2], goals):
            d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
            assert d[~np.eye(6, dtype=bool)].min() >= 1.2
        assert np.hypot(*(starts[:, :2] - goals).T).min() >= 4.0


def test_jitter_moves_starts_and_goals_within_bounds():
    s = envsim.square(jitter=True)
    rng = np.random.default_rng(1)
    base_s = np.array([r.start for r in s.robots])
    starts, goals = s.sample(rng)
    assert not np.allclose(starts, base_s)
    assert np.abs(starts[:, :2] - base_s[:, :2]).max() <= s.noise.start_xy_m
    assert np.abs(starts[:, 2] - base_s[:, 2]).max() <= s.noise.start_heading_rad


def test_toml_round_trip(tmp_path):
    p = tmp_path / "corridor.toml"
    p.write_text(EXAMPLE)
    spec = envsim.load_scenario(p)
    assert spec.n_robots == 2 and len(spec.obstacles) == 2 and spec.noise.start_xy_m == 0.2
    q = tmp_path / "again.toml"
    envsim.dump_scenario(spec, q)
    assert envsim.load_scenario(q) == spec
    for built in (envsim.square(jitter=True), envsim.circle(5), envsim.random_scene(3)):
        envsim.dump_scenario(built, q)
        assert envsim.load_scenario(q) == built
    env = envsim.make_env(str(p), seed=0)  # a TOML scene runs as an env
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"robot_0", "robot_1"}


@pytest.mark.parametrize("patch, message", [
    ({"arena_side_m": 500.0}, "arena_side_m=500.0 is out of range; allowed 2..100"),
    ({"robots": [{"start": [9.0, 0.0, 0.0], "goal": [0.0, 0.0]}]}, r"robots\[0\].start.x=9.0"),
    ({"robots": [{"start": [0.0, 0.0], "goal": [1.0, 0.0]}]}, r"robots\[0\].start=.*3 numbers"),
    ({"robots": [{"start": [0.0, 0.0, 0.0]}]}, r"robots\[0\].goal is required"),
    ({"robots": [{"start": [0, 0, 0], "goal": [1, 1], "speed": 2}]}, r"robots\[0\].speed"),
    ({"noise": {"start_xy_m": -1.0}}, r"noise.start_xy_m=-1.0 is out of range"),
    ({"noise": {"jitter": 1.0}}, "noise.jitter"),
    ({"obstacles": [{"type": "cone", "center": [0, 0]}]}, r"obstacles\[0\].type='cone'"),
    ({"obstacles": [{"type": "cylinder", "center": [0, 0], "radius_m": -1}]}, r"obstacles\[0\]"),
    ({"random": {"min_spacing_m": 1.0}}, "random.n_robots is required"),
    ({"random": {"n_robots": 500}}, "random.n_robots=500"),
    ({"colour": "red"}, "colour"),
    ({"robots": [{"start": [0, 0, 0], "goal": [1, 1]}, {"start": [0.1, 0, 0], "goal": [2, 2]}]},
     r"robots\[1\].start and robots\[0\].start are 0.100 m apart"),
])
def test_bad_fields_are_named(patch, message):
    raw = {"name": "t", "robots": [{"start": [0.0, 0.0, 0.0], "goal": [1.0, 1.0]}]}
    raw.update(patch)
    with pytest.raises(envsim.ScenarioError, match=message):
        scenario_from_dict(raw, source="t.toml")


def test_bad_toml_files(tmp_path):
    with pytest.raises(envsim.ScenarioError, match="does not exist"):
        envsim.load_scenario(tmp_path / "missing.toml")
    p = tmp_path / "bad.toml"
    p.write_text("name = [unclosed")
    with pytest.raises(envsim.ScenarioError, match="not valid TOML"):
        envsim.load_scenario(p)
    with pytest.raises(envsim.ScenarioError, match="unknown scenario 'squares'"):
        envsim.make_env("squares")
    with pytest.raises(ValueError, match="max_steps=0"):
        envsim.make_env("square", max_steps=0)
    with pytest.raises(ValueError, match="collision_ends='never'"):
        envsim.make_env("square", collision_ends="never")


def test_starts_and_goals_inside_obstacles_are_rejected_at_load():
    box = envsim.BoxObstacle((0.0, 0.0), (1.0, 0.5), 0.3)
    for start, goal, where in (((0.2, 0.1, 0.0), (3.0, 0.0), r"robots\[0\]\.start"),
                               ((-3.0, 0.0, 0.0), (0.9, 0.2), r"robots\[0\]\.goal"),
                               ((-3.0, 0.0, 0.0), (0.0, 0.62), r"robots\[0\]\.goal")):
        with pytest.raises(envsim.ScenarioError, match=where + r".*obstacles\[0\]"):
            envsim.ScenarioSpec("s", (envsim.RobotSpec(start, goal),), obstacles=(box,))
    cyl = envsim.CylinderObstacle((2.0, 0.0), 0.5)
    with pytest.raises(envsim.ScenarioError, match=r"robots\[0\]\.goal"):
        envsim.ScenarioSpec("s", (envsim.RobotSpec((-3.0, 0.0, 0.0), (2.6, 0.0)),),
                            obstacles=(cyl,))
    ok = envsim.ScenarioSpec("s", (envsim.RobotSpec((-3.0, 0.0, 0.0), (2.8, 0.0)),),
                             obstacles=(cyl,))
    assert ok.n_robots == 1


def test_impossible_random_layout_fails_at_load_naming_the_fields():
    with pytest.raises(envsim.ScenarioError, match=r"needs .* m\^2.*random.n_robots"):
        envsim.ScenarioSpec("r", (), 10.0, random=envsim.RandomLayout(64, 1.5, 1.0))
    ok = envsim.ScenarioSpec("r", (), 10.0, random=envsim.RandomLayout(30, 1.0, 1.0))
    assert len(ok.sample(np.random.default_rng(0))[0]) == 30


def test_non_utf8_scene_and_mix_files_give_a_clear_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_bytes(b"name = \"\xff\xfe\"\n")
    for load in (envsim.load_scenario, envsim.load_mix, envsim.load_curriculum):
        with pytest.raises(envsim.ScenarioError, match="is not valid TOML"):
            load(p)


def test_noise_that_could_push_robots_out_or_together_is_rejected_at_load():
    """The worst case of the per-episode jitter is checked when the scene loads, so no
    episode can draw a start outside the arena, two overlapping starts or a start inside an
    obstacle (issue 10, item 7)."""
    rs = envsim.RobotSpec
    big = envsim.NoiseSpec(start_xy_m=0.5, goal_xy_m=0.5)
    with pytest.raises(envsim.ScenarioError, match=r"noise.start_xy_m.*outside the arena"):
        envsim.ScenarioSpec("n", (rs((4.5, 0.0, 0.0), (-3.0, 0.0)),), 10.0, noise=big)
    with pytest.raises(envsim.ScenarioError, match=r"noise.goal_xy_m.*outside the arena"):
        envsim.ScenarioSpec("n", (rs((0.0, 0.0, 0.0), (4.6, 0.0)),), 10.0,
                            noise=envsim.NoiseSpec(goal_xy_m=0.3))
    with pytest.raises(envsim.ScenarioError, match=r"into each other"):
        envsim.ScenarioSpec("n", (rs((0.0, 0.0, 0.0), (3.0, 0.0)),
                                  rs((0.0, 1.0, 0.0), (3.0, 2.0))), 10.0, noise=big)
    cyl = envsim.CylinderObstacle((2.0, 0.0), 0.5)
    with pytest.raises(envsim.ScenarioError, match=r"noise.goal_xy_m.*obstacles\[0\]"):
        envsim.ScenarioSpec("n", (rs((-3.0, 0.0, 0.0), (2.8, 0.0)),), 10.0, obstacles=(cyl,),
                            noise=envsim.NoiseSpec(goal_xy_m=0.2))
    # the same scenes without (or with small) noise load, and their episodes stay valid
    ok = envsim.ScenarioSpec("n", (rs((0.0, 0.0, 0.0), (3.0, 0.0)),
                                   rs((0.0, 1.0, 0.0), (3.0, 2.0))), 10.0,
                             noise=envsim.NoiseSpec(start_xy_m=0.1))
    for seed in range(20):
        starts = ok.sample(np.random.default_rng(seed))[0]
        assert np.linalg.norm(starts[0, :2] - starts[1, :2]) > 2 * ROBOT_RADIUS_M


def test_obstacles_that_cover_a_random_layouts_floor_are_rejected_at_load():
    wall = envsim.BoxObstacle((0.0, 0.0), (3.5, 3.5), 0.0)  # 49 of the 64 usable m^2
    with pytest.raises(envsim.ScenarioError, match=r"random.n_robots"):
        envsim.ScenarioSpec("r", (), 10.0, obstacles=(wall,),
                            random=envsim.RandomLayout(20, 1.5, 1.0))
