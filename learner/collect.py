"""Where batches come from: Ray rollout actors, or one in-process worker (serial mode).

Both collectors have the same small interface, so the training loop does not know which it
drives:

- ``publish(weights, version)``: the weights the next collect calls act with;
- ``publish_stage(k)``: the curriculum stage the next collect calls run in;
- ``submit(i)``: queue one ``collect_bytes`` call on actor ``i`` (preceded by
  ``set_weights`` when that actor has not got the published version yet);
- ``wait() -> Result``: the next finished call (bytes, or the error it ended with);
- ``info()``: one dict per actor for ``actors.json`` (id, node, pid, restarts, and
  ``max_inflight``: the most collect calls it had queued at once); ``shutdown()``;
- ``actor_timing()``: the actors' latest cumulative timers summed (env step, inference,
  collect seconds and agent-steps), without blocking: where the actors' time goes;
- ``mark_restarted(i)`` / ``take_silent_restarts()``: restarts no failed call revealed (a
  fresh-weights batch, or a new process id in an actor's stats);
- ``take_recovered()``: actors back from a failed call (actor, new pid, seconds down).

:class:`RayCollector` puts each version into the object store once (``ray.put``) and sends
actors the reference; Ray resolves it in the actor's process, so weights cross the wire once
per node, not once per call. Actors are ``ray.remote(num_cpus=1, max_restarts=-1,
max_task_retries=0)(RolloutWorker)``: Ray restarts a dead actor, the call it was running fails
(``RayActorError`` / ``ActorUnavailableError``, no silent retry), and the collector reports it
once, waits for the restarted process, re-sends the weights and goes on. A kill between calls
can fail no call at all (the queued ``set_weights`` and ``collect_bytes`` go to the new
process); comparing process ids (known from a creation-time call, then from the stats)
catches that case. A process killed while it still constructs the actor is replaced by Ray
as a retry of the creation, not a restart (Ray's own restart count stays 0, no call had run,
nothing is lost), and is not counted here either.
:class:`SerialCollector` runs the same calls in the learner's process, without Ray.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

OK, DIED, ERROR = "ok", "died", "error"


def timing_totals(stats: list[dict[str, Any]]) -> dict[str, float]:
    """``actors/*`` metrics of actor stats: per agent-step milliseconds of env stepping
    (physics + rendering), of which rendering, and of policy inference, summed over actors."""
    if not stats:
        return {}
    steps = max(sum(s.get("agent_steps", 0) for s in stats), 1)

    def ms(key: str) -> float:
        return 1e3 * sum(s.get(key, 0.0) for s in stats) / steps

    return {"actors/env_ms_per_step": ms("env_s"), "actors/render_ms_per_step": ms("render_s"),
            "actors/infer_ms_per_step": ms("inference_s"),
            "actors/collect_ms_per_step": ms("collect_s")}


@dataclass
class Result:
    """One finished collect call."""

    actor: int
    kind: str  # OK, DIED (actor process lost; Ray restarts it) or ERROR (it raised)
    payload: bytes | None = None
    error: BaseException | None = None
    wait_s: float = 0.0  # how long the learner waited for it


class SerialCollector:
    """One ``RolloutWorker`` in this process (``--actors 0``): for tests and debugging."""

    mode = "serial"

    def __init__(self, make_worker: Callable[[int], Any]):
        import torch

        self.n = 1
        threads = torch.get_num_threads()
        self.worker = make_worker(0)
        torch.set_num_threads(threads)  # the worker pins its process to 1 thread; not ours
        self.weights: Any = None
        self.version = -1
        self.sent = -1
        self.pending: list[int] = []
        self.max_inflight = 0
        self.stage = 0

    def publish(self, weights: dict, version: int) -> None:
        self.weights, self.version = weights, version

    def publish_stage(self, stage: int) -> None:
        """Curriculum stage of the next collect calls."""
        self.stage = stage

    def submit(self, i: int) -> None:
        if self.sent != self.version:
            self.worker.set_weights(self.weights, self.version)
            self.sent = self.version
        if self.worker.curriculum is not None and self.worker.stage != self.stage:
            self.worker.set_stage(self.stage)
        self.pending.append(i)
        self.max_inflight = max(self.max_inflight, len(self.pending))

    def wait(self) -> Result:
        i = self.pending.pop(0)
        t0 = time.perf_counter()
        try:
            payload = self.worker.collect_bytes()
        except Exception as e:
            return Result(i, ERROR, error=e, wait_s=time.perf_counter() - t0)
        return Result(i, OK, payload=payload, wait_s=time.perf_counter() - t0)

    def info(self, with_stats: bool = False) -> list[dict[str, Any]]:
        row: dict[str, Any] = {"actor_id": 0, "node_id": "in-process", "pid": os.getpid(),
                               "restarts": 0, "max_inflight": self.max_inflight}
        if with_stats:
            row["stats"] = self.worker.stats()
        return [row]

    def actor_timing(self) -> dict[str, float]:
        return timing_totals([self.worker.stats()])

    def mark_restarted(self, i: int) -> None:
        """An in-process worker is never restarted; nothing to do."""

    def take_recovered(self) -> list[tuple[int, int, float]]:
        """An in-process worker never dies and comes back; nothing to report."""
        return []

    def take_silent_restarts(self) -> int:
        return 0

    def shutdown(self) -> None:
        self.worker.close()


def _identity(_actor: Any) -> tuple[str, int]:
    """The actor process's Ray node id and pid (run inside the actor)."""
    import os

    import ray

    return ray.get_runtime_context().get_node_id(), os.getpid()


class RayCollector:
    """``n`` Ray actors running ``actors.RolloutWorker``.

    When an actor's call fails because its process died, :meth:`wait` reports it once
    (``DIED``) and then probes the actor until Ray has restarted it (a call made while it
    restarts fails at once with ``ActorUnavailableError``, so collect calls submitted in the
    meantime are held back and sent after the probe succeeds, with the latest weights).

    Args:
        n: number of actors.
        worker_kwargs: constructor arguments of actor ``i`` (``RolloutWorker``'s).
        env_vars: environment of the actor processes (MUJOCO_GL, thread counts).
        recovery_timeout_s: give up (RuntimeError) on an actor that is not back after this.
    """

    mode = "ray"
    PROBE_INTERVAL_S = 0.25

    def __init__(self, n: int, worker_kwargs: Callable[[int], dict[str, Any]],
                 env_vars: dict[str, str], recovery_timeout_s: float = 600.0):
        import ray

        from actors import RolloutWorker

        self.ray = ray
        remote_cls = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(RolloutWorker)
        self.n = n
        self.actors = [
            # SPREAD: one renderer per core across the whole cluster, not packed on the head.
            remote_cls.options(runtime_env={"env_vars": env_vars},
                               scheduling_strategy="SPREAD").remote(**worker_kwargs(i))
            for i in range(n)
        ]
        self.recovery_timeout_s = recovery_timeout_s
        self.restarts = [0] * n
        self.sent: list[int | None] = [None] * n
        self.stage = 0  # curriculum stage; actors start in 0 (so does a restarted one)
        self.sent_stage = [0] * n
        self.weights_ref: Any = None
        self.version = -1
        self.pending: dict[Any, int] = {}  # collect call -> actor
        # Backpressure check: collect calls in Ray per actor now, and the most there ever were.
        self.inflight = [0] * n
        self.max_inflight = [0] * n
        self.probes: dict[Any, int] = {}  # liveness probe of a recovering actor -> actor
        self.recovering: dict[int, float] = {}  # actor -> time it died
        self.deferred: dict[int, int] = {}  # actor -> collect calls held back while recovering
        self._probe_at: dict[int, float] = {}  # actor -> when to probe again
        # First in each actor's queue, so it runs in the actor's first process: its node and pid
        self._node_refs = {i: a.__ray_call__.remote(_identity) for i, a in enumerate(self.actors)}
        self.node_ids: list[str | None] = [None] * n
        self._errors = (ray.exceptions.RayActorError, ray.exceptions.ActorUnavailableError)
        self._stats_refs: dict[Any, int] = {}  # stats call in flight -> actor
        self._stats: dict[int, dict[str, Any]] = {}  # actor -> its newest answered stats
        # Each actor's process id (from its creation-time identity call, then its stats): a
        # new pid with no failed call and no fresh-weights batch is a restart Ray made
        # invisible (the calls queued at the kill went to the new process, weights included);
        # counted when its stats answer.
        self._pids: list[int | None] = [None] * n
        self._silent_restarts = 0
        self._recovered: list[tuple[int, int, float]] = []  # (actor, new pid, seconds down)

    def publish(self, weights: dict, version: int) -> None:
        self.weights_ref = self.ray.put(weights)  # once per version; actors get a reference
        self.version = version

    def publish_stage(self, stage: int) -> None:
        """Curriculum stage of the next collect calls (sent before each actor's next call)."""
        self.stage = stage

    def submit(self, i: int) -> None:
        if i in self.recovering:
            self.deferred[i] = self.deferred.get(i, 0) + 1
            return
        if self.sent[i] != self.version:
            # Ordered before the collect: calls from one caller run in submission order.
            self.actors[i].set_weights.remote(self.weights_ref, self.version)
            self.sent[i] = self.version
        if self.sent_stage[i] != self.stage:
            self.actors[i].set_stage.remote(self.stage)
            self.sent_stage[i] = self.stage
        self.pending[self.actors[i].collect_bytes.remote()] = i
        self.inflight[i] += 1
        self.max_inflight[i] = max(self.max_inflight[i], self.inflight[i])

    def mark_restarted(self, i: int) -> None:
        """Actor ``i``'s process was replaced without a failed call: count it, resend weights."""
        self.restarts[i] += 1
        self.sent[i] = None
        self.sent_stage[i] = 0
        self._forget_process(i)

    def _forget_process(self, i: int) -> None:
        """Actor ``i``'s restart is counted: its next stats answer names the new process."""
        self._pids[i] = None
        for ref, j in list(self._stats_refs.items()):
            if j == i:  # may still hold the old process's answer
                del self._stats_refs[ref]

    def take_silent_restarts(self) -> int:
        """Restarts found from a changed process id since the last call (already in
        ``info()``'s restarts; the trainer adds them to its counter)."""
        n, self._silent_restarts = self._silent_restarts, 0
        return n

    def take_recovered(self) -> list[tuple[int, int, float]]:
        """``(actor, new pid, seconds since it died)`` of each actor that came back from a
        failed call since the last call (its held-back collect calls are out again)."""
        out, self._recovered = self._recovered, []
        return out

    def _probe(self, i: int) -> None:
        self.probes[self.actors[i].__ray_call__.remote(_identity)] = i

    def _on_probe(self, ref: Any) -> None:
        i = self.probes.pop(ref)
        try:
            node, pid = self.ray.get(ref)
        except self._errors:
            if time.monotonic() - self.recovering[i] > self.recovery_timeout_s:
                raise RuntimeError(
                    f"actor {i} has not come back {self.recovery_timeout_s:.0f} s after it "
                    "died; check the Ray logs (ray logs / /tmp/ray/session_latest)") from None
            self._probe_at[i] = time.monotonic() + self.PROBE_INTERVAL_S
            return
        self.node_ids[i], self._pids[i] = node, pid  # the restarted process
        self._recovered.append((i, pid, time.monotonic() - self.recovering.pop(i)))
        for _ in range(self.deferred.pop(i, 0)):
            self.submit(i)

    def wait(self) -> Result:
        t0 = time.perf_counter()
        while True:
            now = time.monotonic()
            for i, at in list(self._probe_at.items()):
                if at <= now:
                    del self._probe_at[i]
                    self._probe(i)
            refs = [*self.pending, *self.probes]
            timeout = (max(0.0, min(self._probe_at.values()) - now) if self._probe_at
                       else None)
            if not refs:
                if timeout is None:
                    raise RuntimeError("wait() with no collect call in flight; submit() first")
                time.sleep(timeout)
                continue
            ready, _ = self.ray.wait(refs, num_returns=1, timeout=timeout)
            if not ready:
                continue
            ref = ready[0]
            if ref in self.probes:
                self._on_probe(ref)
                continue
            i = self.pending.pop(ref)
            self.inflight[i] -= 1
            try:
                payload = self.ray.get(ref)
            except self._errors as e:
                # The process is gone; Ray restarts it. Count it once, send weights and stage
                # again (a new process starts in stage 0).
                self.mark_restarted(i)
                self.recovering[i] = time.monotonic()
                self._probe(i)
                return Result(i, DIED, error=e, wait_s=time.perf_counter() - t0)
            except self.ray.exceptions.RayTaskError as e:
                return Result(i, ERROR, error=e, wait_s=time.perf_counter() - t0)
            return Result(i, OK, payload=payload, wait_s=time.perf_counter() - t0)

    def _resolve_nodes(self, timeout_s: float) -> None:
        if not self._node_refs:
            return
        refs = list(self._node_refs.values())
        ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
        for i, ref in list(self._node_refs.items()):
            if ref in ready:
                try:
                    self.node_ids[i], pid = self.ray.get(ref)
                except self._errors:
                    pass  # it died; its recovery probe records the new node
                else:
                    if self.restarts[i] == 0:  # the first process's pid, unless it was replaced
                        self._pids[i] = pid
                del self._node_refs[i]

    def info(self, with_stats: bool = False) -> list[dict[str, Any]]:
        self._resolve_nodes(timeout_s=10.0 if with_stats else 0.0)
        rows = [{"actor_id": i, "node_id": self.node_ids[i], "pid": self._pids[i],
                 "restarts": self.restarts[i], "max_inflight": self.max_inflight[i]}
                for i in range(self.n)]
        if with_stats:
            refs = [a.stats.remote() for a in self.actors]
            for row, ref in zip(rows, refs, strict=True):
                try:
                    row["stats"] = self.ray.get(ref, timeout=30)
                except Exception as e:  # a dead actor has no stats; say so
                    row["stats"] = {"error": f"{type(e).__name__}: {e}"}
                else:  # a restart the run ended too soon to see: counted here
                    self._check_pid(row["actor_id"], row["stats"].get("pid"))
                    row["restarts"] = self.restarts[row["actor_id"]]
        return rows

    def actor_timing(self) -> dict[str, float]:
        """The newest stats each actor has answered, summed; asks again (behind its queued
        collect call, so it never waits) when the previous answer is in."""
        self._resolve_nodes(timeout_s=0.0)  # the first processes' pids, to compare against
        if self._stats_refs:
            ready, _ = self.ray.wait(list(self._stats_refs), num_returns=len(self._stats_refs),
                                     timeout=0)
            for ref in ready:
                i = self._stats_refs.pop(ref)
                try:
                    self._stats[i] = st = self.ray.get(ref)
                except Exception:  # a dead actor answers later, after its restart
                    continue
                self._check_pid(i, st.get("pid"))
        if not self._stats_refs:
            for i, a in enumerate(self.actors):
                if i not in self.recovering:
                    self._stats_refs[a.stats.remote()] = i
        return timing_totals(list(self._stats.values()))

    def _check_pid(self, i: int, pid: int | None) -> None:
        """Actor ``i`` answered from process ``pid``: a new one is a restart no call showed."""
        if self._pids[i] is not None and pid != self._pids[i] and i not in self.recovering:
            self.mark_restarted(i)  # weights and stage go out again with its next call
            self._silent_restarts += 1
        self._pids[i] = pid

    def kill(self, i: int) -> None:
        """Kill actor ``i``'s process (Ray restarts it); for tests of the failure path."""
        self.ray.kill(self.actors[i], no_restart=False)

    def shutdown(self) -> None:
        for a in self.actors:
            try:
                self.ray.kill(a, no_restart=True)
            except Exception:
                pass
