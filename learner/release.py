"""``python -m learner.release RUN_DIR``: the run's release, made by a fixed procedure.

The default training command ends here (``--no-release`` skips it), and it can be run on any
run directory, finished or stopped. In the run directory it writes:

- ``policy.pt`` (the slim checkpoint, :func:`learner.export.export`) and ``policy.onnx`` (its
  runtime contract in the model's metadata, :func:`learner.export.export_onnx`);
- ``report.md`` and ``report.json``: the test split's table beside privileged ORCA's, the
  pick and why, the training's agent-steps and wall-clock, and the figures
  ``release_training.png`` and ``release_validation.png``.

The procedure:

1. **candidates**: ``best.pt`` (the periodic validation's best) and the other best validated
   snapshots the run kept (``run.keep_best``, ``best_<update>.pt``), the last ``--last``
   numbered checkpoints and ``latest.pt`` (one file per update), and the weight average (SWA)
   of the numbered checkpoints kept from the run's last curriculum stage, when there are two
   or more;
2. **pick** on the suite's *validation* split (:func:`evaluation.select.select`, ``--rule bar``
   with a speed target): the candidates that meet the bar on every scene and whose mean extra
   time over the suite's circles is within ORCA's on the same seeds plus :data:`SPEED_MARGIN_S`
   rank first, the safest of them by the success rule; then the other bar-meeting ones, the
   faster first; then the success rule;
3. **score** the pick once on the *test* split, the split no choice looked at.

ORCA's results are computed once per suite version (:func:`evaluation.suite.fingerprint`):
shipped ones under ``evaluation/reference/``, others cached in ``$DEPTHSWARM_CACHE`` (default
``~/.cache/depthswarm``) the first time a release needs them.

    python -m learner.release runs/20261221-170554
    python -m learner.release runs/smoke --suite tiny --select-episodes 2 --jobs 1
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch

from learner import checkpoint as ckpt
from learner.rundir import atomic_write_text

FORMAT, FORMAT_VERSION = "depthswarm.release", 1
SPEED_MARGIN_S = 1.0  # the bar's speed line: within ORCA's mean extra time + 1 s
SHIPPED = Path(__file__).resolve().parent.parent / "evaluation" / "reference"
FILES = ("policy.pt", "policy.onnx", "report.md", "report.json",
         "release_training.png", "release_validation.png")
SWA_NAME = "swa_last_stage.pt"


class ReleaseError(ValueError):
    """A run directory that cannot be released, with what is missing."""


# --------------------------------------------------------------------------- candidates


def swa_checkpoint(run_dir: str | Path, out: str | Path) -> dict[str, Any] | None:
    """Average the weights of the numbered checkpoints kept from the newest one's curriculum
    stage into ``out`` (a checkpoint of the newest, its network replaced by the mean);
    ``{"path", "updates", "stage"}``, or None when that stage has fewer than two."""
    files = ckpt.numbered(Path(run_dir) / "checkpoints")
    states = []
    for p in files:
        try:
            states.append((p, ckpt.load_checkpoint(p)))
        except ckpt.CheckpointError as e:
            print(f"[release] skipping a damaged checkpoint for SWA: {e}", file=sys.stderr)
    if not states:
        return None

    def stage(s: dict[str, Any]) -> int:
        return int(s["trainer"].get("stage", 0))

    last = stage(states[-1][1])
    group = [(p, s) for p, s in states if stage(s) == last]
    if len(group) < 2:
        return None
    nets = [ckpt.net_state(s, p) for p, s in group]
    mean = {}
    for k, v in nets[-1].items():
        if v.is_floating_point():
            mean[k] = torch.stack([n[k].float() for n in nets]).mean(0).to(v.dtype)
        else:
            mean[k] = v.clone()  # integer buffers: the newest's
    state = dict(group[-1][1])
    state["learner"] = {**state["learner"], "net": mean}
    updates = [int(s["update"]) for _, s in group]
    state["trainer"] = {**state["trainer"], "swa": {"updates": updates, "stage": last}}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt.atomic_save(state, out)
    return {"path": str(out), "updates": updates, "stage": last}


# --------------------------------------------------------------------------- references


def cache_dir() -> Path:
    return Path(os.environ.get("DEPTHSWARM_CACHE") or Path.home() / ".cache" / "depthswarm")


def reference_name(suite: str, split: str, episodes: int | None, fp: str) -> str:
    return f"orca_{suite}_{split}_{episodes or 'suite'}_{fp}.json"


def orca_reference(suite: str, split: str, episodes: int | None, jobs: int, envs: int,
                   progress: Any = None) -> tuple[dict[str, Any], str]:
    """ORCA's suite result on ``split``: the shipped or cached one for this suite version, or
    computed now and cached; ``(result, where)``."""
    from evaluation.suite import fingerprint, load_suite, run_suite

    st = load_suite(suite)
    name = reference_name(st.name, split, episodes, fingerprint(st))
    for d in (SHIPPED, cache_dir() / "reference"):
        if (d / name).is_file():
            return json.loads((d / name).read_text()), str(d / name)
    res = run_suite("orca", suite, split=split, episodes=episodes, envs=envs, details=False,
                    jobs=jobs, progress=progress)
    out = cache_dir() / "reference" / name
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(res, indent=1, allow_nan=False))
    return res, f"{out} (computed now)"


# --------------------------------------------------------------------------- the run


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / "metrics.jsonl"
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue  # a line being written
    return rows


def training_summary(run_dir: Path) -> dict[str, Any]:
    """Agent-steps, updates, wall-clock and stages of the run, from its newest checkpoint."""
    from learner import config as C

    state, path, _ = ckpt.load_latest(run_dir / "checkpoints")
    cfg = C.load(run_dir / "config.toml")
    rows = [r for r in read_metrics(run_dir) if not r.get("eval_only")]
    steps = int(state["learner"].get("agent_steps", 0))
    stages = []
    for r in rows:
        s = r.get("curriculum/stage")
        if s is not None and (not stages or stages[-1]["stage"] != int(s)):
            stages.append({"stage": int(s), "from_agent_steps": int(r["agent_steps"])})
    return {"agent_steps": steps, "updates": int(state["update"]),
            "wall_s": float(state["trainer"].get("wall_s", 0.0)),
            "total_steps": cfg.run.total_steps, "finished": steps >= cfg.run.total_steps,
            "preset": cfg.preset, "seed": cfg.run.seed, "scenario": cfg.env.scenario,
            "checkpoint": str(path), "stages": stages,
            "release_suite": cfg.run.release_suite, "release_episodes": cfg.run.release_episodes}


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def git_commit() -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _slim(res: dict[str, Any]) -> dict[str, Any]:
    keep = ("group", "n_robots", "episodes", "robot_episodes", "success_rate",
            "collision_rate", "timeout_rate", "extra_time_s", "ci95", "min_separation_m")
    return {**{k: v for k, v in res.items() if k != "scenes"},
            "scenes": {k: {x: s.get(x) for x in keep} for k, s in res["scenes"].items()}}


# --------------------------------------------------------------------------- release


class LineProgress:
    """``progress(done, total)`` as a line at every tenth, for logs where a bar cannot draw."""

    def __init__(self, desc: str, total: int):
        self.desc, self.total, self.t0, self.said = desc, max(total, 1), time.monotonic(), -1

    def __call__(self, done: int, _n: int) -> None:
        tenth = 10 * done // self.total
        if tenth > self.said:
            self.said = tenth
            print(f"[release] {self.desc}: {done}/{self.total} "
                  f"({time.monotonic() - self.t0:.0f} s)", file=sys.stderr, flush=True)


def release(run_dir: str | Path, *, suite: str | None = None, select_episodes: int | None = -1,
            test_episodes: int | None = None, last: int = 1, jobs: int = 2, envs: int = 8,
            swa: bool = True, quiet: bool = False) -> dict[str, Any]:
    """Make the release of ``run_dir`` (module docstring); returns ``report.json``'s content.
    ``suite`` and ``select_episodes`` (-1) default to the run's ``run.release_suite`` and
    ``run.release_episodes``; None episodes = the suite's."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from evaluation import select as S
    from evaluation.suite import load_suite, run_suite
    from learner.export import export, export_onnx

    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    if not (run_dir / "config.toml").is_file() or not (run_dir / "checkpoints").is_dir():
        raise ReleaseError(f"{str(run_dir)!r} is not a run directory (it needs config.toml "
                           "and checkpoints/, as python -m learner.main writes them)")
    warning = S.still_running(run_dir)
    if warning:
        print(f"[release] warning: {warning}", file=sys.stderr)
    train = training_summary(run_dir)
    if suite is None:
        suite = train["release_suite"]
    if select_episodes == -1:
        select_episodes = train["release_episodes"] or None
    st = load_suite(suite)
    circles = [x.label for x in st.scenes if x.generator == "circle"]
    labels = circles or [x.label for x in st.scenes]  # a suite without circles: all scenes
    paths = [str(p) for p in S.candidates(run_dir, last)]
    kinds = {p: Path(p).name for p in paths}
    swa_info = swa_checkpoint(run_dir, run_dir / "checkpoints" / SWA_NAME) if swa else None
    if swa_info is not None:
        paths.append(swa_info["path"])
        kinds[swa_info["path"]] = (f"SWA of updates {swa_info['updates'][0]}-"
                                   f"{swa_info['updates'][-1]} ({len(swa_info['updates'])} "
                                   "checkpoints)")
    n_val = sum(select_episodes or s.episodes for s in st.scenes)
    n_test = sum(test_episodes or s.episodes for s in st.scenes)
    with Progress(TextColumn("[release] {task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), disable=quiet, transient=False) as bar:
        def track(desc: str, total: int):
            if not bar.console.is_terminal:  # a log file: a line per tenth, not a bar
                return None if quiet else LineProgress(desc, total)
            task = bar.add_task(desc, total=total)
            return lambda d, _n: bar.update(task, completed=d)

        orca_val, orca_val_at = orca_reference(
            suite, "validation", select_episodes, jobs, envs,
            track("ORCA reference, validation split (episodes)", n_val))
        orca_speed = S.speed(orca_val, labels)
        speed_max = None if orca_speed is None else round(orca_speed + SPEED_MARGIN_S, 6)
        picked = S.select(paths, suite, select_episodes, envs, jobs=jobs, rule="bar",
                          speed_labels=labels, speed_max=speed_max,
                          progress=track("candidates on the validation split", len(paths)))
        pick = picked["pick"]
        export(pick, run_dir / "policy.pt")
        onnx = export_onnx(run_dir / "policy.pt", run_dir / "policy.onnx")
        test = run_suite(str(run_dir / "policy.pt"), suite, split="test",
                         episodes=test_episodes, envs=envs, details=False, jobs=jobs,
                         progress=track("the pick on the test split (episodes)", n_test))
        orca_test, orca_test_at = orca_reference(
            suite, "test", test_episodes, jobs, envs,
            track("ORCA reference, test split (episodes)", n_test))
    for r in picked["candidates"]:
        r["kind"] = kinds.get(r["path"], Path(r["path"]).name)
    out = {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "run_dir": str(run_dir), "commit": git_commit(),
        "made_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "training": train,
        "pick": {"path": pick, "kind": kinds.get(pick, Path(pick).name),
                 "update": picked["candidates"][0]["update"]},
        "rule": picked["rule"], "speed_scenes": labels, "speed_max": speed_max,
        "orca_validation_speed_s": orca_speed, "swa": swa_info,
        "select": picked,
        "test": _slim(test), "test_misses": S.misses(_slim(test)),
        "orca_test": _slim(orca_test),
        "references": {"validation": orca_val_at, "test": orca_test_at},
        "files": {},
        "release_wall_s": None,
    }
    for name in ("policy.pt", "policy.onnx"):
        out["files"][name] = {"sha256": sha256(run_dir / name)}
    out["files"]["policy.onnx"]["max_abs_diff"] = onnx["max_abs_diff"]
    figures(run_dir, read_metrics(run_dir))
    out["release_wall_s"] = time.perf_counter() - t0
    atomic_write_text(run_dir / "report.json", json.dumps(out, indent=1, allow_nan=False))
    atomic_write_text(run_dir / "report.md", report_md(out))
    return out


def figures(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    from learner.plots import plot_curves, plot_validation

    plot_curves(rows, run_dir, name="release_training.png")
    plot_validation(rows, run_dir / "release_validation.png")


# --------------------------------------------------------------------------- report


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def report_md(r: dict[str, Any]) -> str:
    """``report.md``: the test table against ORCA first, then the pick, the run, the files."""
    test, orca, tr = r["test"], r["orca_test"], r["training"]
    eps = test["settings"]["episodes"] or "the suite's"
    lines = [f"# Release of `{r['run_dir']}`", "",
             f"Suite `{test['suite']}`, test split (seed {test['seed']}, {eps} episodes per "
             "scene, deterministic), the release beside privileged ORCA (the map and every "
             "robot's state) on the same episodes.", "",
             "| scene | group | robots | success | collisions | timeouts | extra time s "
             "| ORCA success | ORCA collisions | ORCA extra time s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for label, s in test["scenes"].items():
        o = orca["scenes"].get(label, {})
        lines.append(f"| {label} | {s['group']} | {s['n_robots']} | {_pct(s['success_rate'])} "
                     f"| {_pct(s['collision_rate'])} | {_pct(s['timeout_rate'])} "
                     f"| {_s(s['extra_time_s'])} | {_pct(o.get('success_rate'))} "
                     f"| {_pct(o.get('collision_rate'))} | {_s(o.get('extra_time_s'))} |")
    t, o = test["overall"], orca["overall"]
    lines.append(f"| **all** | | | {_pct(t['success_rate'])} | {_pct(t['collision_rate'])} "
                 f"| {_pct(t['timeout_rate'])} | {_s(t['extra_time_s'])} "
                 f"| {_pct(o['success_rate'])} | {_pct(o['collision_rate'])} "
                 f"| {_s(o['extra_time_s'])} |")
    miss = r["test_misses"]
    n_select = r["select"]["episodes"] or "the suite's"
    lines += ["", "The bar (>= 95 % success and <= 3 % collisions on every scene outside "
              "`stress`, >= 85 % success in it): "
              + ("**met on every scene**." if not miss else "**missed**: " + "; ".join(miss)
                 + "."), "",
              "## The pick", "",
              f"`policy.pt` is `{r['pick']['path']}` ({r['pick']['kind']}, update "
              f"{r['pick']['update']}), chosen on the validation split "
              f"({n_select} episodes per scene) by the rule: "
              f"{r['rule']}. Speed scenes: {', '.join(r['speed_scenes'])}; ORCA's mean extra "
              f"time there {_s(r['orca_validation_speed_s'])} s, the target "
              f"{_s(r['speed_max'])} s.", "",
              "| candidate | update | success | collisions | timeouts | bar | speed s |",
              "|---|---|---|---|---|---|---|"]
    for i, c in enumerate(r["select"]["candidates"]):
        ov = c["overall"]
        name = f"**{c['kind']}** (pick)" if i == 0 else c["kind"]
        lines.append(f"| {name} | {c['update']} | {_pct(ov['success_rate'])} "
                     f"| {_pct(ov['collision_rate'])} | {_pct(ov['timeout_rate'])} "
                     f"| {'met' if not c['misses'] else '; '.join(c['misses'])} "
                     f"| {_s(c['speed_s'])} |")
    state = "finished" if tr["finished"] else "stopped before run.total_steps"
    lines += ["", "## The run", "",
              f"- preset `{tr['preset']}`, seed {tr['seed']}, scenario `{tr['scenario']}`; "
              f"{tr['agent_steps']:,} of {tr['total_steps']:,} agent-steps ({state}), "
              f"{tr['updates']} updates;",
              f"- training wall-clock {tr['wall_s'] / 3600:.2f} h; the release "
              f"{r['release_wall_s'] / 60:.1f} min; commit `{r['commit'] or 'unknown'}`;",
              "- stages: " + (", ".join(f"{s['stage']} from {s['from_agent_steps']:,}"
                                       for s in tr["stages"]) or "one") + ".", "",
              "![training curves](release_training.png)", "",
              "![validation curves](release_validation.png)", "",
              "## Files", ""]
    for name, f in r["files"].items():
        lines.append(f"- `{name}`: sha256 `{f['sha256']}`")
    lines += ["", f"ORCA's results: {r['references']['test']} (test), "
              f"{r['references']['validation']} (validation).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learner.release",
                                description=__doc__.splitlines()[0],
                                epilog="The procedure is in the module's docstring and in "
                                       "docs/training.md.")
    p.add_argument("run_dir", help="a run directory (python -m learner.main --run-dir ...)")
    p.add_argument("--suite", default=None,
                   help="the suite whose validation split picks and whose test split scores "
                        "(default: the run's run.release_suite, standard unless set)")
    p.add_argument("--select-episodes", type=int, default=-1,
                   help="episodes per scene on the validation split (default: the run's "
                        "run.release_episodes, 20 unless set; 0 = each scene's own)")
    p.add_argument("--test-episodes", type=int, default=0,
                   help="episodes per scene on the test split (default 0 = each scene's own, "
                        "50 in standard)")
    p.add_argument("--last", type=int, default=1,
                   help="numbered checkpoints from the end of the run (default 1)")
    p.add_argument("--no-swa", action="store_true",
                   help="no weight-average candidate of the last stage")
    p.add_argument("--jobs", type=int, default=2, help="processes that score (default 2)")
    p.add_argument("--envs", type=int, default=8, help="envs stepped together (default 8)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    from evaluation.core import EvaluationError

    try:
        r = release(args.run_dir, suite=args.suite,
                    select_episodes=-1 if args.select_episodes == -1 else
                    args.select_episodes or None,
                    test_episodes=args.test_episodes or None, last=args.last,
                    jobs=args.jobs, envs=args.envs, swa=not args.no_swa, quiet=args.quiet)
    except (ReleaseError, EvaluationError, ckpt.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    miss = r["test_misses"]
    print(f"[release] {args.run_dir}/policy.pt = {r['pick']['kind']} (update "
          f"{r['pick']['update']}); test split: "
          + ("the bar met on every scene" if not miss else f"misses {'; '.join(miss)}")
          + f"; report {args.run_dir}/report.md", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
