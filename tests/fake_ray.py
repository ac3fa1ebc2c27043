"""A stand-in for the few Ray calls :class:`learner.collect.RayCollector` makes, for unit
tests of its failure handling: actors whose processes die, hang or lose a result on demand.

Calls on a live actor answer at once (a collect call with ``b"batch <pid>"``, or what
``payload(actor)`` gives, a ``__ray_call__`` probe with ``("node", pid)``); a dead actor's
calls fail with the error the test chose; a restarting actor fails ``down_probes`` probes
before it answers again; a hung actor (or one Ray has not placed yet) answers nothing until it
is killed or let go; ``restart_quietly`` replaces the process between calls, as a kill Ray
recovers from before any call fails: the queued calls go to the new process. ``wait`` returns
the oldest ready call (``probes_first``: a ready probe before any other). ``ray.wait`` with no
timeout over calls that can never answer is an AssertionError (the real one would block
forever). The errors are Ray's own classes.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import ray.exceptions as X


def actor_died() -> BaseException:
    return X.ActorDiedError()


def unavailable() -> BaseException:
    return X.ActorUnavailableError("the actor is restarting", None)


def owner_died() -> BaseException:
    return X.OwnerDiedError("ab" * 20, None, "collect_bytes")


def object_lost() -> BaseException:
    return X.ObjectLostError("cd" * 20, None, "collect_bytes")


class Ref:
    def __init__(self, actor: Actor, method: str, args: tuple, seq: int):
        self.actor, self.method, self.args, self.seq = actor, method, args, seq
        self.done = False
        self.value: Any = None
        self.error: BaseException | None = None

    def __repr__(self) -> str:
        return f"Ref({self.method} of actor {self.actor.index})"


class _Method:
    def __init__(self, actor: Actor, name: str):
        self.actor, self.name = actor, name

    def remote(self, *args: Any) -> Ref:
        ref = Ref(self.actor, self.name, args, next(self.actor.ray.seq))
        self.actor.calls.append(ref)
        self.actor.ray.calls.append(ref)
        return ref


class Actor:
    def __init__(self, ray: FakeRay, index: int, kwargs: dict):
        self.ray, self.index, self.kwargs = ray, index, kwargs
        self.pid = next(ray.pids)
        self.hung = False
        self.down_probes = 0
        self.calls: list[Ref] = []

    def __getattr__(self, name: str) -> _Method:
        if name.startswith("__") and name != "__ray_call__":
            raise AttributeError(name)
        return _Method(self, name)

    def _answer(self, ref: Ref) -> None:
        if ref.done or self.hung:
            return
        ref.done = True
        if ref.method == "__ray_call__":
            if self.down_probes > 0:
                self.down_probes -= 1
                ref.error = unavailable()
            else:
                ref.value = ("node", self.pid)
        elif ref.method == "collect_bytes":
            ref.value = (self.ray.payload(self) if self.ray.payload is not None else
                         f"batch {self.pid} stage {ref.args[0] if ref.args else None}".encode())
        elif ref.method == "stats":
            ref.value = {"pid": self.pid}

    def crash(self, error: Any = actor_died, down_probes: int = 2) -> None:
        """The process dies: every call it has not answered fails; Ray restarts it."""
        for ref in self.calls:
            if not ref.done:
                ref.done, ref.error = True, error()
        self.calls = []
        self.hung = False
        self.pid = next(self.ray.pids)
        self.down_probes = down_probes

    def restart_quietly(self) -> None:
        """A new process with no call failing: what is queued runs in it."""
        self.pid = next(self.ray.pids)


class _ActorClass:
    def __init__(self, ray: FakeRay, cls: type):
        self.ray, self.cls = ray, cls

    def options(self, **_kw: Any) -> _ActorClass:
        return self

    def remote(self, **kwargs: Any) -> Actor:
        a = Actor(self.ray, len(self.ray.actors), kwargs)
        self.ray.actors.append(a)
        return a


class FakeRay:
    exceptions = X

    def __init__(self, probes_first: bool = False, payload: Any = None):
        self.actors: list[Actor] = []
        self.calls: list[Ref] = []
        self.pids = itertools.count(1000)
        self.seq = itertools.count()
        self.probes_first = probes_first  # wait() returns a ready probe before other calls
        self.killed: list[int] = []
        self.payload = payload  # payload(actor) -> a collect call's bytes; None: b"batch ..."

    def remote(self, **_opts: Any):
        return lambda cls: _ActorClass(self, cls)

    def put(self, obj: Any) -> tuple:
        return ("object", obj)

    def wait(self, refs: list[Ref], num_returns: int = 1, timeout: float | None = None):
        for r in refs:
            r.actor._answer(r)
        # the oldest call first, as on a real cluster where calls answer in time order
        order = sorted(refs, key=lambda r: (not (self.probes_first
                                                 and r.method == "__ray_call__"), r.seq))
        ready = [r for r in order if r.done][:num_returns]
        if len(ready) < num_returns:
            if timeout is None:
                raise AssertionError(f"ray.wait with no timeout over {refs} would block forever")
            time.sleep(min(timeout, 0.01))
        return ready, [r for r in refs if r not in ready]

    def get(self, ref: Ref, timeout: float | None = None) -> Any:
        ref.actor._answer(ref)
        if not ref.done:
            raise X.GetTimeoutError(f"{ref} did not answer")
        if ref.error is not None:
            raise ref.error
        return ref.value

    def kill(self, actor: Actor, no_restart: bool = True) -> None:
        self.killed.append(actor.index)
        actor.crash(unavailable, down_probes=1)
