"""Rebuild each row's depth history from a TrajectoryBatch's one-frame-per-row wire layout.

For each slot its rows are walked in order. At an ``episode_start`` row the history is the
row's frame repeated ``history`` times (the env's own reset convention); at the slot's first row
when it is not an episode start, the history is the slot's ``context_mm`` frames followed by the
row's frame; each following row shifts the window by one. A bootstrap history is its row's
history shifted by one with ``boot_depth_mm`` appended.

All of this is index arithmetic: :func:`history_index` computes, for every row and history
position, which frame (a row's ``depth_mm`` or a context frame) it is, and the gather is one
fancy-indexing copy. The learner can also gather minibatch rows only with
:func:`gather_history`, instead of materialising the whole (N, history, H, W) array.
"""

from __future__ import annotations

import numpy as np

from actors.batch import BatchFormatError, TrajectoryBatch, slot_first_rows


def history_index(batch: TrajectoryBatch) -> tuple[np.ndarray, np.ndarray]:
    """Where each history frame of each row comes from.

    Returns ``(src, from_context)``, both (N, history): where ``from_context`` is False, the
    frame is ``batch.depth_mm[src]``; where True, it is
    ``batch.context_mm.reshape(-1, H, W)[src]`` (context c, position p is ``c*(history-1)+p``).
    Newest frame last, as in the env's observation.
    """
    slot = batch.slot.astype(np.int64)
    n, hist = len(slot), batch.history
    if n == 0:
        return np.zeros((0, hist), np.int64), np.zeros((0, hist), bool)
    i = np.arange(n, dtype=np.int64)
    slot_first = np.maximum.accumulate(np.where(slot_first_rows(slot), i, 0))
    last_start = np.maximum.accumulate(np.where(batch.episode_start, i, -1))
    in_episode = last_start >= slot_first  # an episode start lies between slot start and row

    lag = np.arange(hist - 1, -1, -1, dtype=np.int64)  # history position k has lag hist-1-k
    j = i[:, None] - lag[None, :]
    src = np.where(in_episode[:, None], np.maximum(j, last_start[:, None]), j)
    from_context = ~in_episode[:, None] & (j < slot_first[:, None])
    if from_context.any():
        ctx_of_slot = np.full(batch.envs * batch.n_agents, -1, dtype=np.int64)
        ctx_of_slot[batch.context_slot.astype(np.int64)] = np.arange(len(batch.context_slot))
        c = ctx_of_slot[slot]
        if np.any(c[from_context.any(axis=1)] < 0):
            raise BatchFormatError(
                "a slot whose first row is not an episode_start has no context_mm frames"
            )
        m = slot_first[:, None] - j  # 1..hist-1 frames before the slot's first row
        ctx_src = c[:, None] * (hist - 1) + (hist - 1 - m)
        src = np.where(from_context, ctx_src, src)
    return src, from_context


def gather_history(
    batch: TrajectoryBatch,
    index: tuple[np.ndarray, np.ndarray],
    rows: np.ndarray | slice | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """(len(rows), history, H, W) uint16 histories of ``rows`` (all rows when None).

    ``out`` (uint16, the right shape) is filled and returned instead of a new array; reusing
    one buffer across minibatches saves the page faults of a fresh allocation.
    """
    src, from_context = index
    if rows is not None:
        src, from_context = src[rows], from_context[rows]
    out = np.take(batch.depth_mm, np.where(from_context, 0, src), axis=0, out=out)
    if from_context.any():
        ctx = batch.context_mm.reshape(-1, batch.height, batch.width)
        out[from_context] = ctx[src[from_context]]
    return out


def rebuild_history(batch: TrajectoryBatch) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild ``(depth_mm (N, history, H, W), boot_depth_mm (B, history, H, W))``, uint16.

    The result equals the env's own ``obs.depth_mm`` history of each row (and of the
    observation after each bootstrap row) exactly. Raises :class:`BatchFormatError` when the
    batch is inconsistent (it is validated first).
    """
    batch.validate()
    rows = gather_history(batch, history_index(batch))
    hist = batch.history
    boot = np.empty((len(batch.boot_row), hist, batch.height, batch.width), dtype=np.uint16)
    if len(boot):
        boot[:, : hist - 1] = rows[batch.boot_row.astype(np.int64), 1:]
        boot[:, hist - 1] = batch.boot_depth_mm
    return rows, boot
