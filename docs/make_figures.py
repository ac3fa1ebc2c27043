"""Figures and tables for docs/results.md from run directories and evaluation JSON files.

    python docs/make_figures.py --run default=runs/default_long --run paper=runs/paper \\
        --eval docs/eval --out docs/figures

Writes ``learning_curves.png`` (success rate, collision rate, return and episode length per
run against wall-clock minutes, so presets are compared at the same wall-clock) and prints a
markdown table of every ``docs/eval/*.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line]


def learning_curves(runs: dict[str, Path], out: Path) -> None:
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
    fig.savefig(out / "learning_curves.png", dpi=90)
    plt.close(fig)


def eval_table(eval_dir: Path) -> str:
    lines = ["| policy | scenario | episodes | success | collision | timeout | extra time s | "
             "mean speed m/s | min separation m |", "|---|---|---|---|---|---|---|---|---|"]
    for f in sorted(eval_dir.glob("*.json")):
        d = json.loads(f.read_text())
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
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = dict(item.split("=", 1) for item in args.run)
    if runs:
        learning_curves({k: Path(v) for k, v in runs.items()}, out)
    print(eval_table(Path(args.eval)))


if __name__ == "__main__":
    main()
