"""How much of a scene a reciprocal rule can solve from what one camera sees, by its field of
view: ``orca_fov`` (ORCA told only the robots inside each robot's view and range, with exact
states; walls and obstacles known) on suite scenes, for several horizontal FOVs.

    python docs/orca_fov_sweep.py --fovs 60,90,120 --scenes circle10,circle16,bottleneck \
        --episodes 20 [--json out.json]

Success and collision rates per robot-episode, the suite's test seeds. A scene where even this
bound fails at the policy's FOV is sensor-limited; one where it succeeds and the learned
policy does not is recipe-limited.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import envsim  # noqa: E402,F401  (first: sets MUJOCO_GL before mujoco is imported)
from evaluation.core import Policy  # noqa: E402
from evaluation.orca import OrcaFovController  # noqa: E402
from evaluation.suite import run_suite  # noqa: E402
# isort: on


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fovs", default="60,90,120", help="comma-separated degrees")
    p.add_argument("--scenes", default="circle10,circle16,circle20,bottleneck")
    p.add_argument("--suite", default="standard")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    out: dict[str, dict[str, dict[str, float]]] = {}
    for fov in (float(x) for x in a.fovs.split(",")):
        pol = Policy(f"orca_fov{fov:g}",
                     controller=lambda fov=fov: OrcaFovController(fov_deg=fov))
        r = run_suite(pol, a.suite, episodes=a.episodes, scenes=a.scenes.split(","),
                      details=False)
        out[f"{fov:g}"] = {k: {"success_rate": v["success_rate"],
                              "collision_rate": v["collision_rate"]}
                           for k, v in r["scenes"].items()}
        print(f"fov {fov:g} deg: " + ", ".join(
            f"{k} {v['success_rate']:.1%} / {v['collision_rate']:.1%}"
            for k, v in out[f"{fov:g}"].items()), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
