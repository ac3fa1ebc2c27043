"""Learner and training loop on real batches from a real in-process RolloutWorker."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

import envsim
from actors import RolloutWorker, TrajectoryBatch, rebuild_history
from learner import config as C
from learner.collect import OK, Result, SerialCollector
from learner.display import Display
from learner.learner import Learner
from learner.rundir import RunDir
from learner.samples import advantages_and_returns, flatten
from learner.trainer import Trainer

torch.set_num_threads(1)


def small_ppo(**kw) -> C.PPOConfig:
    base = dict(update_agent_steps=32, minibatches=2, epochs=2)
    return C.PPOConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def batches(staged_scene):
    """Three consecutive fragments (the later ones carry context frames), decoded from bytes,
    with goal, collision and truncation endings."""
    cfg = envsim.EnvConfig(max_steps=9, collision_ends="agent")
    w = RolloutWorker(0, cfg, staged_scene, n_envs=1, fragment_steps=6, seed=0,
                      policy_config={"learn_std": True, "init_log_std": -1.0})
    try:
        sd, _ = w.get_weights()
        sd["mean_head.weight"][:] = 0.0
        sd["mean_head.bias"][:] = [8.0, 0.0]  # straight ahead at ~1 m/s
        w.set_weights(sd, 0)
        out = [TrajectoryBatch.from_bytes(w.collect_bytes()) for _ in range(3)]
    finally:
        w.close()
    return out


def test_batches_cover_every_row_ending(batches):
    term = np.concatenate([b.terminated for b in batches])
    trunc = np.concatenate([b.truncated for b in batches])
    assert term.any() and trunc.any()
    assert any(len(b.context_slot) for b in batches)
    assert sum(len(b.ep_return) for b in batches) >= 4


def test_flatten_histories_equal_rebuild_history(batches):
    s = flatten(batches, 0.99, 0.95)
    expect = np.concatenate([rebuild_history(b)[0] for b in batches])
    np.testing.assert_array_equal(s.histories_mm(), expect)
    assert s.n == sum(b.n_rows for b in batches)
    a0, r0 = advantages_and_returns(batches[0], 0.99, 0.95)
    np.testing.assert_array_equal(s.advantages[: batches[0].n_rows], a0)
    np.testing.assert_allclose(r0, a0 + batches[0].value, rtol=1e-5)


def test_monte_carlo_targets_are_returns(batches):
    b = batches[0]
    adv, ret = advantages_and_returns(b, 0.9, None)
    np.testing.assert_allclose(adv, ret - b.value, rtol=1e-6)
    # a terminal row's return is its reward alone
    t = np.flatnonzero(b.terminated)
    np.testing.assert_allclose(ret[t], b.reward[t])


def test_reward_scale_scales_the_reward_part_of_the_targets(batches):
    b = batches[0]
    _, ret1 = advantages_and_returns(b, 0.9, None, reward_scale=1.0)
    _, ret01 = advantages_and_returns(b, 0.9, None, reward_scale=0.1)
    t = np.flatnonzero(b.terminated)
    assert len(t)
    np.testing.assert_allclose(ret01[t], 0.1 * b.reward[t], rtol=1e-6)
    assert not np.allclose(ret01, ret1)


def test_truncated_and_fragment_end_rows_bootstrap_with_the_acting_value(batches):
    """A cut row's target is r + gamma * V(next obs) with the value the actor computed for
    the observation after it (boot_value); a terminal row's is r alone. A regression that
    bootstrapped cut rows with 0 fails here."""
    from actors.batch import needs_bootstrap

    gamma = 0.9
    seen_truncated = 0
    for b in batches:
        _, ret = advantages_and_returns(b, gamma, 0.95)
        boot = dict(zip(b.boot_row.tolist(), b.boot_value.tolist(), strict=True))
        cut = needs_bootstrap(b.slot, b.terminated, b.truncated)
        assert set(np.flatnonzero(cut).tolist()) == set(boot)
        for i in np.flatnonzero(cut):
            np.testing.assert_allclose(ret[i], b.reward[i] + gamma * boot[i], rtol=1e-5,
                                       atol=1e-6)
            assert abs(boot[i]) > 0  # a real value, so 0 would be caught
        seen_truncated += int(b.truncated.sum())
        t = np.flatnonzero(b.terminated)
        np.testing.assert_allclose(ret[t], b.reward[t], rtol=1e-6)
    assert seen_truncated > 0


def test_an_update_raises_the_log_prob_of_positive_advantage_actions(batches):
    # a fixed std, so only the means move (a shrinking std raises every nearby action's)
    learner = Learner(envsim.CameraConfig().spec, small_ppo(epochs=4, learn_std=False),
                      seed=0)
    s = flatten(batches, 0.99, 0.95)
    d = learner._to_device(s)
    rows = torch.arange(s.n)
    with torch.no_grad():
        before = learner.evaluate_rows(d, rows)[0].numpy()
    learner.train(batches)
    with torch.no_grad():
        after = learner.evaluate_rows(d, rows)[0].numpy()
    gain = after - before
    pos, neg = s.advantages > 0, s.advantages < 0
    assert pos.any() and neg.any()
    assert gain[pos].mean() > gain[neg].mean()
    assert float(np.mean(s.advantages * gain)) > 0  # the surrogate PPO ascends


def test_train_changes_weights_and_bumps_version(batches):
    spec = envsim.CameraConfig().spec
    learner = Learner(spec, small_ppo(), seed=0)
    w0, v0 = learner.weights()
    assert v0 == 0 and all(isinstance(x, np.ndarray) for x in w0.values())
    m = learner.train(batches)
    w1, v1 = learner.weights()
    assert v1 == 1 and learner.agent_steps == sum(b.n_rows for b in batches)
    changed = [k for k in w0 if not np.array_equal(w0[k], w1[k])]
    assert "mean_head.weight" in changed and "value_head.weight" in changed
    assert "log_std" in changed  # learned std
    for k in ("losses/policy_loss", "losses/value_loss", "losses/entropy", "losses/approx_kl",
              "losses/clipfrac", "losses/explained_variance", "policy_lag_mean"):
        assert k in m and np.isfinite(m[k]), k
    assert m["losses/approx_kl"] >= 0 and 0 <= m["losses/clipfrac"] <= 1
    assert m["policy_lag_mean"] == 0.0  # acted with version 0, trained at version 0
    m2 = learner.train(batches)  # the same (now stale) data: lag 1
    assert m2["policy_lag_mean"] == 1.0 and learner.version == 2


def test_paper_update_keeps_sigma_fixed(batches):
    ppo = replace(C.paper().ppo, update_agent_steps=32, epochs=2)
    learner = Learner(envsim.CameraConfig().spec, ppo, seed=0)
    before = learner.net.log_std.clone()
    w0, _ = learner.weights()
    learner.train(batches)
    assert torch.equal(learner.net.log_std, before)
    assert math.exp(before[0].item()) == pytest.approx(0.1)
    w1, _ = learner.weights()
    assert not np.array_equal(w0["mean_head.weight"], w1["mean_head.weight"])


def test_target_kl_stops_epochs_early(batches):
    learner = Learner(envsim.CameraConfig().spec,
                      small_ppo(epochs=5, target_kl=1e-9, lr=1e-3), seed=0)
    m = learner.train(batches)
    assert m["policy/epochs_run"] == 1.0


def test_weights_load_into_a_worker(batches):
    learner = Learner(envsim.CameraConfig().spec, small_ppo(), seed=3)
    learner.train(batches[:1])
    w = RolloutWorker(0, None, "square", n_envs=1, fragment_steps=2, seed=0)
    try:
        w.set_weights(*learner.weights())
        got, version = w.get_weights()
        assert version == 1
        for k, v in learner.weights()[0].items():
            np.testing.assert_array_equal(got[k], v)
        assert w.collect().policy_version == 1
    finally:
        w.close()


def test_trainer_drops_bad_and_stale_batches(tmp_path, batches):
    """The loop's bookkeeping on real bytes: garbage is counted in bad_batches, a batch older
    than max_policy_lag in stale_batches, and neither is trained on."""
    cfg = C.apply(C.default(), {"rollout": {"actors": 0, "max_policy_lag": 0},
                                "run": {"run_dir": str(tmp_path)}})
    run = RunDir(tmp_path)
    run.create(cfg)
    learner = Learner(envsim.CameraConfig().spec, small_ppo(), seed=0)
    collector = SerialCollector(lambda i: RolloutWorker(0, None, "square", n_envs=1,
                                                        fragment_steps=2, seed=0))
    try:
        t = Trainer(cfg, run, learner, collector, 10.0, Display(1, enabled=False))
        assert t._accept(Result(0, OK, payload=b"\x93not a batch")) is None
        assert t.counters["bad_batches"] == 1
        good = batches[0].to_bytes()
        assert t._accept(Result(0, OK, payload=good)) is not None
        learner.version = 1  # the batch acted with version 0: lag 1 > max_policy_lag 0
        assert t._accept(Result(0, OK, payload=good)) is None
        assert t.counters["stale_batches"] == 1 and t.counters["batches"] == 1
        # A batch acted with a worker's own initial weights (version -1) means its process
        # was restarted between calls: counted as a restart, dropped, never trained on.
        fresh = TrajectoryBatch.from_bytes(good)
        fresh.policy_version = -1
        assert t._accept(Result(0, OK, payload=fresh.to_bytes())) is None
        assert t.counters["actor_restarts"] == 1 and t.counters["stale_batches"] == 2
        assert t.counters["batches"] == 1
    finally:
        collector.shutdown()


def test_learning_rate_schedule():
    from learner.ppo import linear_lr
    assert linear_lr(3e-4, 0, 1000) == pytest.approx(3e-4)
    assert linear_lr(3e-4, 500, 1000) == pytest.approx(1.5e-4)
    assert linear_lr(3e-4, 1000, 1000) == 0.0
    assert linear_lr(3e-4, 5000, 1000, final_frac=0.1) == pytest.approx(3e-5)
    assert linear_lr(3e-4, 500, 1000, final_frac=0.1) == pytest.approx(3e-4 * 0.55)
    learner = Learner(envsim.CameraConfig().spec, small_ppo(), seed=0)
    learner.set_lr(1e-5)
    assert learner.lr == 1e-5
    assert all(g["lr"] == 1e-5 for g in learner.optimizer.param_groups)


def test_train_on_batches_of_envs_with_different_robot_counts():
    mix = envsim.SceneMix("c", (envsim.MixEntry("circle", 1.0, "circle",
                                                {"n_robots": (2, 5), "radius_m": 2.5}),))
    w = RolloutWorker(0, envsim.EnvConfig(max_steps=8), mix, n_envs=3, fragment_steps=10,
                      seed=2)
    learner = Learner(w.depth_spec, small_ppo(), seed=0)
    w.set_weights(*learner.weights())
    batches = [TrajectoryBatch.from_bytes(w.collect().to_bytes()) for _ in range(2)]
    w.close()
    m = learner.train(batches)
    assert learner.version == 1 and np.isfinite(m["losses/total"])
