"""The run's figures (PNG, matplotlib without pyplot, so no display and no global state).

The paper's Figures 4-7 plus one summary of the training curves:

- ``reward_per_episode.png`` (Fig. 4): each robot-episode's return, with a rolling mean;
- ``episode_length.png`` (Fig. 5): each robot-episode's length in steps;
- ``speed_distribution.png`` (Fig. 6): linear speeds of the robots in the last update;
- ``trajectories.png`` (Fig. 7): the robots' paths in the last fragment of one env, with their
  goals;
- ``training_curves.png``: success and collision rate, return and agent-steps/s per update.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from learner.episodes import EpisodeLog

FILES = ("reward_per_episode.png", "episode_length.png", "speed_distribution.png",
         "trajectories.png", "training_curves.png")


def _rolling(x: np.ndarray, w: int) -> np.ndarray:
    if len(x) == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    k = np.minimum(np.arange(1, len(x) + 1), w)
    return (c[1:] - c[np.arange(1, len(x) + 1) - k]) / k


def _empty(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} recorded yet", ha="center", va="center",
            transform=ax.transAxes)


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_episodes(log: EpisodeLog, out: Path, key: str, ylabel: str, name: str,
                  title: str) -> None:
    y = log.array(key)
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    if len(y):
        x = np.arange(1, len(y) + 1)
        ax.plot(x, y, ".", ms=2, alpha=0.35, label="episode")
        ax.plot(x, _rolling(y, 100), lw=1.5, label="mean of last 100")
        ax.legend(loc="best")
    else:
        _empty(ax, "episodes")
    ax.set(xlabel="episode (per robot)", ylabel=ylabel, title=title)
    _save(fig, out / name)


def plot_speeds(batches: list, out: Path) -> None:
    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    # The observed velocity of a row is the command applied on the previous step, clipped to
    # the action box; rows that start an episode carry 0 and are left out.
    speeds = [b.velocity[~b.episode_start, 0] for b in batches]
    s = np.concatenate(speeds) if speeds else np.zeros(0)
    if len(s):
        ax.hist(s, bins=np.linspace(0.0, 1.0, 26), color="tab:blue", edgecolor="white")
        ax.axvline(float(s.mean()), color="k", ls="--", label=f"mean {s.mean():.2f} m/s")
        ax.legend(loc="best")
    else:
        _empty(ax, "speeds")
    ax.set(xlabel="linear speed (m/s)", ylabel="agent-steps",
           title="Speed distribution at the end of training (Fig. 6)")
    _save(fig, out / "speed_distribution.png")


def plot_trajectories(batches: list, out: Path, arena_side_m: float) -> None:
    fig = Figure(figsize=(6, 6))
    ax = fig.add_subplot()
    h = arena_side_m / 2.0
    ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], color="0.4", lw=2)
    if batches:
        b = batches[-1]
        for a in range(b.n_agents):  # env 0 of the last batch
            rows = np.flatnonzero(b.slot == a)
            if not len(rows):
                continue
            # The last episode of this robot inside the fragment.
            starts = rows[b.episode_start[rows]]
            rows = rows[rows >= starts[-1]] if len(starts) else rows
            p = b.pose[rows]
            (line,) = ax.plot(p[:, 0], p[:, 1], lw=1.5, label=f"robot_{a}")
            ax.plot(p[0, 0], p[0, 1], "o", color=line.get_color())
            d, bearing = b.goal[rows[-1]]
            gx = p[-1, 0] + d * np.cos(p[-1, 2] + bearing)
            gy = p[-1, 1] + d * np.sin(p[-1, 2] + bearing)
            ax.plot(gx, gy, "*", ms=12, color=line.get_color())
        ax.legend(loc="upper right", fontsize=8)
    else:
        _empty(ax, "trajectories")
    ax.set(xlim=(-h - 0.5, h + 0.5), ylim=(-h - 0.5, h + 0.5), aspect="equal",
           xlabel="x (m)", ylabel="y (m)",
           title="Last trajectories (Fig. 7): o first pose shown, * goal")
    _save(fig, out / "trajectories.png")


def plot_curves(rows: list[dict], out: Path, name: str = "training_curves.png") -> None:
    rows = [r for r in rows if not r.get("eval_only")]  # training numbers only
    fig = Figure(figsize=(10, 6))
    axes = fig.subplots(2, 2)
    x = [r["agent_steps"] for r in rows]

    def series(k: str) -> list[float]:
        return [np.nan if r.get(k) is None else r[k] for r in rows]

    panels = [("success_rate", "success rate"), ("collision_rate", "collision rate"),
              ("episode_return_mean", "return (last 100)"),
              ("agent_steps_per_s", "agent-steps/s")]
    for ax, (k, label) in zip(axes.flat, panels, strict=True):
        if rows:
            ax.plot(x, series(k))
        else:
            _empty(ax, "updates")
        ax.set(xlabel="agent-steps", ylabel=label)
    _save(fig, out / name)


def plot_validation(rows: list[dict], path: Path) -> None:
    """The periodic validation's score, success and collision rates against agent-steps."""
    rows = [r for r in rows if r.get("eval/score") is not None]
    fig = Figure(figsize=(12, 3.6))
    axes = fig.subplots(1, 3)
    panels = [("eval/score", "validation score (mean success over scenes)"),
              ("eval/success_rate", "validation success"),
              ("eval/collision_rate", "validation collisions")]
    for ax, (k, label) in zip(axes, panels, strict=True):
        if rows:
            ax.plot([r["agent_steps"] for r in rows], [r.get(k, np.nan) for r in rows],
                    marker="o")
            ax.set_ylim(0, 1)
        else:
            _empty(ax, "validations")
        ax.set(xlabel="agent-steps", title=label)
    _save(fig, path)


def plot_all(out: str | Path, log: EpisodeLog, last_batches: list, metrics: list[dict],
             arena_side_m: float) -> list[Path]:
    """Write every figure into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plot_episodes(log, out, "ep_return", "return", "reward_per_episode.png",
                  "Reward per episode during training (Fig. 4)")
    plot_episodes(log, out, "ep_length", "steps", "episode_length.png",
                  "Length of each episode during training (Fig. 5)")
    plot_speeds(last_batches, out)
    plot_trajectories(last_batches, out, arena_side_m)
    plot_curves(metrics, out)
    return [out / f for f in FILES]
