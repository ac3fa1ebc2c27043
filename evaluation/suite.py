"""Named evaluation suites: a fixed list of scenes, each scored by
:func:`evaluation.evaluate.evaluate`.

A suite is a TOML file; the built-in ones are ``evaluation/suites/<name>.toml`` (``standard``: the
reported benchmark; ``validation``: a small, cheap one for picking checkpoints during
training; ``tiny``: two scenes for smoke tests)::

    name = "standard"
    validation_seed = 1000     # seeds used during training to pick checkpoints
    test_seed = 2000           # seeds of the reported results; must differ
    episodes = 50              # default per scene
    max_steps = 1000           # default per scene

    [[scene]]
    label = "square"           # unique in the suite; default: the generator's name
    group = "core"             # optional, default "core"; e.g. "stress" scenes get their own row
    generator = "square"       # then its parameters, as an envsim mix [[scene]] entry:
    arena_side_m = 10.0        # a value, or a range [lo, hi] drawn every episode
    # episodes = 50            # optional per-scene overrides
    # max_steps = 1000

    [[scene]]
    label = "warehouse"
    file = "scenes/warehouse.toml"   # a fixed TOML scene, relative to the suite file
                                     # (or inline robots / obstacles / random as in a scene file)

``extends = "standard"`` (a built-in suite or a path, relative to this file) starts from that
suite: its top-level fields are the defaults of this file's, a ``[[scene]]`` whose ``label``
names one of its scenes changes only the fields it gives, and a new label is a scene appended
after them (``name`` defaults to this file's stem, not the base's)::

    name = "select_doors100"
    extends = "standard"
    episodes = 20              # every scene of standard at 20 episodes...
    [[scene]]
    label = "bottleneck"       # ...but this one at 100
    episodes = 100

Each scene is parsed with ``envsim.mix.entry_from_dict``; a generator scene is evaluated as a
one-entry :class:`envsim.SceneMix` (its parameters drawn from each episode's seed), a fixed
scene as its :class:`envsim.ScenarioSpec`. Every scene of a split runs the same episode seeds
(episode ``i`` of every scene from ``(seed, i)``), ``validation_seed`` or ``test_seed``.

The result has one report per scene (exactly :func:`~evaluation.evaluate.evaluate`'s, plus its
``label`` and ``group``), one aggregate per group and an ``overall`` aggregate over every
scene. Aggregates weight by robot-episodes: the rates are the pooled counts over the pooled
robot-episodes, ``extra_time_s`` the mean over all successful robot-episodes, ``mean_speed``
the mean over all robot-steps; ``scene_mean_success_rate`` is the unweighted mean over scenes;
``ci95`` (where the scene reports keep ``per_episode``) resamples episodes within each scene.
"""

from __future__ import annotations

import hashlib
import json
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import envsim
from envsim.mix import entry_from_dict
from evaluation.core import CONTRACT_KEYS, OUTCOMES, EvaluationError, Policy, ci, episode_ci95
from evaluation.evaluate import evaluate, resolve_policy

SUITES_DIR = Path(__file__).parent / "suites"
SPLITS = ("validation", "test")
DEFAULT_GROUP = "core"
_TOP_KEYS = {"name", "description", "version", "validation_seed", "test_seed", "episodes",
             "max_steps", "scene"}
_SUITE_SCENE_KEYS = ("group", "episodes", "max_steps")  # the rest is an envsim mix entry

__all__ = ["SPLITS", "Suite", "SuiteScene", "aggregate", "builtin_suites", "fingerprint",
           "load_suite",
           "print_suite", "run_suite"]


@dataclass(frozen=True)
class SuiteScene:
    """One scene of a suite: what to draw from, and how many episodes of how many steps."""

    label: str
    group: str
    source: envsim.ScenarioSpec | envsim.SceneMix
    episodes: int
    max_steps: int
    generator: str | None = None  # the family, None for a fixed scene
    params: Mapping[str, Any] | None = None

    def describe(self) -> dict[str, Any]:
        return {"label": self.label, "group": self.group, "generator": self.generator,
                "params": {k: list(v) if isinstance(v, tuple) else v
                           for k, v in (self.params or {}).items()}}


@dataclass(frozen=True)
class Suite:
    name: str
    validation_seed: int
    test_seed: int
    scenes: tuple[SuiteScene, ...]
    path: str | None = None
    description: str = ""
    version: int = 1
    raw: Mapping[str, Any] | None = field(default=None, compare=False, repr=False)

    def seed(self, split: str) -> int:
        if split not in SPLITS:
            raise EvaluationError(f"split {split!r} is invalid; allowed: {' | '.join(SPLITS)}")
        return self.validation_seed if split == "validation" else self.test_seed

    @property
    def groups(self) -> list[str]:
        return list(dict.fromkeys(s.group for s in self.scenes))

    def check_labels(self, labels: list[str], what: str = "") -> None:
        """Raise :class:`~evaluation.core.EvaluationError` naming the labels the suite lacks
        and its scenes; ``what`` prefixes the message (e.g. the flag that named them)."""
        known = [s.label for s in self.scenes]
        unknown = [x for x in labels if x not in known]
        if unknown:
            raise EvaluationError(f"{what}suite {self.name!r} has no scene(s) {unknown}; its "
                                  f"scenes: {', '.join(known)}")


# --------------------------------------------------------------------------- loading


def builtin_suites() -> list[str]:
    """Names of the suites shipped in ``evaluation/suites``."""
    return sorted(p.stem for p in SUITES_DIR.glob("*.toml"))


def load_suite(name_or_path: str | Path | Suite) -> Suite:
    """A built-in suite by name (``standard``, ``validation``, ``tiny``) or a suite TOML file.

    Raises :class:`~evaluation.core.EvaluationError` naming the file, the scene (index and
    label) and the field of anything invalid, or listing the built-in suites for an unknown
    name.
    """
    if isinstance(name_or_path, Suite):
        return name_or_path
    name = str(name_or_path)
    path = Path(name)
    if name in builtin_suites() and not path.is_file():
        path = SUITES_DIR / f"{name}.toml"
    elif not path.is_file():
        raise EvaluationError(
            f"--suite {name!r} is neither a built-in suite "
            f"({' | '.join(builtin_suites()) or 'none'}) nor an existing TOML file")
    return suite_from_dict(_suite_raw(path), source=str(path), base_dir=path.parent)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise EvaluationError(f"suite file {str(path)!r} cannot be read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise EvaluationError(f"suite file {str(path)!r} is not valid TOML: {e}") from None


def _suite_raw(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A suite file's parsed TOML with ``extends`` resolved (module docstring): the base's
    fields and scenes, this file's on top; a base scene's relative ``file`` made absolute,
    since it is relative to the base."""
    raw = _read_toml(path)
    if "extends" not in raw:
        return raw
    here = path.resolve()
    base_name = raw["extends"]
    if not isinstance(base_name, str) or not base_name:
        raise EvaluationError(f"{path}: extends = {base_name!r}; allowed: a built-in suite "
                              f"({' | '.join(builtin_suites())}) or a suite TOML path")
    base = SUITES_DIR / f"{base_name}.toml" if base_name in builtin_suites() \
        else path.parent / base_name
    if not base.is_file():
        raise EvaluationError(f"{path}: extends = {base_name!r} is neither a built-in suite "
                              f"({' | '.join(builtin_suites())}) nor a file next to it")
    if base.resolve() in (*chain, here):
        raise EvaluationError(f"{path}: extends {base_name!r} in a loop")
    merged = {k: v for k, v in _suite_raw(base, (*chain, here)).items() if k != "name"}
    scenes = []
    for sc in merged.get("scene", []):
        sc = dict(sc) if isinstance(sc, Mapping) else sc
        if isinstance(sc, dict) and isinstance(sc.get("file"), str) \
                and not Path(sc["file"]).is_absolute():
            sc["file"] = str(base.parent / sc["file"])
        scenes.append(sc)
    labels = [sc.get("label", sc.get("generator")) if isinstance(sc, Mapping) else None
              for sc in scenes]
    own = raw.get("scene", [])
    if not isinstance(own, list):
        raise EvaluationError(f"{path}: scene must be an array of tables ([[scene]] entries)")
    for i, sc in enumerate(own):
        label = sc.get("label") if isinstance(sc, Mapping) else None
        if not isinstance(label, str) or not label:
            raise EvaluationError(f"{path}: scene[{i}] needs a label in a suite that extends "
                                  f"another (to change one of {labels} or add a scene)")
        if label in labels:
            scenes[labels.index(label)] = {**scenes[labels.index(label)], **sc}
        else:
            scenes.append(dict(sc))
            labels.append(label)
    merged.update({k: v for k, v in raw.items() if k not in ("extends", "scene")})
    merged.setdefault("name", path.stem)
    merged["scene"] = scenes
    return merged


def suite_from_dict(raw: Mapping[str, Any], source: str = "<dict>",
                    base_dir: Path | None = None) -> Suite:
    """Build a suite from parsed TOML (format in the module docstring)."""
    extra = set(raw) - _TOP_KEYS
    if extra:
        raise EvaluationError(f"{source}: unknown field(s) {sorted(extra)}; allowed: "
                              f"{', '.join(sorted(_TOP_KEYS))}")
    for key in ("validation_seed", "test_seed"):
        if key not in raw:
            raise EvaluationError(f"{source}: {key} is missing; it must be an integer >= 0")
    val = _int(raw["validation_seed"], f"{source}: validation_seed", 0)
    test = _int(raw["test_seed"], f"{source}: test_seed", 0)
    if val == test:
        raise EvaluationError(f"{source}: validation_seed and test_seed are both {val}; they "
                              "must differ, so checkpoints are not picked on the reported "
                              "episodes")
    episodes = _int(raw.get("episodes", 50), f"{source}: episodes", 1)
    max_steps = _int(raw.get("max_steps", 1000), f"{source}: max_steps", 1, 1_000_000)
    scenes = raw.get("scene")
    if not isinstance(scenes, list) or not scenes:
        raise EvaluationError(f"{source}: scene must be a non-empty array of tables "
                              "([[scene]] entries)")
    out: list[SuiteScene] = []
    for i, s in enumerate(scenes):
        where = f"{source}: scene[{i}]"
        if not isinstance(s, Mapping):
            raise EvaluationError(f"{where} must be a table")
        if isinstance(s.get("label"), str):
            where += f" ({s['label']!r})"
        out.append(_scene(s, where, episodes, max_steps, base_dir))
    seen: dict[str, int] = {}
    for i, sc in enumerate(out):
        if sc.label in seen:
            raise EvaluationError(f"{source}: scene[{i}]: label = {sc.label!r} is already the "
                                  f"label of scene[{seen[sc.label]}]; labels must be unique")
        seen[sc.label] = i
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise EvaluationError(f"{source}: name = {name!r} must be a non-empty string")
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        raise EvaluationError(f"{source}: description = {desc!r} must be a string")
    version = _int(raw.get("version", 1), f"{source}: version", 1)
    return Suite(name, val, test, tuple(out), source, desc, version, raw)


def fingerprint(suite: str | Path | Suite) -> str:
    """12 hex digits that change with anything that changes a suite's episodes (its fields,
    seeds, scenes; the files its scenes name, by content), so a cached result is reused only
    for the same suite version."""
    st = load_suite(suite)
    if st.raw is None:
        raise EvaluationError(f"suite {st.name!r} was not read from a file or dict; it has "
                              "no fingerprint")
    h = hashlib.sha256(json.dumps(st.raw, sort_keys=True, default=str).encode())
    base = Path(st.path).parent if st.path else Path.cwd()
    for sc in st.raw.get("scene", []):
        for v in sc.values() if isinstance(sc, Mapping) else ():
            if isinstance(v, str) and v.endswith(".toml") and (base / v).is_file():
                h.update((base / v).read_bytes())  # a scene file's content, not its name
    return h.hexdigest()[:12]


def _scene(s: Mapping[str, Any], where: str, episodes: int, max_steps: int,
           base_dir: Path | None) -> SuiteScene:
    s = dict(s)
    group = s.pop("group", DEFAULT_GROUP)
    if not isinstance(group, str) or not group:
        raise EvaluationError(f"{where}: group = {group!r} must be a non-empty string")
    n_ep = _int(s.pop("episodes", episodes), f"{where}: episodes", 1)
    steps = _int(s.pop("max_steps", max_steps), f"{where}: max_steps", 1, 1_000_000)
    if "weight" in s:
        raise EvaluationError(f"{where}: weight does not apply to a suite scene (each scene is "
                              "scored on its own); remove it")
    label = s.get("label")
    if label is not None and (not isinstance(label, str) or not label):
        raise EvaluationError(f"{where}: label = {label!r} must be a non-empty string")
    try:
        entry = entry_from_dict(s, where, base_dir)
        source: envsim.ScenarioSpec | envsim.SceneMix
        source = entry.spec if entry.spec is not None else envsim.SceneMix(entry.label, (entry,))
    except envsim.ScenarioError as e:
        raise EvaluationError(str(e)) from None
    if entry.spec is not None and label is not None:
        source = replace(entry.spec, name=entry.label)
    return SuiteScene(entry.label, group, source, n_ep, steps, entry.generator,
                      dict(entry.params) if entry.generator is not None else None)


def _int(v: Any, what: str, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}"
        raise EvaluationError(f"{what} = {v!r} is invalid; allowed: {allowed}")
    return int(v)


# --------------------------------------------------------------------------- running


def run_suite(policy: Any, suite: str | Path | Suite, *, split: str = "test",
              seed: int | None = None, episodes: int | None = None,
              max_steps: int | None = None, envs: int = 1, deterministic: bool = True,
              env_config: envsim.EnvConfig | None = None, scenes: list[str] | None = None,
              plot_dir: str | Path | None = None, details: bool = True,
              progress: Callable[[int, int], None] | None = None,
              goal_input: str | None = None, jobs: int = 1) -> dict[str, Any]:
    """Score ``policy`` on every scene of ``suite``; returns the suite report.

    Args:
        policy: anything :func:`~evaluation.evaluate.resolve_policy` takes: ``"straight"`` /
            ``"orca"``, a checkpoint or run directory (loaded once for all scenes), a
            :class:`~evaluation.core.Policy`, a ``PolicyNet`` (its camera and reward from
            ``env_config``) or a controller object.
        suite: a built-in suite name, a suite TOML path or a :class:`Suite`.
        split: ``"validation"`` (the seeds training picks checkpoints on) or ``"test"`` (the
            reported ones); ignored when ``seed`` is given.
        seed: episode seeds (episode ``i`` of every scene from ``(seed, i)``) instead of the
            split's.
        episodes, max_steps: override every scene's (the suite's defaults or the scene's own).
        envs: envs stepped together per scene.
        scenes: evaluate only these labels (in suite order).
        plot_dir: per scene, ``plot_dir/<label>/`` gets evaluate's plots.
        details: keep each scene report's ``per_episode`` / ``per_robot`` lists (a periodic
            validation during training can drop them).
        progress: ``progress(done, total)`` over the episodes of all scenes.
        goal_input: override the policy's goal input (``"goal"`` | ``"waypoint"``).
        jobs: scenes scored at once, each in its own (spawned) process with one torch thread,
            for a ``policy`` given by name or path (the file it resolves to, read by every
            process). The reports are those of ``jobs=1`` at one torch thread: every scene's
            episodes are seeded (more threads may change a float's last bits, and so,
            rarely, an episode).

    Returns:
        ``{"suite", "suite_file", "split", "seed", "policy", ..., "scenes": {label: report},
        "groups": {group: aggregate}, "overall": aggregate, "wall_s"}``; every scene report
        and aggregate has :data:`~evaluation.core.CONTRACT_KEYS`.
    """
    t0 = time.perf_counter()
    st = load_suite(suite)
    if seed is None:
        seed = st.seed(split)
    else:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise EvaluationError(f"--seed {seed!r} is invalid; allowed: an integer")
        split = "custom"
    chosen = list(st.scenes)
    if scenes is not None:
        st.check_labels(scenes)
        chosen = [s for s in st.scenes if s.label in scenes]
    for flag, v in (("--episodes", episodes), ("--max-steps", max_steps)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | np.integer)
                              or v < 1):
            raise EvaluationError(f"{flag} {v!r} is invalid; allowed: an integer >= 1")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise EvaluationError(f"--jobs {jobs!r} is invalid; allowed: an integer >= 1")
    parallel = jobs > 1 and len(chosen) > 1
    if parallel and not isinstance(policy, str | Path):
        raise EvaluationError(f"jobs={jobs} needs the policy by name or path (each process "
                              f"loads it); got a {type(policy).__name__}")
    pol: Policy = resolve_policy(policy)  # a checkpoint is read once, not once per scene
    total = sum(episodes or s.episodes for s in chosen)
    done = 0
    reports: dict[str, dict[str, Any]] = {}
    if parallel:
        # every process reads the file the parent resolved (a run directory's newest
        # checkpoint may change while the suite runs)
        reports = _run_scenes_in_processes(
            pol.name if pol.update is not None else str(policy), st, chosen, jobs, progress,
            total, seed=int(seed), episodes=episodes, max_steps=max_steps, envs=envs,
            deterministic=deterministic, env_config=env_config, plot_dir=plot_dir,
            details=details, goal_input=goal_input)
        stale = {k: r["checkpoint_update"] for k, r in reports.items()
                 if r["checkpoint_update"] != pol.update}
        if stale:
            raise EvaluationError(f"{pol.name!r} changed while the suite ran (update "
                                  f"{pol.update}; scenes scored on {stale}); evaluate a "
                                  "numbered checkpoint")
    else:
        for sc in chosen:
            n = int(episodes or sc.episodes)
            base = done

            def step(d: int, _n: int, base: int = base) -> None:
                if progress is not None:
                    progress(base + d, total)

            r = evaluate(pol, sc.source, n, max_steps=int(max_steps or sc.max_steps),
                         seed=int(seed), deterministic=deterministic, envs=envs,
                         env_config=env_config,
                         plot_dir=Path(plot_dir) / sc.label if plot_dir is not None else None,
                         progress=step, goal_input=goal_input)
            done += n
            if not details:
                for k in ("per_episode", "per_robot", "env"):
                    r.pop(k, None)
            reports[sc.label] = {"label": sc.label, "group": sc.group, **r,
                                 "scene": sc.describe()}
    by_group: dict[str, list[dict[str, Any]]] = {}
    for r in reports.values():
        by_group.setdefault(r["group"], []).append(r)
    first = next(iter(reports.values()))
    return {
        "suite": st.name,
        "suite_file": st.path,
        "split": split,
        "seed": int(seed),
        "policy": pol.name,
        "policy_kind": first["policy_kind"],
        "checkpoint_update": pol.update,
        "settings": {"episodes": episodes, "max_steps": max_steps, "envs": envs,
                     "deterministic": deterministic, "jobs": jobs},
        "scenes": reports,
        "groups": {g: aggregate(rs) for g, rs in by_group.items()},
        "overall": aggregate(list(reports.values())),
        "wall_s": time.perf_counter() - t0,
    }


def _run_scenes_in_processes(policy: str, st: Suite, chosen: list, jobs: int,
                             progress: Callable[[int, int], None] | None, total: int,
                             **kw: Any) -> dict[str, dict[str, Any]]:
    """:func:`run_suite`'s scenes, one task per scene in ``jobs`` spawned processes, the scene
    with the most robots first. A scene that raises cancels the rest and its error comes
    through; a worker that dies is reported with the scenes left unfinished."""
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

    reports: dict[str, dict[str, Any]] = {}
    done = 0
    if progress is not None:
        progress(0, total)
    pool = spawn_pool(min(jobs, len(chosen)))
    order = sorted(chosen, key=lambda sc: -envsim.mix.capacity(sc.source))
    futures = {pool.submit(run_suite, policy, st, scenes=[sc.label], **kw): sc for sc in order}
    try:
        for f in as_completed(futures):
            sc = futures[f]
            reports[sc.label] = f.result()["scenes"][sc.label]
            done += int(kw["episodes"] or sc.episodes)
            if progress is not None:
                progress(done, total)
    except BrokenProcessPool as e:
        pool.shutdown(wait=False, cancel_futures=True)
        left = [c.label for c in chosen if c.label not in reports]
        raise EvaluationError(f"suite {st.name!r}: a worker process died ({e}) with scenes "
                              f"{left} unfinished; rerun them with jobs=1 to see why") from None
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    return {c.label: reports[c.label] for c in chosen}  # suite order


def one_torch_thread() -> None:
    """A worker process's initializer: one torch thread, so N processes use N cores, and the
    allocator settings of :mod:`actors.memory`."""
    import torch

    from actors.memory import tune_allocator

    tune_allocator()
    torch.set_num_threads(1)


def spawn_pool(workers: int):
    """A process pool of ``workers`` spawned processes (no forked GL or Ray state), one torch
    thread each: what :func:`run_suite` and :mod:`evaluation.select` score in."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(workers, initializer=one_torch_thread,
                               mp_context=multiprocessing.get_context("spawn"))


def aggregate(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """Pool scene reports, weighting by robot-episodes (see the module docstring)."""
    if not reports:
        raise ValueError("aggregate() needs at least one report")
    robot_eps = sum(r["robot_episodes"] for r in reports)
    counts = {o: sum(r["counts"][o] for r in reports) for o in OUTCOMES}
    steps = sum(r["agent_steps"] for r in reports)
    ok = counts["success"]
    timed = [(r["extra_time_s"], r["counts"]["success"]) for r in reports
             if r["extra_time_s"] is not None]
    arrivals = [(r["arrival_time_s"], r["counts"]["success"]) for r in reports
                if r["arrival_time_s"] is not None]
    gaps = [r["min_separation_m"] for r in reports if r["min_separation_m"] is not None]
    episodes = sum(r["episodes"] for r in reports)
    out = {
        "scenes": [r.get("label", r["scenario"]) for r in reports],
        "episodes": episodes,
        "robot_episodes": robot_eps,
        **{f"{o}_rate": counts[o] / robot_eps for o in OUTCOMES},
        "counts": counts,
        "all_success_rate": sum(r["all_success_rate"] * r["episodes"] for r in reports)
        / episodes,
        "extra_time_s": sum(v * k for v, k in timed) / ok if ok else None,
        "arrival_time_s": sum(v * k for v, k in arrivals) / ok if ok else None,
        "mean_speed": sum(r["mean_speed"] * r["agent_steps"] for r in reports) / steps
        if steps else 0.0,
        "min_separation_m": min(gaps) if gaps else None,
        "scene_mean_success_rate": float(np.mean([r["success_rate"] for r in reports])),
        "scene_mean_collision_rate": float(np.mean([r["collision_rate"] for r in reports])),
        "agent_steps": steps,
        "wall_s": sum(r["wall_s"] for r in reports),
    }
    if all(r.get("per_episode") for r in reports):  # a stratified bootstrap over scenes
        strata = [r["per_episode"] for r in reports]
        out["ci95"] = {f"{o}_rate": episode_ci95(strata, o) for o in ("success", "collision")}
    assert set(CONTRACT_KEYS) <= set(out)
    return out


# --------------------------------------------------------------------------- table


def print_suite(result: dict[str, Any], console: Any = None) -> None:
    """One row per scene, then one per group (when there are several) and the overall row."""
    from rich.table import Table

    from learner.display import table_console

    if console is None:
        console = table_console()

    def f(v: Any, spec: str = ".3f") -> str:
        return "-" if v is None else format(v, spec)

    t = Table(title=f"{result['policy']} on suite {result['suite']} ({result['split']} split, "
                    f"seed {result['seed']})")
    for c, j in (("scene", "left"), ("group", "left"), ("robots", "right"),
                 ("episodes", "right"), ("robot-eps", "right"), ("success", "right"),
                 ("success 95 %", "right"), ("collision", "right"), ("timeout", "right"),
                 ("extra s", "right"), ("speed", "right"), ("min sep m", "right"),
                 ("wall s", "right")):
        t.add_column(c, justify=j)

    def row(name: str, group: str, robots: str, r: dict[str, Any], **kw: Any) -> None:
        t.add_row(name, group, robots, str(r["episodes"]), str(r["robot_episodes"]),
                  f(r["success_rate"]), ci(r, "success_rate"), f(r["collision_rate"]),
                  f(r["timeout_rate"]),
                  f(r["extra_time_s"], ".2f"), f(r["mean_speed"], ".2f"),
                  f(r["min_separation_m"], ".2f"), f(r["wall_s"], ".1f"), **kw)

    for label, r in result["scenes"].items():
        lo, hi = r.get("n_robots_range") or (r["n_robots"], r["n_robots"])
        row(label, r["group"], f"{lo}-{hi}" if lo != hi else str(hi), r)
    t.add_section()
    if len(result["groups"]) > 1:
        for g, r in result["groups"].items():
            row(f"group {g}", g, "", r, style="italic")
        t.add_section()
    row("overall", "", "", result["overall"], style="bold")
    console.print(t)
