"""Figures of an evaluation: trajectories of a few episodes and GIFs of the top view beside
robot_0's depth. ``recs`` are :class:`evaluation.core.Episode` records (``spec``, ``path``,
``starts``, ``goals``, ``outcome``, ``frames``, ``index``, ``stride``, ``dt``); each episode is
drawn in its own scene (``rec.spec``: a mix gives every episode another)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import envsim
from envsim import constants as EC
from evaluation.core import COLLISION, SUCCESS, TIMEOUT


def write_plots(out: Path, recs: list, cfg: envsim.EnvConfig) -> list[str]:
    """``trajectories.png`` and one GIF per recorded episode; returns the paths written."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    out.mkdir(parents=True, exist_ok=True)
    written = []
    traced = [r for r in recs if r.path is not None]
    if traced:
        fig = Figure(figsize=(max(4.4, 3.2 * len(traced)), 3.5))
        colors = {SUCCESS: "tab:green", COLLISION: "tab:red", TIMEOUT: "tab:gray"}
        for j, rec in enumerate(traced):
            spec = rec.spec
            half = spec.arena_side_m / 2
            ax = fig.add_subplot(1, len(traced), j + 1)
            ax.plot([-half, half, half, -half, -half], [-half, -half, half, half, -half], "k-")
            for ob in spec.obstacles:
                ax.add_patch(_obstacle_patch(ob, Circle, Polygon))
            path = np.stack(rec.path)  # (T, n, 2)
            for i in range(path.shape[1]):
                line, = ax.plot(path[:, i, 0], path[:, i, 1], lw=1)
                c = line.get_color()
                ax.plot(*rec.starts[i], "o", color=c, ms=4)
                ax.plot(*rec.goals[i], "*", color=c, ms=8)
                last = path[~np.isnan(path[:, i, 0]), i][-1]
                ax.add_patch(Circle(last, EC.ROBOT_RADIUS_M, fill=False,
                                    color=colors[int(rec.outcome[i])]))
            ax.set_aspect("equal")
            ax.set_xlim(-half, half)
            ax.set_ylim(-half, half)
            ax.set_title(f"episode {rec.index}", fontsize=9)
            ax.tick_params(labelsize=7)
        fig.suptitle("o start, * goal; end: green reached, red collided, gray timeout",
                     fontsize=7)
        fig.tight_layout()
        p = out / "trajectories.png"
        fig.savefig(p, dpi=90)
        written.append(str(p))
    for rec in recs:
        if rec.frames:
            p = out / f"episode_{rec.index:03d}.gif"
            _gif(p, rec, cfg)
            written.append(str(p))
    return written


def _obstacle_patch(ob: Any, Circle: Any, Polygon: Any) -> Any:
    if isinstance(ob, envsim.CylinderObstacle):
        return Circle(ob.center, ob.radius_m, color="0.6")
    c, s = np.cos(ob.yaw_rad), np.sin(ob.yaw_rad)
    hx, hy = ob.half_size
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ np.array([[c, s], [-s, c]])
    return Polygon(corners + np.asarray(ob.center), color="0.6")


def _gif(path: Path, rec: Any, cfg: envsim.EnvConfig) -> None:
    """Top view beside robot_0's newest depth frame, at real time, with PillowWriter."""
    from matplotlib.animation import PillowWriter
    from matplotlib.figure import Figure

    cam = cfg.camera
    fig = Figure(figsize=(6.4, 3.2))
    ax_top, ax_depth = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    top, depth_mm, _ = rec.frames[0]
    im_top = ax_top.imshow(top)
    im_depth = ax_depth.imshow(envsim.depth_mm_to_m(depth_mm), cmap="viridis",
                               vmin=cam.min_range_m, vmax=cam.max_range_m)
    fig.colorbar(im_depth, ax=ax_depth, fraction=0.04, label="m")
    for ax in (ax_top, ax_depth):
        ax.set_xticks([])
        ax.set_yticks([])
    ax_depth.set_title("robot_0 depth", fontsize=8)
    title = ax_top.set_title("", fontsize=8)
    fig.tight_layout()
    writer = PillowWriter(fps=1.0 / (rec.stride * rec.dt))
    with writer.saving(fig, str(path), dpi=60):
        for top, depth_mm, step in rec.frames:
            im_top.set_data(top)
            im_depth.set_data(envsim.depth_mm_to_m(depth_mm))
            title.set_text(f"episode {rec.index}  t = {step * rec.dt:.1f} s")
            writer.grab_frame()
