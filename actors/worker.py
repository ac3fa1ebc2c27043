"""RolloutWorker: K batched envs, a CPU copy of the policy, one TrajectoryBatch per fragment.

A plain class (no Ray inside): the Ray actor is ``ray.remote(RolloutWorker)`` where it is
launched, so tests run it in-process. Every ``collect()`` steps all envs in lockstep for
``fragment_steps`` steps; each step runs one batched forward pass over every live robot of every
env, so the policy sees batch sizes of up to ``n_envs * n_agents``.

Episode handling:

- an env whose episode is over (``env.done``) is reset before the next step (auto-reset);
- each robot's episode (return, length, reached goal, collided, mean linear speed) is reported
  in the batch when it ends;
- an env that raises inside ``step`` or ``reset`` is closed and rebuilt from a fresh seed, the
  rows and episode records of its unfinished episode in this fragment are dropped (rows of that
  episode sent in earlier fragments were complete, bootstrapped fragments and stay valid), and
  the error is counted in ``stats()["env_errors"]``.

A policy with a recurrent core (``policy_config`` ``memory`` > 0) keeps each robot's state in
its :class:`FrameFeatureCache` (zeros at an episode start, stepped by every act); each row
carries the state it acted from (``memory_in``), and bootstrap values read the state after the
row's step.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from actors.acting import ACTING_BACKENDS, act_on_new_frames, make_acting
from actors.batch import TrajectoryBatch, needs_bootstrap, slot_first_rows
from actors.policy import (
    FrameFeatureCache,
    PolicyConfig,
    load_numpy_state_dict,
    state_dict_to_numpy,
)

MAX_RESET_ATTEMPTS = 3


class RolloutWorker:
    """Runs ``n_envs`` ``envsim.SwarmEnv`` and produces one :class:`TrajectoryBatch` per call.

    Args:
        actor_id: written into every batch header.
        env_config: an ``envsim.EnvConfig`` (None: the defaults).
        scenario: a built-in scenario name, a TOML path or an ``envsim.ScenarioSpec``.
        n_envs: envs stepped in lockstep.
        fragment_steps: T, env steps per ``collect()``.
        seed: seeds the envs' episode samplers, the initial weights and the action noise.
        policy_config: ``PolicyConfig`` or a mapping of its fields (None: defaults).
        scenario_kwargs: generator options for a built-in scenario (e.g. ``n_robots``).
        keep_full_history: also keep the env's own full depth history of every row and
            bootstrap observation of the last fragment in ``last_full_history`` (for tests).
        inference: what runs the acting forward passes (``rollout.inference``):
            ``"onnxruntime"`` (default) or ``"torch"``; the same function either way.
    """

    def __init__(
        self,
        actor_id: int = 0,
        env_config: Any = None,
        scenario: Any = "square",
        n_envs: int = 4,
        fragment_steps: int = 128,
        seed: int = 0,
        policy_config: PolicyConfig | Mapping[str, Any] | None = None,
        *,
        scenario_kwargs: Mapping[str, Any] | None = None,
        keep_full_history: bool = False,
        inference: str = "onnxruntime",
    ):
        import envsim  # here, so importing actors does not pick a GL backend

        for name, v, lo, hi in (
            ("n_envs", n_envs, 1, 4096),
            ("fragment_steps", fragment_steps, 1, 100_000),
            ("actor_id", actor_id, 0, 2**62),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name}={v!r} is out of range; allowed integers {lo}..{hi}")
        if inference not in ACTING_BACKENDS:
            raise ValueError(f"inference={inference!r}; allowed: {' | '.join(ACTING_BACKENDS)}")
        torch.set_num_threads(1)  # one core per actor; the learner owns the rest
        self._envsim = envsim
        self.actor_id = actor_id
        self.env_config = env_config or envsim.EnvConfig()
        self.scenario = scenario
        self.scenario_kwargs = dict(scenario_kwargs or {})
        self.n_envs = n_envs
        self.fragment_steps = fragment_steps
        self.seed = int(seed)
        self.keep_full_history = keep_full_history
        self.last_full_history: tuple[np.ndarray, np.ndarray] | None = None

        # Resolved once (a TOML mix or curriculum is read here, not once per env).
        self.source = envsim.build_source(scenario, **self.scenario_kwargs)
        self.curriculum = self.source if isinstance(self.source, envsim.Curriculum) else None
        self.stage = 0
        self._rebuilds = [0] * n_envs
        self.envs = [self._make_env(e) for e in range(n_envs)]
        self.n_agents = self.envs[0].n_agents
        self.depth_spec = self.envs[0].depth_spec
        if self.n_envs * self.n_agents > 65_536:
            raise ValueError("n_envs * n_agents must be <= 65536 (slots travel as uint16)")

        self.policy_config = PolicyConfig.from_any(policy_config)
        torch.manual_seed(self.seed)
        self.policy = self.policy_config.build(self.depth_spec)
        self.policy.eval()
        # Acting goes through an inference-only view of the net (actors/acting.py): the same
        # function, fewer per-call costs at a few robots per call; refreshed with the weights.
        self.inference = inference
        self._acting = make_acting(self.policy, inference)
        # A per-frame net encodes each robot's new frame once and keeps the last `history`.
        self._features = (FrameFeatureCache(self._acting, n_envs * self.n_agents)
                          if self.policy.per_frame else None)
        self.policy_version = -1  # the worker's own random weights until set_weights()
        self._gen = torch.Generator().manual_seed(self.seed + 7919 * (actor_id + 1))

        e, a = n_envs, self.n_agents
        self._obs: list[Any] = [None] * e
        self._episode_id = np.zeros(e, dtype=np.int64)
        self._ep_start = np.zeros((e, a), dtype=bool)
        self._ep_return = np.zeros((e, a), dtype=np.float64)
        self._ep_length = np.zeros((e, a), dtype=np.int64)
        self._ep_speed = np.zeros((e, a), dtype=np.float64)
        self._ep_success = np.zeros((e, a), dtype=bool)
        self._ep_collision = np.zeros((e, a), dtype=bool)
        self._stats = {
            "fragments": 0,
            "agent_steps": 0,
            "env_steps": 0,
            "episodes": 0,
            "env_errors": 0,
            "env_rebuilds": 0,
            "dropped_rows": 0,
            "collect_s": 0.0,
            "inference_s": 0.0,
            "env_s": 0.0,
            "last_agent_steps_per_s": 0.0,
        }

    # ------------------------------------------------------------------ weights
    def set_weights(self, state_dict: Mapping[str, np.ndarray], version: int) -> None:
        """Load numpy weights (``actors.state_dict_to_numpy`` of the learner's net) and the
        version that will be written into the batches they act for."""
        if isinstance(version, bool) or not isinstance(version, int | np.integer) or version < 0:
            raise ValueError(f"version={version!r}; allowed integers >= 0")
        load_numpy_state_dict(self.policy, state_dict)
        self._acting.refresh()
        self.policy_version = int(version)

    def get_weights(self) -> tuple[dict[str, np.ndarray], int]:
        """The acting weights as numpy arrays and their version."""
        return state_dict_to_numpy(self.policy), self.policy_version

    # ------------------------------------------------------------------ envs
    def _env_seed(self, e: int) -> int:
        ss = np.random.SeedSequence([self.seed, self.actor_id, e, self._rebuilds[e]])
        return int(ss.generate_state(1)[0])

    def _make_env(self, e: int):
        env = self._envsim.SwarmEnv(self.source, config=self.env_config, seed=self._env_seed(e))
        if self.curriculum is not None:
            self._enter_stage(env, self.curriculum.stages[self.stage])
        return env

    def _enter_stage(self, env, stage) -> None:
        env.set_source(stage.source)
        env.set_reward(stage.reward_config(self.env_config.reward))

    def set_stage(self, stage: int) -> None:
        """Move every env to curriculum stage ``stage`` from its next episode on."""
        if self.curriculum is None:
            raise ValueError("set_stage() needs a curriculum scenario")
        n = len(self.curriculum.stages)
        if isinstance(stage, bool) or not isinstance(stage, int) or not 0 <= stage < n:
            raise ValueError(f"stage={stage!r}; allowed integers 0..{n - 1}")
        self.stage = stage
        for env in self.envs:
            self._enter_stage(env, self.curriculum.stages[stage])

    def _rebuild(self, e: int) -> None:
        try:
            self.envs[e].close()
        except Exception:  # a broken env may fail to close too; it is dropped anyway
            pass
        self._rebuilds[e] += 1
        self._stats["env_rebuilds"] += 1
        self.envs[e] = self._make_env(e)

    def _reset(self, e: int) -> None:
        """Reset env ``e`` (rebuilding it if reset raises) and start new episodes."""
        for attempt in range(MAX_RESET_ATTEMPTS):
            try:
                seed = self._env_seed(e) if self._obs[e] is None else None
                self._obs[e] = self.envs[e].reset(seed=seed)
                break
            except Exception as exc:
                self._stats["env_errors"] += 1
                if attempt == MAX_RESET_ATTEMPTS - 1:
                    raise RuntimeError(
                        f"env {e} of actor {self.actor_id} failed to reset "
                        f"{MAX_RESET_ATTEMPTS} times; last error: {exc!r}"
                    ) from exc
                self._rebuild(e)
                self._obs[e] = None
        self._episode_id[e] += 1
        self._ep_start[e] = True
        self._ep_return[e] = 0.0
        self._ep_length[e] = 0
        self._ep_speed[e] = 0.0
        self._ep_success[e] = False
        self._ep_collision[e] = False

    # ------------------------------------------------------------------ rollout
    def collect(self) -> TrajectoryBatch:
        """Step every env ``fragment_steps`` times and return the fragment's batch."""
        t0 = time.perf_counter()
        T, E, A = self.fragment_steps, self.n_envs, self.n_agents
        H, W, L = self.depth_spec.height, self.depth_spec.width, self.depth_spec.history
        policy_version = self.policy_version
        for e in range(E):
            if self._obs[e] is None or self.envs[e].done:
                self._reset(e)

        valid = np.zeros((T, E, A), dtype=bool)
        start = np.zeros((T, E, A), dtype=bool)
        row_episode = np.zeros((T, E), dtype=np.int64)
        depth = np.zeros((T, E, A, H, W), dtype=np.uint16)
        vel = np.zeros((T, E, A, 2), dtype=np.float32)
        goal = np.zeros((T, E, A, 2), dtype=np.float32)
        pose = np.zeros((T, E, A, 3), dtype=np.float32)
        action = np.zeros((T, E, A, 2), dtype=np.float32)
        logp = np.zeros((T, E, A), dtype=np.float32)
        value = np.zeros((T, E, A), dtype=np.float32)
        reward = np.zeros((T, E, A), dtype=np.float32)
        term = np.zeros((T, E, A), dtype=bool)
        trunc = np.zeros((T, E, A), dtype=bool)
        full = np.zeros((T, E, A, L, H, W), np.uint16) if self.keep_full_history else None
        M = self.policy.memory
        memory = np.zeros((T, E, A, M), np.float32) if M else None
        # Context: the older frames of every robot mid-episode at the fragment's start.
        context = {
            (e, a): self._obs[e].depth_mm[a, :-1].copy()
            for e in range(E)
            for a in range(A)
            if self.envs[e].alive[a] and not self._ep_start[e, a]
        }
        if self._features is not None:  # the weights may have changed since the last fragment
            for e in range(E):
                alive = np.flatnonzero(self.envs[e].alive)
                self._features.refill(e * A + alive,
                                      self._envsim.depth_mm_to_m(self._obs[e].depth_mm[alive]))
        boot: dict[tuple[int, int, int], tuple] = {}  # (t, e, a) -> obs after a truncated row
        pending: list[tuple[int, int, int, np.ndarray, np.ndarray, np.ndarray]] = []
        episodes: list[tuple[int, int, float, int, bool, bool, float]] = []  # e, episode id, ...
        infer_s = env_s = 0.0

        for t in range(T):
            for e in range(E):
                if self.envs[e].done:
                    self._reset(e)
            live = [np.flatnonzero(self.envs[e].alive) for e in range(E)]
            ti = time.perf_counter()
            v_in = np.concatenate([self._obs[e].velocity[live[e]] for e in range(E)])
            g_in = np.concatenate([self._obs[e].goal[live[e]] for e in range(E)])
            if self._features is None:
                d_mm = np.concatenate([self._obs[e].depth_mm[live[e]] for e in range(E)])
                act_t, logp_t, value_t = self._acting.act(
                    self._envsim.depth_mm_to_m(d_mm), v_in, g_in, generator=self._gen
                )
            else:
                slots_t = np.concatenate([e * A + live[e] for e in range(E)])
                restart_t = np.concatenate([self._ep_start[e, live[e]] for e in range(E)])
                if memory is not None:  # what the rows act from, before the step moves it
                    mem_t = self._features.memory_in(slots_t, restart_t)
                act_t, logp_t, value_t = act_on_new_frames(
                    self._acting, self._features, slots_t,
                    self._envsim.depth_mm_to_m(
                        np.concatenate([self._obs[e].depth_mm[live[e], -1] for e in range(E)])),
                    restart_t, v_in, g_in, generator=self._gen,
                )
            act_t, logp_t, value_t = act_t.numpy(), logp_t.numpy(), value_t.numpy()
            infer_s += time.perf_counter() - ti
            k = 0
            for e in range(E):
                env, idx = self.envs[e], live[e]
                sl = slice(k, k + len(idx))
                k += len(idx)
                obs = self._obs[e]
                row_episode[t, e] = self._episode_id[e]
                valid[t, e, idx] = True
                start[t, e, idx] = self._ep_start[e, idx]
                depth[t, e, idx] = obs.depth_mm[idx, -1]
                vel[t, e, idx] = obs.velocity[idx]
                goal[t, e, idx] = obs.goal[idx]
                pose[t, e, idx] = env.poses()[idx]
                action[t, e, idx] = act_t[sl]
                logp[t, e, idx] = logp_t[sl]
                value[t, e, idx] = value_t[sl]
                if memory is not None:
                    memory[t, e, idx] = mem_t[sl]
                if full is not None:
                    full[t, e, idx] = obs.depth_mm[idx]
                env_actions = np.zeros((A, 2), dtype=np.float32)
                env_actions[idx] = act_t[sl]
                te = time.perf_counter()
                try:
                    out = env.step(env_actions)
                except Exception:
                    env_s += time.perf_counter() - te
                    self._env_failed(e, valid, row_episode, boot, pending, episodes, t)
                    continue
                env_s += time.perf_counter() - te
                self._obs[e] = out.obs
                act_mask = out.active
                reward[t, e] = np.where(act_mask, out.reward, 0.0)
                term[t, e] = out.terminated & act_mask
                trunc[t, e] = out.truncated & act_mask & ~out.terminated
                self._ep_start[e, act_mask] = False
                self._ep_return[e, act_mask] += out.reward[act_mask]
                self._ep_length[e, act_mask] += 1
                self._ep_speed[e, act_mask] += out.obs.velocity[act_mask, 0]
                self._ep_success[e] |= out.reached_goal & act_mask
                self._ep_collision[e] |= out.collided & act_mask
                for a in np.flatnonzero(act_mask & (out.terminated | out.truncated)):
                    n = int(self._ep_length[e, a])
                    episodes.append((
                        e, int(self._episode_id[e]), float(self._ep_return[e, a]), n,
                        bool(self._ep_success[e, a]), bool(self._ep_collision[e, a]),
                        float(self._ep_speed[e, a] / max(n, 1)),
                    ))
                for a in np.flatnonzero(trunc[t, e]):
                    pending.append((t, e, int(a), out.obs.depth_mm[a], out.obs.velocity[a],
                                    out.obs.goal[a]))
            if pending:  # values of the observations after truncated rows, in one pass
                self._flush_boot(pending, boot)

        batch = self._assemble(
            policy_version, valid, start, depth, vel, goal, pose, action, logp, value, reward,
            term, trunc, context, boot, episodes, full, memory,
        )
        dt = time.perf_counter() - t0
        s = self._stats
        s["fragments"] += 1
        s["agent_steps"] += batch.n_rows
        s["env_steps"] += T * E
        s["episodes"] += len(batch.ep_return)
        s["collect_s"] += dt
        s["inference_s"] += infer_s
        s["env_s"] += env_s
        s["last_agent_steps_per_s"] = batch.n_rows / dt if dt > 0 else 0.0
        return batch

    def collect_bytes(self, stage: int | None = None) -> bytes:
        """``collect().to_bytes()``: what the Ray actor returns to the learner. ``stage``
        (a curriculum's) is entered first, so a restarted process collects in the learner's
        stage from its first call; None or 0 without a curriculum changes nothing."""
        if stage is not None and stage != self.stage:
            self.set_stage(stage)
        return self.collect().to_bytes()

    def stats(self) -> dict[str, Any]:
        """Counters since construction (agent_steps, episodes, env_errors, timings, ...), the
        OS process id (a restarted Ray actor has a new one) and its nice value."""
        return {"actor_id": self.actor_id, "pid": os.getpid(), "niceness": os.nice(0),
                "policy_version": self.policy_version, "stage": self.stage, **self._stats,
                # the part of env_s spent rendering depth (rebuilt envs restart their count)
                "render_s": float(sum(env.render_s for env in self.envs))}

    def close(self) -> None:
        """Close every env (frees GL resources)."""
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ internals
    def _boot_values(self, depth_mm: np.ndarray, velocity: np.ndarray, goal: np.ndarray,
                     slots: list[int]) -> np.ndarray:
        """The acting policy's values of observations after rows of ``slots``; a core reads
        each slot's state after that row's step (the one the next step would act from)."""
        memory = (self._features.stored_memory(np.asarray(slots, np.int64))
                  if self.policy.memory else None)
        return self.policy.value(self._envsim.depth_mm_to_m(depth_mm), velocity, goal,
                                 memory=memory).numpy()

    def _flush_boot(self, pending: list, boot: dict) -> None:
        d = np.stack([p[3] for p in pending])
        v = np.stack([p[4] for p in pending])
        g = np.stack([p[5] for p in pending])
        values = self._boot_values(d, v, g, [p[1] * self.n_agents + p[2] for p in pending])
        for p, val in zip(pending, values, strict=True):  # frame, vel, goal, value, history
            boot[p[:3]] = (p[3][-1], p[4], p[5], float(val), p[3])
        pending.clear()

    def _env_failed(self, e, valid, row_episode, boot, pending, episodes, t) -> None:
        """Drop env ``e``'s unfinished episode from this fragment, rebuild and reset it."""
        self._stats["env_errors"] += 1
        ep = self._episode_id[e]
        drop = row_episode[: t + 1, e] == ep
        self._stats["dropped_rows"] += int(valid[: t + 1][drop, e].sum())
        valid[: t + 1][drop, e] = False
        for key in [k for k in boot if k[1] == e and row_episode[k[0], e] == ep]:
            del boot[key]
        pending[:] = [p for p in pending if not (p[1] == e and row_episode[p[0], e] == ep)]
        episodes[:] = [r for r in episodes if not (r[0] == e and r[1] == ep)]
        self._rebuild(e)
        self._obs[e] = None
        self._reset(e)

    def _assemble(
        self, policy_version, valid, start, depth, vel, goal, pose, action, logp, value, reward,
        term, trunc, context, boot, episodes, full, memory=None,
    ) -> TrajectoryBatch:
        T, E, A = valid.shape
        H, W, L = self.depth_spec.height, self.depth_spec.width, self.depth_spec.history

        def rows_of(x: np.ndarray) -> np.ndarray:  # (T, E, A, ...) -> (N, ...), slot-major
            return np.moveaxis(x, 0, 2).reshape(E * A, T, *x.shape[3:])[s_idx, t_idx]

        s_idx, t_idx = np.nonzero(valid.transpose(1, 2, 0).reshape(E * A, T))
        slot = s_idx.astype(np.uint16)
        episode_start = rows_of(start)
        terminated, truncated = rows_of(term), rows_of(trunc)
        first = slot_first_rows(slot)
        ctx_rows = np.flatnonzero(first & ~episode_start)
        context_slot = slot[ctx_rows]
        context_mm = np.zeros((len(ctx_rows), L - 1, H, W), dtype=np.uint16)
        for c, r in enumerate(ctx_rows):
            e, a = divmod(int(s_idx[r]), A)
            if t_idx[r] != 0 or (e, a) not in context:
                raise RuntimeError(f"bug: slot {s_idx[r]} needs context frames it does not have")
            context_mm[c] = context[(e, a)]

        boot_rows = np.flatnonzero(needs_bootstrap(slot, terminated, truncated))
        n_b = len(boot_rows)
        boot_depth = np.zeros((n_b, H, W), dtype=np.uint16)
        boot_vel = np.zeros((n_b, 2), dtype=np.float32)
        boot_goal = np.zeros((n_b, 2), dtype=np.float32)
        boot_value = np.zeros(n_b, dtype=np.float32)
        boot_full = np.zeros((n_b, L, H, W), np.uint16) if full is not None else None
        end_rows = []
        for j, r in enumerate(boot_rows):
            e, a = divmod(int(s_idx[r]), A)
            key = (int(t_idx[r]), e, a)
            if key in boot:
                boot_depth[j], boot_vel[j], boot_goal[j], boot_value[j], hist = boot[key]
                if boot_full is not None:
                    boot_full[j] = hist
            elif t_idx[r] == T - 1 and self.envs[e].alive[a]:
                end_rows.append((j, e, a))
            else:
                raise RuntimeError(f"bug: row {r} (slot {s_idx[r]}, t {t_idx[r]}) lacks a boot")
        if end_rows:  # robots still in their episode at the end: value of the current obs
            d = np.stack([self._obs[e].depth_mm[a] for _, e, a in end_rows])
            v = np.stack([self._obs[e].velocity[a] for _, e, a in end_rows])
            g = np.stack([self._obs[e].goal[a] for _, e, a in end_rows])
            vals = self._boot_values(d, v, g, [e * A + a for _, e, a in end_rows])
            for (j, _, _), dj, vj, gj, val in zip(end_rows, d, v, g, vals, strict=True):
                boot_depth[j], boot_vel[j], boot_goal[j], boot_value[j] = dj[-1], vj, gj, val
                if boot_full is not None:
                    boot_full[j] = dj

        if full is not None:
            self.last_full_history = (rows_of(full), boot_full)
        ep = list(zip(*episodes, strict=True)) if episodes else [()] * 7
        return TrajectoryBatch(
            actor_id=self.actor_id,
            policy_version=policy_version,
            n_agents=A,
            envs=E,
            height=H,
            width=W,
            history=L,
            slot=slot,
            episode_start=episode_start,
            depth_mm=rows_of(depth),
            velocity=rows_of(vel),
            goal=rows_of(goal),
            pose=rows_of(pose),
            action=rows_of(action),
            logp=rows_of(logp),
            value=rows_of(value),
            reward=rows_of(reward),
            terminated=terminated,
            truncated=truncated,
            context_slot=context_slot,
            context_mm=context_mm,
            boot_row=boot_rows.astype(np.uint32),
            boot_depth_mm=boot_depth,
            boot_velocity=boot_vel,
            boot_goal=boot_goal,
            boot_value=boot_value,
            ep_return=np.asarray(ep[2], dtype=np.float32),
            ep_length=np.asarray(ep[3], dtype=np.uint32),
            ep_success=np.asarray(ep[4], dtype=bool),
            ep_collision=np.asarray(ep[5], dtype=bool),
            ep_mean_speed=np.asarray(ep[6], dtype=np.float32),
            memory_in=None if memory is None else rows_of(memory),
        )
