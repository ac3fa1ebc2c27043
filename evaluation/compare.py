"""``python -m evaluation.compare A.json B.json``: is policy A better than B on a suite?

Reads two ``--json`` reports of ``python -m evaluation --suite`` and prints, per scene,
group and overall, both success and collision rates and their difference A - B with a 95 %
interval by bootstrap over episodes. Where both runs used the same episode seeds (the same
suite split and episode count; the default), episode ``i`` of a scene is the same scene, starts
and goals for both policies, so the bootstrap resamples episode indices jointly (a *paired*
bootstrap: common random numbers cancel the scene-to-scene variance and the interval is
narrower than the two reports' own intervals suggest). Otherwise the two are resampled
independently, and the table says so.

Where episodes are paired, an exact sign test over them (which policy had more robots
succeed, or collide, in the same episode) is printed beside the interval: near 0 or 100 % a
handful of discordant episodes gives a percentile interval that excludes 0 too easily, and
the test does not. A row is marked ``*`` when the interval excludes 0 and the sign test has
p < 0.05. Both are per row, not corrected for the 15-20 rows a suite has: expect about one
row in twenty to be marked by chance. Scenes in only one file are left out (and listed); the
overall row is then ``overall (common scenes)``.

    python -m evaluation.compare docs/eval/suite_d5patientb17.json docs/eval/suite_orca.json
    python -m evaluation.compare new.json old.json --json diff.json
    python -m evaluation.compare new.json orca.json --pool circles=circle6,circle10,circle16

Where both reports keep each robot's extra time (``per_episode[i]["extra_time_s"]``, in every
report from release 10's on), a second table gives the difference of mean extra time over the
straight line, each policy's mean over its own successful robot-episodes (the reports'
number), with a bootstrap interval over episodes, paired as above; ``--pool`` adds rows that
pool scenes, as a group row does.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.core import CI_RESAMPLES, episode_counts

RATES = ("success", "collision")


def paired(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    """Whether two reports' episodes are the same episodes: the same seeds, scenes and robot
    counts, in order (the same suite file, split and episode count give this)."""
    return len(a) == len(b) and all(
        x.get("seed") is not None and x.get("seed") == y.get("seed")
        and x.get("n_robots") == y.get("n_robots") and x.get("scene") == y.get("scene")
        for x, y in zip(a, b, strict=True))


def sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact sign test: the probability, with no difference, of a split of the
    ``wins + losses`` discordant pairs at least as uneven as this one (ties are dropped)."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _pooled_ratio(a: list[list[dict[str, Any]]], b: list[list[dict[str, Any]]],
                  values: Any, resamples: int, seed: int) -> tuple | None:
    """The stratified bootstrap under both differences: ``values(episodes) -> (num, den)``,
    one pair of arrays per episode; each side's point is sum(num) / sum(den) over the scenes,
    and each scene's episodes are resampled on their own, jointly for A and B where
    :func:`paired`. Returns ``(ra, rb, diffs, paired_kind, [(num_a, num_b) per paired
    scene])``, or None where one side has no denominator at all."""
    rng = np.random.default_rng(seed)
    tot = {s: [np.zeros(resamples), np.zeros(resamples)] for s in "ab"}
    point = {s: [0.0, 0.0] for s in "ab"}
    pairs = [paired(x, y) for x, y in zip(a, b, strict=True)]
    matched = []
    for ea, eb, pair in zip(a, b, pairs, strict=True):
        if not ea or not eb:
            continue
        (ka, na), (kb, nb) = values(ea), values(eb)
        ia = rng.integers(0, na.size, (resamples, na.size))
        ib = ia if pair else rng.integers(0, nb.size, (resamples, nb.size))
        for side, k, n, i in (("a", ka, na, ia), ("b", kb, nb, ib)):
            tot[side][0] += k[i].sum(1)
            tot[side][1] += n[i].sum(1)
            point[side][0] += k.sum()
            point[side][1] += n.sum()
        if pair:
            matched.append((ka, kb))
    if not point["a"][1] or not point["b"][1]:
        return None
    ra, rb = (point[side][0] / point[side][1] for side in "ab")
    with np.errstate(divide="ignore", invalid="ignore"):  # a resample with no denominator: nan
        diffs = tot["a"][0] / tot["a"][1] - tot["b"][0] / tot["b"][1]
    kind: bool | str = all(pairs) or ("partly" if any(pairs) else False)
    return ra, rb, diffs, kind, matched


def rate_difference(a: list[list[dict[str, Any]]], b: list[list[dict[str, Any]]],
                    outcome: str = "success", resamples: int = CI_RESAMPLES,
                    seed: int = 0) -> dict[str, Any]:
    """Difference of pooled rates A - B over the scenes (strata) ``a`` and ``b`` (lists of
    report ``per_episode`` lists, scene for scene), with a 95 % percentile bootstrap interval.

    Each scene is resampled on its own (stratified): jointly for A and B where its episodes
    are :func:`paired`, independently where not. Returns ``{"a", "b", "diff", "ci95": [lo,
    hi], "paired": True | False | "partly", "sign_test": {"a_more", "b_more", "p"} | None}``;
    the sign test (over paired episodes only: which policy had more robots with the
    outcome) is exact, so it stays honest where the bootstrap is not: near 0 or 100 %, where
    a handful of discordant episodes gives a percentile interval that excludes 0 too easily."""
    if len(a) != len(b) or not a:
        raise ValueError("rate_difference needs the same, non-empty list of scenes for A and B")
    pooled = _pooled_ratio(a, b, lambda eps: episode_counts(eps, outcome), resamples, seed)
    if pooled is None:
        raise ValueError("rate_difference: no robot-episodes on one side")
    ra, rb, diffs, kind, matched = pooled
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    more = [sum(int((x > y).sum()) for x, y in matched),
            sum(int((y > x).sum()) for x, y in matched)]
    sign = {"a_more": more[0], "b_more": more[1], "p": sign_test_p(*more)} if kind \
        else None
    return {"a": float(ra), "b": float(rb), "diff": float(ra - rb),
            "ci95": [float(lo), float(hi)], "paired": kind, "sign_test": sign}


def _extra_times(eps: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: the sum of its successful robots' extra times, and their count."""
    t = [[x for x in e["extra_time_s"] if x is not None] for e in eps]
    return np.array([sum(x) for x in t], float), np.array([len(x) for x in t], float)


def time_difference(a: list[list[dict[str, Any]]], b: list[list[dict[str, Any]]],
                    resamples: int = CI_RESAMPLES, seed: int = 0) -> dict[str, Any] | None:
    """Difference A - B of the mean extra time over the straight line (s) over the scenes
    ``a`` and ``b`` (lists of ``per_episode`` lists), each side's mean over its own successful
    robot-episodes, as the reports' ``extra_time_s``, with a 95 % percentile bootstrap
    interval: episodes resampled per scene, jointly for A and B where :func:`paired`. ``None``
    where an episode has no per-robot ``extra_time_s`` (reports written before it was kept)
    or one side has no success. Returns ``{"a", "b", "diff", "ci95", "paired"}``."""
    if len(a) != len(b) or not a:
        raise ValueError("time_difference needs the same, non-empty list of scenes for A and B")
    if any("extra_time_s" not in e for side in (a, b) for eps in side for e in eps):
        return None
    pooled = _pooled_ratio(a, b, _extra_times, resamples, seed)
    if pooled is None:
        return None
    ta, tb, diffs, kind, _ = pooled
    lo, hi = np.nanpercentile(diffs, [2.5, 97.5])
    return {"a": float(ta), "b": float(tb), "diff": float(ta - tb),
            "ci95": [float(lo), float(hi)], "paired": kind}


def significant(x: dict[str, Any], alpha: float = 0.05) -> bool:
    """A row's difference is marked when its interval excludes 0 and, where episodes are
    paired, the exact sign test agrees (p < ``alpha``)."""
    lo, hi = x["ci95"]
    if not (lo > 0 or hi < 0):
        return False
    return x["sign_test"] is None or x["sign_test"]["p"] < alpha


def compare(a: dict[str, Any], b: dict[str, Any], names: tuple[str, str] = ("A", "B"),
            pools: dict[str, list[str]] | None = None) -> dict[str, Any]:
    """Rows for the scenes both suite results have, their groups (A's grouping), the
    ``pools`` (name -> scene labels, pooled like a group) and overall; each row has the
    success and collision differences and, where the reports keep per-robot extra times,
    ``extra_time`` (:func:`time_difference`, else None). ``only_a`` / ``only_b`` list the
    scenes left out, and then the overall row is named ``overall (common scenes)``."""
    scenes = [s for s in a["scenes"] if s in b["scenes"]]
    only = {side: [s for s in r["scenes"] if s not in other["scenes"]]
            for side, r, other in (("a", a, b), ("b", b, a))}
    if not scenes:
        raise ValueError(f"{names[0]} and {names[1]} have no scene label in common "
                         f"({names[0]}: {', '.join(a['scenes'])}; {names[1]}: "
                         f"{', '.join(b['scenes'])})")
    for name, r in zip(names, (a, b), strict=True):
        for s in scenes:
            if not r["scenes"][s].get("per_episode"):
                raise ValueError(f"{name}: scene {s!r} has no per_episode list; compare "
                                 "needs the full --json of python -m evaluation --suite")
    groups: dict[str, list[str]] = {}
    for s in scenes:
        groups.setdefault(a["scenes"][s].get("group", "core"), []).append(s)
    regrouped = [s for s in scenes if b["scenes"][s].get("group", "core")
                 != a["scenes"][s].get("group", "core")]
    overall = "overall" if not only["a"] and not only["b"] else "overall (common scenes)"
    for name, ss in (pools or {}).items():
        missing = [s for s in ss if s not in scenes]
        if not ss or missing:
            raise ValueError(f"pool {name!r}: scenes {', '.join(missing) or '(none)'} are not "
                             f"in both files; allowed: {', '.join(scenes)}")
    rows: dict[str, dict[str, Any]] = {}
    sets = [(s, [s]) for s in scenes] + [(f"group {g}", ss) for g, ss in groups.items()
                                         if len(groups) > 1] \
        + [(f"pool {n}", ss) for n, ss in (pools or {}).items()] + [(overall, scenes)]
    for name, ss in sets:
        ea = [a["scenes"][s]["per_episode"] for s in ss]
        eb = [b["scenes"][s]["per_episode"] for s in ss]
        rows[name] = {**{o: rate_difference(ea, eb, o) for o in RATES},
                      "extra_time": time_difference(ea, eb)}
    return {"a": a.get("policy"), "b": b.get("policy"), "rows": rows,
            "only_a": only["a"], "only_b": only["b"], "regrouped": regrouped}


def _kind(row: str) -> str:
    """A row's section: scene, group, pool or overall."""
    return row.split(" ")[0] if row.startswith(("group ", "pool ", "overall")) else "scene"


def _table(title: str, columns: tuple[str, ...], rows: Any) -> Any:
    """A rich table of ``(row name, cells)``: a section per kind of row (scene, group, pool,
    overall), the overall row bold."""
    from rich.table import Table

    t = Table(title=title)
    for c in columns:
        t.add_column(c, justify="left" if c == "scene" else "right")
    kind = "scene"
    for name, cells in rows:
        if _kind(name) != kind:
            t.add_section()
        kind = _kind(name)
        t.add_row(name, *cells, style="bold" if kind == "overall" else None)
    return t


def _paired_text(x: dict[str, Any]) -> str:
    return {True: "yes", False: "no"}.get(x["paired"], str(x["paired"]))


def print_compare(result: dict[str, Any], console: Any = None) -> None:
    """The rows as rich tables (rates; extra time where both reports keep it); scenes left out
    and regrouped scenes as notes below them."""
    from learner.display import table_console

    if console is None:
        console = table_console()

    def d(x: dict[str, Any]) -> str:
        lo, hi = x["ci95"]
        return (f"{100 * x['diff']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"
                f"{'*' if significant(x) else ' '}")

    def p(x: dict[str, Any]) -> str:
        return "-" if x["sign_test"] is None else f"{x['sign_test']['p']:.3f}"

    console.print(_table(
        f"A = {result['a']}  vs  B = {result['b']}",
        ("scene", "success A", "success B", "A - B (95 %)", "sign p", "collision A",
         "collision B", "A - B (95 %)", "sign p", "paired"),
        ((name, (f"{100 * s['a']:.1f}", f"{100 * s['b']:.1f}", d(s), p(s),
                 f"{100 * c['a']:.1f}", f"{100 * c['b']:.1f}", d(c), p(c), _paired_text(s)))
         for name, s, c in ((n, r["success"], r["collision"])
                            for n, r in result["rows"].items()))))

    def dt(x: dict[str, Any]) -> str:
        lo, hi = x["ci95"]
        return f"{x['diff']:+.2f} [{lo:+.2f}, {hi:+.2f}]{'*' if lo > 0 or hi < 0 else ' '}"

    timed = [(n, r["extra_time"]) for n, r in result["rows"].items() if r.get("extra_time")]
    if timed:
        console.print(_table(
            "extra time over the straight line (s), over each policy's successes",
            ("scene", "A", "B", "A - B (95 %)", "paired"),
            ((name, (f"{x['a']:.2f}", f"{x['b']:.2f}", dt(x), _paired_text(x)))
             for name, x in timed)))
    console.print("* the 95 % interval excludes 0 and, over paired episodes, the exact sign "
                  "test has p < 0.05 (per row, not corrected for the number of rows; extra "
                  "time: the interval alone)")
    for side, what in (("only_a", "only in A"), ("only_b", "only in B")):
        if result.get(side):
            console.print(f"scenes {what}, left out: {', '.join(result[side])}")
    if result.get("regrouped"):
        console.print(f"scenes in another group in B (A's groups are used): "
                      f"{', '.join(result['regrouped'])}")


def load(path: str) -> dict[str, Any]:
    """A suite result JSON, or ValueError naming the file and what it lacks."""
    try:
        r = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    if not isinstance(r, dict) or not isinstance(r.get("scenes"), dict) or not r["scenes"]:
        raise ValueError(f"{path}: not a suite result (no 'scenes' table); write one with "
                         "python -m evaluation --suite NAME --json FILE")
    for label, rep in r["scenes"].items():
        eps = rep.get("per_episode") if isinstance(rep, dict) else None
        if not isinstance(eps, list) or not all(
                isinstance(e, dict) and isinstance(e.get("outcomes"), list) for e in eps):
            raise ValueError(f"{path}: scene {label!r} has no per_episode list of episodes "
                             "with 'outcomes'; compare needs the full --json of python -m "
                             "evaluation --suite (not a periodic validation's)")
    return r


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.compare",
                                description=__doc__.splitlines()[0])
    p.add_argument("a", help="suite result JSON of policy A (python -m evaluation "
                             "--suite ... --json)")
    p.add_argument("b", help="suite result JSON of policy B")
    p.add_argument("--pool", action="append", default=[], metavar="NAME=LABEL,LABEL",
                   help="an extra row pooling these scenes (repeatable), e.g. "
                        "circles=circle6,circle10,circle16,circle20")
    p.add_argument("--json", help="write the rows as JSON")
    args = p.parse_args(argv)
    try:
        pools = {}
        for x in args.pool:
            name, sep, labels = x.partition("=")
            if not sep or not name or not labels.strip(", "):
                raise ValueError(f"--pool {x!r}: expected NAME=LABEL,LABEL")
            pools[name] = [s.strip() for s in labels.split(",") if s.strip()]
        a, b = (load(x) for x in (args.a, args.b))
        result = compare(a, b, names=(args.a, args.b), pools=pools)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print_compare(result)
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(result, indent=1, allow_nan=False))
        except OSError as e:
            print(f"error: --json {args.json!r}: {e}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
