"""The record of finished episodes: what metrics.jsonl summarises and the figures plot.

Each ``TrajectoryBatch`` lists the per-robot episodes that ended in its fragment
(``ep_return``, ``ep_length``, ``ep_success``, ``ep_collision``, ``ep_mean_speed``).
:class:`EpisodeLog` keeps them all, in arrival order, with the update they were trained in,
and gives rolling means over the last ``window`` episodes (100, as SB3 and CleanRL's
``ep_info_buffer`` do) so the logged success rate does not jump with every small update.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

FIELDS = ("ep_return", "ep_length", "ep_success", "ep_collision", "ep_mean_speed")


class EpisodeLog:
    """All finished episodes of a run (float64 arrays, one entry per robot-episode)."""

    def __init__(self, window: int = 100):
        self.window = window
        self.data: dict[str, list[np.ndarray]] = {k: [] for k in (*FIELDS, "update")}

    def add(self, batch: Any, update: int) -> int:
        """Append the episodes of ``batch``; returns how many there were."""
        n = len(batch.ep_return)
        if n:
            for k in FIELDS:
                self.data[k].append(np.asarray(getattr(batch, k), np.float64))
            self.data["update"].append(np.full(n, update, np.float64))
        return n

    def array(self, key: str) -> np.ndarray:
        parts = self.data[key]
        return np.concatenate(parts) if parts else np.zeros(0)

    def __len__(self) -> int:
        return int(sum(len(p) for p in self.data["ep_return"]))

    def rolling(self) -> dict[str, float]:
        """Means over the last ``window`` episodes; NaN (JSON null) before the first one."""
        nan = float("nan")
        if len(self) == 0:
            return {"episode_return_mean": nan, "episode_length_mean": nan,
                    "success_rate": nan, "collision_rate": nan, "episode_speed_mean": nan}
        w = -self.window

        def last(k: str) -> float:
            return float(self.array(k)[w:].mean())

        return {"episode_return_mean": last("ep_return"),
                "episode_length_mean": last("ep_length"),
                "success_rate": last("ep_success"), "collision_rate": last("ep_collision"),
                "episode_speed_mean": last("ep_mean_speed")}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(self.array(k).copy()) for k in self.data}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.data = {k: [state[k].numpy().astype(np.float64)] if len(state[k]) else []
                     for k in (*FIELDS, "update")}
