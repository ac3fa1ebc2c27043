"""A stop request (SIGTERM) and validation: prompt at the final update, a checkpoint at once
between updates (written by the main flow, never inside the signal handler), a synchronous
round abandoned, and a validation pending at the stop neither lost nor waited for silently.

Real training (one in-process worker), real signals sent to this process (the trainer's own
handler runs), a real Ray task for the validation, real checkpoint files.
"""

from __future__ import annotations

import os
import signal

import pytest
import torch

from actors import RolloutWorker
from learner import checkpoint as ckpt
from learner import config as C
from learner.collect import SerialCollector
from learner.display import Display
from learner.learner import Learner
from learner.main import actor_env_vars
from learner.rundir import RunDir
from learner.trainer import Trainer
from learner.validation import BEST, Validator
from tests.test_validation import tiny_suite


class Recorder(Display):
    def __init__(self):
        super().__init__(1, enabled=False)
        self.lines: list[str] = []

    def message(self, text: str) -> None:
        self.lines.append(text)


class SignalAt(SerialCollector):
    """The in-process worker; at wait number ``at`` this process gets a real SIGTERM (while
    the trainer waits for a batch), then ``then()`` runs and that wait's slice ends with
    nothing (as a Ray wait's slice does while the batch is still being collected)."""

    def __init__(self, make, at: int, ckpt_dir, then=lambda: None):
        super().__init__(make)
        self.at, self.ckpt_dir, self.then = at, ckpt_dir, then
        self.calls = 0
        self.on_disk_at_signal: list[str] | None = None  # right after the handler ran
        self.on_disk_next: list[str] | None = None  # at the next wait after the signal

    def wait(self, timeout_s=None):
        self.calls += 1
        if self.calls == self.at:
            os.kill(os.getpid(), signal.SIGTERM)
            self.on_disk_at_signal = [p.name for p in ckpt.numbered(self.ckpt_dir)]
            self.then()
            return None
        if self.calls == self.at + 1:
            self.on_disk_next = [p.name for p in ckpt.numbered(self.ckpt_dir)]
        return super().wait(timeout_s)


def until(cond, timeout_s: float, what: str) -> None:
    """Poll cond every 0.2 s; fail naming what did not happen in timeout_s."""
    import time

    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"waited {timeout_s:.0f} s for {what}")
        time.sleep(0.2)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        yield ray
    finally:
        ray.shutdown()


def make_trainer(tmp_path, at: int, total_steps: int, update_rows: int, then=None,
                 sync: bool = False, validate: bool = True):
    cfg = C.resolve("default", None, {
        "rollout": {"actors": 0, "envs_per_actor": 1, "fragment_steps": 4, "sync": sync},
        "ppo": {"update_agent_steps": update_rows, "minibatches": 2, "epochs": 1},
        # 4 robots that all act every step: 16 rows per batch
        "env": {"scenario": "square", "collision_ends": "episode"},
        "run": {"run_dir": str(tmp_path / "run"), "total_steps": total_steps,
                "checkpoint_every": 1000, "eval_every": 1,
                "eval_suite": tiny_suite(tmp_path)}})
    env_cfg, spec = C.build_env(cfg.env)
    run = RunDir(cfg.run.run_dir)
    run.create(cfg)
    learner = Learner(env_cfg.camera.spec, cfg.ppo, seed=0)
    col = SignalAt(lambda i: RolloutWorker(0, env_cfg, spec, n_envs=1, fragment_steps=4,
                                           seed=0, policy_config=C.policy_options(cfg.ppo)),
                   at, run.checkpoints, then or (lambda: None))
    validator = Validator(cfg, run.checkpoints, actor_env_vars(cfg)) if validate else None
    display = Recorder()
    trainer = Trainer(cfg, run, learner, col, 10.0, display, validator=validator)
    return trainer, run, col, display


def train_with_handler(trainer):
    old = signal.signal(signal.SIGTERM, trainer.request_stop)
    try:
        return trainer.train()
    finally:
        signal.signal(signal.SIGTERM, old)
        trainer.collector.shutdown()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_sigterm_checkpoints_at_once_and_the_final_update_does_not_wait(tmp_path, ray_local):
    """SIGTERM while the trainer waits for the batch of its final update: the handler writes
    nothing, update 1 is on disk before the wait goes on (checkpoint_every is 1000), the
    final update runs but neither waits for a validation nor starts one, and the run ends
    checkpointed at update 2."""
    trainer, run, col, display = make_trainer(tmp_path, at=2, total_steps=32, update_rows=16)
    summary = train_with_handler(trainer)
    assert col.on_disk_at_signal == [], col.on_disk_at_signal
    assert col.on_disk_next == [ckpt.numbered_name(1)], col.on_disk_next
    rows = run.read_metrics()
    assert [r["update"] for r in rows if not r.get("eval_only")] == [1, 2]
    assert summary["update"] == 2
    # update 2 was not validated: its row was not held back, and none was started after it
    assert all(r.get("eval/update") != 2.0 for r in rows), rows
    state = ckpt.load_checkpoint(run.checkpoints / ckpt.LATEST)
    assert state["update"] == 2 and state["learner"]["agent_steps"] == 32
    # update 1's validation either came in (at update 2 or at the end: one row has its
    # numbers) or was still running at the end and is said to be dropped, never silently
    came = [m for m in display.lines if m.startswith("[eval] update 1:")]
    dropped = [m for m in display.lines if "is dropped" in m]
    assert len(came) + len(dropped) == 1, display.lines
    scored = [r for r in rows if r.get("eval/update") == 1.0]
    if came:
        assert len(scored) == 1 and (run.checkpoints / BEST).exists()
    else:
        assert "validation of update 1 was still running" in dropped[0] and scored == []


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_stop_in_sync_mode_abandons_the_round_and_its_partial_buffer(tmp_path):
    """--sync, a SIGTERM while the round waits for its batch: nothing more is waited for, the
    buffer (one batch of the three an update needs) is not trained on, and the last update
    (none: update 0) is checkpointed."""
    trainer, run, col, display = make_trainer(tmp_path, at=2, total_steps=96, update_rows=48,
                                              sync=True, validate=False)
    summary = train_with_handler(trainer)
    assert col.calls == 2, "the round went on waiting after the stop"
    assert summary["update"] == 0 and summary["agent_steps"] == 0
    assert run.read_metrics() == []
    assert [p.name for p in ckpt.numbered(run.checkpoints)] == [ckpt.numbered_name(0)]
    assert any(m.startswith("[stop] checkpoint of update 0") for m in display.lines)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_finish_drops_a_validation_still_running_and_says_so(tmp_path, ray_local):
    """A validation that will not finish before the end: finish() cancels it, says so and
    keeps going (checkpoint, actors.json, plots); no metrics row claims its numbers."""
    import ray

    trainer, run, col, display = make_trainer(tmp_path, at=0, total_steps=16, update_rows=16)

    started = tmp_path / "never.pid"

    @ray.remote(num_cpus=0)
    def never(path: str) -> dict:
        import os
        import time

        with open(path + ".tmp", "w") as f:
            f.write(str(os.getpid()))
        os.replace(path + ".tmp", path)
        time.sleep(3600)
        return {}

    ref = never.remote(str(started))
    # Cancelling a task Ray has pushed to a worker that has not begun it can be lost
    # (ray-project/ray#24359); a validation at the end of a run is always already running.
    until(started.exists, 300, "the validation task to start")
    pid = int(started.read_text())
    trainer.validator._pending = (ref, 7, trainer.state_dict())
    trainer.finish()
    col.shutdown()
    assert any("the validation of update 7 was still running at the end and is dropped" in m
               for m in display.lines), display.lines
    assert trainer.validator._pending is None and not (run.checkpoints / BEST).exists()
    assert run.read_metrics() == []
    assert [p.name for p in ckpt.numbered(run.checkpoints)] == [ckpt.numbered_name(0)]
    until(lambda: not _alive(pid), 120, "the cancelled validation's worker to exit")
    with pytest.raises((ray.exceptions.TaskCancelledError, ray.exceptions.WorkerCrashedError)):
        ray.get(ref, timeout=120)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_validation_finished_before_the_stop_still_writes_best_pt(tmp_path, ray_local):
    """Validation of update 1 finishes after update 1's row, the stop comes before update 2:
    its result is taken at the end (best.pt, the message, the checkpoint's best score)."""
    import ray

    holder: dict = {}

    def finish_validation() -> None:
        pending = holder["trainer"].validator._pending
        assert pending is not None and pending[1] == 1
        ray.wait([pending[0]], timeout=500)

    trainer, run, col, display = make_trainer(tmp_path, at=3, total_steps=96, update_rows=32,
                                              then=finish_validation)
    holder["trainer"] = trainer
    summary = train_with_handler(trainer)
    assert summary["update"] == 1
    best = torch.load(run.checkpoints / BEST, weights_only=True)
    assert best["update"] == 1 and best["validation"]["eval/update"] == 1.0
    assert any(m.startswith("[eval] update 1") for m in display.lines), display.lines
    # its numbers are in metrics.jsonl too: a row of their own after update 1's
    rows = run.read_metrics()
    assert [r["update"] for r in rows] == [1, 1] and "eval/update" not in rows[0]
    assert rows[1]["eval_only"] == 1 and rows[1]["eval/update"] == 1.0
    assert rows[1]["eval/score"] == best["validation"]["eval/score"]
    state = ckpt.load_checkpoint(run.checkpoints / ckpt.LATEST)
    assert state["trainer"]["validation"]["best_score"] == best["validation"]["eval/score"]
