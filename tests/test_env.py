"""The PettingZoo contract, observations, rewards, kinematics and collisions."""

import math

import mujoco
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import envsim
from envsim import constants as C


def test_parallel_api_test():
    parallel_api_test(envsim.make_env("square", max_steps=60), num_cycles=200)


def test_parallel_api_test_per_agent_ending_circle():
    parallel_api_test(envsim.make_env("circle", n_robots=5, collision_ends="agent",
                                      max_steps=60), num_cycles=200)


def test_parallel_seed_test():
    parallel_seed_test(lambda: envsim.make_env("square", jitter=True, max_steps=40), num_cycles=40)


def test_observations_lie_in_their_spaces_and_are_not_constant():
    env = envsim.make_env("random", n_robots=4, collision_ends="agent", seed=0)
    obs, _ = env.reset(seed=3)
    space = env.observation_space("robot_0")
    assert env.observation_space("robot_0") is space  # the same object every call
    seen = []
    rng = np.random.default_rng(0)
    for _ in range(80):
        for a, o in obs.items():
            assert space.contains(o), a
            assert o["depth"].dtype == np.float32 and o["depth"].shape == (10, 64, 80)
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: env.action_space(a).sample() for a in env.agents}
        seen.append(obs[env.agents[0]]["depth"][-1].copy())
        obs, *_ = env.step(acts if env.agents else {})
        _ = rng
    assert np.std(np.stack(seen)) > 0.01


def test_consecutive_observations_do_not_share_memory():
    env = envsim.make_env("square", seed=0)
    o1, _ = env.reset(seed=0)
    o2, *_ = env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
    for a in o2:
        for k in o1[a]:
            assert not np.shares_memory(o1[a][k], o2[a][k]), (a, k)
    before = o1["robot_0"]["depth"].copy()
    env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
    np.testing.assert_array_equal(o1["robot_0"]["depth"], before)


def test_history_is_newest_last_and_fills_with_the_first_frame():
    env = envsim.SwarmEnv("square", seed=0)
    o = env.reset(seed=0)
    assert all(np.array_equal(o.depth_mm[:, k], o.depth_mm[:, -1]) for k in range(10))
    frames = [o.depth_mm[:, -1]]
    for _ in range(12):
        o = env.step(np.tile([1.0, 0.3], (4, 1))).obs
        frames.append(o.depth_mm[:, -1])
    np.testing.assert_array_equal(o.depth_mm, np.stack(frames[-10:], axis=1))


def test_same_seed_same_trajectory():
    def run(seed):
        env = envsim.SwarmEnv("random", n_robots=4, collision_ends="agent", seed=seed)
        rng = np.random.default_rng(1)
        obs = env.reset(seed=seed)
        traj = [env.poses()]
        depth = [obs.depth_mm]
        for _ in range(30):
            if env.done:
                env.reset()
            obs = env.step(rng.uniform([0, -1.5], [1, 1.5], size=(4, 2))).obs
            traj.append(env.poses())
            depth.append(obs.depth_mm)
        return np.stack(traj), np.stack(depth)

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_driving_straight_and_turning():
    env = envsim.SwarmEnv("square", seed=0)
    env.reset(seed=0)
    p0 = env.poses()
    steps = round(1.0 / env.dt)
    for _ in range(steps):  # 1 s at 1 m/s, robots 8 m apart: nobody collides
        env.step(np.tile([1.0, 0.0], (4, 1)))
    moved = np.hypot(*(env.poses()[:, :2] - p0[:, :2]).T)
    np.testing.assert_allclose(moved, 1.0, atol=1e-9)
    env.reset(seed=0)
    h0 = env.poses()[:, 2]
    for _ in range(steps):  # 1 s at pi/2 rad/s in place
        env.step(np.tile([0.0, math.pi / 2], (4, 1)))
    turned = (env.poses()[:, 2] - h0 + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(turned, math.pi / 2, atol=1e-9)
    env.reset(seed=0)  # an arc keeps a constant radius v / w
    for _ in range(5):
        env.step(np.tile([0.5, 0.5], (4, 1)))
    r = 1.0
    p = env.poses()[2]  # robot_2 starts at (-4, 0) heading 0: circle centre (-4, r)
    np.testing.assert_allclose(math.hypot(p[0] + 4, p[1] - r), r, atol=1e-9)


def test_actions_are_clipped_and_bad_actions_rejected():
    env = envsim.SwarmEnv("square", seed=0)
    env.reset(seed=0)
    out = env.step(np.tile([5.0, 10.0], (4, 1)))
    np.testing.assert_allclose(out.obs.velocity, np.tile([1.0, math.pi / 2], (4, 1)), atol=1e-6)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        env.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([[np.nan, 0], [0, 0], [0, 0], [0, 0]]))
    pz = envsim.make_env("square", seed=0)
    pz.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        pz.step({a: np.zeros(3) for a in pz.agents})
    with pytest.raises(ValueError, match="missing"):
        pz.step({"robot_0": np.zeros(2)})


def test_reward_is_the_sum_of_its_terms():
    env = envsim.make_env("circle", n_robots=6, collision_ends="agent", rotation_threshold=0.5,
                          progress_weight=2.5, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    n = 0
    while env.agents and n < 200:
        _, rew, _, _, infos = env.step({a: rng.uniform([0, -1.5], [1, 1.5]).astype(np.float32)
                                        for a in env.agents})
        for a, r in rew.items():
            i = infos[a]
            assert r == pytest.approx(i["reward_goal"] + i["reward_collision"]
                                      + i["reward_rotation"] + i["reward_proximity"],
                                      rel=1e-6, abs=1e-6)
        n += 1


def test_progress_term_is_distance_gained_times_weight():
    env = envsim.SwarmEnv.from_overrides("square", seed=0, progress_weight=2.5)
    env.reset(seed=0)
    d0 = np.hypot(*(env.goals - env.poses()[:, :2]).T)
    out = env.step(np.tile([0.8, 0.3], (4, 1)))
    d1 = np.hypot(*(env.goals - env.poses()[:, :2]).T)
    np.testing.assert_allclose(out.terms["goal"], 2.5 * (d0 - d1), rtol=1e-5)
    np.testing.assert_allclose(out.terms["rotation"], -0.3, rtol=1e-6)  # paper: -1 * |w|


def test_rotation_penalty_threshold():
    env = envsim.SwarmEnv.from_overrides("square", seed=0, rotation_weight=0.1,
                                         rotation_threshold=0.7)
    env.reset(seed=0)
    out = env.step(np.array([[0, 0.5], [0, -0.69], [0, 0.8], [0, -1.2]]))
    np.testing.assert_allclose(out.terms["rotation"], [0, 0, -0.08, -0.12], rtol=1e-6)


def test_proximity_penalty_grows_as_free_space_shrinks():
    env = envsim.SwarmEnv.from_overrides("square", seed=0, collision_ends="agent",
                                         proximity_radius_m=0.4, proximity_weight=0.3)
    contact = 2 * C.ROBOT_RADIUS_M
    env.reset(seed=0)
    # robots 0 and 2 at 0.1 m of free space, 1 and 3 far from everyone
    env._pose[0], env._pose[2] = [0.0, 0.0, 0.0], [contact + 0.1, 0.0, 0.0]
    env._pose[1], env._pose[3] = [3.0, 3.0, 0.0], [-3.0, -3.0, 0.0]
    out = env.step(np.zeros((4, 2)))
    np.testing.assert_allclose(out.terms["proximity"], [-0.3 * 0.75, 0, -0.3 * 0.75, 0],
                               atol=1e-5)
    np.testing.assert_allclose(out.reward, sum(out.terms.values()), atol=1e-6)
    # off by default (the paper's reward), and a robot that left the episode does not count
    env2 = envsim.SwarmEnv.from_overrides("square", seed=0)
    env2.reset(seed=0)
    env2._pose[0], env2._pose[2] = [0.0, 0.0, 0.0], [contact + 0.1, 0.0, 0.0]
    assert not env2.step(np.zeros((4, 2))).terms["proximity"].any()
    env.reset(seed=0)
    env._pose[0], env._pose[2] = [0.0, 0.0, 0.0], [contact - 0.01, 0.0, 0.0]  # collide
    env._pose[1], env._pose[3] = [3.0, 3.0, 0.0], [-3.0, -3.0, 0.0]
    assert env.step(np.zeros((4, 2))).collided[[0, 2]].all()
    env._pose[1] = [contact + 0.05, 0.0, 0.0]  # beside where robot 2 was
    assert env.step(np.zeros((4, 2))).terms["proximity"][1] == 0.0
    for bad, needle in ((dict(proximity_radius_m=3.0), "proximity_radius_m"),
                        (dict(proximity_weight=-1.0), "proximity_weight")):
        with pytest.raises(ValueError, match=needle):
            envsim.RewardConfig(**bad)


def test_static_proximity_counts_walls_and_obstacles_at_their_own_radius():
    # a swap past one cylinder at the centre: robot 0 beside it, robot 1 beside an arena wall
    scene = dict(box_fraction=0.0, offset_m=0.0, obstacle_size_m=0.5)
    env = envsim.SwarmEnv.from_overrides("swap", seed=0, collision_ends="agent",
                                         proximity_radius_m=0.6, proximity_weight=0.5,
                                         proximity_static_radius_m=0.3, **scene)
    env.reset(seed=0)
    (cylinder,) = env.spec.obstacles
    np.testing.assert_allclose(cylinder.center, [0.0, 0.0], atol=1e-9)
    half = env.spec.arena_side_m / 2.0
    env._pose[0] = [-(cylinder.radius_m + C.ROBOT_RADIUS_M + 0.15), 0.0, 0.0]  # 0.15 m free
    env._pose[1] = [0.0, half - C.ROBOT_RADIUS_M - 0.06, 0.0]  # 0.06 m to the wall
    out = env.step(np.zeros((2, 2)))
    np.testing.assert_allclose(out.terms["proximity"], [-0.5 * 0.5, -0.5 * 0.8], atol=1e-5)
    np.testing.assert_allclose(out.reward, sum(out.terms.values()), atol=1e-6)
    # 0.35 m from a wall is beyond the static radius: nothing, though < proximity_radius_m
    env.reset(seed=0)
    env._pose[0] = [0.0, half - 1.0, 0.0]
    env._pose[1] = [0.0, -half + C.ROBOT_RADIUS_M + 0.35, 0.0]
    assert not env.step(np.zeros((2, 2))).terms["proximity"].any()
    # robots only (the default): the wall costs nothing
    env2 = envsim.SwarmEnv.from_overrides("swap", seed=0, collision_ends="agent",
                                          proximity_radius_m=0.6, proximity_weight=0.5, **scene)
    env2.reset(seed=0)
    env2._pose[1] = [0.0, half - C.ROBOT_RADIUS_M - 0.06, 0.0]
    assert env2.step(np.zeros((2, 2))).terms["proximity"][1] == 0.0
    with pytest.raises(ValueError, match="proximity_static_radius_m"):
        envsim.RewardConfig(proximity_static_radius_m=2.5)


def test_time_to_collision_of_discs_at_constant_velocity():
    ttc = envsim.reward.time_to_collision
    r = 0.2
    # head on, 2 m apart centre to centre, 0.5 m/s each: the bodies close 1.6 m at 1 m/s
    xy, vel = np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([[0.5, 0.0], [-0.5, 0.0]])
    np.testing.assert_allclose(ttc(xy, vel, r), [1.6, 1.6])
    # moving apart, side by side in one flow, or standing: never
    assert np.isinf(ttc(xy, -vel, r)).all()
    assert np.isinf(ttc(xy, np.array([[0.5, 0.3], [0.5, 0.3]]), r)).all()
    assert np.isinf(ttc(xy, np.zeros((2, 2)), r)).all()
    # a miss: the paths pass 0.5 m apart, more than the 0.4 m of two bodies
    assert np.isinf(ttc(np.array([[0.0, 0.0], [2.0, 0.5]]), vel, r)).all()
    # a graze: 0.3 m apart sideways, they touch when the along-track gap is sqrt(0.16-0.09)
    t = ttc(np.array([[0.0, 0.0], [2.0, 0.3]]), vel, r)
    np.testing.assert_allclose(t, (2.0 - np.sqrt(0.4 ** 2 - 0.3 ** 2)) / 1.0)
    # touching now: 0; a robot not in ``which`` counts for no one
    three = np.array([[0.0, 0.0], [0.35, 0.0], [5.0, 5.0]])
    np.testing.assert_allclose(ttc(three, np.zeros((3, 2)), r)[:2], [0.0, 0.0])
    assert np.isinf(ttc(three, np.zeros((3, 2)), r, np.array([True, False, True]))).all()
    # the brute force: step both along their lines and find the first touch
    rng = np.random.default_rng(0)
    for _ in range(20):
        xy, vel = rng.uniform(-2, 2, (2, 2)), rng.uniform(-1, 1, (2, 2))
        ts = np.linspace(0, 20, 200001)
        d = np.hypot(*((xy[1] - xy[0])[:, None] + (vel[1] - vel[0])[:, None] * ts))
        first = ts[np.argmax(d <= 2 * r)] if (d <= 2 * r).any() else np.inf
        got = ttc(xy, vel, r)[0]
        assert (np.isinf(got) and np.isinf(first)) or abs(got - first) < 1e-3


def test_time_to_collision_closeness_charges_closing_in_not_a_common_flow():
    cfg = envsim.RewardConfig(proximity_weight=0.5, proximity_ttc_s=2.0)
    zeros = np.zeros(3)
    no = np.zeros(3, bool)
    t = envsim.reward.reward_terms(cfg, zeros, no, no, zeros, None, None,
                                   np.array([0.5, 1.5, np.inf]))
    np.testing.assert_allclose(t["proximity"], [-0.5 * 0.75, -0.5 * 0.25, 0.0])
    with pytest.raises(ValueError, match="needs ttc_s"):
        envsim.reward.reward_terms(cfg, zeros, no, no, zeros)
    # with a distance radius too, the larger closeness counts
    both = envsim.RewardConfig(proximity_weight=0.5, proximity_ttc_s=2.0, proximity_radius_m=0.4)
    t = envsim.reward.reward_terms(both, zeros, no, no, zeros, np.array([0.1, 0.3, 0.1]), None,
                                   np.array([1.5, 0.5, np.inf]))
    np.testing.assert_allclose(t["proximity"], [-0.5 * 0.75, -0.5 * 0.75, -0.5 * 0.75])
    with pytest.raises(ValueError, match="proximity_ttc_s"):
        envsim.RewardConfig(proximity_ttc_s=-1.0)
    # in the env: two robots driving at each other are charged, two driving the same way not
    env = envsim.SwarmEnv.from_overrides("square", seed=0, collision_ends="agent",
                                         proximity_weight=0.5, proximity_ttc_s=2.0)
    env.reset(seed=0)
    env._pose[0], env._pose[2] = [-1.0, 0.0, 0.0], [1.0, 0.0, math.pi]  # facing, 2 m apart
    env._pose[1], env._pose[3] = [-3.0, 3.0, 0.0], [-3.0, 3.6, 0.0]  # side by side, 0.6 m
    out = env.step(np.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0]]))
    gap = 2.0 - 2 * 0.5 * env.dt - 2 * C.ROBOT_RADIUS_M  # after the step, closing at 1 m/s
    np.testing.assert_allclose(out.terms["proximity"][[0, 2]], -0.5 * (1 - gap / 2.0),
                               atol=1e-4)
    assert not out.terms["proximity"][[1, 3]].any()


def test_step_reward_prices_every_step_before_the_goal():
    cfg = envsim.RewardConfig(step_reward=-0.05, progress_weight=2.0)
    t = envsim.reward.reward_terms(cfg, np.array([0.1, 0.0, 0.1]), np.array([False, False, True]),
                                   np.array([False, True, False]), np.zeros(3))
    # moving: progress minus the price; colliding still pays it; the arriving step does not
    np.testing.assert_allclose(t["goal"], [0.2 - 0.05, -0.05, C.GOAL_REWARD], rtol=1e-6)
    for bad in (0.1, -2.0):
        with pytest.raises(ValueError, match=r"step_reward=.*allowed -1\.\.0"):
            envsim.RewardConfig(step_reward=bad)
    # in the env: a robot standing still pays it every step until its episode ends, and robots
    # that have left pay nothing more
    env = envsim.SwarmEnv.from_overrides("square", seed=0, collision_ends="agent",
                                         step_reward=-0.05)
    env.reset(seed=0)
    out = env.step(np.zeros((4, 2)))
    np.testing.assert_allclose(out.terms["goal"], -0.05, rtol=1e-6)
    np.testing.assert_allclose(out.reward, -0.05, rtol=1e-6)
    env._pose[1] = env._pose[0] + [0.1, 0.0, 0.0]  # robots 0 and 1 touch: both leave
    out = env.step(np.zeros((4, 2)))
    assert out.terminated[[0, 1]].all() and not out.terminated[[2, 3]].any()
    out = env.step(np.zeros((4, 2)))
    np.testing.assert_allclose(out.terms["goal"], [0.0, 0.0, -0.05, -0.05], rtol=1e-6)
    env.close()


def test_static_gaps_are_the_surface_distances_of_yawed_boxes_and_cylinders():
    boxes = (envsim.BoxObstacle((1.0, -0.5), (0.6, 0.2), 0.7),
             envsim.BoxObstacle((-2.0, 1.5), (0.3, 0.9), -1.2),
             envsim.CylinderObstacle((2.5, 2.0), 0.4))
    spec = envsim.ScenarioSpec("gaps", robots=tuple(
        envsim.RobotSpec((-4.0 + 0.5 * k, -4.0, 0.0), (4.0, 4.0)) for k in range(4)),
        obstacles=boxes)
    env = envsim.SwarmEnv(spec, config=envsim.EnvConfig(reward=envsim.RewardConfig(
        proximity_weight=0.5, proximity_static_radius_m=0.3)), seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    half = spec.arena_side_m / 2.0
    for _ in range(50):
        env._pose[:, :2] = rng.uniform(-half, half, (4, 2))
        env._pose[0, :2] = boxes[0].center  # inside a box: no free space
        want = half - np.abs(env._pose[:, :2]).max(axis=1)
        for o in boxes:
            dist = envsim.route.closest_points(o, env._pose[:, :2])[0]
            signed = envsim.route.surface_distance(o, env._pose[:, :2])
            np.testing.assert_allclose(np.maximum(signed, 0.0), dist, atol=1e-12)
            want = np.minimum(want, dist)
        np.testing.assert_allclose(env._static_gaps(),
                                   np.maximum(want - C.ROBOT_RADIUS_M, 0.0), atol=1e-12)
    env.close()
    # inside, the signed distance is minus the depth to the nearest face
    assert envsim.route.surface_distance(boxes[0], np.array([boxes[0].center]))[0] == \
        pytest.approx(-0.2)
    assert envsim.route.surface_distance(boxes[2], np.array([[2.5, 2.1]]))[0] == \
        pytest.approx(-0.3)
    # robots alone off (radius 0): the static term still works, and needs no robot gaps
    cfg = envsim.RewardConfig(proximity_weight=0.5, proximity_static_radius_m=0.3)
    t = envsim.reward.reward_terms(cfg, np.zeros(3), np.zeros(3, bool), np.zeros(3, bool),
                                   np.zeros(3), None, np.array([0.0, 0.15, 1.0]))
    np.testing.assert_allclose(t["proximity"], [-0.5, -0.25, 0.0])
    with pytest.raises(ValueError, match="needs static_gap_m"):
        envsim.reward.reward_terms(cfg, np.zeros(3), np.zeros(3, bool), np.zeros(3, bool),
                                   np.zeros(3))


def test_goal_reward_and_termination():
    env = envsim.make_env("square", seed=0)
    env.reset(seed=0)
    sw = env.swarm
    # Put robot_2 just short of its goal (4, 0), facing it; robot_0 (which starts there) aside.
    sw._pose[0] = [2.0, 2.0, np.pi]
    sw._pose[2] = [4.0 - 0.15, 0.0, 0.0]
    _, rew, term, trunc, infos = env.step({a: np.array([1.0, 0], np.float32) for a in env.agents})
    assert rew["robot_2"] == pytest.approx(15.0)
    assert term["robot_2"] and not trunc["robot_2"] and infos["robot_2"]["reached_goal"]
    assert "robot_2" not in env.agents and len(env.agents) == 3
    # The robot that left is parked out of everyone's way and never comes back.
    for _ in range(5):
        obs, *_ = env.step({a: np.array([0.0, 0], np.float32) for a in env.agents})
        assert "robot_2" not in obs


def test_collision_ends_the_episode_like_the_paper():
    env = envsim.make_env("square", seed=0)  # collision_ends="episode" is the default
    env.reset(seed=0)
    env.swarm._pose[0] = [0.2, 0.0, np.pi]
    env.swarm._pose[2] = [-0.2, 0.0, 0.0]
    _, rew, term, trunc, infos = env.step({a: np.array([0.5, 0], np.float32) for a in env.agents})
    assert term["robot_0"] and term["robot_2"]
    assert rew["robot_0"] == pytest.approx(-15.0 + 0.025, abs=1e-5)  # stopped after 2 substeps
    assert infos["robot_0"]["collided"] and infos["robot_2"]["collided"]
    assert trunc["robot_1"] and trunc["robot_3"] and not term["robot_1"]
    assert env.agents == []


def test_per_agent_collision_ending():
    env = envsim.make_env("square", seed=0, collision_ends="agent")
    env.reset(seed=0)
    env.swarm._pose[0] = [0.2, 0.0, np.pi]
    env.swarm._pose[2] = [-0.2, 0.0, 0.0]
    _, _, term, trunc, _ = env.step({a: np.array([0.5, 0], np.float32) for a in env.agents})
    assert term["robot_0"] and term["robot_2"] and not trunc["robot_1"]
    assert env.agents == ["robot_1", "robot_3"]


def test_robots_out_of_the_episode_are_not_drawn():
    # Robots that left the episode are parked outside the arena in the geom group no camera
    # draws (a mix env's unused bodies too): the live robots' depth is what it would be with
    # them drawn, and a reset brings every robot back into view.
    from envsim.world import PARKED_GEOM_GROUP

    env = envsim.SwarmEnv("square", seed=0, collision_ends="agent")
    env.reset(seed=0)
    env._pose[0] = [0.2, 0.0, np.pi]
    env._pose[2] = [-0.2, 0.0, 0.0]
    out = env.step(np.tile([0.5, 0.0], (4, 1)))
    assert out.collided.tolist() == [True, False, True, False]
    groups = env.model.geom_group[env._geom]
    assert groups.tolist() == [PARKED_GEOM_GROUP, 0, PARKED_GEOM_GROUP, 0]
    live = env.alive.copy()
    # the world as the next step renders it: the parked robots moved out of the arena
    mujoco.mj_kinematics(env.model, env.data)
    mujoco.mj_camlight(env.model, env.data)
    hidden = env._cameras.render_mm(env.data, which=live).copy()
    env.model.geom_group[env._geom] = 0
    drawn = env._cameras.render_mm(env.data, which=live)
    np.testing.assert_array_equal(hidden[live], drawn[live])
    env.reset(seed=1)
    assert env.model.geom_group[env._geom].tolist() == [0, 0, 0, 0]
    env.close()


def _gap_collides(env, pose_a, pose_b, ia=0, ib=2):
    env.reset(seed=0)
    env._pose[ia], env._pose[ib] = pose_a, pose_b
    return env.step(np.zeros((env.n_agents, 2))).collided[[ia, ib]]


def test_robot_robot_collision_begins_at_contact_distance():
    env = envsim.SwarmEnv.from_overrides("square", seed=0, collision_ends="agent")
    contact = 2 * C.ROBOT_RADIUS_M
    assert not _gap_collides(env, [0, 0, 0], [contact + 1e-4, 0, 0]).any()
    assert _gap_collides(env, [0, 0, 0], [contact - 1e-4, 0, 0]).all()
    # Driving into each other stops at the substep that first overlaps.
    env.reset(seed=0)
    env._pose[0], env._pose[2] = [0.5, 0, np.pi], [-0.5, 0, 0.0]
    steps = 0
    while not env.step(np.array([[1.0, 0], [0, 0], [1.0, 0], [0, 0]])).collided[0]:
        steps += 1
    gap = abs(env.poses()[0, 0] - env.poses()[2, 0])
    assert contact - 2 * env.dt / env.config.substeps <= gap < contact


def test_robot_wall_collision_begins_at_contact_distance():
    env = envsim.SwarmEnv.from_overrides("square", seed=0, collision_ends="agent")
    half = env.spec.arena_side_m / 2
    r = C.ROBOT_RADIUS_M
    env.reset(seed=0)
    env._pose[0] = [half - r - 1e-4, 0, 0]
    assert not env.step(np.zeros((4, 2))).collided[0]
    env.reset(seed=0)
    env._pose[0] = [half - r + 1e-4, 0, 0]
    assert env.step(np.zeros((4, 2))).collided[0]


def test_obstacles_collide_and_are_seen(tmp_path):
    spec = envsim.ScenarioSpec(
        "one_box", robots=(envsim.RobotSpec((-3.0, 0.0, 0.0), (3.0, 0.0)),),
        obstacles=(envsim.BoxObstacle((0.0, 0.0), (0.5, 0.5)),))
    env = envsim.SwarmEnv(spec, envsim.EnvConfig(), seed=0)
    obs = env.reset(seed=0)
    # Camera at x = -3 + 0.182, box face at -0.5: 2.318 m.
    np.testing.assert_allclose(envsim.depth_mm_to_m(obs.depth_mm[0, -1, 28:36, 38:42]),
                               3.0 - 0.5 - C.CAMERA_FORWARD_M, atol=0.002)
    n = 0
    while not env.done:
        out = env.step(np.array([[1.0, 0.0]]))
        n += 1
    assert out.collided[0]
    assert env.poses()[0, 0] == pytest.approx(-0.5 - C.ROBOT_RADIUS_M, abs=0.03)


def test_truncation_at_max_steps():
    env = envsim.make_env("square", max_steps=5, seed=0)
    env.reset(seed=0)
    for _k in range(5):
        _, _, term, trunc, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []


def test_render_top_view_shows_robots_and_poses_contract():
    env = envsim.make_env("square", render_mode="rgb_array", seed=0)
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (480, 480, 3) and img.dtype == np.uint8
    assert img.std() > 10
    assert env.poses().shape == (4, 3) and env.dt == pytest.approx(0.1)
    names = {env.model.camera(i).name for i in range(env.model.ncam)}
    assert {f"robot_{i}/depth" for i in range(4)} <= names
    assert all(env.model.body(f"robot_{i}").name == f"robot_{i}" for i in range(4))
    for kind, count in (("geom", env.model.ngeom), ("body", env.model.nbody),
                        ("camera", env.model.ncam), ("joint", env.model.njnt)):
        for i in range(1 if kind == "body" else 0, count):
            assert getattr(env.model, kind)(i).name, f"unnamed {kind} {i}"
