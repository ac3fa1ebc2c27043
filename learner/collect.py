"""Where batches come from: Ray rollout actors, or one in-process worker (serial mode).

Both collectors have the same small interface, so the training loop does not know which it
drives:

- ``publish(weights, version)``: the weights the next collect calls act with;
- ``publish_stage(k)``: the curriculum stage the next collect calls run in;
- ``submit(i)``: queue one ``collect_bytes`` call on actor ``i`` (preceded by
  ``set_weights`` when that actor has not got the published version yet);
- ``wait(timeout_s=None) -> Result | None``: the next finished call (bytes, or the error it
  ended with); None when ``timeout_s`` passed first (the serial collector runs its call to the
  end);
- ``info()``: one dict per actor for ``actors.json`` (id, node, pid, restarts, and
  ``max_inflight``: the most collect calls it had queued at once); ``shutdown()``;
- ``actor_timing()``: the actors' latest cumulative timers summed (env step, inference,
  collect seconds and agent-steps), without blocking: where the actors' time goes;
- ``mark_restarted(i) -> bool`` / ``take_silent_restarts()``: restarts no failed call revealed
  (a fresh-weights batch, or a new process id in an actor's stats); ``mark_restarted`` says
  whether it counted one (a result with ``before_restart`` set came from a call queued before
  the last restart counted: its fresh-weights batch shows that restart again, not a new one);
- ``take_recovered()``: actors back from a failed call (actor, new pid, seconds down).

:class:`RayCollector` puts each version into the object store once (``ray.put``) and sends
actors the reference; Ray resolves it in the actor's process, so weights cross the wire once
per node, not once per call. Actors are ``ray.remote(num_cpus=1, max_restarts=-1,
max_task_retries=0)(RolloutWorker)``: Ray restarts a dead actor, the calls it had queued fail
(``RayActorError`` / ``ActorUnavailableError``, no silent retry), and the collector reports it
once, waits for the restarted process, re-sends the weights, queues the lost calls again and
goes on. A result lost on its own (``ObjectLostError`` and its subclasses such as
``OwnerDiedError``) is a death only when a liveness probe finds a new process (or none);
from the same process it is reported ``LOST`` and the call is simply made again. An actor
that answers nothing for ``hung_after_s`` while it has calls in flight is killed and handled
the same way, so a hung process cannot stall ``--sync``; its clock starts once its
creation-time call has answered (Ray may take long to place an actor on an autoscaling
cluster, and the constructor runs first). Each collect call carries the curriculum stage, and
a restarted process draws fresh seeds. A kill between calls can fail no call at all (the
queued ``set_weights`` and ``collect_bytes`` go to the new process); comparing process ids
(known from the creation-time call, then from the stats) catches that case. A process
killed while it still constructs the actor is replaced by Ray as a retry of the creation, not
a restart (Ray's own restart count stays 0, no call had run, nothing is lost), and is not
counted here either.
:class:`SerialCollector` runs the same calls in the learner's process, without Ray.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

OK, DIED, ERROR, LOST = "ok", "died", "error", "lost"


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
    kind: str  # OK, DIED (actor process lost; Ray restarts it), ERROR (it raised) or LOST
    # (its result was lost, the actor lives on: submit it again)
    payload: bytes | None = None
    error: BaseException | None = None
    wait_s: float = 0.0  # how long the learner waited for it
    before_restart: bool = False  # queued before the actor's last counted restart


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

    def wait(self, timeout_s: float | None = None) -> Result:
        """The next call, run now to its end (``timeout_s`` cannot cut it short)."""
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

    def mark_restarted(self, i: int) -> bool:
        """An in-process worker is not restarted by anyone; a fresh-weights batch still
        counts (True) as the restart it shows."""
        return True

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


# Ray errors that mean a call is lost with its actor's process or node (the restart path),
# not that the call raised: a dead or restarting actor, an object lost with its node or
# owner, a worker or node that crashed, a worker killed for memory.
ACTOR_FAILURES = ("RayActorError", "ActorUnavailableError", "ObjectLostError",
                  "WorkerCrashedError", "NodeDiedError", "OutOfMemoryError")


def actor_failures(ray: Any) -> tuple[type[BaseException], ...]:
    """The :data:`ACTOR_FAILURES` classes this Ray has."""
    return tuple(getattr(ray.exceptions, n) for n in ACTOR_FAILURES
                 if hasattr(ray.exceptions, n))


def restart_seed(seed: int) -> int:
    """A fresh seed for a restarted actor process, so it does not replay its first
    process's episodes and action noise."""
    import secrets

    import numpy as np

    return int(np.random.SeedSequence([int(seed), secrets.randbits(64)]).generate_state(1)[0]
               % (2**31))


def _rollout_actor_class() -> type:
    """``RolloutWorker`` as Ray constructs it: a process Ray restarted gets fresh seeds."""
    from actors import RolloutWorker

    class RayRolloutWorker(RolloutWorker):
        def __init__(self, **kwargs: Any):
            import warnings

            import ray

            with warnings.catch_warnings():  # Ray's own use of a deprecated id inside it
                warnings.simplefilter("ignore")
                again = ray.get_runtime_context().was_current_actor_reconstructed
            if again:
                kwargs["seed"] = restart_seed(kwargs.get("seed", 0))
            super().__init__(**kwargs)

    RayRolloutWorker.__name__ = RayRolloutWorker.__qualname__ = "RolloutWorker"
    return RayRolloutWorker


class RayCollector:
    """``n`` Ray actors running ``actors.RolloutWorker``.

    When an actor's call fails because its process died, :meth:`wait` reports it once
    (``DIED``) and then probes the actor until Ray has restarted it (a call made while it
    restarts fails at once with ``ActorUnavailableError``, so collect calls submitted in the
    meantime are held back and sent after the probe succeeds, with the latest weights). The
    other calls lost in the same death (``rollout.inflight_per_actor`` > 1) are not reported
    again: they are queued again for the restarted process. A lost result is checked with a
    probe first: ``DIED`` when the probe finds a new process or none, else ``LOST`` (nothing
    counted as a restart). An actor with calls in flight that answers none for
    ``hung_after_s`` after its creation-time call answered is killed (Ray restarts it) and
    reported ``DIED``, so one hung process cannot stall a run; one Ray has not placed or
    constructed yet is waited for. Every collect call carries the curriculum stage, so a
    restarted process collects in the current stage from its first call.

    Args:
        n: number of actors.
        worker_kwargs: constructor arguments of actor ``i`` (``RolloutWorker``'s).
        env_vars: environment of the actor processes (MUJOCO_GL, thread counts).
        recovery_timeout_s: give up (RuntimeError) on an actor that is not back after this.
        hung_after_s: kill an actor that answers no call for this long while it has calls
            in flight (counted from when its creation-time call answered); None never does.
        ray: the Ray module (tests pass a stand-in); None imports it.
    """

    mode = "ray"
    PROBE_INTERVAL_S = 0.25

    def __init__(self, n: int, worker_kwargs: Callable[[int], dict[str, Any]],
                 env_vars: dict[str, str], recovery_timeout_s: float = 600.0,
                 hung_after_s: float | None = 600.0, ray: Any = None):
        if ray is None:
            import ray

        self.ray = ray
        remote_cls = ray.remote(num_cpus=1, max_restarts=-1,
                                max_task_retries=0)(_rollout_actor_class())
        self.n = n
        self.actors = [
            # SPREAD: one renderer per core across the whole cluster, not packed on the head.
            remote_cls.options(runtime_env={"env_vars": env_vars},
                               scheduling_strategy="SPREAD").remote(**worker_kwargs(i))
            for i in range(n)
        ]
        self.recovery_timeout_s = recovery_timeout_s
        self.hung_after_s = hung_after_s
        self.restarts = [0] * n
        self.sent: list[int | None] = [None] * n
        self.stage = 0  # curriculum stage; sent with every collect call
        self.weights_ref: Any = None
        self.version = -1
        self.pending: dict[Any, int] = {}  # collect call -> actor
        # Restarts counted per actor (deaths and silent ones); a call submitted before the last
        # one (its epoch is older) that fails was lost in that death, already counted, and its
        # fresh-weights batch shows that restart again.
        self._epoch = [0] * n
        self._call_epoch: dict[Any, int] = {}  # collect call -> its actor's epoch at submit
        self._progress_at = [0.0] * n  # when actor i last answered or became busy
        # Backpressure check: collect calls in Ray per actor now, and the most there ever were.
        self.inflight = [0] * n
        self.max_inflight = [0] * n
        self.probes: dict[Any, int] = {}  # liveness probe of a recovering actor -> actor
        self.recovering: dict[int, float] = {}  # actor -> time it died
        self.deferred: dict[int, int] = {}  # actor -> collect calls held back while recovering
        self._probe_at: dict[int, float] = {}  # actor -> when to probe again
        # Liveness check of an actor whose result was lost -> (actor, its pid then, its epoch)
        self._checks: dict[Any, tuple[int, int | None, int]] = {}
        self._lost: dict[int, list[BaseException]] = {}  # actor -> its lost results' errors
        # First in each actor's queue, so it runs in the actor's first process: its node and pid
        self._node_refs = {i: a.__ray_call__.remote(_identity) for i, a in enumerate(self.actors)}
        self.node_ids: list[str | None] = [None] * n
        self._errors = actor_failures(ray)
        self._object_lost = getattr(ray.exceptions, "ObjectLostError", ())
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
        """Curriculum stage of the next collect calls (each call carries it)."""
        self.stage = stage

    def submit(self, i: int) -> None:
        if i in self.recovering:
            self.deferred[i] = self.deferred.get(i, 0) + 1
            return
        if self.sent[i] != self.version:
            # Ordered before the collect: calls from one caller run in submission order.
            self.actors[i].set_weights.remote(self.weights_ref, self.version)
            self.sent[i] = self.version
        ref = self.actors[i].collect_bytes.remote(self.stage)
        self.pending[ref] = i
        self._call_epoch[ref] = self._epoch[i]
        if self.inflight[i] == 0:
            self._progress_at[i] = time.monotonic()
        self.inflight[i] += 1
        self.max_inflight[i] = max(self.max_inflight[i], self.inflight[i])

    def mark_restarted(self, i: int) -> bool:
        """Actor ``i``'s process was replaced without a failed call: count it, resend weights.
        False (nothing counted) while a reported death of ``i`` is still recovering. The calls
        queued before it answer with ``before_restart`` set."""
        if i in self.recovering:
            return False
        self.restarts[i] += 1
        self._epoch[i] += 1
        self.sent[i] = None
        self._forget_process(i)
        return True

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
        if i not in self.recovering:
            return  # an answer for a recovery already over
        try:
            node, pid = self.ray.get(ref)
        except self._errors:
            self._check_recovery(i, time.monotonic())
            self._probe_at[i] = time.monotonic() + self.PROBE_INTERVAL_S
            return
        self.node_ids[i], self._pids[i] = node, pid  # the restarted process
        self._recovered.append((i, pid, time.monotonic() - self.recovering.pop(i)))
        for _ in range(self.deferred.pop(i, 0)):
            self.submit(i)

    def _check_recovery(self, i: int, now: float) -> None:
        if now - self.recovering[i] > self.recovery_timeout_s:
            raise RuntimeError(
                f"actor {i} has not come back {self.recovery_timeout_s:.0f} s after it "
                "died; check the Ray logs (ray logs / /tmp/ray/session_latest)")

    def _died(self, i: int) -> None:
        """Actor ``i``'s process is gone (Ray restarts it): count it once, resend the
        weights to the new process, probe until it answers."""
        self.mark_restarted(i)
        self.recovering[i] = time.monotonic()
        self._probe(i)

    def _requeue(self, i: int) -> None:
        """Queue again a collect call lost in a death already reported."""
        if i in self.recovering:
            self.deferred[i] = self.deferred.get(i, 0) + 1
        else:
            self.submit(i)

    def _started(self, i: int) -> bool:
        """Whether actor ``i``'s creation-time call has answered (Ray placed it and ran its
        constructor); until then its clock for ``hung_after_s`` does not run."""
        return i not in self._node_refs

    def _on_identity(self, i: int, now: float) -> None:
        """Actor ``i``'s creation-time call answered: its node and first pid; its collect
        calls start running now."""
        ref = self._node_refs.pop(i)
        try:
            node, pid = self.ray.get(ref)
        except self._errors:
            pass  # it died; the failed collect call or its recovery probe says so
        else:
            self.node_ids[i] = node
            if self.restarts[i] == 0:  # the first process's pid, unless it was replaced
                self._pids[i] = pid
        self._progress_at[i] = now

    def _timed(self, i: int) -> bool:
        """Whether actor ``i`` is on the hung-actor clock: calls (or a lost result's check)
        in flight, started, not recovering."""
        return ((self.inflight[i] > 0 or i in self._lost) and self._started(i)
                and i not in self.recovering)

    def _hung(self, now: float) -> int | None:
        """An actor with calls in flight that answered nothing for ``hung_after_s`` (an
        answer that is in but not yet taken is an answer)."""
        if self.hung_after_s is None:
            return None
        for i in range(self.n):
            if self._timed(i) and now - self._progress_at[i] > self.hung_after_s:
                mine = [ref for ref, j in self.pending.items() if j == i]
                mine += [ref for ref, (j, *_) in self._checks.items() if j == i]
                ready, _ = self.ray.wait(mine, num_returns=len(mine), timeout=0)
                if not ready:
                    return i
                self._progress_at[i] = now
        return None

    def _declare_hung(self, i: int, t0: float) -> Result:
        """Kill hung actor ``i`` (Ray restarts it); its calls in flight are lost: one
        ``DIED`` result, the others queued again for the restarted process."""
        lost = [ref for ref, j in self.pending.items() if j == i]
        for ref in lost:
            del self.pending[ref]
            self._call_epoch.pop(ref, None)
        for ref in [ref for ref, (j, *_) in self._checks.items() if j == i]:
            del self._checks[ref]
        n_lost = len(lost) + len(self._lost.pop(i, []))  # with results lost before it hung
        self.inflight[i] = 0
        try:
            self.ray.kill(self.actors[i], no_restart=False)
        except Exception:  # already gone: Ray restarts it all the same
            pass
        self._died(i)
        self.deferred[i] = self.deferred.get(i, 0) + n_lost - 1
        err = TimeoutError(f"actor {i} answered no collect call for {self.hung_after_s:.0f} s "
                           "(hung); it was killed and Ray restarts it")
        return Result(i, DIED, error=err, wait_s=time.perf_counter() - t0)

    def _deadline(self, now: float) -> float | None:
        """Seconds until the next probe, recovery limit or hung-actor limit; None: none."""
        times = list(self._probe_at.values())
        times += [t + self.recovery_timeout_s for t in self.recovering.values()]
        if self.hung_after_s is not None:
            times += [self._progress_at[i] + self.hung_after_s for i in range(self.n)
                      if self._timed(i)]
        return max(0.0, min(times) - now) if times else None

    def _check_lost(self, i: int, error: BaseException) -> None:
        """A result of actor ``i`` was lost: probe it (behind its queued calls) to tell a lost
        object on a live process from a death."""
        self._resolve_nodes(timeout_s=0.0)  # the process it had, to compare with
        if i not in self._lost:
            self._checks[self.actors[i].__ray_call__.remote(_identity)] = (
                i, self._pids[i], self._epoch[i])
        self._lost.setdefault(i, []).append(error)

    def _on_check(self, ref: Any, t0: float) -> Result | None:
        """A lost result's probe answered: the same process -> ``LOST`` (the other lost calls
        go out again), a new one or none -> ``DIED``; nothing when a restart of that actor was
        counted meanwhile (the lost calls are queued again)."""
        i, pid, epoch = self._checks.pop(ref)
        errors = self._lost.pop(i)
        if epoch != self._epoch[i]:
            for _ in errors:
                self._requeue(i)
            return None
        try:
            _, now_pid = self.ray.get(ref)
        except self._errors:
            now_pid = None
        if pid is not None and now_pid == pid:
            for _ in errors[1:]:
                self.submit(i)
            return Result(i, LOST, error=errors[0], wait_s=time.perf_counter() - t0)
        self._died(i)
        self.deferred[i] = self.deferred.get(i, 0) + len(errors) - 1
        return Result(i, DIED, error=errors[0], wait_s=time.perf_counter() - t0)

    def wait_started(self, timeout_s: float) -> list[int]:
        """Wait up to ``timeout_s`` for every actor's creation-time call (Ray placed it and
        ran its constructor); returns the actors still not started."""
        self._resolve_nodes(timeout_s)
        return sorted(self._node_refs)

    def wait(self, timeout_s: float | None = None) -> Result | None:
        """The next finished collect call; None when ``timeout_s`` passes first."""
        t0 = time.perf_counter()
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            for i in list(self.recovering):
                self._check_recovery(i, now)
            hung = self._hung(now)
            if hung is not None:
                return self._declare_hung(hung, t0)
            for i, at in list(self._probe_at.items()):
                if at <= now:
                    del self._probe_at[i]
                    self._probe(i)
            # creation-time calls of busy actors: their answer starts the hung-actor clock
            starting = {ref: i for i, ref in self._node_refs.items() if self.inflight[i]}
            refs = [*self.pending, *self.probes, *self._checks, *starting]
            timeout = self._deadline(now)
            if end is not None:
                timeout = max(0.0, end - now) if timeout is None else min(timeout,
                                                                          max(0.0, end - now))
            if not refs:
                if timeout is None:
                    raise RuntimeError("wait() with no collect call in flight; submit() first")
                time.sleep(timeout)
                ready = []
            else:
                ready, _ = self.ray.wait(refs, num_returns=1, timeout=timeout)
            if not ready:
                if end is not None and time.monotonic() >= end:
                    return None
                continue  # a probe or a limit is due
            ref = ready[0]
            if ref in self.probes:
                self._on_probe(ref)
                continue
            if ref in starting:
                self._on_identity(starting[ref], time.monotonic())
                continue
            if ref in self._checks:
                res = self._on_check(ref, t0)
                if res is not None:
                    return res
                continue
            i = self.pending.pop(ref)
            epoch = self._call_epoch.pop(ref, self._epoch[i])
            self.inflight[i] -= 1
            self._progress_at[i] = time.monotonic()
            try:
                payload = self.ray.get(ref)
            except self._errors as e:
                if epoch != self._epoch[i]:
                    self._requeue(i)  # lost in the death reported already; not a new one
                    continue
                if isinstance(e, self._object_lost):
                    self._check_lost(i, e)  # a death only if the process is not the same
                    continue
                # The process (or its node) is gone; Ray restarts it.
                self._died(i)
                return Result(i, DIED, error=e, wait_s=time.perf_counter() - t0)
            except self.ray.exceptions.RayTaskError as e:
                return Result(i, ERROR, error=e, wait_s=time.perf_counter() - t0)
            return Result(i, OK, payload=payload, wait_s=time.perf_counter() - t0,
                          before_restart=epoch != self._epoch[i])

    def _resolve_nodes(self, timeout_s: float) -> None:
        if not self._node_refs:
            return
        refs = list(self._node_refs.values())
        ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
        for i, ref in list(self._node_refs.items()):
            if ref in ready:
                self._on_identity(i, time.monotonic())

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
