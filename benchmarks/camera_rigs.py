"""Env agent-steps/s of a wider camera or a rig of cameras against one 120-degree camera.

The baseline is release 6's camera, one 120-degree pinhole at 120 x 40 (the default preset's
camera is the 2 x 100-degree rig since release 7). A wider view costs pixels
(a wider single pinhole at the same height) or draw calls (``camera.views = N`` renders N
cameras per robot, each drawing the whole scene). Measured in the same run with process CPU
time (robust to other load), random actions from a fixed seed, the fastest of ``--repeats``
interleaved runs; the ratio is the rig's rate over the 120-degree camera's.

    python benchmarks/camera_rigs.py [--steps 300] [--repeats 3] [--no-append]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

# isort: off
import envsim  # noqa: E402  (first: sets MUJOCO_GL before mujoco is imported)
import numpy as np  # noqa: E402
from _report import append_row, machine  # noqa: E402
# isort: on

BASELINE = {"width": 120, "height": 40, "hfov_deg": 120.0}  # release 6's camera

RIGS = {
    "150 deg, 160x40": {"width": 160, "height": 40, "hfov_deg": 150.0},
    "2 x 100 deg, 2 x 80x40": {"width": 160, "height": 40, "hfov_deg": 200.0, "views": 2},
    "3 x 60 deg, 3 x 60x40": {"width": 180, "height": 40, "hfov_deg": 180.0, "views": 3},
}
SCENES = ("generalist_crowds", "circle")


def rate(scenario: str, camera: dict, steps: int) -> float:
    """Agent-steps per CPU second over ``steps`` steps of random actions."""
    kw = {"n_robots": 16} if scenario == "circle" else {}
    env = envsim.SwarmEnv(scenario, seed=0, camera=envsim.CameraConfig(**camera), **kw)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    done, t = 0, time.process_time()
    for _ in range(steps):
        if env.done:
            env.reset()
        n = env.n_agents
        act = np.stack([rng.uniform(0.0, 1.0, n), rng.uniform(-1.5, 1.5, n)], 1)
        done += int(env.step(act.astype(np.float32)).active.sum())
    dt = time.process_time() - t
    env.close()
    return done / dt


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-append", action="store_true")
    args = p.parse_args(argv)
    cmd = ("python benchmarks/camera_rigs.py " + " ".join(argv or sys.argv[1:])).strip()
    header = ["machine", "scene", "rig", "rig agent-steps/s", "default agent-steps/s",
              "ratio", "command"]
    for scenario in SCENES:
        for name, cam in RIGS.items():
            base = rig = 0.0
            for _ in range(args.repeats):
                base = max(base, rate(scenario, BASELINE, args.steps))
                rig = max(rig, rate(scenario, cam, args.steps))
            print(f"{scenario}: {name} {rig:.0f} vs one 120-degree camera {base:.0f} "
                  f"agent-steps/s, ratio {rig / base:.2f}")
            if not args.no_append:
                append_row("Camera rigs: env agent-steps/s, rig vs the default camera", header,
                           [machine(), scenario, name, f"{rig:.0f}", f"{base:.0f}",
                            f"{rig / base:.2f}", f"`{cmd}`"], cmd)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
