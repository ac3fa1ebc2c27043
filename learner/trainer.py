"""The training loop: a thin process wrapper around the plain :class:`~learner.learner.Learner`.

It moves bytes from a collector (Ray actors or one in-process worker) into the learner and the
learner's weights back out, and keeps the books: decoding (a ``BatchFormatError`` drops the
batch and counts it in ``bad_batches``), policy lag (a batch more than ``max_policy_lag``
versions behind is dropped and counted in ``stale_batches``), actor deaths (counted in
``actor_restarts``; the actor gets the latest weights again), results lost on a live actor
(``lost_calls``; collected again), metrics, checkpoints and plots.

Two schedules:

- asynchronous (default): every actor always has ``inflight_per_actor`` collect calls queued;
  an update starts as soon as ``update_agent_steps`` rows are buffered, and the actor whose
  batch completed the buffer is resubmitted after the update, with the new weights;
- synchronous (``sync``): each round, every actor collects once with the same version; rounds
  repeat until the buffer is full, then one update (exactly on-policy, Algorithm 1).

A stop request (SIGTERM, Ctrl-C) ends the run after the update in progress: the signal
handler only sets a flag, which the wait for batches looks at every ``STOP_POLL_S``; a stop
while the loop waits or decodes checkpoints the last update at once, a stop during an update
checkpoints at its end, and neither waits for a validation. In ``sync`` mode the round in
progress is abandoned and its partial buffer is not trained on.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import torch

from actors import BatchFormatError, TrajectoryBatch
from actors.batch import depth_mm_range
from actors.memory import ProcessCounters
from learner import checkpoint as ckpt
from learner import config as C
from learner import ppo
from learner.collect import DIED, ERROR, LOST, Result
from learner.display import Display
from learner.episodes import EpisodeLog
from learner.learner import Learner
from learner.plots import plot_all
from learner.rundir import RunDir
from learner.validation import Validator

MAX_CONSECUTIVE_FAILURES = 5  # per actor, calls that raised (not deaths) before we give up
FINAL_EVAL_WAIT_S = 900.0  # the last update waits this long for its validation (not on stop)
STOP_POLL_S = 0.5  # the wait for a batch looks at the stop flag this often
COUNTERS = ("update", "batches", "bad_batches", "stale_batches", "actor_restarts",
            "actor_errors", "lost_calls", "wire_bytes", "wire_rows", "episodes",
            "skipped_updates")


class Trainer:
    """Runs one training job until ``run.total_steps`` agent-steps are trained.

    Args:
        cfg: the resolved config (already validated).
        run: the run directory (created).
        learner: the PPO learner.
        collector: a :class:`~learner.collect.RayCollector` or
            :class:`~learner.collect.SerialCollector`.
        arena_side_m: for the trajectory figure.
        display: progress output.
    """

    def __init__(self, cfg: C.TrainConfig, run: RunDir, learner: Learner, collector: Any,
                 arena_side_m: float, display: Display, curriculum: Any = None,
                 validator: Validator | None = None):
        self.cfg, self.run, self.learner, self.collector = cfg, run, learner, collector
        self.arena_side_m = arena_side_m
        self.display = display
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.wall_s = 0.0  # summed over the resumed parts of a run
        self.episodes = EpisodeLog()
        self.last_batches: list[TrajectoryBatch] = []
        self.failures = [0] * collector.n
        self._actors_seen: list = []  # (pid, restarts) per actor in the last actors.json
        self._t0 = time.perf_counter()
        self._wall_base = 0.0
        self._t_last = self._t0
        self._times = dict.fromkeys(("wait_s", "decode_s", "update_s", "publish_s"), 0.0)
        self._proc = ProcessCounters()  # the learner process's CPU split and page faults
        self._last_ckpt = -1
        self.stop_requested = False
        self.curriculum = curriculum  # an envsim.Curriculum, or None
        self.stage = 0
        self._last_eval_success: float | None = None
        self.validator = validator
        self._skip_reason: str | None = None
        cam = C.build_camera(cfg.env)  # depth a batch may carry: what this sensor writes
        self._depth_mm = depth_mm_range(cam.min_range_m, cam.max_range_m)
        self._stop_signal: int | None = None
        self._stop_said = False  # the stop message was shown

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        """The checkpoint: learner state, counters, episodes and the resolved config."""
        return {
            "format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION,
            "update": self.counters["update"],
            "learner": self.learner.state_dict(),
            "trainer": {"counters": dict(self.counters), "wall_s": self._wall_now(),
                        "episodes": self.episodes.state_dict(),
                        "restarts_per_actor": list(getattr(self.collector, "restarts", [0])),
                        "stage": self.stage,
                        "validation": self.validator.state_dict() if self.validator else {}},
            "config_toml": C.dumps(self.cfg),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint with the same counters and optimiser state."""
        self.learner.load_state_dict(state["learner"])
        tr = state["trainer"]
        self.counters.update({k: int(v) for k, v in tr["counters"].items()})
        self._wall_base = float(tr["wall_s"])
        self.episodes.load_state_dict(tr["episodes"])
        self._last_ckpt = self.counters["update"]
        self.stage = int(tr.get("stage", 0))
        if self.validator is not None:
            self.validator.load_state_dict(tr.get("validation", {}))
        self.collector.publish_stage(self.stage)

    def _wall_now(self) -> float:
        return self._wall_base + time.perf_counter() - self._t0

    # ------------------------------------------------------------------ loop

    def train(self) -> dict[str, Any]:
        """Collect and update until the step budget is spent; then checkpoint and plot."""
        self._t_last = time.perf_counter()
        try:
            self._publish()
            if self.learner.agent_steps < self.cfg.run.total_steps:
                self._loop_sync() if self.cfg.rollout.sync else self._loop_async()
        finally:
            self.finish()
        return {"update": self.counters["update"], "agent_steps": self.learner.agent_steps,
                "wall_s": self._wall_now(), **{k: self.counters[k] for k in COUNTERS}}

    def request_stop(self, signum: int | None = None, _frame: object = None) -> None:
        """Stop after the update in progress (SIGTERM/SIGINT handler): checkpoint, plots, exit.
        It only sets a flag (no I/O where the signal interrupted the main thread); the wait
        for batches sees it within ``STOP_POLL_S`` and checkpoints the last update, so a
        SIGKILL after a scheduler's grace period loses at most the update in progress."""
        if not self.stop_requested:
            self._stop_signal = signum
        self.stop_requested = True

    def _on_stop(self) -> None:
        """A stop was requested: say so once, and checkpoint the last update if it has none."""
        if not self._stop_said:
            self._stop_said = True
            self.display.message(f"[stop] signal {self._stop_signal}: finishing the current "
                                 "update, then checkpointing; --resume continues from there")
        if self._needs_checkpoint():
            self.checkpoint()
            self.display.message(f"[stop] checkpoint of update {self.counters['update']} "
                                 "written")

    def _needs_checkpoint(self) -> bool:
        return (self._last_ckpt != self.counters["update"]
                or not ckpt.numbered(self.run.checkpoints))

    def _wait(self, give_up_on_stop: bool = False) -> Result | None:
        """The collector's next result, waited for in slices of ``STOP_POLL_S`` so a stop
        request checkpoints the last update at once; with ``give_up_on_stop`` None then."""
        t0 = time.perf_counter()
        while True:
            if self.stop_requested:
                self._on_stop()
                if give_up_on_stop:
                    return None
            res = self.collector.wait(timeout_s=STOP_POLL_S)
            if res is not None:
                res.wait_s = time.perf_counter() - t0  # every slice, not the last one's
                return res

    def _done(self) -> bool:
        return self.stop_requested or self.learner.agent_steps >= self.cfg.run.total_steps

    def _loop_async(self) -> None:
        r = self.cfg.rollout
        for i in range(self.collector.n):
            for _ in range(r.inflight_per_actor):
                self.collector.submit(i)
        buffer: list[TrajectoryBatch] = []
        while not self._done():
            res = self._wait()
            batch = self._accept(res)
            if batch is not None:
                buffer.append(batch)
                if sum(b.n_rows for b in buffer) >= self.cfg.ppo.update_agent_steps:
                    self._update(buffer)
                    buffer = []
            if not self._done():
                self.collector.submit(res.actor)

    def _loop_sync(self) -> None:
        n = self.collector.n
        while not self._done():
            buffer: list[TrajectoryBatch] = []
            while (sum(b.n_rows for b in buffer) < self.cfg.ppo.update_agent_steps
                   and not self.stop_requested):
                for i in range(n):
                    self.collector.submit(i)
                for _ in range(n):
                    res = self._wait(give_up_on_stop=True)
                    if res is None:  # a stop: the rest of the round is not waited for
                        break
                    batch = self._accept(res)
                    if batch is not None:
                        buffer.append(batch)
            if buffer and not self.stop_requested:  # a partial buffer is not trained on
                self._update(buffer)

    # ------------------------------------------------------------------ one result

    def _accept(self, res: Result) -> TrajectoryBatch | None:
        """Decode and check one result; None when it is dropped (and counted)."""
        c = self.counters
        self._times["wait_s"] += res.wait_s
        if res.kind == DIED:
            c["actor_restarts"] += 1
            self.display.message(f"[warn] actor {res.actor} died ({type(res.error).__name__}); "
                                 "Ray restarts it and it gets the latest weights")
            self.run.write_actors(self.collector.info(), self.collector.mode)
            return None
        if res.kind == ERROR:
            c["actor_errors"] += 1
            self.failures[res.actor] += 1
            if self.failures[res.actor] >= MAX_CONSECUTIVE_FAILURES:
                raise RuntimeError(
                    f"actor {res.actor} failed {self.failures[res.actor]} collect calls in a "
                    f"row; last error: {res.error}") from res.error
            self.display.message(f"[warn] actor {res.actor} collect failed: {res.error}")
            return None
        if res.kind == LOST:
            c["lost_calls"] += 1
            self.display.message(f"[warn] a result of actor {res.actor} was lost "
                                 f"({type(res.error).__name__}); the actor is alive and "
                                 "collects again")
            return None
        self.failures[res.actor] = 0
        t0 = time.perf_counter()
        try:
            batch = TrajectoryBatch.from_bytes(res.payload, depth_mm_range=self._depth_mm)
        except BatchFormatError as e:
            c["bad_batches"] += 1
            self.display.message(f"[warn] dropped a bad batch from actor {res.actor}: {e}")
            return None
        finally:
            self._times["decode_s"] += time.perf_counter() - t0
        problem = self._inconsistent(batch, res.actor)
        if problem is not None:
            c["bad_batches"] += 1
            self.display.message(f"[warn] dropped a bad batch from actor {res.actor}: {problem}")
            return None
        lag = self.learner.version - batch.policy_version
        if batch.policy_version < 0:
            # Weights go out before every actor's first collect, so version -1 means the
            # process was restarted between calls (a SIGKILL while idle: no call failed);
            # counted unless it is a restart counted already (the death being recovered
            # from, or a call queued before the last restart counted).
            if not res.before_restart and self.collector.mark_restarted(res.actor):
                c["actor_restarts"] += 1
            self.display.message(f"[warn] actor {res.actor} came back with fresh weights (it "
                                 "was restarted between calls); sending the latest again")
            self.run.write_actors(self.collector.info(), self.collector.mode)
            c["stale_batches"] += 1
            return None
        if lag > self.cfg.rollout.max_policy_lag:
            c["stale_batches"] += 1
            return None
        c["batches"] += 1
        c["wire_bytes"] += batch.nbytes_wire
        c["wire_rows"] += batch.n_rows
        c["episodes"] += self.episodes.add(batch, c["update"] + 1)
        return batch

    def _inconsistent(self, batch: TrajectoryBatch, actor: int) -> str | None:
        """Why a well-formed batch cannot be trained on here, or None: another camera's
        geometry, another recurrent state size, a policy version the learner never
        published, or another actor's id."""
        net = self.learner.net
        want = (net.height, net.width, net.history)
        got = (batch.height, batch.width, batch.history)
        if got != want:
            return (f"its depth is {got[1]}x{got[0]} with history {got[2]}, the learner's "
                    f"network takes {want[1]}x{want[0]} with history {want[2]}")
        if batch.memory != net.memory:
            return (f"its rows carry a recurrent state of {batch.memory} (memory_in), the "
                    f"learner's network has memory {net.memory}")
        if batch.policy_version > self.learner.version:
            return (f"policy_version {batch.policy_version} is newer than the learner's "
                    f"{self.learner.version} (no such weights were published)")
        if batch.actor_id != actor:
            return f"its actor_id is {batch.actor_id} but actor {actor} sent it"
        return None

    # ------------------------------------------------------------------ one update

    def _publish(self) -> None:
        t0 = time.perf_counter()
        self.collector.publish(*self.learner.weights())
        self._times["publish_s"] += time.perf_counter() - t0

    def _update(self, buffer: list[TrajectoryBatch]) -> None:
        c = self.counters
        p = self.cfg.ppo
        # the config's rate every update, also without annealing: a resumed optimizer's
        # state would otherwise keep the checkpoint's rate over a changed ppo.lr
        self.learner.set_lr(ppo.linear_lr(p.lr, self.learner.agent_steps,
                                          self.cfg.run.total_steps, p.lr_final_frac)
                            if p.anneal_lr else p.lr)
        t0 = time.perf_counter()
        m = self.learner.train(buffer)
        self._times["update_s"] += time.perf_counter() - t0
        if "skipped" in m:
            # Nothing was applied: the weights, version and published copy stay as they were.
            c["skipped_updates"] += 1
            self._skip_reason = m["skipped"]
            self.display.message(f"[warn] update skipped ({m['skipped']}); its "
                                 f"{sum(b.n_rows for b in buffer)} rows are dropped")
            return
        c["update"] += 1
        self._publish()
        self.last_batches = buffer
        now = time.perf_counter()
        rows = sum(b.n_rows for b in buffer)
        row = {
            "update": c["update"],
            "version": self.learner.version,
            "agent_steps": self.learner.agent_steps,
            "agent_steps_per_s": rows / max(now - self._t_last, 1e-9),
            "episodes": c["episodes"],
            **self.episodes.rolling(),
            "policy_lag_mean": m.pop("policy_lag_mean"),
            "policy_lag_max": m.pop("policy_lag_max"),
            "batch_bytes_per_agent_step": c["wire_bytes"] / max(c["wire_rows"], 1),
            "batches": c["batches"],
            "bad_batches": c["bad_batches"],
            "stale_batches": c["stale_batches"],
            "actor_restarts": c["actor_restarts"],
            "actor_errors": c["actor_errors"],
            "lost_calls": c["lost_calls"],
            "skipped_updates": c["skipped_updates"],
            **({"skipped_reason": self._skip_reason} if self._skip_reason else {}),
            "wall_s": self._wall_now(),
            **m,
            **{f"time/{k}": v for k, v in self._times.items()},
            **self._actor_timing(),
            **self._proc.delta(),
        }
        if self.validator is not None:
            row.update(self._validation(c["update"]))
        if self.curriculum is not None:
            self._advance_stage(row)
        self._t_last = now
        self.run.log(row)
        self.display.update(row)
        # A stop request checkpoints at this boundary, whatever checkpoint_every says.
        if self.stop_requested:
            self._on_stop()
        elif c["update"] % self.cfg.run.checkpoint_every == 0:
            self.checkpoint()

    def _actor_timing(self) -> dict[str, float]:
        """Where the actors' time goes (never fails an update over a stats call)."""
        timing = getattr(self.collector, "actor_timing", None)
        if timing is None:
            return {}
        try:
            out = timing()
        except Exception:
            return {}
        self._count_silent_restarts()
        for i, pid, down_s in getattr(self.collector, "take_recovered", list)():
            self.display.message(f"[info] actor {i} is back (process {pid}, {down_s:.1f} s "
                                 "after it died); its collect calls go out again")
        # actors.json follows the actors' processes: rewritten when a restart is counted or a
        # (new) process id becomes known
        rows = self.collector.info()
        seen = [(r.get("pid"), r.get("restarts")) for r in rows]
        if seen != self._actors_seen:
            self.run.write_actors(rows, self.collector.mode)
            self._actors_seen = seen
        return out

    def _count_silent_restarts(self) -> int:
        """Add the restarts the collector found from a changed pid to the counters."""
        take = getattr(self.collector, "take_silent_restarts", None)
        silent = take() if take is not None else 0
        if silent:
            self.counters["actor_restarts"] += silent
            self.display.message(f"[warn] {silent} actor process(es) were restarted by Ray "
                                 "between calls (a new pid); weights and stage go out again")
        return silent

    def _validation(self, update: int) -> dict[str, Any]:
        """Numbers of a finished validation, and a new one when it is due. The last update
        of a run (of at least ``eval_every`` updates) is always validated and waited for, so
        its row holds the final numbers."""
        v = self.validator
        # (a stop signal skips it, before or during the wait: whoever sends SIGTERM wants the
        # run to end now; so does a run shorter than one validation interval, e.g. a smoke run)
        final = (not self.stop_requested
                 and self.learner.agent_steps >= self.cfg.run.total_steps
                 and update >= v.every)
        stop = self._stopping
        out = v.poll(wait_s=FINAL_EVAL_WAIT_S if final else 0.0, stop=stop)
        if (v.due(update) or final) and not self.stop_requested:
            # A copy: the live optimiser and (on CPU) net tensors change while it runs.
            out.update(v.submit(update, self.learner.weights()[0],
                                copy.deepcopy(self.state_dict())))
            if final:
                out.update(v.poll(wait_s=FINAL_EVAL_WAIT_S, stop=stop))
        self._report_eval(out)
        return out

    def _stopping(self) -> bool:
        return self.stop_requested

    def _report_eval(self, out: dict[str, Any]) -> None:
        if "eval/success_rate" in out:
            self._last_eval_success = out["eval/success_rate"]
            self.display.message(
                f"[eval] update {int(out['eval/update'])}: success {out['eval/success_rate']:.3f}"
                f", collisions {out['eval/collision_rate']:.3f}, score {out['eval/score']:.3f}"
                + (" (best)" if out.get("eval/best") else ""))
        elif "eval/error" in out:
            self.display.message(f"[warn] validation of update {int(out['eval/failed_update'])}"
                                 f" failed: {out['eval/error']}")

    def _advance_stage(self, row: dict[str, Any]) -> None:
        """Move to the next curriculum stage when this one's condition holds; the success
        rate is the latest validation's when validation runs, else the training rolling
        rate."""
        success = row.get("eval/success_rate", self._last_eval_success)
        if success is None:
            success = row.get("success_rate")
        if self.curriculum.ends(self.stage, self.learner.agent_steps, success):
            self.stage += 1
            self.collector.publish_stage(self.stage)
            label = self.curriculum.stages[self.stage].label
            self.display.message(f"[curriculum] stage {self.stage} ({label}) from update "
                                 f"{self.counters['update']}")
        row["curriculum/stage"] = self.stage

    # ------------------------------------------------------------------ end

    def checkpoint(self) -> None:
        ckpt.save_checkpoint(self.run.checkpoints, self.state_dict(),
                             keep=self.cfg.run.keep_checkpoints)
        self._last_ckpt = self.counters["update"]

    def finish(self) -> None:
        """A validation that finished since the last update (best.pt and an eval-only
        metrics row), the final checkpoint (if the last update has none), actors.json with
        stats, plots."""
        v, scored = self.validator, False
        if v is not None:
            try:
                out = v.poll(wait_s=0.0)
                scored = "eval/score" in out  # the checkpoint then carries its best score
                self._report_eval(out)
                if out:
                    self.run.log({"update": self.counters["update"], "eval_only": 1,
                                  "agent_steps": self.learner.agent_steps,
                                  "wall_s": self._wall_now(), **out})
            except Exception as e:  # never lose the checkpoint over a validation
                self.display.message(f"[warn] could not read the validation result: {e}")
            dropped = v.cancel()
            if dropped is not None:
                self.display.message(
                    f"[warn] the validation of update {dropped} was still running at the end "
                    f"and is dropped; best.pt keeps the best score so far ({v.best_score:.3f})")
        if scored or self._needs_checkpoint():
            self.checkpoint()
        try:
            self.run.write_actors(self.collector.info(with_stats=True), self.collector.mode)
            self._count_silent_restarts()  # one the run ended before its stats answered
        except Exception as e:  # never lose the checkpoint and plots over a stats call
            self.display.message(f"[warn] could not read actor stats: {e}")
        plot_all(self.run.plots, self.episodes, self.last_batches, self.run.read_metrics(),
                 self.arena_side_m)


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when available, else ``cpu``; ``cuda`` without a GPU is an error."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise C.ConfigError("run.device = 'cuda' but torch sees no CUDA device; allowed here: "
                            "cpu | auto")
    return device


def worker_seed(seed: int, update: int) -> int:
    """Actor seeds differ per resume point, so a resumed run does not replay its episodes."""
    return int(np.random.SeedSequence([seed, update]).generate_state(1)[0] % (2**31))


def max_update_rows(cfg: C.TrainConfig, max_robots: int) -> int:
    """The most rows one update can train on: batches are added until ``update_agent_steps``
    is reached, so it overshoots by one batch (async) or one round of every actor's batch
    (sync), each at most ``fragment_steps x envs_per_actor x max_robots`` rows."""
    r = cfg.rollout
    batch = r.fragment_steps * r.envs_per_actor * max_robots
    return cfg.ppo.update_agent_steps - 1 + batch * (max(r.actors, 1) if r.sync else 1)
