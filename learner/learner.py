"""The PPO learner: a plain object (no Ray inside) that turns batches into new weights.

It owns the ``actors.PolicyNet``, the Adam optimiser, a torch generator for minibatch order
and the version counter (one version per update; version 0 is the initial weights). The Ray
orchestration in :mod:`learner.main` is a thin loop around :meth:`Learner.train`, so the whole
algorithm runs and is tested in one process (Sample Factory's ``Learner`` vs
``LearnerWorker`` split).

The update reads top to bottom like CleanRL's ``ppo_continuous_action.py``: advantages per
batch, flatten, then epochs x minibatches of clipped-surrogate + value - entropy, gradient
clipping, and the diagnostics logged under ``losses/``.

A net with a recurrent core (``ppo.memory`` > 0) trains it by truncated backpropagation
through time over the minibatches' segments (:meth:`Learner.replay_memory`).
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import torch

from actors import PolicyConfig, state_dict_to_numpy
from actors.memory import release_free_memory
from learner import ppo
from learner.config import PPOConfig, policy_options
from learner.samples import Samples, flatten, minibatch_rows

FRAME_BUCKET = 256
STATE_FORMAT = "depthswarm.Learner"
STATE_VERSION = 1


class Learner:
    """PPO on a shared ``PolicyNet``.

    Args:
        depth_spec: the env's ``envsim.DepthSpec`` (image size, history, range).
        cfg: the PPO settings.
        device: a torch device string (``"cpu"``, ``"cuda"``); resolve ``auto`` before.
        seed: seeds the initial weights and the minibatch order.
    """

    def __init__(self, depth_spec: Any, cfg: PPOConfig, device: str = "cpu", seed: int = 0):
        self.cfg = cfg
        self.device = torch.device(device)
        torch.manual_seed(seed)
        self.depth_spec = depth_spec
        self.net = PolicyConfig(**policy_options(cfg)).build(depth_spec).to(self.device)
        # Adam epsilon 1e-5 in the default preset (37 details, core detail 3).
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
        self.generator = torch.Generator().manual_seed(seed + 1)
        self.version = 0
        self.agent_steps = 0  # rows trained on, summed over updates
        # Depth on the device as int32 millimetres, converted to metres per minibatch (True),
        # or converted once per update to float32 (False). See BENCHMARKS.md, CPU tuning.
        self.depth_mm_on_device = False
        # Reused from update to update (the frames in metres, each minibatch's gather), so an
        # update does not allocate, and fault in, its largest tensors afresh.
        self._frames_buf: torch.Tensor | None = None
        self._gather_buf: torch.Tensor | None = None
        # Distinct frames of a minibatch encoded in multiples of this many (1: as many as
        # there are); see evaluate_rows and BENCHMARKS.md, "Learner resident memory".
        self.frame_bucket = FRAME_BUCKET

    # ------------------------------------------------------------------ weights

    def weights(self) -> tuple[dict[str, np.ndarray], int]:
        """The current weights as numpy arrays (what goes into the object store) and their
        version."""
        return state_dict_to_numpy(self.net), self.version

    def set_lr(self, lr: float) -> None:
        """Set the learning rate of every parameter group (the annealing schedule)."""
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    # ------------------------------------------------------------------ update

    def warm_up(self, rows: int, fragment_steps: int) -> dict[str, Any]:
        """One update on a blank batch of ``rows`` rows (:func:`actors.batch.blank_batch`,
        encoded and decoded as a real one), then undone: weights, optimiser, minibatch order,
        version and counters are as before.

        Run once at the start with the largest update a run can produce
        (:func:`learner.trainer.max_update_rows`), it takes the heap towards its peak before
        training. Not all the way: a default run still grows at its second stage's largest
        updates (1,438 -> 1,921 MiB; ``BENCHMARKS.md``, "Learner resources by curriculum
        stage"). Returns the warm-up update's diagnostics."""
        from actors.batch import TrajectoryBatch, blank_batch

        spec = self.depth_spec
        depth = int(round(spec.max_range_m * 1000.0))
        # through the wire and back, as the trainer's batches come: their decoded arrays are
        # part of the peak an update holds
        batch = TrajectoryBatch.from_bytes(blank_batch(
            rows, fragment_steps, spec.height, spec.width, spec.history, depth,
            memory=self.net.memory).to_bytes())
        saved = copy.deepcopy((self.net.state_dict(), self.optimizer.state_dict()))
        generator, version, agent_steps = self.generator.get_state(), self.version, \
            self.agent_steps
        try:
            return self.train([batch])
        finally:
            self.net.load_state_dict(saved[0])
            self.optimizer.load_state_dict(saved[1])
            self.generator.set_state(generator)
            self.version, self.agent_steps = version, agent_steps

    def train(self, batches: list) -> dict[str, Any]:
        """One PPO update on decoded ``TrajectoryBatch``es; bumps :attr:`version`.

        When a minibatch's loss or gradient norm, or the weights after a step, are not finite,
        the whole update is undone (weights and optimiser restored, version unchanged) and
        the result is ``{"skipped": reason, ...}`` instead.

        Returns the diagnostics: ``losses/*`` (policy, value, entropy, approx_kl,
        old_approx_kl, clipfrac, explained_variance, grad_norm), ``policy/*`` (std), the policy
        lag of the batches (``policy_lag_mean``, ``policy_lag_max``) and timings.
        """
        t0 = time.perf_counter()
        cfg = self.cfg
        batches = [b for b in batches if b.n_rows > 0]
        if not batches:
            raise ValueError("train() needs at least one batch with rows")
        s = flatten(batches, cfg.gamma, cfg.gae_lambda, cfg.reward_scale)
        lag = self.version - s.policy_version
        t_prep = time.perf_counter() - t0

        data = self.device_data(s)
        n = s.n
        # Restored if any minibatch's loss or gradient is not finite: such an update is
        # skipped whole, and non-finite weights never leave the learner.
        snapshot = copy.deepcopy((self.net.state_dict(), self.optimizer.state_dict()))
        skipped: str | None = None
        sums: dict[str, float] = {}
        count = 0
        epochs_run = 0
        approx_kl = 0.0
        self.net.train()
        t_epochs = time.perf_counter()
        for _epoch in range(cfg.epochs):
            epochs_run += 1
            epoch_kl = []
            for mb in minibatch_rows(n, cfg.minibatches, self.generator, cfg.segment_steps):
                mb = mb.to(self.device)
                stats = self._minibatch_step(data, mb)
                if isinstance(stats, str):
                    skipped = stats
                    break
                epoch_kl.append(stats["losses/approx_kl"])
                for k, v in stats.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
            if skipped is None and not all(torch.isfinite(p).all() for p in
                                           self.net.parameters()):
                skipped = "non-finite weights after an optimiser step"
            if skipped is not None:
                self.net.load_state_dict(snapshot[0])
                self.optimizer.load_state_dict(snapshot[1])
                return {"skipped": skipped, "learner/update_s": time.perf_counter() - t0,
                        "policy_lag_mean": float(lag.mean()),
                        "policy_lag_max": float(lag.max())}
            approx_kl = float(np.mean(epoch_kl))
            # Early stop on KL (CleanRL's target_kl, checked after each epoch).
            if cfg.target_kl is not None and approx_kl > cfg.target_kl:
                break

        self.version += 1
        self.agent_steps += n
        dt = time.perf_counter() - t0
        dt_epochs = time.perf_counter() - t_epochs
        out = {k: v / count for k, v in sums.items()}
        out["losses/approx_kl"] = approx_kl  # the last epoch's mean (CleanRL logs the last)
        out["losses/explained_variance"] = ppo.explained_variance(s.value, s.returns)
        std = self.net.log_std.detach().exp().cpu().numpy()
        out.update({
            "policy/std_linear": float(std[0]),
            "policy/std_angular": float(std[1]),
            "policy/advantage_mean": float(s.advantages.mean()),
            "policy/return_mean": float(s.returns.mean()),
            "policy/epochs_run": float(epochs_run),
            "policy/lr": self.lr,
            "policy_lag_mean": float(lag.mean()),
            "policy_lag_max": float(lag.max()),
            "learner/samples": float(n),
            "learner/update_s": dt,
            "learner/prepare_s": t_prep,
            "learner/samples_per_s": n * epochs_run / dt if dt > 0 else 0.0,
            # the optimisation alone (forward + backward + Adam), without batch preparation
            "learner/epoch_samples_per_s": n * epochs_run / dt_epochs if dt_epochs > 0 else 0.0,
        })
        # The update's tensors are free now; glibc keeps them for the next update (all of
        # them, or up to actors.memory.KEEP_FREE resident when that is set: its heap fragments
        # when updates vary in size). No-op unless tune_allocator() ran in this process.
        del data, snapshot, s
        release_free_memory()
        return out

    def _to_device(self, s: Samples) -> dict[str, torch.Tensor]:
        import envsim  # the one shared mm -> m conversion

        dev = self.device

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x)).to(dev)

        adv = torch.from_numpy(s.advantages).to(dev)
        if self.depth_mm_on_device:
            frames = t(s.frames_mm.astype(np.int32))
        elif dev.type == "cpu":
            frames = self._frames_metres(s.frames_mm)
        else:
            frames = t(envsim.depth_mm_to_m(s.frames_mm))
        return {
            "frames_m": frames,
            "history_index": t(s.history_index),
            "velocity": t(s.velocity), "goal": t(s.goal), "action": t(s.action),
            "logp": t(s.logp), "advantages": adv, "returns": t(s.returns),
        }

    def _frames_metres(self, frames_mm: np.ndarray) -> torch.Tensor:
        """``envsim.depth_mm_to_m(frames_mm)``, written into the reused CPU buffer."""
        import envsim

        self._frames_buf = _reserve(self._frames_buf, frames_mm.shape, self.device)
        out = self._frames_buf[:len(frames_mm)]
        # the same float32 cast and division as envsim.depth_mm_to_m, bit for bit
        np.divide(frames_mm, envsim.depth.MM_PER_M, out=out.numpy(), dtype=np.float32)
        return out

    def _gather(self, frames: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``frames[rows]`` (no gradient flows into ``frames``) into the reused buffer; it is
        overwritten by the next minibatch, after this one's backward pass."""
        if frames.requires_grad or frames.device.type != "cpu":
            return frames[rows]
        self._gather_buf = _reserve(self._gather_buf, (len(rows), *frames.shape[1:]),
                                    frames.device, frames.dtype)
        return torch.index_select(frames, 0, rows, out=self._gather_buf[:len(rows)])

    def device_data(self, s: Samples) -> dict[str, torch.Tensor]:
        """:meth:`_to_device`, and for a recurrent core each row's stored ``memory_in`` and
        ``chain_start``: what :meth:`evaluate_rows` reads."""
        d = self._to_device(s)
        if self.net.memory:
            if s.memory_in is None or s.memory_in.shape[1:] != (self.net.memory,):
                got = None if s.memory_in is None else tuple(s.memory_in.shape)
                raise ValueError(f"samples carry memory_in of shape {got}; the learner's core "
                                 f"needs (N, {self.net.memory})")
            d["memory_in"] = torch.from_numpy(s.memory_in).to(self.device)
            d["chain_start"] = torch.from_numpy(s.chain_start).to(self.device)
        return d

    def replay_memory(self, h: torch.Tensor, d: dict[str, torch.Tensor],
                      mb: torch.Tensor) -> torch.Tensor:
        """The core's outputs ``(len(mb), M)`` for the merged features ``h`` of rows ``mb``,
        with gradients through the recurrence (truncated BPTT).

        ``mb`` holds whole segments (:func:`~learner.samples.minibatch_rows`: contiguous rows,
        each starting at a multiple of ``ppo.segment_steps`` or where ``mb`` jumps). Each
        segment starts from its first row's stored ``memory_in``, restarts from the stored
        state at every ``chain_start`` row (zeros at an episode start) and otherwise carries
        the previous row's output: the segments step side by side, one row each per step.
        """
        n = len(mb)
        seg = torch.ones(n, dtype=torch.bool, device=mb.device)
        seg[1:] = mb[1:] != mb[:-1] + 1
        seg |= mb % self.cfg.segment_steps == 0
        reset = seg | d["chain_start"][mb]
        seg_id = torch.cumsum(seg.long(), 0) - 1
        step = torch.arange(n, device=mb.device) - torch.nonzero(seg).squeeze(1)[seg_id]
        n_seg, n_steps = int(seg_id[-1]) + 1, int(step.max()) + 1
        grid = torch.full((n_seg, n_steps), -1, dtype=torch.long, device=mb.device)
        grid[seg_id, step] = torch.arange(n, device=mb.device)  # position in mb, -1: padding
        stored = d["memory_in"][mb]
        memory = stored.new_zeros(n_seg, self.net.memory)
        outs = []
        for k in range(n_steps):
            pos = grid[:, k].clamp(min=0)  # padded entries run on a real row; never read
            restart = (reset[pos] & (grid[:, k] >= 0)).unsqueeze(1)
            memory = self.net.core(h[pos], torch.where(restart, stored[pos], memory))
            outs.append(memory)
        return torch.stack(outs, 1)[seg_id, step]

    def evaluate_rows(self, d: dict[str, torch.Tensor], mb: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
        """``(logp, entropy, value, frames encoded per sample)`` of rows ``mb`` of the device
        data ``d`` (:meth:`device_data`), with gradients."""
        index = d["history_index"][mb]  # (M, history) into frames_m
        if not self.net.per_frame:
            logp, ent, value = self.net.evaluate_actions(
                _metres(d["frames_m"][index]), d["velocity"][mb], d["goal"][mb],
                d["action"][mb])
            return logp, ent, value, float(index.shape[1])
        # Each distinct frame of the minibatch is encoded once; its features are shared by
        # every sample whose history holds it (and its gradient accumulates there).
        frames, inverse = torch.unique(index, return_inverse=True)
        distinct = len(frames)
        if self.frame_bucket > 1:
            # padded with copies of the last frame to a multiple of frame_bucket (features
            # never read, so no gradient): the encoder's activations, the update's largest
            # blocks, come in a few sizes that glibc reuses instead of fragmenting the heap
            pad = -distinct % self.frame_bucket
            frames = torch.cat([frames, frames[-1:].expand(pad)]) if pad else frames
        feats = self.net.encode_frames(_metres(self._gather(d["frames_m"], frames)))[inverse]
        if self.net.memory:
            h = self.net.features(None, d["velocity"][mb], d["goal"][mb], frame_features=feats)
            logp, ent, value = self.net.evaluate_heads(self.replay_memory(h, d, mb),
                                                       d["action"][mb])
            return logp, ent, value, distinct / len(mb)
        logp, ent, value = self.net.evaluate_actions(
            None, d["velocity"][mb], d["goal"][mb], d["action"][mb], frame_features=feats)
        return logp, ent, value, distinct / len(mb)

    def _minibatch_step(self, d: dict[str, torch.Tensor],
                        mb: torch.Tensor) -> dict[str, float] | str:
        """One gradient step; the reason instead when the loss or gradient is not finite
        (no step is taken then)."""
        cfg = self.cfg
        new_logp, ent, new_value, frames_per_sample = self.evaluate_rows(d, mb)
        adv = d["advantages"][mb]
        if cfg.normalize_advantages:
            adv = ppo.normalize(adv)
        pg_loss, ratio, logratio = ppo.clipped_surrogate(new_logp, d["logp"][mb], adv, cfg.clip)
        v_loss = ppo.value_loss(new_value, d["returns"][mb])
        entropy = ent.mean()
        loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        # Global gradient clipping (37 details, core detail 11); inf only measures the norm.
        max_norm = cfg.max_grad_norm if cfg.max_grad_norm is not None else float("inf")
        grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), max_norm)
        if not torch.isfinite(loss) or not torch.isfinite(grad_norm):
            self.optimizer.zero_grad(set_to_none=True)
            return (f"non-finite loss ({loss.item():.4g}) or gradient norm "
                    f"({float(grad_norm):.4g})")
        self.optimizer.step()
        with torch.no_grad():
            old_kl = (-logratio).mean()  # the naive estimator, logged next to the unbiased one
            return {
                "losses/policy_loss": pg_loss.item(),
                "losses/value_loss": v_loss.item(),
                "losses/entropy": entropy.item(),
                "losses/total": loss.item(),
                "losses/approx_kl": ppo.approx_kl(logratio).item(),
                "losses/old_approx_kl": old_kl.item(),
                "losses/clipfrac": ppo.clipfrac(ratio, cfg.clip).item(),
                "losses/grad_norm": float(grad_norm),
                "learner/frames_per_sample": frames_per_sample,
            }

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: weights, optimiser, generator, counters.
        Only tensors, numbers and strings, so ``torch.load(weights_only=True)`` reads it."""
        return {
            "format": STATE_FORMAT,
            "format_version": STATE_VERSION,
            "net": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "version": self.version,
            "agent_steps": self.agent_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; a state of another format raises ``ValueError``."""
        if state.get("format") != STATE_FORMAT or state.get("format_version") != STATE_VERSION:
            raise ValueError(
                f"learner state has format {state.get('format')!r} version "
                f"{state.get('format_version')!r}; expected {STATE_FORMAT!r} {STATE_VERSION}")
        self.net.load_state_dict(state["net"], strict=True)
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.version = int(state["version"])
        self.agent_steps = int(state["agent_steps"])


def _reserve(buf: torch.Tensor | None, shape: tuple[int, ...], device: torch.device,
             dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``buf`` when it holds ``shape`` rows of the same row shape and dtype, else a new
    buffer with a quarter more rows than asked (updates vary a little in size)."""
    n, row = shape[0], tuple(shape[1:])
    if (buf is not None and buf.shape[0] >= n and tuple(buf.shape[1:]) == row
            and buf.dtype == dtype):
        return buf
    return torch.empty((n + n // 4 + 1, *row), dtype=dtype, device=device)


def _metres(frames: torch.Tensor) -> torch.Tensor:
    """Depth frames as float32 metres: integer millimetres are converted exactly as
    ``envsim.depth_mm_to_m`` does (float32, then / 1000)."""
    if frames.is_floating_point():
        return frames
    return frames.to(torch.float32) / 1000.0
