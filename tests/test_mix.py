"""Scene mixes and families: weights and ranges honoured, obstacles never on starts or goals,
TOML errors, and envs whose robot count changes per episode."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

import envsim
from envsim import constants as EC
from envsim import generators as G
from envsim.mix import MixEntry, SceneMix, build_source, load_mix
from envsim.scenario import BoxObstacle, CylinderObstacle


def circle_mix(lo: int, hi: int) -> SceneMix:
    return SceneMix("c", (MixEntry("circle", 1.0, "circle",
                                   {"n_robots": (lo, hi), "radius_m": 3.0}),))


def surface_distance(p: np.ndarray, o) -> float:
    """Distance from point ``p`` to the surface of obstacle ``o`` (negative inside)."""
    d = np.asarray(p, float) - np.asarray(o.center)
    if isinstance(o, CylinderObstacle):
        return float(np.hypot(*d) - o.radius_m)
    c, s = math.cos(-o.yaw_rad), math.sin(-o.yaw_rad)
    local = np.abs([c * d[0] - s * d[1], s * d[0] + c * d[1]]) - np.asarray(o.half_size)
    outside = np.hypot(*np.maximum(local, 0.0))
    return float(outside if outside > 0 else local.max())


def test_weights_are_honoured():
    mix = SceneMix("m", (MixEntry("a", 3.0, "swap"), MixEntry("b", 1.0, "crossing")))
    rng = np.random.default_rng(0)
    names = Counter(mix.sample(rng).name for _ in range(2000))
    assert set(names) == {"swap", "crossing"}
    assert abs(names["swap"] / 2000 - 0.75) < 0.04


def test_ranges_are_honoured_and_every_value_is_drawn():
    rng = np.random.default_rng(1)
    counts, sides = Counter(), []
    entry = MixEntry("r", 1.0, "random", {"n_robots": (2, 5), "arena_side_m": (8.0, 12.0)})
    for _ in range(300):
        spec = entry.draw(rng)
        counts[spec.n_robots] += 1
        sides.append(spec.arena_side_m)
    assert set(counts) == {2, 3, 4, 5}
    assert 8.0 <= min(sides) and max(sides) <= 12.0 and max(sides) - min(sides) > 3.0
    radii = set()
    for _ in range(50):
        spec = G.circle(rng, n_robots=(3, 3), radius_m=(2.0, 3.0))
        starts = np.array([r.start[:2] for r in spec.robots])
        r = np.hypot(*starts.T)
        assert np.allclose(r, r[0]) and 2.0 - 1e-9 <= r[0] <= 3.0 + 1e-9
        radii.add(round(float(r[0]), 3))
    assert len(radii) > 10


@pytest.mark.parametrize("family,params", [
    ("random", {"n_robots": (2, 8), "n_obstacles": (2, 6), "obstacle_size_m": (0.2, 0.8)}),
    ("swap", {}), ("bottleneck", {}), ("corridor", {}), ("crossing", {}),
])
def test_obstacles_never_on_starts_or_goals(family, params):
    rng = np.random.default_rng(2)
    n_obstacles = 0
    for _ in range(100):
        spec = G.FAMILIES[family](rng, **params)
        starts, goals = spec.sample(rng)
        n_obstacles += len(spec.obstacles)
        half = spec.arena_side_m / 2.0 - EC.ROBOT_RADIUS_M
        assert np.all(np.abs(starts[:, :2]) <= half) and np.all(np.abs(goals) <= half)
        for o in spec.obstacles:
            for p in (*starts[:, :2], *goals):
                assert surface_distance(p, o) > EC.ROBOT_RADIUS_M, (family, p, o)
        gaps = [math.dist(a, b) for i, a in enumerate(starts[:, :2]) for b in starts[:i, :2]]
        assert not gaps or min(gaps) > 2 * EC.ROBOT_RADIUS_M
    if family != "crossing":
        assert n_obstacles > 0


def test_bottleneck_has_a_door_between_its_two_walls():
    spec = G.bottleneck(np.random.default_rng(3), door_m=(1.5, 1.5))
    a, b = spec.obstacles
    assert isinstance(a, BoxObstacle) and isinstance(b, BoxObstacle)
    # the two walls lie on one line and leave exactly the door between their ends
    ca, cb = np.array(a.center), np.array(b.center)
    gap = np.linalg.norm(ca - cb) - a.half_size[1] - b.half_size[1]
    assert gap == pytest.approx(1.5)


def test_mix_toml_round_and_errors(tmp_path):
    (tmp_path / "one.toml").write_text(envsim.dump_scenario(envsim.square()))
    good = tmp_path / "mix.toml"
    good.write_text('name = "m"\n[[scene]]\nweight = 2\ngenerator = "circle"\n'
                    'n_robots = [2, 6]\n[[scene]]\nfile = "one.toml"\n')
    mix = build_source(str(good))
    assert isinstance(mix, SceneMix) and mix.max_robots == 6
    assert [e.label for e in mix.entries] == ["circle", "square"]
    np.testing.assert_allclose(mix.probabilities, [2 / 3, 1 / 3])
    bad = {
        'generator = "spiral"': "generator = 'spiral'",
        'generator = "circle"\nn_robots = [6, 2]': "n_robots",
        'generator = "circle"\nspeed = 3': "unknown option",
        'generator = "circle"\nweight = 0': "weight",
        'generator = "random"\nn_robots = [60, 64]\narena_side_m = 4.0': "needs .* m\\^2",
        'file = "missing.toml"': "does not exist",
    }
    for body, needle in bad.items():
        p = tmp_path / "bad.toml"
        p.write_text(f"[[scene]]\n{body}\n")
        with pytest.raises(envsim.ScenarioError, match=needle):
            load_mix(p)
    with pytest.raises(envsim.ScenarioError, match="do not apply to a mix"):
        build_source(str(good), jitter=True)
    with pytest.raises(envsim.ScenarioError, match="generalist"):
        build_source("no-such-scene")


def test_builtin_mix_loads():
    assert {"generalist", "starter", "curriculum"} <= set(envsim.builtin_mixes())
    mix = build_source("generalist")
    assert mix.max_robots == 20
    names = {mix.sample(np.random.default_rng(s)).name for s in range(200)}
    assert names == {"square", "circle", "random", "swap", "bottleneck", "corridor", "crossing"}


def test_env_robot_count_changes_per_episode_and_rebuilds_only_for_new_walls():
    env = envsim.SwarmEnv(circle_mix(2, 5), seed=0, max_steps=5)
    assert env.n_agents == 5 and len(env.agents) == 5
    seen = set()
    for ep in range(12):
        obs = env.reset(seed=ep)
        k = env.n_robots
        seen.add(k)
        assert env.alive.tolist() == [True] * k + [False] * (5 - k)
        assert obs.depth_mm.shape == (5, 10, 64, 80)
        # parked robots stay far outside the arena
        assert np.all(np.abs(env.data.qpos[env._qadr[k:, 0]]) > env.spec.arena_side_m)
        while not env.done:
            out = env.step(np.tile([0.5, 0.0], (5, 1)))
            assert not out.active[k:].any()
    assert seen == {2, 3, 4, 5}
    assert env.rebuilds == 0  # same arena, no obstacles: poses change, the model does not
    env.close()
    mixed = envsim.SwarmEnv("swap", seed=0, max_steps=2)
    for ep in range(3):
        mixed.reset(seed=ep)
    assert mixed.rebuilds >= 2  # a new obstacle every episode
    mixed.close()


def test_same_seed_same_scene_sequence():
    a = envsim.SwarmEnv("generalist", seed=4, max_steps=3)
    b = envsim.SwarmEnv("generalist", seed=4, max_steps=3)
    for _ in range(4):
        oa, ob = a.reset(), b.reset()
        assert a.spec == b.spec
        np.testing.assert_array_equal(oa.depth_mm, ob.depth_mm)
    a.close()
    b.close()


def test_pettingzoo_view_lists_only_the_robots_of_the_episode():
    env = envsim.make_env(circle_mix(2, 4), seed=0, max_steps=4)
    for ep in range(6):
        obs, _ = env.reset(seed=ep)
        assert len(env.agents) == env.swarm.n_robots == len(obs)
        for a in env.agents:
            assert env.observation_space(a).contains(obs[a])
    env.close()
