"""Time to the bar: from a run's own files, when its periodic validation first met the release
bar on every scene, and when its release was made.

    python benchmarks/time_to_bar.py runs/20261221-170554 [RUN_DIR ...] [--note "loaded"]

For each run: the agent-steps and wall-clock of the first validation (``eval/<scene>/*`` in
``metrics.jsonl``, the run's ``run.eval_suite``) at >= 95 % success and <= 3 % collisions on
every scene outside the ``stress`` group (``evaluation.select.BAR``; a stress group by the
unweighted mean of its scenes), the run's whole training wall-clock, and from ``report.json``
the release's own wall-clock and whether its pick met the bar on the test split. The periodic
validation is a few episodes per scene, so its first pass is an early signal, not the release.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(Path(__file__).resolve().parent)]

from _report import append_row, machine, run_dirs_args  # noqa: E402


def first_at_bar(run_dir: Path) -> dict | None:
    """The first metrics row whose validation meets the bar on every scene, or None."""
    from evaluation.select import STRESS, misses
    from evaluation.suite import load_suite
    from learner import config as C
    from learner.rundir import RunDir

    cfg = C.load(run_dir / "config.toml")
    groups = {s.label: s.group for s in load_suite(cfg.run.eval_suite).scenes}
    for row in RunDir(run_dir).read_metrics():
        if "eval/score" not in row:
            continue
        scenes = {x: {"group": g, "success_rate": row.get(f"eval/{x}/success_rate"),
                      "collision_rate": row.get(f"eval/{x}/collision_rate")}
                  for x, g in groups.items()}
        if any(r["success_rate"] is None or r["collision_rate"] is None
               for r in scenes.values()):
            continue
        stress = [r["success_rate"] for r in scenes.values() if r["group"] == STRESS]
        pooled = {STRESS: {"success_rate": sum(stress) / len(stress)}} if stress else {}
        if not misses({"scenes": scenes, "groups": pooled}):  # the release's own bar
            return row
    return None


def measure(run_dir: Path) -> dict:
    from learner import config as C

    cfg = C.load(run_dir / "config.toml")
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x]
    last = [r for r in rows if not r.get("eval_only")][-1]
    rep = json.loads((run_dir / "report.json").read_text()) \
        if (run_dir / "report.json").is_file() else None
    return {"run": run_dir.name, "seed": cfg.run.seed, "bar": first_at_bar(run_dir),
            "train_s": float(last["wall_s"]), "steps": int(last["agent_steps"]),
            "release_s": None if rep is None else float(rep["release_wall_s"]),
            "test_met": None if rep is None else not rep["test_misses"],
            "eval_suite": cfg.run.eval_suite}


def main(argv: list[str] | None = None) -> int:
    a = run_dirs_args(__doc__, argv)
    for run_dir in a.runs:
        m = measure(run_dir)
        b = m["bar"]
        at = "never" if b is None else \
            f"{b['agent_steps'] / 1e6:.2f}M / {b['wall_s'] / 3600:.2f} h"
        total = None if m["release_s"] is None else (m["train_s"] + m["release_s"]) / 3600
        row = [m["run"], str(m["seed"]), at, f"{m['steps'] / 1e6:.2f}M",
               f"{m['train_s'] / 3600:.2f} h",
               "-" if m["release_s"] is None else f"{m['release_s'] / 60:.1f} min",
               "-" if total is None else f"{total:.2f} h",
               {None: "no release yet", True: "met", False: "missed"}[m["test_met"]],
               machine() + (f", {a.note}" if a.note else "")]
        print(" | ".join(row))
        if not a.no_append:
            append_row("Time to the bar (the default command, 2 Ray actors)",
                       ["run", "seed", f"validation ({m['eval_suite']}) first at the bar: "
                        "agent-steps / wall-clock", "agent-steps", "training wall-clock",
                        "release", "recipe in all", "release on the test split", "machine"],
                       row, "python benchmarks/time_to_bar.py RUN_DIR")
    return 0


if __name__ == "__main__":
    sys.exit(main())
