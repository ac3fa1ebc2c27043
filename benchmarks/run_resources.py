"""A run's learner resources by curriculum stage, from its own ``metrics.jsonl``: resident
memory, the kernel's share of CPU time and page faults per update.

    python benchmarks/run_resources.py RUN_DIR [RUN_DIR ...] [--note loaded] [--no-append]

The learner writes ``proc/*`` with every update (``actors.memory.ProcessCounters``): user and
system CPU seconds and page faults since the previous update, and its own resident memory
(``proc/rss_mb``: anonymous memory, not the object store pages it maps). Per stage: the
updates, resident memory at the stage's first update, its minimum, maximum and last, the
largest fall from one update to the next (a trim of the heap shows as a fall and a regrowth),
the system share of the stage's CPU time and its median page faults per update. The summary
line compares the later stages' maximum with the first stage's: a heap that does not churn
holds what the first stage reached.
"""

from __future__ import annotations

import itertools
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(Path(__file__).resolve().parent)]

from _report import append_row, machine, run_dirs_args  # noqa: E402

SECTION = "Learner resources by curriculum stage (the default command, 2 Ray actors)"
HEADER = ["run", "stage", "updates", "resident MiB: first / min / max / last",
          "largest fall MiB (at update)", "system CPU %", "page faults per update (median)",
          "machine"]


def stages(run_dir: Path) -> list[dict]:
    """One summary per curriculum stage of the run's training rows that carry ``proc/*``."""
    from learner.rundir import RunDir  # its reader skips a killed run's torn last line

    rows = [r for r in RunDir(run_dir).read_metrics()
            if not r.get("eval_only") and "proc/rss_mb" in r]
    if not rows:
        raise SystemExit(f"{run_dir}/metrics.jsonl: no training row has proc/rss_mb (the "
                         "learner writes it since actors.memory.ProcessCounters)")
    out = []
    for stage, group in itertools.groupby(rows, key=lambda r: int(r.get("curriculum/stage", 0))):
        part = list(group)
        rss = [r["proc/rss_mb"] for r in part]
        falls = [(rss[i - 1] - rss[i], part[i]["update"]) for i in range(1, len(rss))]
        user = sum(r["proc/cpu_user_s"] for r in part)
        sys_ = sum(r["proc/cpu_sys_s"] for r in part)
        out.append({"stage": stage, "updates": len(rss), "first": rss[0], "min": min(rss),
                    "max": max(rss), "last": rss[-1], "fall": max(falls, default=(0.0, None)),
                    "sys_pct": 100.0 * sys_ / max(user + sys_, 1e-9),
                    "faults": statistics.median(r["proc/page_faults"] for r in part)})
    return out


def main(argv: list[str] | None = None) -> int:
    a = run_dirs_args(__doc__, argv)
    where = machine() + (f", {a.note}" if a.note else "")
    for run_dir in a.runs:
        found = stages(run_dir)
        for s in found:
            fall, at = s["fall"]
            row = [run_dir.name, str(s["stage"]), str(s["updates"]),
                   f"{s['first']:.0f} / {s['min']:.0f} / {s['max']:.0f} / {s['last']:.0f}",
                   f"{max(fall, 0.0):.0f}" + (f" ({at})" if fall > 0 else ""),
                   f"{s['sys_pct']:.1f}", f"{s['faults']:.0f}", where]
            print(" | ".join(row))
            if not a.no_append:
                append_row(SECTION, HEADER, row, "python benchmarks/run_resources.py RUN_DIR")
        later = [s["max"] for s in found[1:]]
        if later:
            print(f"{run_dir.name}: first stage's max {found[0]['max']:.0f} MiB, later stages' "
                  f"max {max(later):.0f} MiB ({max(later) - found[0]['max']:+.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
