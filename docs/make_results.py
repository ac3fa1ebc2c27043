"""Write docs/results.md, the current release's results page, from the evaluation JSON it keeps.

    python docs/make_results.py            # rewrite docs/results.md
    python docs/make_results.py --check    # exit 1 when docs/results.md is not what it would write

The tables are ``docs/make_figures.py``'s, the bar is ``evaluation.select``'s and the pooled
numbers are ``evaluation.suite.aggregate``'s, so the page says what those tools would.
Earlier releases are in CHANGELOG.md.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(ROOT), str(HERE)]

# isort: off
from make_figures import eval_table, suite_table  # noqa: E402  (docs/make_figures.py)
from evaluation.select import BAR, misses, speed  # noqa: E402
# isort: on

RELEASE = 11
POLICY = "policies/default.pt"
CONFIG = "configs/default11_run_config.toml"
SELECT_SUITE = "configs/experiments/select_crowds.toml"
EVAL = "docs/eval"
FILES = {
    "suite": f"{EVAL}/suite_d5patientb17.json",          # the test split, the release
    "orca": f"{EVAL}/suite_orca.json",                    # the same episodes, ORCA
    "orca_circles": f"{EVAL}/circles_orca15.json",        # ORCA's circles with per-robot times
    "compare": f"{EVAL}/compare_circles_d5patientb17.json",
    "jitter": f"{EVAL}/default11_square_jitter.json",
    "holdout": f"{EVAL}/holdout777_default11.json",       # fresh seeds, the release
    "holdout_orca": f"{EVAL}/holdout777_orca.json",
    "sweep": f"{EVAL}/sweep_default11.json",
    "select": f"{EVAL}/select_patientb17.json",
    "metrics": "docs/run_metrics/default11_metrics.jsonl.gz",
}
FIGURES = (("validation", "figures/generalist11_validation_curves.png"),
           ("learning", "figures/generalist11_learning_curves.png"),
           ("circle sweep", "figures/generalist11_circle_sweep.png"))
CIRCLES = ("circle6", "circle10", "circle16", "circle20")
PAGE = HERE / "results.md"


def load(key: str) -> Any:
    path = ROOT / FILES[key]
    if path.suffix == ".gz":
        return [json.loads(line) for line in gzip.decompress(path.read_bytes()).splitlines()
                if line]
    return json.loads(path.read_text())


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def rates(r: dict[str, Any]) -> str:
    return f"{100 * r['success_rate']:.1f} / {100 * r['collision_rate']:.1f}"


def lowest(result: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The non-stress scene with the lowest success (the first such in suite order)."""
    core = [(k, r) for k, r in result["scenes"].items() if r["group"] != "stress"]
    return min(core, key=lambda kr: kr[1]["success_rate"])


def bar_line(result: dict[str, Any]) -> str:
    miss = misses(result)
    bar = (f">= {100 * BAR['success']:.0f} % success and <= {100 * BAR['collision']:.0f} % "
           f"collisions outside the stress group, >= {100 * BAR['stress_success']:.0f} % "
           "success in it")
    return (f"every scene meets the bar ({bar})" if not miss
            else f"misses of the bar ({bar}): {'; '.join(miss)}")


def camera_line(cfg: dict[str, Any]) -> str:
    cam = cfg["env"]["camera"]
    views = int(cam.get("views", 1))
    if views == 1:
        return f"one {cam['hfov_deg']:g}-degree depth camera at {cam['width']}x{cam['height']}"
    each = cam["hfov_deg"] / views
    return (f"a rig of {views} depth cameras of {each:g} degrees each ({cam['hfov_deg']:g} in "
            f"all, {views} x {cam['width'] // views}x{cam['height']})")


def select_lines(sel: dict[str, Any]) -> tuple[str, str]:
    """(a sentence on the pick, the select command with run directories as placeholders)."""
    runs: dict[str, str] = {}
    for c in sel["candidates"]:
        run = Path(c["path"]).parts[-3]
        runs.setdefault(run, f"RUN_{chr(ord('A') + len(runs))}")
    pick = next(c for c in sel["candidates"] if c["path"] == sel["pick"])
    met = [c for c in sel["candidates"] if not c["misses"]]
    text = (f"Picked by `evaluation.select --rule bar --speed-max {sel['speed_max']:g}` on the "
            f"validation split of `{SELECT_SUITE}`, among {len(sel['candidates'])} checkpoints "
            f"(the last three of each of {len(runs)} draws of the last stage): {len(met)} met "
            f"the bar, and the pick, update {pick['update']}, has "
            f"{pct(pick['overall']['success_rate'])} success and "
            f"{pct(pick['overall']['collision_rate'])} collisions there, circles "
            f"{pick['speed_s']:.2f} s (`{FILES['select']}`).")
    by_run: dict[str, list[str]] = {}
    for c in sel["candidates"]:
        p = Path(c["path"])
        by_run.setdefault(runs[p.parts[-3]], []).append(p.name)
    names = " ".join(f"{run}/checkpoints/{n}" for run, ns in by_run.items() for n in sorted(ns))
    cmd = (f"python -m evaluation.select --candidates {names} \\\n"
           f"  --suite {SELECT_SUITE} --episodes 0 --rule bar --speed-max "
           f"{sel['speed_max']:g} --jobs 2 --json {FILES['select']} --export {POLICY}")
    return text, cmd


def render() -> str:
    suite, orca, cmp_, jitter = load("suite"), load("orca"), load("compare"), load("jitter")
    holdout, holdout_orca, sweep, sel = (load("holdout"), load("holdout_orca"), load("sweep"),
                                         load("select"))
    metrics = load("metrics")
    cfg = tomllib.loads((ROOT / CONFIG).read_text())
    sha = hashlib.sha256((ROOT / POLICY).read_bytes()).hexdigest()
    eps = suite["scenes"]["square"]["episodes"]
    low, low_r = lowest(suite)
    h_low, h_low_r = lowest(holdout)
    pooled = cmp_["rows"]["pool circles"]["extra_time"]
    last = metrics[-1]
    val = [r for r in metrics if "eval/score" in r]
    best = max(val, key=lambda r: r["eval/score"])
    late = min(r["eval/score"] for r in val if r["agent_steps"] >= 2 * last["agent_steps"] / 3)
    sweep_low = min(sweep["scenes"].items(), key=lambda kr: kr[1]["success_rate"])
    select_text, select_cmd = select_lines(sel)
    jitter_row = eval_table(ROOT / EVAL)
    lines = [
        f"# Results: release {RELEASE}",
        "",
        "<!-- Written by `python docs/make_results.py` from the JSON files it names; edit the "
        "script, not this page. -->",
        "",
        f"`{POLICY}` is release {RELEASE} (update {suite['checkpoint_update']} of its run; "
        f"SHA-256 `{sha}`): the default preset's {cfg['ppo']['encoder'].replace('_', '-')} "
        "network on "
        f"{camera_line(cfg)}, trained with the curriculum of `{cfg['env']['scenario']}` "
        f"to {cfg['run']['total_steps']:,} agent-steps. Its resolved config is `{CONFIG}`; "
        "earlier releases and what changed in each are in `CHANGELOG.md`, the other kept "
        "policies in `policies/README.md`.",
        "",
        "## The test split, against ORCA",
        "",
        f"The `{suite['suite']}` suite's {suite['split']} split (seed {suite['seed']}), {eps} "
        "episodes per scene, deterministic actions, sensor noise on; ORCA is privileged (the "
        "exact positions and velocities of every robot, wall and obstacle) and runs the same "
        "episodes. Each cell: success / collision / mean extra seconds over the straight line "
        f"(of the robots that arrived). `{FILES['suite']}`, `{FILES['orca']}`:",
        "",
        suite_table({f"release {RELEASE}": suite, "ORCA": orca}),
        "",
        f"- Overall {rates(suite['overall'])} (success / collisions, %); {bar_line(suite)}. "
        f"The lowest non-stress scene is {low} ({rates(low_r)}).",
        f"- Circles ({', '.join(CIRCLES)}; the mean of the scenes' extra times, as "
        f"`evaluation.select` times a candidate): {speed(suite, list(CIRCLES)):.3f} s against "
        f"ORCA's {speed(orca, list(CIRCLES)):.3f}. Pooled over the circles' robot-episodes and "
        f"paired by episode: {pooled['a']:.2f} s against {pooled['b']:.2f}, difference "
        f"{pooled['diff']:+.2f} s [{pooled['ci95'][0]:+.2f}, {pooled['ci95'][1]:+.2f}] "
        f"(`{FILES['compare']}`, from ORCA's per-robot times in `{FILES['orca_circles']}`).",
        "",
        "## The jittered square",
        "",
        f"The paper's square, {jitter['episodes']} episodes ({jitter['robot_episodes']} "
        f"robot-episodes) with start, heading and goal noise (`{FILES['jitter']}`):",
        "",
        jitter_row,
        "",
        "## Fresh seeds",
        "",
        f"The `{holdout['suite']}` suite on seed {holdout['seed']}, neither the validation nor "
        f"the test seeds (no choice was made on them), "
        f"{holdout['scenes']['square']['episodes']} episodes per scene (`{FILES['holdout']}`, "
        f"ORCA `{FILES['holdout_orca']}`): overall {rates(holdout['overall'])}, stress "
        f"{pct(holdout['groups']['stress']['success_rate'])} success; {bar_line(holdout)}; "
        f"the lowest non-stress scene is {h_low} ({rates(h_low_r)}); circles "
        f"{speed(holdout, list(CIRCLES)):.2f} s against ORCA's "
        f"{speed(holdout_orca, list(CIRCLES)):.2f} on the same episodes.",
        "",
        "## The circle sweep",
        "",
        f"4-20 robots on a circle, {sweep['scenes']['circle4']['episodes']} episodes per count "
        f"(`{FILES['sweep']}`): the lowest success is {pct(sweep_low[1]['success_rate'])} at "
        f"{sweep_low[0]}, {pct(sweep['overall']['collision_rate'])} collisions overall.",
        "",
        f"![circle sweep]({FIGURES[2][1]})",
        "",
        "## The run",
        "",
        f"`{FILES['metrics']}` (every update from 1): {last['update']:,} updates, "
        f"{last['agent_steps']:,} agent-steps, {last['wall_s']:,.0f} s = "
        f"{last['wall_s'] / 3600:.2f} h of training on 2 CPU cores by the last row's clock; "
        f"{last['bad_batches']} bad batches, {last['stale_batches']} stale, "
        f"{last['actor_restarts']} actor restarts. Validation during training (4 episodes "
        f"per scene): best {best['eval/score']:.3f} at update {best['update']}, the minimum "
        f"over the last third {late:.3f}.",
        "",
        f"![{FIGURES[0][0]}]({FIGURES[0][1]})",
        f"![{FIGURES[1][0]}]({FIGURES[1][1]})",
        "",
        select_text,
        "",
        "## Commands",
        "",
        "`RUN_DIR` is a new run directory; `RUN_A` and `RUN_B` are two copies of it at 7M "
        "agent-steps, each resumed to the end: two draws of the last stage. The training "
        "commands step `run.total_steps` as the release's run did (the learning rate anneals "
        "over it).",
        "",
        "```bash",
        f"python -m learner.main --config {CONFIG} --run-dir RUN_DIR --total-steps 6500000",
        "python -m learner.main --run-dir RUN_DIR --resume --total-steps 7000000",
        "cp -r RUN_DIR RUN_A && cp -r RUN_DIR RUN_B",
        *(f"python -m learner.main --run-dir {run} --resume --total-steps "
          f"{cfg['run']['total_steps']}" for run in ("RUN_A", "RUN_B")),
        select_cmd,
        f"python -m learner.export {POLICY} --onnx default.onnx   # the robot's copy",
        f"python -m evaluation --policy {POLICY} --suite standard --envs 8 --episodes {eps} "
        f"--jobs 2 --json {FILES['suite']}",
        f"python -m evaluation --policy orca --suite standard --json {FILES['orca']}",
        f"python -m evaluation --policy orca --suite standard --scenes {','.join(CIRCLES)} "
        f"--envs 8 --episodes {eps} --jobs 2 --json {FILES['orca_circles']}",
        f"python -m evaluation.compare {FILES['suite']} {FILES['orca_circles']} "
        f"--pool circles={','.join(CIRCLES)} --json {FILES['compare']}",
        f"python -m evaluation --policy {POLICY} --scenario square --jitter --episodes "
        f"{jitter['episodes']} --envs 8 --json {FILES['jitter']}",
        f"python -m evaluation --policy {POLICY} --suite standard --seed {holdout['seed']} "
        f"--envs 8 --episodes {eps} --jobs 2 --json {FILES['holdout']}",
        f"python -m evaluation --policy orca --suite standard --seed {holdout['seed']} "
        f"--envs 8 --episodes {eps} --jobs 2 --json {FILES['holdout_orca']}",
        f"python -m evaluation --policy {POLICY} --suite circle_sweep --envs 8 --episodes "
        f"{sweep['scenes']['circle4']['episodes']} --jobs 2 --json {FILES['sweep']}",
        f'python docs/make_figures.py --run "release {RELEASE}={FILES["metrics"]}" '
        f'--sweep "release {RELEASE}={FILES["sweep"]}" --prefix generalist{RELEASE}_ '
        "--out docs/figures",
        "python docs/make_results.py",
        "```",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 when the page differs from what it would write")
    p.add_argument("--out", type=Path, default=PAGE)
    a = p.parse_args(argv)
    page = render()
    if a.check:
        same = a.out.is_file() and a.out.read_text() == page
        if not same:
            print(f"{a.out} is stale: run python docs/make_results.py", file=sys.stderr)
        return 0 if same else 1
    a.out.write_text(page)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
