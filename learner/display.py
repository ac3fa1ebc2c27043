"""Live progress: a rich progress bar on a terminal, one plain line per update otherwise."""

from __future__ import annotations

import sys
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


def table_console(min_width: int = 150) -> Console:
    """A console for a report's table: the terminal's width, or at least ``min_width``
    columns when the output is a pipe or a file (no need to squeeze into 80)."""
    console = Console()
    if not console.is_terminal:
        console = Console(width=max(console.width, min_width))
    return console


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None or v != v else format(v, spec)  # v != v: NaN


class Display:
    """Shows agent-steps/s, return and success rate as training goes.

    Args:
        total_steps: the run's goal in agent-steps.
        done_steps: agent-steps already done (on resume).
        enabled: False prints nothing (``--quiet``).
    """

    def __init__(self, total_steps: int, done_steps: int = 0, enabled: bool = True):
        self.console = Console(stderr=False)
        self.enabled = enabled
        self.live = enabled and self.console.is_terminal
        self.progress: Progress | None = None
        if self.live:
            self.progress = Progress(
                TextColumn("[bold]train[/]"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=self.console)
            self.task = self.progress.add_task("train", total=total_steps,
                                               completed=done_steps, info="starting")
            self.progress.start()

    def update(self, row: dict[str, Any]) -> None:
        """Show one metrics row."""
        if not self.enabled:
            return
        info = (f"upd {row['update']}  {_fmt(row['agent_steps_per_s'], '.0f')} steps/s  "
                f"return {_fmt(row['episode_return_mean'], '.2f')}  "
                f"success {_fmt(row['success_rate'], '.2f')}  "
                f"collision {_fmt(row['collision_rate'], '.2f')}  "
                f"lag {_fmt(row['policy_lag_mean'], '.2f')}  "
                f"kl {_fmt(row.get('losses/approx_kl'), '.4f')}  "
                f"learn {_fmt(row.get('learner/epoch_samples_per_s'), '.0f')} samples/s  "
                f"actors env {_fmt(row.get('actors/env_ms_per_step'), '.2f')} / infer "
                f"{_fmt(row.get('actors/infer_ms_per_step'), '.2f')} ms/step")
        if self.progress is not None:
            self.progress.update(self.task, completed=row["agent_steps"], info=info)
        else:
            print(f"[train] steps {row['agent_steps']}  {info}", flush=True)

    def message(self, text: str) -> None:
        """A line above the bar (warnings: an actor died, a batch was dropped)."""
        if not self.enabled:
            return
        if self.progress is not None:
            self.progress.console.print(text)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()
            self.progress = None
