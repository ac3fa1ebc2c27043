"""The evaluation's GIF: its top view shows the robots (and their goals) where they are.

envsim draws cylinders with one band along their height, and MuJoCo closes a cylinder with
``numstacks // 2`` rings per cap, so the top view's cylinders were open: seen from straight
above, an edge-on ring, and the GIFs showed an empty arena. These tests run a real short
episode (the ``straight`` baseline on a circle of 4, 16 steps) and look at the pixels."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

import envsim
from envsim import constants as EC
from evaluation.baselines import StraightController
from evaluation.cli import main
from evaluation.core import Policy, eval_env_config, resolve_scenario, run_episodes

torch.set_num_threads(1)
STEPS = 16  # frames every 2 steps: 8 frames


def robot_blue(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the robots' colour (envsim.world.ROBOT_RGBA 0.15 0.35 0.75, lit): blue well
    above red. The floor, walls and robots' white heading marks are grey, goals green."""
    rgb = rgb.astype(np.int16)
    return rgb[..., 2] - rgb[..., 0] > 60


def goal_green(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.int16)
    return (rgb[..., 1] - rgb[..., 0] > 40) & (rgb[..., 1] - rgb[..., 2] > 40)


@pytest.fixture(scope="module")
def episode():
    env = envsim.SwarmEnv(resolve_scenario("circle", n_robots=4, jitter=False),
                          eval_env_config(None, STEPS), seed=0)
    try:
        rec, = run_episodes(Policy("straight", controller=StraightController), [env], 1, 0,
                            True, 1, 1, None)
    finally:
        env.close()
    return rec


def pixel(rec, xy: np.ndarray, side: int) -> tuple[int, int]:
    """(row, column) of the world point ``xy`` in a ``side``-pixel top view: the top camera
    sees the arena and its walls, x to the right, y up."""
    half = rec.spec.arena_side_m / 2 + EC.WALL_THICKNESS_M
    col = (xy[0] + half) / (2 * half) * side
    row = (half - xy[1]) / (2 * half) * side
    return int(row), int(col)


def test_every_top_view_frame_shows_each_robot_at_its_pose(episode):
    rec = episode
    path = np.stack(rec.path)  # path[k]: the poses after step k
    assert [step for _, _, step in rec.frames] == list(range(2, STEPS + 1, 2))
    assert np.isfinite(path).all(), "a robot left the episode: the scene no longer fits"
    assert (rec.end_step == STEPS).all()  # all truncated: in the arena until the last step
    for top, _, step in rec.frames:
        assert top.shape == (240, 240, 3) and top.dtype == np.uint8
        blue = robot_blue(top)
        # a robot that left (at its end step) is parked outside the arena, out of the picture
        here = [i for i in range(rec.n) if step < rec.end_step[i]]
        for i in here:
            r, c = pixel(rec, path[step, i], 240)
            assert blue[r, c], (f"step {step}: robot_{i} at {path[step, i].round(2)} is not "
                                f"drawn at pixel ({r}, {c})")
        # a disc of 0.177 m radius (3.9 px) per robot, and nothing else of their colour
        assert 25 * len(here) <= blue.sum() <= 80 * len(here), (step, blue.sum())


def test_the_goals_show_and_the_robots_move_between_frames(episode):
    rec = episode
    first, last = rec.frames[0][0], rec.frames[-1][0]
    green = goal_green(first)
    for i, g in enumerate(rec.goals):
        r, c = pixel(rec, g, 240)
        assert green[r, c], f"robot_{i}'s goal {g} not drawn at ({r}, {c})"
    moved = robot_blue(first) != robot_blue(last)
    assert moved.sum() > 4 * 25  # every robot drove ~1.4 m, more than its diameter


def test_the_gif_file_shows_the_robots_in_its_top_view(tmp_path):
    out = tmp_path / "plots"
    assert main(["--policy", "straight", "--scenario", "circle", "--n-robots", "4",
                 "--no-jitter", "--episodes", "1", "--max-steps", str(STEPS),
                 "--plot-dir", str(out)]) == 0
    frames = []
    with Image.open(out / "episode_000.gif") as im:
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
    assert len(frames) == STEPS // 2
    # the top view's panel: the left 45 % (robot_0's depth panel begins just short of half)
    tops = [f[:, : int(0.45 * f.shape[1])] for f in frames]
    counts = [int(robot_blue(t).sum()) for t in tops]
    # 4 robots of ~5 px across in every frame but the last (they left at the truncation)
    assert min(counts[:-1]) > 4 * 4 and counts[-1] == 0, counts
    assert (robot_blue(tops[0]) != robot_blue(tops[-1])).sum() > 4 * 4
