"""Periodic validation during training: the current weights on a suite's validation seeds.

Every ``run.eval_every`` updates the trainer snapshots its weights (and the whole checkpoint
state) and a :class:`Validator` scores them deterministically with
:func:`evaluation.suite.run_suite` on ``run.eval_suite``'s *validation* seeds (the reported
results use its *test* seeds, so checkpoint selection never sees them). With Ray the
evaluation is a Ray task beside the actors (``num_cpus=0``: it shares the cores, but the
learner and the actors never wait for it); at most one runs at a time, and a due validation
is skipped (counted in ``eval/skipped``) while one is still running. Serially (``--actors
0``) it runs in the learner's process.

When a result arrives its numbers go into that update's metrics row as ``eval/*``
(``eval/update`` is the update that was scored, ``eval/score`` the mean success over the
suite's scenes) and, when ``eval/score`` is the best so far, the snapshot is written to
``checkpoints/best.pt`` (an ordinary checkpoint: ``python -m evaluation --policy`` and
``learner.export`` read it). A resumed run keeps ``best.pt``'s score as the bar when it is
better than its checkpoint's (a validation may have finished after that checkpoint). At the
end of a run a finished validation is still taken; one still running is cancelled and said so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from learner import checkpoint as ckpt

BEST = "best.pt"


def validate(weights: dict, config_toml: str, suite: str, episodes: int | None,
             envs: int) -> dict[str, float]:
    """Score numpy ``weights`` of a run with config ``config_toml`` on ``suite``'s
    validation seeds; flat ``eval/*`` numbers."""
    import envsim  # noqa: F401  (picks the GL backend before MuJoCo loads)
    from actors import PolicyConfig, load_numpy_state_dict
    from evaluation.core import Policy, eval_env_config
    from evaluation.suite import run_suite
    from learner import config as C

    cfg = C.loads(config_toml)
    camera = eval_env_config(cfg, max_steps=1).camera
    net = PolicyConfig(**C.policy_options(cfg.ppo)).build(camera.spec)
    load_numpy_state_dict(net, weights)
    net.eval()
    res = run_suite(Policy("training", net=net, train_config=cfg), suite, split="validation",
                    episodes=episodes, envs=envs, details=False)
    out = {f"eval/{k}": float(res["overall"][k])
           for k in ("success_rate", "collision_rate", "timeout_rate", "extra_time_s")
           if res["overall"].get(k) is not None}
    scenes = res["scenes"]
    out["eval/score"] = sum(r["success_rate"] for r in scenes.values()) / len(scenes)
    for label, r in scenes.items():
        out[f"eval/{label}/success_rate"] = float(r["success_rate"])
        out[f"eval/{label}/collision_rate"] = float(r["collision_rate"])
    out["eval/wall_s"] = float(res["wall_s"])
    return out


class Validator:
    """Runs :func:`validate` every ``cfg.run.eval_every`` updates and keeps ``best.pt``.

    Args:
        cfg: the resolved training config.
        ckpt_dir: the run's ``checkpoints/``.
        env_vars: the Ray task's environment (as the actors'); None runs in-process.
    """

    def __init__(self, cfg: Any, ckpt_dir: str | Path, env_vars: dict[str, str] | None):
        self.cfg = cfg
        self.every = cfg.run.eval_every
        self.ckpt_dir = Path(ckpt_dir)
        self.env_vars = env_vars
        self.best_score = float("-inf")
        self.skipped = 0
        self._pending: Any = None  # (ray ref, update, state)
        self._remote: Any = None

    @property
    def enabled(self) -> bool:
        return self.every > 0

    def due(self, update: int) -> bool:
        return self.enabled and update % self.every == 0

    def submit(self, update: int, weights: dict, state: dict[str, Any]) -> dict[str, float]:
        """Start a validation of ``weights`` (update ``update``; ``state`` is its checkpoint).
        In-process it runs now and its numbers are returned; with Ray they come from
        :meth:`poll` later."""
        r = self.cfg.run
        episodes = r.eval_episodes or None
        if self.env_vars is None:
            res = validate(weights, state["config_toml"], r.eval_suite, episodes, r.eval_envs)
            return self._finish(update, state, res)
        if self._pending is not None:
            self.skipped += 1
            return {"eval/skipped": float(self.skipped)}
        import ray

        if self._remote is None:
            self._remote = ray.remote(num_cpus=0, max_retries=0)(validate).options(
                runtime_env={"env_vars": self.env_vars})
        ref = self._remote.remote(weights, state["config_toml"], r.eval_suite, episodes,
                                  r.eval_envs)
        self._pending = (ref, update, state)
        return {}

    POLL_SLICE_S = 0.5  # a wait is cut into slices this long, to see a stop request

    def poll(self, wait_s: float = 0.0, stop: Callable[[], bool] | None = None
             ) -> dict[str, float]:
        """The numbers of a finished Ray validation (empty while none has finished); waits
        up to ``wait_s``, less once ``stop()`` is true (a stop request ends the wait)."""
        if self._pending is None:
            return {}
        import ray

        ref, update, state = self._pending
        deadline = time.monotonic() + wait_s
        while True:
            left = max(0.0, deadline - time.monotonic())
            ready, _ = ray.wait([ref], timeout=min(left, self.POLL_SLICE_S))
            if ready or left <= 0.0 or (stop is not None and stop()):
                break
        if not ready:
            return {}
        self._pending = None
        try:
            res = ray.get(ref)
        except Exception as e:  # a failed validation must not stop training; say so
            return {"eval/failed_update": float(update), "eval/error": str(e)[:300]}
        return self._finish(update, state, res)

    def cancel(self) -> int | None:
        """Stop waiting for a running Ray validation (and cancel it); its update, or None."""
        if self._pending is None:
            return None
        ref, update, _ = self._pending
        self._pending = None
        try:
            import ray

            ray.cancel(ref, force=True)
        except Exception:  # finished or gone meanwhile: nothing to stop
            pass
        return update

    def _finish(self, update: int, state: dict[str, Any], res: dict[str, float]) -> dict:
        res = {**res, "eval/update": float(update)}
        if res["eval/score"] > self.best_score:
            self.best_score = res["eval/score"]
            ckpt.atomic_save({**state, "validation": res}, self.ckpt_dir / BEST)
            res["eval/best"] = 1.0
        res["eval/best_score"] = self.best_score
        if self.cfg.run.keep_best:
            ckpt.keep_top(self.ckpt_dir, {**state, "validation": res}, self.cfg.run.keep_best)
        return res

    def state_dict(self) -> dict[str, float]:
        return {"best_score": self.best_score, "skipped": self.skipped}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's validation state; ``best.pt`` on disk may hold a
        better score (a validation that finished after that checkpoint): it stays the bar."""
        self.best_score = float(state.get("best_score", float("-inf")))
        on_disk = self.best_on_disk()
        if on_disk is not None and on_disk > self.best_score:
            self.best_score = on_disk
        self.skipped = int(state.get("skipped", 0))

    def best_on_disk(self) -> float | None:
        """``eval/score`` of the ``best.pt`` in the checkpoint folder, None without one."""
        # unreadable: a new best replaces it, nothing valid is lost
        return ckpt.validated_score(self.ckpt_dir / BEST)
