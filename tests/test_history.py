"""rebuild_history equals the env's own observation history, across every kind of boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import envsim
from actors import BatchFormatError, RolloutWorker, TrajectoryBatch, rebuild_history
from actors.batch import slot_first_rows
from actors.history import gather_history, history_index

torch.set_num_threads(1)


def straight_ahead(worker: RolloutWorker, version: int = 1) -> None:
    """Weights whose action mean is (1 m/s, 0 rad/s) whatever the input."""
    sd, _ = worker.get_weights()
    sd["mean_head.weight"][:] = 0.0
    sd["mean_head.bias"][:] = [8.0, 0.0]
    worker.set_weights(sd, version)


def check_fragment(worker: RolloutWorker) -> TrajectoryBatch:
    """Collect, send through real bytes, rebuild, compare with the env's own histories."""
    batch = TrajectoryBatch.from_bytes(worker.collect().to_bytes())
    rows, boots = rebuild_history(batch)
    env_rows, env_boots = worker.last_full_history
    assert rows.dtype == np.uint16 and boots.dtype == np.uint16
    assert rows.shape == env_rows.shape and boots.shape == env_boots.shape
    np.testing.assert_array_equal(rows, env_rows)
    np.testing.assert_array_equal(boots, env_boots)
    # the newest history frame is the row's own frame
    np.testing.assert_array_equal(rows[:, -1], batch.depth_mm)
    return batch


@pytest.fixture(scope="module")
def staged_worker(staged_scene):
    cfg = envsim.EnvConfig(max_steps=9, collision_ends="agent")
    w = RolloutWorker(
        0, cfg, staged_scene, n_envs=2, fragment_steps=8, seed=0,
        policy_config={"learn_std": False, "init_log_std": math.log(0.02)},
        keep_full_history=True,
    )
    straight_ahead(w)
    yield w
    w.close()


def test_history_across_resets_agent_endings_and_fragments(staged_worker):
    seen = {"mid_slot_starts": 0, "contexts": 0, "agent_end_env_alive": 0, "truncated": 0,
            "terminated": 0, "boots": 0}
    for _ in range(4):  # episodes of 9 steps against fragments of 8: boundaries drift
        b = check_fragment(staged_worker)
        first = slot_first_rows(b.slot)
        seen["mid_slot_starts"] += int((b.episode_start & ~first).sum())
        seen["contexts"] += len(b.context_slot)
        seen["truncated"] += int(b.truncated.sum())
        seen["terminated"] += int(b.terminated.sum())
        seen["boots"] += len(b.boot_row)
        # a robot left (terminated) while another robot of its env kept going
        for r in np.flatnonzero(b.terminated):
            env = int(b.slot[r]) // b.n_agents
            others = (b.slot // b.n_agents == env) & (b.slot != b.slot[r])
            seen["agent_end_env_alive"] += int(others.sum() > 0)
    assert all(v > 0 for v in seen.values()), seen


def test_history_with_episode_wide_endings_and_short_history():
    # Random actions in the square scenario with collisions ending the whole episode, and a
    # 3-frame history: a different window length and a different ending rule.
    cfg = envsim.EnvConfig(camera=envsim.CameraConfig(history=3), max_steps=5)
    w = RolloutWorker(1, cfg, "square", n_envs=2, fragment_steps=7, seed=4,
                      keep_full_history=True)
    try:
        for _ in range(2):
            b = check_fragment(w)
            assert b.history == 3 and b.context_mm.shape[1:] == (2, 64, 80)
        assert len(b.context_slot) > 0
    finally:
        w.close()


def test_gather_history_subset_matches_full(staged_worker):
    b = TrajectoryBatch.from_bytes(staged_worker.collect().to_bytes())
    rows, _ = rebuild_history(b)
    index = history_index(b)
    pick = np.array([0, 3, len(rows) - 1, 5, 5])
    np.testing.assert_array_equal(gather_history(b, index, pick), rows[pick])
    np.testing.assert_array_equal(gather_history(b, index, slice(2, 9)), rows[2:9])
    buf = np.zeros((len(pick), *rows.shape[1:]), np.uint16)
    assert gather_history(b, index, pick, out=buf) is buf
    np.testing.assert_array_equal(buf, rows[pick])


def _hand_batch(episode_start, slot, history=3, context=True):
    """A tiny hand-made batch: row r's frame is 10 * r + 1, context c's frames 100 + 10 * c + p."""
    slot = np.asarray(slot, np.uint16)
    n = len(slot)
    episode_start = np.asarray(episode_start, bool)
    z = np.zeros
    ctx_slot = slot[slot_first_rows(slot) & ~episode_start] if context else z(0, np.uint16)
    c = len(ctx_slot)
    p = np.arange(history - 1)
    ctx = (100 + 10 * np.arange(c)[:, None] + p[None, :]).astype(np.uint16)[:, :, None, None]
    last = np.ones(n, bool)
    last[:-1] = slot[1:] != slot[:-1]
    boot_row = np.flatnonzero(last).astype(np.uint32)
    # the row before a mid-slot episode start ended its episode (terminated)
    terminated = np.zeros(n, bool)
    terminated[:-1] = episode_start[1:] & ~last[:-1]
    nb = len(boot_row)
    return TrajectoryBatch(
        actor_id=0, policy_version=0, n_agents=2, envs=1, height=1, width=1, history=history,
        slot=slot, episode_start=episode_start,
        depth_mm=(10 * np.arange(n, dtype=np.uint16) + 1)[:, None, None],
        velocity=z((n, 2), np.float32), goal=z((n, 2), np.float32), pose=z((n, 3), np.float32),
        action=z((n, 2), np.float32), logp=z(n, np.float32), value=z(n, np.float32),
        reward=z(n, np.float32), terminated=terminated, truncated=z(n, bool),
        context_slot=ctx_slot, context_mm=ctx,
        boot_row=boot_row, boot_depth_mm=np.full((nb, 1, 1), 999, np.uint16),
        boot_velocity=z((nb, 2), np.float32), boot_goal=z((nb, 2), np.float32),
        boot_value=z(nb, np.float32), ep_return=z(0, np.float32), ep_length=z(0, np.uint32),
        ep_success=z(0, bool), ep_collision=z(0, bool), ep_mean_speed=z(0, np.float32),
    )


def test_hand_built_rules():
    # slot 0: mid-episode at its first row (context 100, 101), an episode start at row 2;
    # slot 1: starts an episode at its first row.
    b = _hand_batch([0, 0, 1, 0, 1, 0], [0, 0, 0, 0, 1, 1])
    rows, boots = rebuild_history(b)
    got = rows[:, :, 0, 0].tolist()
    assert got == [
        [100, 101, 1],   # context frames, then the row's frame
        [101, 1, 11],    # shifted by one
        [21, 21, 21],    # episode start: the frame repeated
        [21, 21, 31],
        [41, 41, 41],    # slot 1's own episode start, nothing from slot 0
        [41, 41, 51],
    ]
    assert boots[:, :, 0, 0].tolist() == [[21, 31, 999], [41, 51, 999]]


def test_history_of_one_frame():
    b = _hand_batch([1, 0, 0], [0, 0, 1], history=1)
    rows, boots = rebuild_history(b)
    assert rows[:, :, 0, 0].tolist() == [[1], [11], [21]]
    assert boots[:, :, 0, 0].tolist() == [[999], [999]]


def test_missing_context_is_a_format_error():
    b = _hand_batch([0, 0, 1], [0, 0, 1], context=False)
    with pytest.raises(BatchFormatError, match="context_slot"):
        rebuild_history(b)


def test_history_with_robot_counts_that_change_per_episode():
    """Envs of one actor with different robot counts (a mix of circles of 2..4 robots):
    worker -> real bytes -> rebuilt histories equal the envs' own, and no row of a robot
    absent from its episode is on the wire."""
    mix = envsim.SceneMix("c", (envsim.MixEntry("circle", 1.0, "circle",
                                                {"n_robots": (2, 4), "radius_m": 2.0}),))
    cfg = envsim.EnvConfig(max_steps=6, collision_ends="agent")
    w = RolloutWorker(0, cfg, mix, n_envs=3, fragment_steps=7, seed=5, keep_full_history=True)
    straight_ahead(w)
    try:
        counts = set()
        for _ in range(4):
            before = [env.n_robots for env in w.envs]
            b = check_fragment(w)
            counts.update(before)
            counts.update(env.n_robots for env in w.envs)
            assert b.n_agents == 4
        assert len(counts) >= 2
        assert w.stats()["env_errors"] == 0
    finally:
        w.close()
