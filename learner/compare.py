"""``python -m learner.compare A.json B.json``: is policy A better than B on a suite?

Reads two ``--json`` reports of ``python -m learner.evaluate --suite`` and prints, per scene,
group and overall, both success and collision rates and their difference A - B with a 95 %
interval by bootstrap over episodes. Where both runs used the same episode seeds (the same
suite split and episode count; the default), episode ``i`` of a scene is the same scene, starts
and goals for both policies, so the bootstrap resamples episode indices jointly (a *paired*
bootstrap: common random numbers cancel the scene-to-scene variance and the interval is
narrower than the two reports' own intervals suggest). Otherwise the two are resampled
independently, and the table says so.

A difference whose interval excludes 0 is marked ``*``. The intervals are per row, not
corrected for the 15-20 rows a suite has: expect about one row in twenty to be marked by
chance.

    python -m learner.compare docs/eval/suite_ft1943.json docs/eval/suite_default6.json
    python -m learner.compare new.json old.json --json diff.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from learner.evaluate import CI_RESAMPLES

RATES = ("success", "collision")


def _counts(eps: list[dict[str, Any]], outcome: str) -> tuple[np.ndarray, np.ndarray]:
    n = np.array([len(e["outcomes"]) for e in eps], dtype=np.float64)
    k = np.array([sum(o == outcome for o in e["outcomes"]) for e in eps], dtype=np.float64)
    return k, n


def paired(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    """Whether two reports' episodes are the same episodes (same seeds, in order)."""
    return len(a) == len(b) and all(x.get("seed") == y.get("seed") and
                                    x.get("n_robots") == y.get("n_robots")
                                    for x, y in zip(a, b, strict=True))


def rate_difference(a: list[list[dict[str, Any]]], b: list[list[dict[str, Any]]],
                    outcome: str = "success", resamples: int = CI_RESAMPLES,
                    seed: int = 0) -> dict[str, Any]:
    """Difference of pooled rates A - B over the scenes (strata) ``a`` and ``b`` (lists of
    report ``per_episode`` lists, scene for scene), with a 95 % percentile bootstrap interval:
    ``{"a", "b", "diff", "ci95": [lo, hi], "paired"}``. Scenes are resampled separately
    (stratified); within a scene, paired when :func:`paired` holds for every scene."""
    if len(a) != len(b) or not a:
        raise ValueError("rate_difference needs the same, non-empty list of scenes for A and B")
    pair = all(paired(x, y) for x, y in zip(a, b, strict=True))
    rng = np.random.default_rng(seed)
    tot = {s: [np.zeros(resamples), np.zeros(resamples)] for s in "ab"}
    point = {s: [0.0, 0.0] for s in "ab"}
    for ea, eb in zip(a, b, strict=True):
        ka, na = _counts(ea, outcome)
        kb, nb = _counts(eb, outcome)
        ia = rng.integers(0, na.size, (resamples, na.size))
        ib = ia if pair else rng.integers(0, nb.size, (resamples, nb.size))
        for s, k, n, i in (("a", ka, na, ia), ("b", kb, nb, ib)):
            tot[s][0] += k[i].sum(1)
            tot[s][1] += n[i].sum(1)
            point[s][0] += k.sum()
            point[s][1] += n.sum()
    ra, rb = (point[s][0] / point[s][1] for s in "ab")
    diffs = tot["a"][0] / tot["a"][1] - tot["b"][0] / tot["b"][1]
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return {"a": float(ra), "b": float(rb), "diff": float(ra - rb),
            "ci95": [float(lo), float(hi)], "paired": pair}


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Rows for the scenes both suite results have, their groups and overall."""
    scenes = [s for s in a["scenes"] if s in b["scenes"]]
    if not scenes:
        raise ValueError("the two results have no scene label in common")
    missing = [s for s in scenes for r in (a, b) if not r["scenes"][s].get("per_episode")]
    if missing:
        raise ValueError(f"scene(s) {sorted(set(missing))} have no per_episode list; "
                         "compare needs the full --json of python -m learner.evaluate --suite")
    groups: dict[str, list[str]] = {}
    for s in scenes:
        groups.setdefault(a["scenes"][s].get("group", "core"), []).append(s)
    rows: dict[str, dict[str, Any]] = {}
    sets = [(s, [s]) for s in scenes] + [(f"group {g}", ss) for g, ss in groups.items()
                                         if len(groups) > 1] + [("overall", scenes)]
    for name, ss in sets:
        ea = [a["scenes"][s]["per_episode"] for s in ss]
        eb = [b["scenes"][s]["per_episode"] for s in ss]
        rows[name] = {o: rate_difference(ea, eb, o) for o in RATES}
    return {"a": a.get("policy"), "b": b.get("policy"), "rows": rows}


def print_compare(result: dict[str, Any], console: Any = None) -> None:
    from rich.console import Console
    from rich.table import Table

    if console is None:
        console = Console()
        if not console.is_terminal:
            console = Console(width=max(console.width, 132))
    t = Table(title=f"A = {result['a']}  vs  B = {result['b']}")
    for c in ("scene", "success A", "success B", "A - B (95 %)", "collision A", "collision B",
              "A - B (95 %)", "paired"):
        t.add_column(c, justify="left" if c == "scene" else "right")

    def d(x: dict[str, Any]) -> str:
        lo, hi = x["ci95"]
        mark = "*" if lo > 0 or hi < 0 else " "
        return f"{100 * x['diff']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]{mark}"

    kind = "scene"
    for name, r in result["rows"].items():
        s, c = r["success"], r["collision"]
        now = "group" if name.startswith("group ") else "overall" if name == "overall" \
            else "scene"
        if now != kind:
            t.add_section()
        kind = now
        t.add_row(name, f"{100 * s['a']:.1f}", f"{100 * s['b']:.1f}", d(s),
                  f"{100 * c['a']:.1f}", f"{100 * c['b']:.1f}", d(c),
                  "yes" if s["paired"] else "no",
                  style="bold" if name == "overall" else None)
    console.print(t)


def load(path: str) -> dict[str, Any]:
    """A suite result JSON, or ValueError naming the file and what it lacks."""
    try:
        r = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    if not isinstance(r, dict) or not isinstance(r.get("scenes"), dict):
        raise ValueError(f"{path}: not a suite result (no 'scenes' table); write one with "
                         "python -m learner.evaluate --suite NAME --json FILE")
    return r


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learner.compare",
                                description=__doc__.splitlines()[0])
    p.add_argument("a", help="suite result JSON of policy A (python -m learner.evaluate "
                             "--suite ... --json)")
    p.add_argument("b", help="suite result JSON of policy B")
    p.add_argument("--json", help="write the rows as JSON")
    args = p.parse_args(argv)
    try:
        a, b = (load(x) for x in (args.a, args.b))
        result = compare(a, b)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print_compare(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
