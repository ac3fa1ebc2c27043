"""RayCollector under actor faults: deaths with several calls in flight, lost objects, hung
and not yet started processes, restarts counted once, and restarted processes' stage and
seeds.

The unit tests drive the real collector against ``tests/fake_ray.py`` (Ray's own error
classes, actors that die, hang or lose a result on demand); the slow tests run it on a real
local Ray with real rollout workers.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from learner import config as C
from learner.collect import DIED, LOST, OK, RayCollector
from tests.fake_ray import FakeRay, object_lost, owner_died


def fake_collector(fake: FakeRay, n: int = 2, **kw) -> RayCollector:
    col = RayCollector(n, lambda i: {"actor_id": i, "seed": i}, {}, ray=fake, **kw)
    col.publish({"w": np.zeros(1)}, 0)
    return col


def run_loop(col: RayCollector, results: int) -> list:
    """What the trainer's asynchronous loop does: each result's actor is resubmitted."""
    out = []
    for _ in range(results):
        res = col.wait()
        out.append(res)
        col.submit(res.actor)
    return out


@pytest.mark.parametrize("probes_first", [False, True])
def test_a_death_with_two_calls_in_flight_is_one_restart(probes_first):
    """Both calls in flight fail with the process; whether the probe of the restarted
    process answers before or after the second failure, one death is reported and counted,
    and both calls go out again to the new process."""
    fake = FakeRay(probes_first=probes_first)
    col = fake_collector(fake, n=1)
    col.submit(0)
    col.submit(0)
    first_pid = fake.actors[0].pid
    fake.actors[0].crash(down_probes=0 if probes_first else 2)
    results = run_loop(col, 6)
    assert [r.kind for r in results].count(DIED) == 1, results
    assert results[0].kind == DIED and all(r.kind == OK for r in results[1:])
    assert col.restarts == [1]
    assert col.inflight == [2] and col.max_inflight == [2]  # both calls out again
    new_pid = fake.actors[0].pid
    assert all(str(new_pid).encode() in r.payload for r in results[1:])
    assert col.info()[0]["pid"] == new_pid != first_pid
    assert [a for a, *_ in col.take_recovered()] == [0]


@pytest.mark.parametrize("error", [owner_died, object_lost])
def test_a_lost_object_with_its_process_is_an_actor_failure_and_the_run_goes_on(error):
    """OwnerDiedError / ObjectLostError with the process gone (a node lost with the result):
    the probe finds a new process, so the restart path: reported once, weights sent again,
    the actor collects again."""
    fake = FakeRay()
    col = fake_collector(fake)
    col.submit(0)
    col.submit(1)
    fake.actors[0].crash(error, down_probes=0)
    results = run_loop(col, 6)
    died = [r for r in results if r.kind == DIED]
    assert [r.actor for r in died] == [0] and isinstance(died[0].error, type(error()))
    assert col.restarts == [1, 0]
    assert any(r.actor == 0 and r.kind == OK for r in results[1:])
    weights = [r for r in fake.actors[0].calls if r.method == "set_weights"]
    assert weights, "the weights were not sent again after the failure"


@pytest.mark.parametrize("error", [owner_died, object_lost])
def test_a_lost_object_on_a_live_actor_is_not_a_restart(error):
    """The result is lost but the probe answers from the same process: ``LOST``, no restart
    counted, no weights sent again, and the call made again collects from that process."""
    fake = FakeRay()
    col = fake_collector(fake, n=1)
    col.submit(0)
    assert col.wait().kind == OK
    pid = fake.actors[0].pid
    col.submit(0)
    (ref,) = [r for r in fake.actors[0].calls if r.method == "collect_bytes" and not r.done]
    ref.done, ref.error = True, error()
    lost = col.wait()
    assert lost.kind == LOST and isinstance(lost.error, type(error()))
    assert col.restarts == [0] and col.recovering == {}
    col.submit(0)  # what the trainer does with any result
    again = col.wait()
    assert again.kind == OK and str(pid).encode() in again.payload
    assert len([r for r in fake.actors[0].calls if r.method == "set_weights"]) == 1


def test_a_hung_actor_is_killed_and_restarted_in_sync_mode():
    """--sync waits for every actor: one whose process answers nothing for hung_after_s is
    killed (Ray restarts it) and reported, instead of blocking the run forever."""
    fake = FakeRay()
    col = fake_collector(fake, hung_after_s=0.05)
    for i in range(2):  # one synchronous round that works
        col.submit(i)
    assert sorted(col.wait().actor for _ in range(2)) == [0, 1]
    fake.actors[1].hung = True
    for i in range(2):
        col.submit(i)
    got = [col.wait(), col.wait()]
    assert [(r.actor, r.kind) for r in got] == [(0, OK), (1, DIED)]
    assert "hung" in str(got[1].error) and fake.killed == [1]
    assert col.restarts == [0, 1]
    for i in range(2):  # the next round has both actors again
        col.submit(i)
    assert sorted((r.actor, r.kind) for r in (col.wait(), col.wait())) == [(0, OK), (1, OK)]


def test_a_hung_actor_is_found_while_the_others_answer():
    fake = FakeRay()
    col = fake_collector(fake, hung_after_s=0.05)
    assert col.wait_started(1.0) == []  # constructed: from here on the clock runs
    fake.actors[0].hung = True
    for i in range(2):
        col.submit(i)
        col.submit(i)
    deadline = time.monotonic() + 60
    died = []
    while not died and time.monotonic() < deadline:
        res = col.wait()
        col.submit(res.actor)
        died = [res] if res.kind == DIED else []
    assert died and died[0].actor == 0 and col.restarts == [1, 0]
    assert col.deferred.get(0) == 2  # both lost calls go out again once it is back


def test_an_actor_ray_has_not_started_is_not_hung():
    """An actor still waiting for a node (an autoscaler) or in its constructor answers
    nothing, not even its creation-time call: it is waited for, not killed, while the others
    collect; once it starts, its calls answer and its hung-actor clock runs."""
    fake = FakeRay()
    col = fake_collector(fake, hung_after_s=0.05)
    fake.actors[0].hung = True  # not placed yet
    for i in range(2):
        col.submit(i)
    time.sleep(0.1)
    got = run_loop(col, 20)
    assert {r.actor for r in got} == {1} and fake.killed == [] and col.restarts == [0, 0]
    assert col.wait_started(0.0) == [0]
    fake.actors[0].hung = False  # placed and constructed
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        res = col.wait()
        col.submit(res.actor)
        if res.actor == 0:
            break
    assert res.actor == 0 and res.kind == OK and col.wait_started(0.0) == []
    fake.actors[0].hung = True  # now hung for real
    time.sleep(0.1)
    died = []
    while not died and time.monotonic() < deadline:
        res = col.wait()
        col.submit(res.actor)
        died = [res] if res.kind == DIED else []
    assert died and died[0].actor == 0 and fake.killed == [0]


def test_wait_with_a_timeout_returns_none_when_nothing_answers():
    fake = FakeRay()
    col = fake_collector(fake, n=1, hung_after_s=None)
    assert col.wait_started(1.0) == []
    fake.actors[0].hung = True
    col.submit(0)
    assert col.wait(timeout_s=0.05) is None
    fake.actors[0].hung = False
    assert col.wait(timeout_s=5.0).kind == OK


def test_hung_after_s_is_a_rollout_config_key():
    assert C.resolve("default", None, {}).rollout.hung_after_s == 600.0
    cfg = C.resolve("default", None, {"rollout": {"hung_after_s": "none"}})
    assert cfg.rollout.hung_after_s is None
    with pytest.raises(C.ConfigError, match=r"rollout.hung_after_s = 0.5 is out of range"):
        C.resolve("default", None, {"rollout": {"hung_after_s": 0.5}})


def test_calls_queued_before_a_counted_restart_say_so():
    """Two calls queued when a process was replaced between calls both reach the new one;
    once the first's fresh-weights batch is counted as the restart, the second is flagged
    (it shows the same restart), and so is one queued before a restart found from a pid."""
    fake = FakeRay()
    col = fake_collector(fake, n=1)
    col.submit(0)
    col.submit(0)
    fake.actors[0].restart_quietly()
    first = col.wait()
    assert first.kind == OK and not first.before_restart
    assert col.mark_restarted(0)  # what the trainer does with a version -1 batch
    second = col.wait()
    assert second.kind == OK and second.before_restart
    col.submit(0)
    assert not col.wait().before_restart
    # a restart found from a new pid in the stats, then a batch of a call queued before it
    col.actor_timing()
    col.actor_timing()  # the stats name the process; the next ones are asked for
    col.submit(0)
    fake.actors[0].restart_quietly()
    col.actor_timing()  # they answer from the new process: counted
    assert col.take_silent_restarts() == 1
    assert col.wait().before_restart
    assert col.restarts == [2]


def test_the_trainer_counts_a_quiet_restart_with_two_calls_queued_once(tmp_path):
    """Both calls queued at the restart reach the new process and return fresh-weights
    (version -1) batches: one restart in the trainer's counters and the collector's, both
    batches dropped as stale."""
    from actors import RolloutWorker
    from learner.display import Display
    from learner.learner import Learner
    from learner.rundir import RunDir
    from learner.trainer import Trainer

    cfg = C.resolve("default", None, {
        "rollout": {"actors": 1, "envs_per_actor": 1, "fragment_steps": 2,
                    "inflight_per_actor": 2},
        "env": {"scenario": "square"},
        "run": {"run_dir": str(tmp_path / "run"), "eval_every": 0}})
    env_cfg, spec = C.build_env(cfg.env)
    worker = RolloutWorker(0, env_cfg, spec, n_envs=1, fragment_steps=2, seed=0,
                           policy_config=C.policy_options(cfg.ppo))
    fresh = worker.collect_bytes()  # its own weights, as a new process has: version -1
    worker.close()
    fake = FakeRay(payload=lambda actor: fresh)
    col = RayCollector(1, lambda i: {}, {}, ray=fake)
    run = RunDir(cfg.run.run_dir)
    run.create(cfg)
    trainer = Trainer(cfg, run, Learner(env_cfg.camera.spec, cfg.ppo, seed=0), col, 10.0,
                      Display(1, enabled=False))
    trainer._publish()
    col.submit(0)
    col.submit(0)
    fake.actors[0].restart_quietly()
    assert [trainer._accept(col.wait()) for _ in range(2)] == [None, None]
    assert trainer.counters["actor_restarts"] == 1 and col.restarts == [1]
    assert trainer.counters["stale_batches"] == 2


def test_a_result_waiting_to_be_taken_is_not_a_hang():
    """A learner busy in a long update takes results late: they are answers, not a hang."""
    fake = FakeRay()
    col = fake_collector(fake, n=1, hung_after_s=0.05)
    col.submit(0)
    time.sleep(0.1)  # the answer is in; nobody took it for longer than hung_after_s
    assert col.wait().kind == OK and fake.killed == []


# --------------------------------------------------------------------- real Ray


@pytest.fixture()
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, logging_level="ERROR")
    try:
        yield ray
    finally:
        ray.shutdown()


def two_stage_curriculum(tmp_path) -> str:
    p = tmp_path / "cur.toml"
    p.write_text('name = "two"\n[[stage]]\nscenario = "swap"\nuntil_agent_steps = 40\n'
                 '[[stage]]\nscenario = "crossing"\n')
    return str(p)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_restarted_actor_collects_in_the_current_stage_with_fresh_seeds(tmp_path,
                                                                          local_ray):
    """An actor killed between calls (no call fails: Ray restarts it and the next calls go
    to the new process): its first batch is collected in the learner's curriculum stage,
    not stage 0, and its episodes and action noise are not its first process's again."""
    import envsim
    from actors import RolloutWorker, TrajectoryBatch
    from learner import config as C
    from learner.collect import _identity
    from learner.main import actor_env_vars

    cfg = C.resolve("default", None, {"env": {"scenario": two_stage_curriculum(tmp_path)}})
    env_cfg, spec = C.build_env(cfg.env)
    assert isinstance(spec, envsim.Curriculum)
    kwargs = dict(actor_id=0, env_config=env_cfg, scenario=spec, n_envs=1, fragment_steps=6,
                  seed=11, policy_config=C.policy_options(cfg.ppo), inference="torch")
    ref_worker = RolloutWorker(**kwargs)
    weights = ref_worker.get_weights()[0]
    col = RayCollector(1, lambda i: kwargs, actor_env_vars(cfg))
    try:
        col.publish(weights, 0)
        col.publish_stage(1)
        col.submit(0)
        first = col.wait()
        assert first.kind == OK
        first_batch = TrajectoryBatch.from_bytes(first.payload)
        pid = col.ray.get(col.actors[0].stats.remote())["pid"]

        col.kill(0)  # between calls: the collector is not told
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            try:
                _, new_pid = col.ray.get(col.actors[0].__ray_call__.remote(_identity))
            except col._errors:
                time.sleep(0.25)
                continue
            if new_pid != pid:
                break
            time.sleep(0.25)
        else:
            pytest.fail("the killed actor did not come back")

        col.publish(weights, 1)  # the same weights as a new version: sent with the call
        col.submit(0)
        res = col.wait()
        assert res.kind == OK
        batch = TrajectoryBatch.from_bytes(res.payload)
        stats = col.ray.get(col.actors[0].stats.remote())
        assert stats["pid"] == new_pid and batch.policy_version == 1
        assert stats["stage"] == 1, "the restarted process collected in stage 0"
        # the same weights, stage and constructor arguments: a replay would be identical
        ref_worker.set_weights(weights, 1)
        ref_worker.set_stage(1)
        replay = TrajectoryBatch.from_bytes(ref_worker.collect_bytes())
        # (the reference replays the first process exactly: the comparison below can tell)
        assert np.array_equal(replay.action, first_batch.action)
        assert not (batch.n_rows == replay.n_rows
                    and np.array_equal(batch.action, replay.action)), \
            "the restarted process replayed its first process's seeds"
    finally:
        col.shutdown()
        ref_worker.close()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_stopped_actor_process_is_found_hung_and_restarted(local_ray):
    """A real actor process frozen with SIGSTOP (what a hung renderer looks like from
    outside) with a call in flight: the wait reports it, Ray restarts it, it collects again."""
    import os
    import signal

    from actors import TrajectoryBatch
    from learner import config as C
    from learner.main import actor_env_vars

    cfg = C.resolve("default", None, {"env": {"scenario": "square"}})
    kwargs = dict(actor_id=0, scenario="square", n_envs=1, fragment_steps=4, seed=0,
                  inference="torch")
    col = RayCollector(1, lambda i: kwargs, actor_env_vars(cfg), hung_after_s=5.0)
    try:
        from actors import RolloutWorker

        w = RolloutWorker(**kwargs)
        col.publish(w.get_weights()[0], 0)
        w.close()
        assert col.wait_started(240.0) == []  # placed and constructed: the clock may run
        col.submit(0)
        assert col.wait().kind == OK
        pid = col.ray.get(col.actors[0].stats.remote())["pid"]
        os.kill(pid, signal.SIGSTOP)  # before the call: it cannot answer
        col.submit(0)
        res = col.wait()
        assert res.kind == DIED and "hung" in str(res.error)
        assert col.restarts == [1]
        col.submit(0)
        res = col.wait()
        assert res.kind == OK and TrajectoryBatch.from_bytes(res.payload).policy_version == 0
        assert col.info()[0]["pid"] not in (None, pid)
    finally:
        col.shutdown()
