"""From decoded ``TrajectoryBatch``es to the flat arrays one PPO update trains on.

Depth stays compact: instead of materialising every row's (history, H, W) stack (200 KB per
row at 80x64x10 float32), :func:`flatten` keeps one table of distinct frames (each row's newest
frame plus the context frames, as they travelled) and a (N, history) index into it, built with
``actors.history_index``. A minibatch gathers its stacks from the table on the device; the
result equals ``actors.rebuild_history`` row for row (``tests/test_learner.py`` checks it).

Advantages and returns are computed per batch (rows of different batches never chain: every
slot's last row is terminal or cut), with GAE or Monte-Carlo returns (:mod:`learner.ppo`).

For a recurrent core each row keeps the state it acted from (``memory_in``) and whether it
starts a chain (``chain_start``: its slot's first row in its batch, or the row after its
episode ended), where the learner's replay of the core restarts from the stored state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from actors import history_index
from actors.batch import needs_bootstrap, slot_first_rows
from learner import ppo


@dataclass
class Samples:
    """The flat training data of one update (numpy, CPU); ``N`` rows, ``F`` distinct frames."""

    frames_mm: np.ndarray  # (F, H, W) uint16, every distinct depth frame
    history_index: np.ndarray  # (N, history) int64 into frames_mm, newest frame last
    velocity: np.ndarray  # (N, 2) float32
    goal: np.ndarray  # (N, 2) float32
    action: np.ndarray  # (N, 2) float32, the sampled (unclipped) actions
    logp: np.ndarray  # (N,) float32, log-probability under the acting policy
    value: np.ndarray  # (N,) float32, the acting policy's value
    advantages: np.ndarray  # (N,) float32
    returns: np.ndarray  # (N,) float32, the value targets
    policy_version: np.ndarray  # (N,) int64, the acting version of each row
    memory_in: np.ndarray | None = None  # (N, M) float32, the state each row acted from
    chain_start: np.ndarray | None = None  # (N,) bool, the core's replay restarts here

    @property
    def n(self) -> int:
        return len(self.logp)

    def histories_mm(self, rows: np.ndarray | slice | None = None) -> np.ndarray:
        """(len(rows), history, H, W) uint16 depth stacks (for checks; training gathers on the
        device instead)."""
        idx = self.history_index if rows is None else self.history_index[rows]
        return self.frames_mm[idx]


def minibatch_rows(n: int, parts: int, generator: torch.Generator,
                   segment_steps: int = 0) -> list[torch.Tensor]:
    """The row indices of one epoch's ``parts`` minibatches; together they hold every row of
    ``0..n-1`` exactly once.

    ``segment_steps = 0``: rows in random order (CleanRL's ``b_inds`` shuffle). Otherwise the
    rows are cut into contiguous segments of ``segment_steps`` (rows are slot-major and
    time-ordered, so a segment is a stretch of one robot's trajectory), the segments are
    shuffled, and the shuffled rows are split into ``parts`` near-equal minibatches. A
    minibatch then holds whole stretches whose depth histories overlap: a per-frame encoder
    encodes about ``(segment + history - 1) / segment`` frames per sample instead of
    ``history``.
    """
    if segment_steps <= 0:
        perm = torch.randperm(n, generator=generator)
    else:
        starts = torch.arange(0, n, segment_steps)
        order = starts[torch.randperm(len(starts), generator=generator)]
        perm = (order[:, None] + torch.arange(segment_steps)[None, :]).flatten()
        perm = perm[perm < n]  # only the last segment can be short
    return list(torch.tensor_split(perm, min(parts, n)))


def advantages_and_returns(batch, gamma: float, lam: float | None,
                           reward_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(advantages, returns)`` of one batch: GAE(``lam``), or Monte-Carlo when ``lam`` is
    None. Truncated and fragment-final rows bootstrap with the acting policy's ``boot_value``;
    terminal rows with 0. Rewards are multiplied by ``reward_scale`` first: the paper's +-15
    terminal rewards otherwise make the value loss dominate the clipped gradient norm."""
    cut = needs_bootstrap(batch.slot, batch.terminated, batch.truncated)
    boot = np.zeros(batch.n_rows, np.float32)
    boot[batch.boot_row.astype(np.int64)] = batch.boot_value
    reward = batch.reward * np.float32(reward_scale)
    if lam is None:
        returns = ppo.monte_carlo_returns(reward, batch.terminated, cut, boot, gamma)
        return returns - batch.value, returns
    return ppo.gae(reward, batch.value, batch.terminated, cut, boot, gamma, lam)


def chain_starts(batch) -> np.ndarray:
    """(N,) bool: rows whose slot has no earlier row in ``batch`` or whose previous row ended
    its episode (terminated or truncated): no recurrent state runs into them from a row."""
    start = slot_first_rows(batch.slot)
    ended = batch.terminated | batch.truncated
    start[1:] |= ended[:-1]
    return start


def flatten(batches: list, gamma: float, lam: float | None,
            reward_scale: float = 1.0) -> Samples:
    """Concatenate ``batches`` (decoded, validated) into one :class:`Samples`; they must
    share one recurrent state size (``memory``)."""
    if not batches:
        raise ValueError("flatten() needs at least one batch")
    memory = {b.memory for b in batches}
    if len(memory) > 1:
        raise ValueError(f"flatten() needs batches of one recurrent state size; got memory "
                         f"{sorted(memory)}")
    index, adv, ret, version = [], [], [], []
    h, w = batches[0].height, batches[0].width
    # every batch's frames, then its context frames, written once into the one table
    sizes = [b.n_rows + b.context_mm.size // (h * w) for b in batches]
    frames = np.empty((sum(sizes), h, w), np.uint16)
    offset = 0
    for b, size in zip(batches, sizes, strict=True):
        src, from_context = history_index(b)
        frames[offset:offset + b.n_rows] = b.depth_mm
        frames[offset + b.n_rows:offset + size] = b.context_mm.reshape(-1, h, w)
        index.append(offset + np.where(from_context, b.n_rows + src, src))
        offset += size
        a, r = advantages_and_returns(b, gamma, lam, reward_scale)
        adv.append(a)
        ret.append(r)
        version.append(np.full(b.n_rows, b.policy_version, np.int64))

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(b, name) for b in batches])

    return Samples(
        frames_mm=frames, history_index=np.concatenate(index),
        velocity=cat("velocity"), goal=cat("goal"), action=cat("action"), logp=cat("logp"),
        value=cat("value"), advantages=np.concatenate(adv), returns=np.concatenate(ret),
        policy_version=np.concatenate(version), memory_in=cat("memory_in"),
        chain_start=np.concatenate([chain_starts(b) for b in batches]))
