"""RolloutWorker with real envs: batch layout, policy versions, weights, episodes, env errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import envsim
from actors import (
    PolicyConfig,
    PolicyNet,
    RolloutWorker,
    TrajectoryBatch,
    rebuild_history,
    state_dict_to_numpy,
)
from actors.batch import ARRAYS, slot_last_rows

torch.set_num_threads(1)
ACTION_LOW = np.array([0.0, -math.pi / 2], np.float32)
ACTION_HIGH = np.array([1.0, math.pi / 2], np.float32)


@pytest.fixture(scope="module")
def square_worker():
    w = RolloutWorker(2, None, "square", n_envs=2, fragment_steps=5, seed=11)
    yield w
    w.close()


def test_collect_layout(square_worker):
    w = square_worker
    b = w.collect()
    E, A, T = 2, 4, 5
    assert (b.actor_id, b.envs, b.n_agents, b.history) == (2, E, A, 10)
    assert (b.height, b.width) == (64, 80)
    assert b.n_rows == E * A * T  # nobody's episode ends within 5 steps of the square start
    for name, (dtype, _) in ARRAYS.items():
        assert getattr(b, name).dtype.str == dtype, name
    assert b.depth_mm.shape == (E * A * T, 64, 80) and b.pose.shape == (E * A * T, 3)
    np.testing.assert_array_equal(b.slot, np.repeat(np.arange(E * A), T))  # slot-major
    assert b.episode_start.reshape(E * A, T)[:, 0].all()  # first fragment: fresh episodes
    assert not b.episode_start.reshape(E * A, T)[:, 1:].any()
    assert len(b.context_slot) == 0
    np.testing.assert_array_equal(b.boot_row, np.flatnonzero(slot_last_rows(b.slot)))
    # rows start at the scenario's start poses
    spec = envsim.square()
    starts = np.array([r.start for r in spec.robots], np.float32)
    first = b.pose.reshape(E, A, T, 3)[:, :, 0]
    np.testing.assert_allclose(first[..., :2], np.stack([starts[:, :2]] * E), atol=1e-5)
    dh = np.angle(np.exp(1j * (first[..., 2] - starts[None, :, 2])))  # headings wrap at +-pi
    np.testing.assert_allclose(dh, 0.0, atol=1e-5)
    # the velocity observed at t+1 is the (clipped) action taken at t
    v = b.velocity.reshape(E * A, T, 2)
    a = np.clip(b.action.reshape(E * A, T, 2), ACTION_LOW, ACTION_HIGH)
    np.testing.assert_allclose(v[:, 1:], a[:, :-1], atol=1e-6)
    b.validate()
    b2 = w.collect()  # the next fragment continues the same episodes: context frames
    np.testing.assert_array_equal(b2.context_slot, np.arange(E * A))
    assert not b2.episode_start.any()
    st = w.stats()
    assert st["fragments"] == 2 and st["agent_steps"] == 2 * E * A * T
    assert st["env_steps"] == 2 * E * T and st["env_errors"] == 0


def test_policy_version_carried_and_checked(square_worker):
    w = square_worker
    sd, version = w.get_weights()
    assert version == -1 and w.collect().policy_version == -1  # own weights, not the learner's
    w.set_weights(sd, 7)
    assert w.collect().policy_version == 7 and w.stats()["policy_version"] == 7
    with pytest.raises(ValueError, match="version"):
        w.set_weights(sd, -3)


def test_logp_value_and_boot_value_match_learner_side_recomputation(square_worker):
    w = square_worker
    b = TrajectoryBatch.from_bytes(w.collect_bytes())
    rows, boots = rebuild_history(b)
    net = w.policy
    with torch.no_grad():
        logp, _, value = net.evaluate_actions(
            envsim.depth_mm_to_m(rows), b.velocity, b.goal, b.action)
        boot_value = net.value(envsim.depth_mm_to_m(boots), b.boot_velocity, b.boot_goal)
    np.testing.assert_allclose(logp.numpy(), b.logp, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(value.numpy(), b.value, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(boot_value.numpy(), b.boot_value, rtol=1e-4, atol=1e-4)


def test_same_seed_same_batch_and_set_weights_changes_actions():
    kw = dict(n_envs=1, fragment_steps=3, seed=5)
    w1, w2 = RolloutWorker(0, None, "square", **kw), RolloutWorker(0, None, "square", **kw)
    try:
        b1, b2 = w1.collect(), w2.collect()
        assert b1 == b2
        torch.manual_seed(123)
        other = PolicyNet(w1.depth_spec)
        w2.set_weights(state_dict_to_numpy(other), 1)
        b1, b2 = w1.collect(), w2.collect()
        assert not np.allclose(b1.action, b2.action)
        assert not np.allclose(b1.value, b2.value)
        # the new weights are the ones acting: their value of the first row matches
        rows, _ = rebuild_history(b2)
        v = other.value(envsim.depth_mm_to_m(rows[:1]), b2.velocity[:1], b2.goal[:1])
        np.testing.assert_allclose(v.numpy(), b2.value[:1], rtol=1e-4, atol=1e-4)
    finally:
        w1.close()
        w2.close()


def test_episode_bookkeeping_and_auto_reset(staged_scene):
    cfg = envsim.EnvConfig(max_steps=9, collision_ends="agent")
    w = RolloutWorker(0, cfg, staged_scene, n_envs=1, fragment_steps=12, seed=0,
                      policy_config={"learn_std": False, "init_log_std": math.log(0.02)})
    try:
        sd, _ = w.get_weights()
        sd["mean_head.weight"][:] = 0.0
        sd["mean_head.bias"][:] = [8.0, 0.0]  # straight ahead at ~1 m/s
        w.set_weights(sd, 1)
        b = TrajectoryBatch.from_bytes(w.collect().to_bytes())
    finally:
        w.close()
    # robots 0 and 1 leave early; everyone is back after the reset at step 9
    lengths = [int((b.slot == s).sum()) for s in range(4)]
    assert lengths == [4 + 3, 6 + 3, 9 + 3, 9 + 3]
    assert len(b.ep_length) == 4
    order = np.argsort(b.ep_length, kind="stable")
    np.testing.assert_array_equal(b.ep_length[order], [4, 6, 9, 9])
    np.testing.assert_array_equal(b.ep_success[order], [True, False, False, False])
    np.testing.assert_array_equal(b.ep_collision[order], [False, True, False, False])
    assert np.all(b.ep_mean_speed > 0.95)
    # each episode's return is the sum of its rows' rewards
    returns = sorted(float(b.reward[(b.slot == s)][:n].sum())
                     for s, n in zip(range(4), [4, 6, 9, 9], strict=True))
    np.testing.assert_allclose(sorted(b.ep_return), returns, rtol=1e-5)
    assert b.terminated[b.slot == 0][3] and b.terminated[b.slot == 1][5]
    assert b.truncated[b.slot == 2][8] and b.truncated[b.slot == 3][8]
    for s, n in zip(range(4), [4, 6, 9, 9], strict=True):  # the reset gives episode starts
        assert b.episode_start[b.slot == s][n]


def _raise_on_call(env, method: str, call: int):
    real = getattr(env, method)
    count = {"n": 0}

    def broken(*args, **kwargs):
        count["n"] += 1
        if count["n"] == call:
            raise RuntimeError(f"injected {method} failure")
        return real(*args, **kwargs)

    setattr(env, method, broken)  # the env is a collaborator here; the worker is under test


def test_env_error_in_step_is_rebuilt_counted_and_its_episode_dropped():
    T = 8
    w = RolloutWorker(0, None, "square", n_envs=2, fragment_steps=T, seed=3)
    try:
        w.collect()  # the episodes now span fragments
        broken = w.envs[1]
        _raise_on_call(broken, "step", 4)  # fails at t = 3 of the next fragment
        b = TrajectoryBatch.from_bytes(w.collect().to_bytes())
        st = w.stats()
        assert st["env_errors"] == 1 and st["env_rebuilds"] == 1
        assert st["dropped_rows"] == 4 * 4  # 4 robots x steps 0..3 of the failed episode
        assert w.envs[1] is not broken
        for s in range(4):  # env 0 is untouched and continues its episodes
            assert (b.slot == s).sum() == T and not b.episode_start[b.slot == s].any()
        for s in range(4, 8):  # env 1: only the new episode, from t = 4
            starts = b.episode_start[b.slot == s]
            assert len(starts) == T - 4 and starts[0] and not starts[1:].any()
        np.testing.assert_array_equal(b.context_slot, np.arange(4))
        b3 = w.collect()  # the rebuilt env goes on normally
        assert b3.n_rows == 8 * T and len(b3.context_slot) == 8
    finally:
        w.close()


def test_env_error_in_reset_is_rebuilt_and_counted():
    w = RolloutWorker(0, None, "square", n_envs=2, fragment_steps=2, seed=3)
    try:
        _raise_on_call(w.envs[0], "reset", 1)
        b = w.collect()
        assert b.n_rows == 2 * 4 * 2 and b.episode_start.reshape(8, 2)[:, 0].all()
        assert w.stats()["env_errors"] == 1 and w.stats()["env_rebuilds"] == 1
    finally:
        w.close()


@pytest.mark.parametrize("encoder", ["per_frame", "stacked"])
def test_onnxruntime_and_torch_inference_collect_the_same_fragment(encoder):
    """rollout.inference changes what runs the forward passes, not what they compute: the
    same seed gives the same trajectory (actions, log-probs, values to float32 rounding; a
    rounding difference could only move a robot by micrometres in 6 steps)."""
    kw = dict(n_envs=2, fragment_steps=6, seed=4, policy_config={"encoder": encoder})
    w1 = RolloutWorker(0, None, "square", inference="torch", **kw)
    w2 = RolloutWorker(0, None, "square", inference="onnxruntime", **kw)
    try:
        torch.manual_seed(7)
        weights = state_dict_to_numpy(PolicyConfig(encoder=encoder).build(w1.depth_spec))
        for w in (w1, w2):
            w.set_weights(weights, 1)
        for _ in range(2):  # the second fragment starts from cached (refilled) features
            b1, b2 = w1.collect(), w2.collect()
            np.testing.assert_array_equal(b1.slot, b2.slot)
            for name in ("action", "logp", "value", "boot_value"):
                np.testing.assert_allclose(getattr(b2, name), getattr(b1, name),
                                           rtol=1e-3, atol=1e-4, err_msg=name)
    finally:
        w1.close()
        w2.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="inference='cuda'; allowed: onnxruntime | torch"):
        RolloutWorker(0, None, "square", n_envs=1, inference="cuda")
    with pytest.raises(ValueError, match="n_envs"):
        RolloutWorker(0, None, "square", n_envs=0)
    with pytest.raises(ValueError, match="fragment_steps"):
        RolloutWorker(0, None, "square", fragment_steps=0)
    with pytest.raises(ValueError, match="policy option"):
        RolloutWorker(0, None, "square", n_envs=1, policy_config={"bogus": 1})


@pytest.mark.slow
def test_ray_remote_collect_bytes():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        actor = ray.remote(RolloutWorker).remote(4, None, "square", 1, 2, 0)
        b = TrajectoryBatch.from_bytes(ray.get(actor.collect_bytes.remote(), timeout=300))
        assert b.actor_id == 4 and b.n_rows == 8
        assert ray.get(actor.stats.remote())["fragments"] == 1
    finally:
        ray.shutdown()
