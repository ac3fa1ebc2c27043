"""From decoded ``TrajectoryBatch``es to the flat arrays one PPO update trains on.

Depth stays compact: instead of materialising every row's (history, H, W) stack (200 KB per
row at 80x64x10 float32), :func:`flatten` keeps one table of distinct frames (each row's newest
frame plus the context frames, as they travelled) and a (N, history) index into it, built with
``actors.history_index``. A minibatch gathers its stacks from the table on the device; the
result equals ``actors.rebuild_history`` row for row (``tests/test_learner.py`` checks it).

Advantages and returns are computed per batch (rows of different batches never chain: every
slot's last row is terminal or cut), with GAE or Monte-Carlo returns (:mod:`learner.ppo`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actors import history_index
from actors.batch import needs_bootstrap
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

    @property
    def n(self) -> int:
        return len(self.logp)

    def histories_mm(self, rows: np.ndarray | slice | None = None) -> np.ndarray:
        """(len(rows), history, H, W) uint16 depth stacks (for checks; training gathers on the
        device instead)."""
        idx = self.history_index if rows is None else self.history_index[rows]
        return self.frames_mm[idx]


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


def flatten(batches: list, gamma: float, lam: float | None,
            reward_scale: float = 1.0) -> Samples:
    """Concatenate ``batches`` (decoded, validated) into one :class:`Samples`."""
    if not batches:
        raise ValueError("flatten() needs at least one batch")
    frames, index, adv, ret, version = [], [], [], [], []
    offset = 0
    for b in batches:
        src, from_context = history_index(b)
        h, w = b.height, b.width
        table = np.concatenate([b.depth_mm, b.context_mm.reshape(-1, h, w)])
        index.append(offset + np.where(from_context, b.n_rows + src, src))
        frames.append(table)
        offset += len(table)
        a, r = advantages_and_returns(b, gamma, lam, reward_scale)
        adv.append(a)
        ret.append(r)
        version.append(np.full(b.n_rows, b.policy_version, np.int64))

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(b, name) for b in batches])

    return Samples(
        frames_mm=np.concatenate(frames), history_index=np.concatenate(index),
        velocity=cat("velocity"), goal=cat("goal"), action=cat("action"), logp=cat("logp"),
        value=cat("value"), advantages=np.concatenate(adv), returns=np.concatenate(ret),
        policy_version=np.concatenate(version))
