"""Figures and tables for docs/results.md from run directories and evaluation JSON files.

    python docs/make_figures.py --run default=runs/default_long --run paper=runs/paper \\
        --eval docs/eval --out docs/figures

Writes ``learning_curves.png`` (success rate, collision rate, return and episode length per
run against wall-clock minutes, so presets are compared at the same wall-clock),
``validation_curves.png`` (the periodic validation's ``eval/*`` by wall-clock, where a run has
them) and prints a markdown table of every ``docs/eval/*.json``. Suite results
(``python -m evaluation --suite ... --json``) become one side-by-side table::

    python docs/make_figures.py --suite policy=docs/eval/suite_policy.json \
        --suite orca=docs/eval/suite_orca.json --sweep policy=docs/eval/sweep_policy.json
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_metrics(run: Path) -> list[dict]:
    """Rows of a run directory's metrics.jsonl, or of a metrics .jsonl / .jsonl.gz file."""
    path = run / "metrics.jsonl" if run.is_dir() else run
    text = (gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz"
            else path.read_text())
    return [json.loads(line) for line in text.splitlines() if line]


def learning_curves(runs: dict[str, Path], out: Path, prefix: str = "") -> None:
    keys = [("success_rate", "success rate (last 100 robot-episodes)"),
            ("collision_rate", "collision rate"),
            ("episode_return_mean", "episode return"),
            ("episode_length_mean", "episode length (steps)")]
    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8))
    for name, run in runs.items():
        rows = [r for r in read_metrics(run) if r.get("success_rate") is not None]
        t = [r["wall_s"] / 60 for r in rows]
        for ax, (k, label) in zip(axes, keys, strict=True):
            ax.plot(t, [r[k] for r in rows], label=name)
            ax.set_xlabel("wall-clock minutes")
            ax.set_title(label)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / f"{prefix}learning_curves.png", dpi=90)
    plt.close(fig)


def validation_curves(runs: dict[str, Path], out: Path, prefix: str = "") -> bool:
    """eval/score, eval/success_rate and eval/collision_rate against wall-clock minutes."""
    keys = [("eval/score", "validation score (mean success over scenes)"),
            ("eval/success_rate", "validation success (robot-episodes)"),
            ("eval/collision_rate", "validation collisions")]
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    drawn = False
    for name, run in runs.items():
        rows = [r for r in read_metrics(run) if "eval/score" in r]
        if not rows:
            continue
        drawn = True
        t = [r["wall_s"] / 60 for r in rows]
        for ax, (k, label) in zip(axes, keys, strict=True):
            ax.plot(t, [r[k] for r in rows], marker="o", label=name)
            ax.set_xlabel("wall-clock minutes")
            ax.set_title(label)
            ax.set_ylim(0, 1)
    if drawn:
        axes[0].legend()
        fig.tight_layout()
        fig.savefig(out / f"{prefix}validation_curves.png", dpi=90)
    plt.close(fig)
    return drawn


def suite_table(suites: dict[str, dict]) -> str:
    """Scenes as rows, one ``success / collision`` column per policy, group and overall rows."""
    names = list(suites)
    head = "| scene | group | " + " | ".join(f"{n} success / collision / extra s"
                                              for n in names) + " |"
    lines = [head, "|---|---|" + "---|" * len(names)]

    def cell(r: dict | None) -> str:
        if r is None:
            return "-"
        extra = r.get("extra_time_s")
        extra_s = "-" if extra is None else f"{extra:.2f}"
        return (f"{100 * r['success_rate']:.1f} % / {100 * r['collision_rate']:.1f} % / "
                f"{extra_s}")

    first = suites[names[0]]
    for label, r in first["scenes"].items():
        lines.append(f"| {label} | {r['group']} | " +
                     " | ".join(cell(suites[n]["scenes"].get(label)) for n in names) + " |")
    for g in first["groups"]:
        lines.append(f"| **group {g}** | | " +
                     " | ".join(cell(suites[n]["groups"].get(g)) for n in names) + " |")
    lines.append("| **overall** | | " + " | ".join(cell(suites[n]["overall"]) for n in names) +
                 " |")
    return "\n".join(lines)


def sweep_plot(sweeps: dict[str, dict], out: Path, prefix: str = "") -> None:
    """Success and collision rate against the robot count of the circle sweep suite."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, res in sweeps.items():
        pts = sorted((r["n_robots"] if isinstance(r.get("n_robots"), int)
                      else int(r["label"].removeprefix("circle")), r)
                     for r in res["scenes"].values())
        n = [p[0] for p in pts]
        axes[0].plot(n, [p[1]["success_rate"] for p in pts], marker="o", label=name)
        axes[1].plot(n, [p[1]["collision_rate"] for p in pts], marker="o", label=name)
    for ax, t in zip(axes, ("success rate", "collision rate"), strict=True):
        ax.set_xlabel("robots on the circle (radius 6 m, 14 m arena)")
        ax.set_title(t)
        ax.set_ylim(0, 1)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / f"{prefix}circle_sweep.png", dpi=90)
    plt.close(fig)


def eval_table(eval_dir: Path) -> str:
    lines = ["| policy | scenario | episodes | success | collision | timeout | extra time s | "
             "mean speed m/s | min separation m |", "|---|---|---|---|---|---|---|---|---|"]
    for f in sorted(eval_dir.glob("*.json")):
        d = json.loads(f.read_text())
        if "scenes" in d or "success_rate" not in d:  # a suite report (suite_table) or other
            continue
        scen = d["scenario"] + (f" ({d['n_robots']} robots)" if d.get("n_robots") else "")
        lines.append(
            f"| {d['policy']} | {scen} | {d['episodes']} | {d['success_rate']:.3f} | "
            f"{d['collision_rate']:.3f} | {d['timeout_rate']:.3f} | "
            f"{d['extra_time_s'] if d['extra_time_s'] is None else round(d['extra_time_s'], 2)}"
            f" | {d['mean_speed']:.2f} | {d['min_separation_m']:.3f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", action="append", default=[], help="NAME=RUN_DIR (repeatable)")
    ap.add_argument("--eval", default="docs/eval", help="folder of evaluate --json files")
    ap.add_argument("--out", default="docs/figures")
    ap.add_argument("--prefix", default="", help="prefix of the figures' file names")
    ap.add_argument("--suite", action="append", default=[],
                    help="NAME=SUITE_JSON (repeatable): one side-by-side suite table")
    ap.add_argument("--sweep", action="append", default=[],
                    help="NAME=CIRCLE_SWEEP_JSON (repeatable): circle_sweep.png")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = dict(item.split("=", 1) for item in args.run)
    if runs:
        learning_curves({k: Path(v) for k, v in runs.items()}, out, args.prefix)
        validation_curves({k: Path(v) for k, v in runs.items()}, out, args.prefix)
    load = {k: json.loads(Path(v).read_text())
            for k, v in (item.split("=", 1) for item in args.suite)}
    if load:
        print(suite_table(load))
    sweeps = {k: json.loads(Path(v).read_text())
              for k, v in (item.split("=", 1) for item in args.sweep)}
    if sweeps:
        sweep_plot(sweeps, out, args.prefix)
    if not load and not sweeps:
        print(eval_table(Path(args.eval)))


if __name__ == "__main__":
    main()
