"""``python -m evaluation.select RUN_DIR``: pick the checkpoint to release, on validation seeds.

Training keeps ``checkpoints/best.pt`` by its periodic validation (a few episodes per scene),
and PPO's latest weights are not always its best; both are noisy picks (``docs/results.md``:
a 4-episode validation picked a checkpoint with 20 % collisions on the swap). This scores a
short list of candidates on a suite's **validation split** with more episodes, ranks them by
a fixed rule and names (or exports) the winner, so the test split stays untouched until the
pick is made:

- candidates: ``best.pt``, the last ``--last`` numbered checkpoints and ``latest.pt``, one
  per update (``--candidates`` names files instead);
- rank (``--rule success``, the default): overall success, then the ``core`` group's
  success (the scenes of the acceptance bar), then fewer collisions, then the later update;
- or (``--rule bar``) first the candidates that meet the release bar on every scene of the
  split (:data:`BAR`: >= 95 % success and <= 3 % collisions outside the ``stress`` group,
  >= 85 % success in it), among them the shorter mean extra time over ``--speed-scenes``
  (default: the suite's circle scenes), then the success rule. Several training draws of
  one recipe each meet the bar or not by a few episodes; this picks the fastest of those that
  do, on validation seeds;
- or (``--rule bar --speed-max S``) among the candidates that meet the bar, those whose speed
  is at most ``S`` seconds rank first by the success rule: the safest one fast enough, not the
  fastest. The fastest of several candidates at the bar is also the one nearest its edge
  (two such picks of releases 10-11's
  draws met the bar on validation and missed it on the test split, at the door and on
  circle16); ``S`` is a speed target, e.g. a baseline's
  on the same seeds less a margin. "Safest" is the success rule's overall success, not the
  distance of the weakest scene from the bar.

    python -m evaluation.select runs/default --last 3 --episodes 20
    python -m evaluation.select runs/default --export policies/default.pt --json select.json
    python -m evaluation.select --candidates runs/a/checkpoints/latest.pt runs/b/... --rule bar
    python -m evaluation --policy policies/default.pt --suite standard   # then test it

Each candidate costs one suite evaluation (about 4-5 minutes per candidate for the standard
suite at 20 episodes with ``--envs 8`` and a rig policy, on one core); ``--jobs 2`` scores two
at once on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from evaluation.core import EvaluationError, ci
from evaluation.suite import load_suite, run_suite, spawn_pool
from learner import checkpoint as ckpt

RULE = "overall success, then core-group success, then fewer collisions, then the later update"
#: The release bar of ``--rule bar``, the suite's part of issue 8's acceptance: every scene
#: outside the stress group at >= 95 % success and <= 3 % collisions, the stress group at
#: >= 85 % success (the jittered square's 98 % / 1 % is another evaluation, not a suite scene).
BAR = {"success": 0.95, "collision": 0.03, "stress_success": 0.85}
STRESS = "stress"
RULES = {
    "success": RULE,
    "bar": (f"meets the bar on every scene (>= {100 * BAR['success']:.0f} % success, <= "
            f"{100 * BAR['collision']:.0f} % collisions; stress group >= "
            f"{100 * BAR['stress_success']:.0f} % success), then the shorter mean extra time "
            "over the speed scenes, then the success rule"),
}
SPEED_MAX_RULE = ("meets the bar on every scene and a mean extra time over the speed scenes of "
                  "at most {s:g} s, ranked by the success rule; then the others that meet the "
                  "bar, the shorter mean extra time first; then the success rule")


def candidates(run_dir: str | Path, last: int = 3) -> list[Path]:
    """``best.pt``, the kept ``best_<update>.pt`` (``run.keep_best``), the last ``last``
    numbered checkpoints and ``latest.pt`` of a run, one file per update (the numbered name
    where an update has several), oldest first."""
    d = Path(run_dir) / "checkpoints"
    if not d.is_dir():
        raise EvaluationError(f"{str(run_dir)!r} has no checkpoints/ directory; is it a run "
                              "directory (python -m learner.main --run-dir ...)?")
    if isinstance(last, bool) or not isinstance(last, int) or last < 0:
        raise EvaluationError(f"--last {last!r} is invalid; allowed: an integer >= 0")
    files = ([d / "best.pt"] if (d / "best.pt").is_file() else []) + \
        [p for _, _, p in ckpt.kept_top(d)] + \
        (ckpt.numbered(d)[-last:] if last else []) + \
        ([d / ckpt.LATEST] if (d / ckpt.LATEST).is_file() else [])
    def rank(p: Path) -> int:  # the name an update's file goes by: numbered, best_, latest, best
        return 0 if p.name == "best.pt" else 1 if p.name == ckpt.LATEST else \
            2 if p.name.startswith(ckpt.TOP_PREFIX) else 3

    by_update: dict[int, Path] = {}
    for p in files:
        state = ckpt.load_checkpoint(p)  # CheckpointError names a corrupt file
        u = int(state["update"])
        if u not in by_update or rank(p) > rank(by_update[u]):
            by_update[u] = p
    if not by_update:
        raise EvaluationError(f"{str(d)!r} holds no checkpoint to select from")
    return [by_update[u] for u in sorted(by_update)]


def still_running(run_dir: str | Path) -> str | None:
    """A warning when the run's ``metrics.jsonl`` has updates past its newest checkpoint, as
    while it is still training (its last updates are then not candidates); None otherwise."""
    run_dir = Path(run_dir)
    d, metrics = run_dir / "checkpoints", run_dir / "metrics.jsonl"
    if not metrics.is_file() or not d.is_dir():
        return None
    logged = None
    for line in metrics.read_text().splitlines():
        try:
            logged = int(json.loads(line)["update"])
        except (ValueError, KeyError, TypeError):
            continue  # a line being written, or not a row
    saved = []
    for p in ([d / ckpt.LATEST] if (d / ckpt.LATEST).is_file() else []) + ckpt.numbered(d)[-1:]:
        try:
            saved.append(int(ckpt.load_checkpoint(p)["update"]))
        except ckpt.CheckpointError:
            continue
    if logged is None or not saved or logged <= max(saved):
        return None
    return (f"{run_dir}: metrics.jsonl goes to update {logged} but the newest checkpoint is "
            f"update {max(saved)}; if the run is still training, its last updates are not "
            "candidates (wait for its [done] line)")


def rank_key(result: dict[str, Any]) -> tuple[float, float, float, int]:
    """The selection rule (:data:`RULE`) as a sort key, larger is better."""
    o = result["overall"]
    core = result["groups"].get("core", o)
    return (round(o["success_rate"], 9), round(core["success_rate"], 9),
            -round(o["collision_rate"], 9), int(result["checkpoint_update"] or 0))


def misses(result: dict[str, Any]) -> list[str]:
    """The scenes (and the stress group) of a candidate's row that miss :data:`BAR`, e.g.
    ``["corridor: collisions 0.040 > 0.03"]``; empty when it meets the bar."""
    out = []
    for label, r in result["scenes"].items():
        if r["group"] == STRESS:
            continue
        if r["success_rate"] < BAR["success"]:
            out.append(f"{label}: success {r['success_rate']:.3f} < {BAR['success']}")
        if r["collision_rate"] > BAR["collision"]:
            out.append(f"{label}: collisions {r['collision_rate']:.3f} > {BAR['collision']}")
    stress = result["groups"].get(STRESS)
    if stress is not None and stress["success_rate"] < BAR["stress_success"]:
        out.append(f"{STRESS}: success {stress['success_rate']:.3f} < {BAR['stress_success']}")
    return out


def speed(result: dict[str, Any], labels: list[str]) -> float | None:
    """Unweighted mean over ``labels`` of each scene's extra time (s) of its successful
    robots, as the reports give it; None where a scene has no success to time."""
    times = [result["scenes"][x]["extra_time_s"] for x in labels]
    return None if any(t is None for t in times) else sum(times) / len(times)


def bar_key(result: dict[str, Any], labels: list[str], speed_max: float | None = None) -> tuple:
    """The ``bar`` rule (:data:`RULES`) as a sort key, larger is better: speed ranks only
    the candidates that meet the bar (an untimed one last among them); the others fall back
    to the success rule. With ``speed_max`` (:data:`SPEED_MAX_RULE`), the candidates that meet
    the bar at or under it come first, ranked by the success rule."""
    met = not misses(result)
    t = speed(result, labels) if met else None
    fast = speed_max is not None and t is not None and round(t, 9) <= speed_max
    return (met, fast, *(rank_key(result) if fast else ()),
            t is not None, -round(t, 9) if t is not None else 0.0, *rank_key(result))


def speed_scenes(suite: str | Path, labels: list[str] | None = None) -> list[str]:
    """``labels`` checked against the suite, or by default its circle scenes (any group)."""
    st = load_suite(suite)
    known = ", ".join(s.label for s in st.scenes)
    if labels is None:
        labels = [s.label for s in st.scenes if s.generator == "circle"]
        if not labels:
            raise EvaluationError(f"suite {st.name!r} has no circle scene to time; name "
                                  f"--speed-scenes among its scenes: {known}")
    if not labels:
        raise EvaluationError(f"--speed-scenes names no scene; allowed: labels among {known}")
    st.check_labels(labels, "--speed-scenes: ")
    return list(labels)


def _score(path: str, suite: str, episodes: int | None, envs: int) -> dict[str, Any]:
    """One candidate's row: its suite result on the validation split, every scene's rates."""
    r = run_suite(path, suite, split="validation", episodes=episodes, envs=envs, details=True)
    scenes = {label: {k: s[k] for k in ("group", "success_rate", "collision_rate",
                                        "timeout_rate", "extra_time_s")}
              for label, s in r["scenes"].items()}
    return {"path": path, "update": r["checkpoint_update"], "overall": r["overall"],
            "groups": r["groups"], "scenes": scenes,
            "checkpoint_update": r["checkpoint_update"], "seed": r["seed"]}


def select(paths: list[str | Path], suite: str = "standard", episodes: int | None = 20,
           envs: int = 8, progress: Any = None, jobs: int = 1, rule: str = "success",
           speed_labels: list[str] | None = None,
           speed_max: float | None = None) -> dict[str, Any]:
    """Score every candidate on ``suite``'s validation split; ``{"pick", "rule", "suite",
    "split", "candidates": [{"path", "update", "overall", "groups", "scenes"}, ...]}`` (best
    first by ``rule``, a key of :data:`RULES`; ``bar`` adds each row's ``misses`` and
    ``speed_s`` and the result's ``speed_scenes``; ``speed_max``, seconds, only with
    ``bar``: :data:`SPEED_MAX_RULE`, and the result's ``speed_max``). ``jobs`` > 1 scores
    that many candidates at once, each in its own (spawned) process with one torch thread;
    the scores are the same, the evaluation being deterministic."""
    if not paths:
        raise EvaluationError("select needs at least one candidate checkpoint")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise EvaluationError(f"--jobs {jobs!r} is invalid; allowed: an integer >= 1")
    if rule not in RULES:
        raise EvaluationError(f"--rule {rule!r} is invalid; allowed: {' | '.join(RULES)}")
    if speed_max is not None:
        if rule != "bar":
            raise EvaluationError("--speed-max is a target of --rule bar; add --rule bar")
        if isinstance(speed_max, bool) or not isinstance(speed_max, int | float) \
                or not 0 < speed_max < 1e6:
            raise EvaluationError(f"--speed-max {speed_max!r} is invalid; allowed: seconds, "
                                  "0 < S < 1e6")
    labels = speed_scenes(suite, speed_labels) if rule == "bar" else None
    args = [(str(p), suite, episodes, envs) for p in paths]
    rows = []
    if jobs == 1 or len(paths) == 1:
        for i, a in enumerate(args):
            rows.append(_score(*a))
            if progress is not None:
                progress(i + 1, len(paths))
    else:
        from concurrent.futures import as_completed

        with spawn_pool(min(jobs, len(paths))) as pool:
            for i, f in enumerate(as_completed([pool.submit(_score, *a) for a in args])):
                rows.append(f.result())
                if progress is not None:
                    progress(i + 1, len(paths))
    if labels is None:
        rows.sort(key=rank_key, reverse=True)
    else:
        rows.sort(key=lambda r: bar_key(r, labels, speed_max), reverse=True)
        for r in rows:
            r["misses"], r["speed_s"] = misses(r), speed(r, labels)
    for r in rows:
        r.pop("checkpoint_update")
    text = RULES[rule] if speed_max is None else SPEED_MAX_RULE.format(s=speed_max)
    out = {"pick": rows[0]["path"], "rule": text, "suite": suite, "split": "validation",
           "episodes": episodes, "candidates": rows}
    if labels is not None:
        out["speed_scenes"] = labels
    if speed_max is not None:
        out["speed_max"] = speed_max
    return out


def print_select(result: dict[str, Any]) -> None:
    from rich.table import Table

    from learner.display import table_console

    t = Table(title=f"candidates on suite {result['suite']} (validation split, "
                    f"{result['episodes'] or 'suite default'} episodes per scene)")
    bar = "speed_scenes" in result
    many = len({Path(r["path"]).parent for r in result["candidates"]}) > 1
    for c in ("", "checkpoint", "update", "success", "success 95 %", "core success",
              "collision", "timeout", *(("bar", "speed s") if bar else ())):
        t.add_column(c, justify="left" if c in ("", "checkpoint", "bar") else "right")
    for i, r in enumerate(result["candidates"]):
        o = r["overall"]
        core = r["groups"].get("core", o)
        p = Path(r["path"])
        name = str(Path(*p.parts[-3:])) if many else p.name  # run/checkpoints/file
        extra = ("met" if not r["misses"] else "; ".join(r["misses"]),
                 "-" if r["speed_s"] is None else f"{r['speed_s']:.2f}") if bar else ()
        t.add_row("pick" if i == 0 else "", name, str(r["update"]),
                  f"{o['success_rate']:.3f}", ci(o, "success_rate"),
                  f"{core['success_rate']:.3f}", f"{o['collision_rate']:.3f}",
                  f"{o['timeout_rate']:.3f}", *extra, style="bold" if i == 0 else None)
    console = table_console(160 if bar else 120)
    console.print(t)
    if bar:
        console.print(f"speed scenes: {', '.join(result['speed_scenes'])}"
                      + (f"; speed target <= {result['speed_max']:g} s"
                         if "speed_max" in result else ""))
    console.print(f"rule: {result['rule']}\npick: {result['pick']}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.select",
                                description=__doc__.splitlines()[0])
    p.add_argument("run_dir", nargs="?", help="the run directory to pick from")
    p.add_argument("--candidates", nargs="+", metavar="CKPT",
                   help="checkpoint files to choose among instead of a run's")
    p.add_argument("--last", type=int, default=3,
                   help="numbered checkpoints from the end of the run (default 3)")
    p.add_argument("--suite", default="standard", help="suite name or TOML (default standard)")
    p.add_argument("--episodes", type=int, default=20,
                   help="episodes per scene (default 20; 0 = each scene's own)")
    p.add_argument("--envs", type=int, default=8, help="envs stepped together (default 8)")
    p.add_argument("--jobs", type=int, default=1,
                   help="candidates scored at once, one process each (default 1; 2 on 2 "
                        "cores halves the time)")
    p.add_argument("--rule", choices=list(RULES), default="success",
                   help="success (default): overall, then core success, then fewer "
                        "collisions; bar: those meeting the release bar on every scene "
                        "first, the fastest over --speed-scenes among them")
    p.add_argument("--speed-scenes", metavar="A,B,...",
                   help="scenes whose mean extra time ranks --rule bar (default: the "
                        "suite's circle scenes)")
    p.add_argument("--speed-max", type=float, metavar="S",
                   help="with --rule bar: among those meeting the bar, the ones at or under "
                        "S seconds of extra time over the speed scenes rank first, by the "
                        "success rule (the safest fast enough, not the fastest)")
    p.add_argument("--json", help="write every candidate's scores and the pick")
    p.add_argument("--export", metavar="OUT", help="export the pick (python -m "
                   "learner.export), e.g. policies/default.pt")
    args = p.parse_args(argv)
    if (args.run_dir is None) == (args.candidates is None):
        p.error("give a run directory or --candidates, not both")
    if args.speed_scenes is not None and args.rule != "bar":
        p.error("--speed-scenes ranks only --rule bar; add --rule bar")
    if args.speed_max is not None and args.rule != "bar":
        p.error("--speed-max is a target of --rule bar; add --rule bar")
    try:
        paths = [Path(c) for c in args.candidates] if args.candidates else \
            candidates(args.run_dir, args.last)
        warning = still_running(args.run_dir) if args.run_dir else None
        if warning:
            print(f"warning: {warning}", file=sys.stderr)
        missing = [str(c) for c in paths if not c.is_file()]
        if missing:
            raise EvaluationError(f"--candidates: no such file(s): {', '.join(missing)}")
        labels = [x.strip() for x in args.speed_scenes.split(",") if x.strip()] \
            if args.speed_scenes is not None else None
        t0 = time.monotonic()

        def progress(done: int, total: int) -> None:  # minutes per candidate: say where it is
            print(f"[select] {done}/{total} candidates scored ({time.monotonic() - t0:.0f} s)",
                  file=sys.stderr, flush=True)

        result = select(paths, args.suite, args.episodes or None, args.envs, jobs=args.jobs,
                        rule=args.rule, speed_labels=labels, speed_max=args.speed_max,
                        progress=progress)
    except (EvaluationError, ckpt.CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print_select(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1, allow_nan=False))
    if args.export:
        from learner.export import export

        print(f"wrote {export(result['pick'], args.export)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
