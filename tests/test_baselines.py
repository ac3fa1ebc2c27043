"""evaluation.orca: the privileged ORCA baseline avoids static obstacles, on both backends.

The scenes are built here as ``ScenarioSpec`` objects: a two-robot swap past a cylinder or a
box, random layouts with random obstacles, a bottleneck (a wall with a door) and a corridor.
Run this file as a script to measure the success and collision rates per scene::

    .venv/bin/python tests/test_baselines.py --episodes 20 [--backend numpy]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envsim  # noqa: E402
from envsim import BoxObstacle, CylinderObstacle, NoiseSpec, RobotSpec, ScenarioSpec  # noqa: E402
from evaluation import orca  # noqa: E402
from evaluation.baselines import CONTROLLERS, OrcaController  # noqa: E402
from evaluation.evaluate import evaluate  # noqa: E402

# A tiny camera: ORCA never looks at depth, and rendering is most of an env step.
FAST = envsim.EnvConfig(camera=envsim.CameraConfig(width=8, height=8, history=1))
NOISE = NoiseSpec(start_xy_m=0.3, start_heading_rad=0.2, goal_xy_m=0.3)
HAS_RVO2 = orca.pyrvo is not None
BACKENDS = ["numpy", pytest.param("rvo2", marks=pytest.mark.skipif(
    not HAS_RVO2, reason="pyrvo is not installed"))]


def _robots(*pairs) -> tuple[RobotSpec, ...]:
    out = []
    for (sx, sy), (gx, gy) in pairs:
        out.append(RobotSpec((sx, sy, math.atan2(gy - sy, gx - sx)), (gx, gy)))
    return tuple(out)


def swap(obstacle, name: str = "swap") -> ScenarioSpec:
    """Two robots swap places past ``obstacle`` at the centre, exactly on their line."""
    return ScenarioSpec(name, _robots(((-3.0, 0.0), (3.0, 0.0)), ((3.0, 0.0), (-3.0, 0.0))),
                        obstacles=(obstacle,), noise=NOISE)


def swap_cylinder() -> ScenarioSpec:
    return swap(CylinderObstacle((0.0, 0.0), 0.6), "swap_cylinder")


def swap_box() -> ScenarioSpec:
    return swap(BoxObstacle((0.0, 0.0), (0.5, 0.8), 0.3), "swap_box")


def bottleneck(door_m: float = 1.2, side: float = 10.0) -> ScenarioSpec:
    """A wall across the arena at y=0 made of two boxes, a ``door_m`` door in the middle;
    three robots on each side cross to the other."""
    half = side / 2.0
    hx = (half - door_m / 2.0) / 2.0
    walls = (BoxObstacle((-half + hx, 0.0), (hx, 0.1)), BoxObstacle((half - hx, 0.0), (hx, 0.1)))
    xs = (-2.5, 0.0, 2.5)
    pairs = [((x, -3.0), (-x, 3.0)) for x in xs] + [((x, 3.0), (-x, -3.0)) for x in xs]
    return ScenarioSpec(f"bottleneck_{door_m:g}m", _robots(*pairs), side, walls, NOISE)


def corridor(width_m: float = 2.0) -> ScenarioSpec:
    """Two 6 m box walls ``width_m`` apart along x; three robots enter from each end."""
    y = width_m / 2.0 + 0.1
    walls = (BoxObstacle((0.0, y), (3.0, 0.1)), BoxObstacle((0.0, -y), (3.0, 0.1)))
    ys = (-1.5, 0.0, 1.5)
    pairs = [((-4.3, s), (4.3, -s)) for s in ys] + [((4.3, s), (-4.3, -s)) for s in ys]
    return ScenarioSpec("corridor", _robots(*pairs), obstacles=walls, noise=NOISE)


def random_obstacles(seed: int, n_obstacles: int, side: float = 10.0) -> tuple:
    """``n_obstacles`` cylinders and boxes with random sizes, poses and yaws, at least 1.6 m
    apart (centre to centre, so the random robot layout still finds room)."""
    rng = np.random.default_rng(seed)
    out: list = []
    centres: list[np.ndarray] = []
    while len(out) < n_obstacles:
        c = rng.uniform(-side / 2 + 1.5, side / 2 - 1.5, 2)
        if any(np.hypot(*(c - q)) < 1.6 for q in centres):
            continue
        centres.append(c)
        if rng.random() < 0.5:
            out.append(CylinderObstacle(tuple(c), float(rng.uniform(0.2, 0.6))))
        else:
            out.append(BoxObstacle(tuple(c), tuple(rng.uniform(0.15, 0.7, 2)),
                                   float(rng.uniform(-math.pi, math.pi))))
    return tuple(out)


def random_layout(seed: int) -> ScenarioSpec:
    """6-10 robots with fresh random starts and goals every episode, 3-6 random obstacles."""
    rng = np.random.default_rng(1000 + seed)
    n_robots, n_obs = int(rng.integers(6, 11)), int(rng.integers(3, 7))
    return envsim.random_scene(n_robots, obstacles=random_obstacles(seed, n_obs))


def run(spec: ScenarioSpec | str, episodes: int, backend: str = "numpy", seed: int = 0,
        **kw) -> dict:
    ctl = OrcaController(backend=backend, **kw)
    return evaluate(ctl, spec, episodes, seed=seed, env_config=FAST)


# --------------------------------------------------------------------------- geometry


def test_polygons_are_counter_clockwise_and_contain_the_obstacle():
    for o in (CylinderObstacle((1.0, -2.0), 0.5), BoxObstacle((0.5, 0.5), (0.3, 1.0), 0.7)):
        poly = orca.obstacle_polygon(o, 0.05)
        x, y = poly[:, 0], poly[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # CCW: positive area
        # Every vertex lies at least the inflation outside the obstacle.
        dist, _ = orca.closest_points(o, poly)
        assert dist.min() >= 0.05 - 1e-9


def test_closest_points_box_and_cylinder():
    box = BoxObstacle((0.0, 0.0), (1.0, 0.5), math.pi / 2)  # long side along y after yaw
    d, n = orca.closest_points(box, np.array([[2.0, 0.0], [0.0, 3.0], [0.1, 0.0]]))
    np.testing.assert_allclose(d, [1.5, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(n[:2], [[1.0, 0.0], [0.0, 1.0]], atol=1e-9)
    assert np.isclose(np.linalg.norm(n[2]), 1.0)  # inside: a unit normal out of a face
    cyl = CylinderObstacle((1.0, 1.0), 0.5)
    d, n = orca.closest_points(cyl, np.array([[1.0, 3.0]]))
    np.testing.assert_allclose(d, [1.5])
    np.testing.assert_allclose(n, [[0.0, 1.0]], atol=1e-12)


def test_roadmap_leads_through_the_door():
    spec = bottleneck(1.2)
    rm = orca.Roadmap(spec.obstacles, spec.arena_side_m, 0.41, 0.29)
    start, goal = np.array([-2.5, -3.0]), np.array([2.5, 3.0])
    assert not rm.visible(start[None], goal[None])[0]  # the wall hides the goal
    cost, _ = rm.cost_to(goal)
    k = rm.waypoint(start, goal, cost, -1)
    assert k >= 0 and abs(rm.nodes[k, 0]) < 0.6 and rm.nodes[k, 1] < 0  # this side's door post
    # The path is hardly longer than the straight line, and exists only through the door.
    assert np.hypot(*(rm.nodes[k] - start)) + cost[k] < np.hypot(*(goal - start)) + 0.5


# --------------------------------------------------------------------------- behaviour


def test_backend_choice():
    assert OrcaController(backend="numpy").backend == "numpy"
    assert OrcaController().backend == ("rvo2" if HAS_RVO2 else "numpy")
    assert CONTROLLERS["orca"] is OrcaController
    with pytest.raises(ValueError, match="allowed"):
        OrcaController(backend="nope")


@pytest.mark.parametrize("backend", BACKENDS)
def test_swap_past_a_cylinder_reaches_both_goals(backend):
    r = run(swap_cylinder(), 4, backend)
    assert r["counts"] == {"success": 8, "collision": 0, "timeout": 0}
    assert r["all_success_rate"] == 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_swap_past_a_box_reaches_both_goals(backend):
    r = run(swap_box(), 3, backend)
    assert r["counts"] == {"success": 6, "collision": 0, "timeout": 0}


@pytest.mark.parametrize("backend", BACKENDS)
def test_waypoints_lead_round_a_pillar_on_the_line(backend):
    # Why the waypoints exist: one robot, a pillar exactly on its line to the goal. Straight
    # at the goal, RVO2 stops in front of it for good and the numpy ORCA creeps round it;
    # with the waypoints both drive round it at once.
    spec = ScenarioSpec("pillar", _robots(((-3.0, 0.0), (3.0, 0.0))),
                        obstacles=(CylinderObstacle((0.0, 0.0), 0.6),))
    plain = run(spec, 1, backend, waypoints=False)
    assert plain["success_rate"] == 0.0 or plain["extra_time_s"] > 5.0
    r = run(spec, 1, backend)
    assert r["success_rate"] == 1.0 and r["extra_time_s"] < 3.0


def test_without_pyrvo_the_numpy_orca_is_used(monkeypatch):
    monkeypatch.setattr(orca, "pyrvo", None)
    assert OrcaController().backend == "numpy"
    with pytest.raises(ValueError, match="pyrvo"):
        OrcaController(backend="rvo2")
    r = run(swap_box(), 2, "auto")
    assert r["counts"] == {"success": 4, "collision": 0, "timeout": 0}


@pytest.mark.skipif(not HAS_RVO2, reason="pyrvo is not installed")
def test_numpy_orca_matches_rvo2_without_obstacles():
    # The numpy linear programs are a port of RVO2's: with no obstacles both give the same
    # commands (to float32 precision, RVO2's).
    env = envsim.SwarmEnv(envsim.circle(8), FAST, seed=0)
    try:
        env.reset(seed=1)
        a, b = OrcaController(backend="rvo2"), OrcaController(backend="numpy")
        a.reset(env)
        b.reset(env)
        for _ in range(40):
            x, y = a.act(env), b.act(env)
            np.testing.assert_allclose(x, y, atol=1e-3)
            env.step(x)
    finally:
        env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_corridor_never_touches_the_walls(backend):
    r = run(corridor(), 2, backend)
    assert r["collision_rate"] == 0.0
    assert r["success_rate"] >= 11 / 12


@pytest.mark.parametrize("backend", BACKENDS)
def test_bottleneck_everyone_crosses_the_door(backend):
    # Six robots through a 1.2 m door from both sides: without one-way gate traffic ORCA
    # gridlocks in the door now and then (the waiting robots block its exits).
    r = run(bottleneck(1.2), 3, backend)
    assert r["counts"] == {"success": 18, "collision": 0, "timeout": 0}


def test_gates_are_the_narrow_gaps():
    rm = orca.Roadmap(bottleneck(1.2).obstacles, 10.0, 0.41, 0.29)
    assert len(rm.gates) == 1  # the door; the wall boxes touch the arena walls
    qa, qb = rm.gates[0]
    assert np.isclose(np.hypot(*(qb - qa)), 1.2)  # across the door, on a face of the wall
    assert np.isclose(qa[1], qb[1]) and abs(qa[1]) <= 0.1 and np.isclose(qa[0] + qb[0], 0.0)
    assert orca.Roadmap(corridor(2.0).obstacles, 10.0, 0.41, 0.29).gates == []  # wide


@pytest.mark.parametrize("backend", BACKENDS)
def test_random_obstacle_layout(backend):
    r = run(random_layout(1), 3, backend)  # 10 robots, 5 obstacles
    assert r["collision_rate"] == 0.0
    assert r["success_rate"] >= 0.95


def test_scene_and_robot_count_may_change_between_episodes():
    # One controller across envs with different scenes and robot counts, as when env.spec
    # changes between episodes: nothing about a scene is cached past its reset.
    ctl = OrcaController(backend="auto")
    for spec in (swap_cylinder(), corridor(), swap_box()):
        env = envsim.SwarmEnv(spec, FAST, seed=1)
        try:
            env.reset(seed=3)
            ctl.reset(env)
            for _ in range(60):
                a = ctl.act(env)
                assert a.shape == (env.n_agents, 2) and np.isfinite(a).all()
                out = env.step(a)
                assert not out.collided.any()
                if env.done:
                    break
        finally:
            env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_scene_mix_with_a_new_scene_every_episode(backend):
    # envsim's generalist mix: each episode draws a scene (doors, corridors, pillars, random
    # obstacles, ...) and places only some of the env's robots; the controller follows.
    r = run("generalist", 6, backend)
    assert r["collision_rate"] == 0.0
    assert r["success_rate"] >= 0.95


def test_deterministic():
    a = run(swap_box(), 2, "auto", seed=5)
    b = run(swap_box(), 2, "auto", seed=5)
    assert a["per_episode"] == b["per_episode"]


# --------------------------------------------------------------------------- measuring


def _measure(argv: list[str]) -> None:
    import argparse
    import time

    p = argparse.ArgumentParser(description="ORCA success / collision rates per obstacle scene")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--backend", default="auto", choices=orca.BACKENDS)
    p.add_argument("--scenes", default="swap_cylinder,swap_box,random,bottleneck,corridor")
    args = p.parse_args(argv)
    scenes = {
        "swap_cylinder": [swap_cylinder()], "swap_box": [swap_box()],
        "random": [random_layout(s) for s in range(5)],
        "bottleneck": [bottleneck(w) for w in (1.2, 1.6, 2.0)],
        "corridor": [corridor(2.0)],
    }
    for name in args.scenes.split(","):
        for spec in scenes[name]:
            t0 = time.perf_counter()
            r = run(spec, args.episodes, args.backend)
            c = r["counts"]
            print(f"{spec.name:18s} n={r['n_robots']:2d} obst={len(spec.obstacles)} "
                  f"episodes={r['episodes']} success={r['success_rate']:.3f} "
                  f"collision={r['collision_rate']:.3f} timeout={r['timeout_rate']:.3f} "
                  f"{c} extra_time_s={r['extra_time_s'] or 0:.2f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    _measure(sys.argv[1:])


def test_orca_fov_knows_only_the_robots_in_its_cameras_view():
    from evaluation.baselines import CONTROLLERS, OrcaFovController

    env = envsim.SwarmEnv("square", seed=0)
    env.reset(seed=0)
    # robot 0 at the origin facing +x; 1 ahead at 2 m, 2 behind, 3 ahead but 6 m away
    env._pose[:4] = [[0, 0, 0], [2, 0, 0], [-2, 0, 0], [4.9, 3.0, 0]]
    ctl = CONTROLLERS["orca_fov"]()
    sees = ctl.sees(env)
    assert sees[0].tolist() == [True, True, False, False]
    # a body half inside the view's edge counts: 30° + its angular half-width
    env._pose[1] = [1.0, np.tan(np.radians(38.0)), 0]
    assert ctl.sees(env)[0, 1]
    with pytest.raises(ValueError, match="numpy backend only"):
        OrcaFovController(backend="rvo2")
    r = evaluate("orca_fov", "swap", episodes=1, max_steps=50)
    assert r["episodes"] == 1 and r["policy"] == "orca_fov"
