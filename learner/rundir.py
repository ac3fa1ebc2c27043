"""The run directory (DESIGN.md, contract)::

    <run_dir>/config.toml     the resolved TrainConfig (learner.config.save / load)
    <run_dir>/metrics.jsonl   one JSON object per update (REQUIRED_METRICS at least), and
                              one eval_only row for a validation taken at the end
    <run_dir>/actors.json     each actor's id, Ray node id and restarts
    <run_dir>/checkpoints/    latest.pt and numbered ckpt_000010.pt (learner.checkpoint)
    <run_dir>/tb/             TensorBoard event files (the same numbers as metrics.jsonl)
    <run_dir>/plots/          PNG figures (learner.plots)

Non-finite numbers (a mean over no episodes) are written as JSON ``null``, so every line is
strict JSON.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from learner import config as C

REQUIRED_METRICS = (
    "update", "agent_steps", "agent_steps_per_s", "episodes", "episode_return_mean",
    "episode_length_mean", "success_rate", "collision_rate", "policy_lag_mean",
    "batch_bytes_per_agent_step", "bad_batches", "actor_restarts", "wall_s",
)
# A row with ``eval_only`` set carries a validation that finished after the last update's row
# (taken at the end of a run): the update it follows, and its ``eval/*`` numbers.
EVAL_ONLY_METRICS = ("update", "agent_steps", "wall_s")


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and not isinstance(v, str | bytes):  # numpy / torch scalars
        return _jsonable(v.item())
    return v


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class RunDir:
    """Paths of a run directory and the writers of its files."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.config = self.path / "config.toml"
        self.metrics = self.path / "metrics.jsonl"
        self.actors = self.path / "actors.json"
        self.checkpoints = self.path / "checkpoints"
        self.tb = self.path / "tb"
        self.plots = self.path / "plots"
        self._tb_writer = None

    def create(self, cfg: C.TrainConfig) -> None:
        """Make the directories and write ``config.toml``."""
        for d in (self.path, self.checkpoints, self.tb, self.plots):
            d.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.config, C.dumps(cfg))
        self.metrics.touch()

    def open_tensorboard(self, purge_step: int | None = None) -> None:
        """Start the SummaryWriter; on resume ``purge_step`` hides events past the
        checkpoint."""
        from torch.utils.tensorboard import SummaryWriter

        self._tb_writer = SummaryWriter(str(self.tb), purge_step=purge_step)

    def log(self, row: Mapping[str, Any]) -> None:
        """Append ``row`` to metrics.jsonl and its numbers to TensorBoard (step = update)."""
        required = EVAL_ONLY_METRICS if row.get("eval_only") else REQUIRED_METRICS
        missing = [k for k in required if k not in row]
        if missing:
            raise ValueError(f"metrics row lacks {missing}")
        clean = {k: _jsonable(v) for k, v in row.items()}
        with self.metrics.open("a") as f:
            f.write(json.dumps(clean, allow_nan=False) + "\n")
        if self._tb_writer is not None:
            self._tb_writer._get_file_writer().add_summary(tb_summary(clean), int(row["update"]))
            self._tb_writer.flush()

    def read_metrics(self) -> list[dict[str, Any]]:
        """Every row of metrics.jsonl (a torn last line, from a crash mid-write, is skipped)."""
        if not self.metrics.exists():
            return []
        rows = []
        for line in self.metrics.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return rows

    def truncate_metrics(self, last_update: int) -> None:
        """Keep only rows with ``update <= last_update`` (on resume from an older checkpoint)."""
        rows = [r for r in self.read_metrics() if int(r.get("update", 0)) <= last_update]
        atomic_write_text(self.metrics, "".join(json.dumps(r) + "\n" for r in rows))

    def write_actors(self, actors: list[Mapping[str, Any]], mode: str) -> None:
        """Rewrite actors.json (atomically): ``{"mode": "ray" | "serial", "actors": [...]}``
        with one entry per actor (at least ``actor_id``, ``node_id``, ``restarts``)."""
        rows = [{k: _jsonable(v) for k, v in a.items()} for a in actors]
        text = json.dumps({"mode": mode, "actors": rows}, indent=2)
        atomic_write_text(self.actors, text + "\n")

    def close(self) -> None:
        if self._tb_writer is not None:
            self._tb_writer.close()
            self._tb_writer = None


def tb_summary(row: Mapping[str, Any]) -> Any:
    """One TensorBoard ``Summary`` with every number of a metrics row (tag ``charts/<key>``
    for a key without a ``/``), as ``SummaryWriter.add_scalar`` would write each.

    One message per update, its values added in place rather than made apart: protobuf's
    upb backend calls glibc's ``malloc_trim(0)`` every 10,000 arena blocks it frees (every
    message made alone has an arena), which gave the learner's free heap back every ~61
    updates of ~160 numbers each, and the next update faulted it in again."""
    from tensorboard.compat.proto.summary_pb2 import Summary

    summary = Summary()
    for k, v in row.items():
        if k != "update" and isinstance(v, int | float) and not isinstance(v, bool):
            value = summary.value.add()  # in the summary's own arena, not one of its own
            value.tag, value.simple_value = (k if "/" in k else f"charts/{k}"), float(v)
    return summary
