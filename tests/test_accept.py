"""Accept-time consistency: a well-formed batch that cannot be trained on here is a counted
bad batch, never a crash of the run (issue 10, item 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import envsim
from actors import BatchFormatError, RolloutWorker, TrajectoryBatch
from learner import config as C
from learner.collect import OK, Result, SerialCollector
from learner.display import Display
from learner.learner import Learner
from learner.rundir import RunDir
from learner.trainer import Trainer

torch.set_num_threads(1)


def collect(camera: envsim.CameraConfig | None = None, actor_id: int = 0, **kw) -> bytes:
    cfg = envsim.EnvConfig(camera=camera or envsim.CameraConfig(), max_steps=9,
                           collision_ends="agent")
    w = RolloutWorker(actor_id, cfg, "square", n_envs=1, fragment_steps=5, seed=0, **kw)
    try:
        w.set_weights(w.get_weights()[0], 0)
        return w.collect_bytes()
    finally:
        w.close()


@pytest.fixture()
def trainer(tmp_path):
    cfg = C.apply(C.default(), {"rollout": {"actors": 0, "max_policy_lag": 4},
                                "run": {"run_dir": str(tmp_path)}})
    run = RunDir(tmp_path)
    run.create(cfg)
    learner = Learner(envsim.CameraConfig().spec, C.PPOConfig(update_agent_steps=16,
                                                               minibatches=2), seed=0)
    collector = SerialCollector(lambda i: RolloutWorker(0, None, "square", n_envs=1,
                                                        fragment_steps=2, seed=0))
    t = Trainer(cfg, run, learner, collector, 10.0, Display(1, enabled=False))
    yield t
    collector.shutdown()


def test_wrong_geometry_is_a_bad_batch_not_a_crash(trainer):
    small = envsim.CameraConfig(width=40, height=40, history=3)
    payload = collect(small)  # decodes fine: a valid batch of another camera
    assert TrajectoryBatch.from_bytes(payload).history == 3
    assert trainer._accept(Result(0, OK, payload=payload)) is None
    assert trainer.counters["bad_batches"] == 1 and trainer.counters["batches"] == 0
    good = trainer._accept(Result(0, OK, payload=collect()))
    assert good is not None
    trainer.learner.train([good])  # the run goes on with the good one


def test_depth_the_sensor_cannot_write_is_a_bad_batch(trainer):
    """65535 mm against a 4.5 m far clip (and 1 mm against a 0.5 m near clip): decodes as
    a well-formed batch, but the configured sensor never writes it."""
    good = TrajectoryBatch.from_bytes(collect())
    for value in (65535, 4502, 1):
        b = TrajectoryBatch.from_bytes(good.to_bytes())
        b.depth_mm[0, 0, 0] = value
        assert trainer._accept(Result(0, OK, payload=b.to_bytes())) is None, value
    assert trainer.counters["bad_batches"] == 3 and trainer.counters["batches"] == 0
    b = TrajectoryBatch.from_bytes(good.to_bytes())
    b.depth_mm[0, 0, 0] = 4500  # the far clip itself (no return reads as it): valid
    assert trainer._accept(Result(0, OK, payload=b.to_bytes())) is not None
    assert trainer.counters["batches"] == 1


def test_policy_version_from_the_future_is_rejected(trainer):
    b = TrajectoryBatch.from_bytes(collect())
    b.policy_version = 2**62
    assert trainer._accept(Result(0, OK, payload=b.to_bytes())) is None
    b.policy_version = trainer.learner.version + 1
    assert trainer._accept(Result(0, OK, payload=b.to_bytes())) is None
    assert trainer.counters["bad_batches"] == 2 and trainer.counters["stale_batches"] == 0
    b.policy_version = trainer.learner.version
    assert trainer._accept(Result(0, OK, payload=b.to_bytes())) is not None


def test_actor_id_must_be_the_sender(trainer):
    # the (single, serial) actor 0 hands over a batch that says actor 3 made it
    assert trainer._accept(Result(0, OK, payload=collect(actor_id=3))) is None
    assert trainer.counters["bad_batches"] == 1
    assert trainer._accept(Result(0, OK, payload=collect(actor_id=0))) is not None


def test_episode_start_after_an_unended_row_is_rejected():
    b = TrajectoryBatch.from_bytes(collect())
    slot = b.slot
    # a row in the middle of a slot's run whose previous row did not end
    i = next(k for k in range(1, len(slot)) if slot[k] == slot[k - 1]
             and not (b.terminated[k - 1] or b.truncated[k - 1]) and not b.episode_start[k])
    b.episode_start = b.episode_start.copy()
    b.episode_start[i] = True
    with pytest.raises(BatchFormatError, match="episode_start row must follow"):
        b.validate()
    with pytest.raises(BatchFormatError, match="episode_start row must follow"):
        TrajectoryBatch.from_bytes(b.to_bytes())


def test_real_batches_with_resets_inside_fragments_still_pass(staged_scene):
    """The new check does not reject what the worker really sends: episodes that end and
    restart inside a fragment, per-robot endings, truncations."""
    cfg = envsim.EnvConfig(max_steps=4, collision_ends="agent")
    w = RolloutWorker(0, cfg, staged_scene, n_envs=2, fragment_steps=11, seed=0)
    try:
        for _ in range(3):
            b = TrajectoryBatch.from_bytes(w.collect_bytes())
            first = np.r_[True, b.slot[1:] != b.slot[:-1]]
            assert (b.episode_start & ~first).any()  # restarts inside the fragment
    finally:
        w.close()
