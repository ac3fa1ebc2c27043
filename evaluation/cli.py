"""``python -m evaluation``: run a checkpoint or a baseline on a scenario, or on every scene of
a suite, and score it.

Every robot-episode ends in exactly one of three outcomes, so the three rates sum to 1:
**success** (it came within the goal radius of its goal), **collision** (it touched another
robot, a wall or an obstacle) or **timeout** (it was still driving after ``--max-steps``
steps). Evaluation runs with ``collision_ends="agent"``: a collision removes only the robots
that touched. The report's other numbers (extra time over the straight line, mean speed,
separation, bootstrap intervals, per robot and per episode) are described in
:mod:`evaluation.core`.

``--suite`` scores every scene of a named suite instead (``evaluation/suites/*.toml``; the
format and the aggregates are in :mod:`evaluation.suite`): one row per scene, one per group,
one overall.

A checkpoint brings its own settings: the camera and reward (its goal radius decides success)
come from the config saved in it, and the policy's ``learn_std`` / ``init_log_std`` from its
PPO section, so a policy runs with the camera it was trained with. ``--scenario`` defaults to
the scenario it was trained on; ``--jitter`` (envsim's evaluation noise, +-0.3 m and +-0.2 rad)
is on by default for ``square`` and ``circle`` whatever the training used. Episode ``i`` is
seeded from ``(--seed, i)``, so a baseline or a deterministic policy scores the same whatever
``--envs`` is.

Examples::

    python -m evaluation --policy runs/exp1/checkpoints/latest.pt --episodes 100
    python -m evaluation --policy runs/exp1 --scenario circle --n-robots 8 --envs 4
    python -m evaluation --policy orca --scenario square --json orca.json
    python -m evaluation --policy straight --no-jitter --episodes 5 --plot-dir plots/
    python -m evaluation --policy orca --scenario bottleneck --episodes 20
    python -m evaluation --policy policies/default.pt --suite standard --json std.json
    python -m evaluation --policy runs/exp1 --suite validation --split validation
    python -m evaluation --policy square_v1.onnx --sensor 640x480@57 --scenario square
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import envsim
from evaluation.baselines import CONTROLLERS
from evaluation.closed_loop import load_onnx_policy
from evaluation.core import EvaluationError, print_report
from evaluation.evaluate import evaluate
from evaluation.suite import print_suite, run_suite
from learner import checkpoint as ckpt
from learner import config as C

PROG = "python -m evaluation"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Score a checkpoint or a baseline controller on a scenario, or on every "
                    "scene of a named suite (--suite): success, collision and timeout rates "
                    "per robot-episode (collision_ends='agent'), extra time over the straight "
                    "line, mean speed, robot separation.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:" + __doc__.split("Examples::", 1)[1])
    p.add_argument("--policy", required=True,
                   help=f"a checkpoint file, a run directory, an exported .onnx policy (run "
                        f"through the robot runtime), or a baseline: {' | '.join(CONTROLLERS)}")
    p.add_argument("--sensor", default=None, metavar="WxH@HFOV",
                   help="with an .onnx policy: render sensor-like frames of this size and "
                        "horizontal FOV (degrees, square pixels), e.g. 640x480@57, for the "
                        "runtime to crop or pad and resample (default: the policy's camera)")
    p.add_argument("--scenario", default=None,
                   help="square | circle | random, a scene family (swap | bottleneck | "
                        "corridor | crossing | long_wall | dead_end | cul_de_sac), a mix "
                        "(generalist, generalist_hard) or a TOML scene or mix "
                        "(default: the checkpoint's training scenario, square for baselines)")
    p.add_argument("--suite", default=None, metavar="NAME_OR_TOML",
                   help="evaluate every scene of a suite instead: a built-in one (standard | "
                        "validation | hard | circle_sweep | square | tiny, in "
                        "evaluation/suites/) or a suite TOML file")
    p.add_argument("--split", choices=("validation", "test"), default=None,
                   help="--suite: run the suite's validation_seed or test_seed (default test)")
    p.add_argument("--scenes", default=None, metavar="LABEL,LABEL",
                   help="--suite: evaluate only these scenes (comma-separated labels)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes to run (default 100; with --suite, each scene's own)")
    p.add_argument("--jitter", action=argparse.BooleanOptionalAction, default=None,
                   help="start/goal noise for square and circle (default on: +-0.3 m, +-0.2 rad)")
    p.add_argument("--n-robots", type=int, default=None, help="robots for circle and random")
    p.add_argument("--max-steps", type=int, default=None,
                   help="steps before a robot times out (default 1000, the paper's; with "
                        "--suite, each scene's own)")
    p.add_argument("--seed", type=int, default=None,
                   help="seeds the episodes and action noise (default 0; with --suite, the "
                        "suite's test_seed or, with --split validation, its validation_seed)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--deterministic", dest="deterministic", action="store_true", default=True,
                   help="learned policy: act with the Gaussian's means (default)")
    g.add_argument("--stochastic", dest="deterministic", action="store_false",
                   help="learned policy: sample actions from its Gaussian")
    p.add_argument("--envs", type=int, default=1,
                   help="envs stepped together; one batched forward pass over all their robots")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="write the report as JSON (with --suite: every scene's report, the "
                        "groups' and the overall aggregate)")
    p.add_argument("--plot-dir", metavar="DIR", default=None,
                   help="write trajectories.png (4 episodes) and episode_000.gif there (with "
                        "--suite, in DIR/<scene label>/)")
    p.add_argument("--goal-input", choices=C.GOAL_INPUTS, default=None,
                   help="what the policy's goal observation points at: its goal, or the next "
                        "waypoint of the shortest path round the static walls and obstacles "
                        "(a global planner); default: what the checkpoint trained with")
    p.add_argument("--jobs", type=int, default=None,
                   help="with --suite: scenes scored at once, one process (and core) each; "
                        "the same report as one job's")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    return p


def check_cli(args: argparse.Namespace) -> None:
    """Options that only make sense with or without ``--suite``."""
    if args.suite is not None:
        for flag, v in (("--scenario", args.scenario), ("--n-robots", args.n_robots),
                        ("--jitter / --no-jitter", args.jitter)):
            if v is not None:
                raise EvaluationError(f"{flag} does not apply with --suite (the suite file "
                                      "sets each scene); give one of --suite or --scenario")
        if args.split is not None and args.seed is not None:
            raise EvaluationError(f"--split {args.split} and --seed {args.seed} both pick the "
                                  "episode seeds; give one")
    elif args.split is not None:
        raise EvaluationError(f"--split {args.split} needs --suite (a suite names its "
                              "validation and test seeds)")
    elif args.scenes is not None:
        raise EvaluationError(f"--scenes {args.scenes} needs --suite (it picks a suite's "
                              "scenes by label)")
    if args.jobs is not None and args.jobs > 1 and args.sensor is not None:
        raise EvaluationError(f"--sensor {args.sensor} with --jobs {args.jobs}: the runtime's "
                              "sensor is set up in this process only; drop --jobs (or "
                              "--sensor)")
    if args.suite is not None:
        return
    if args.jobs is not None:
        raise EvaluationError(f"--jobs {args.jobs} needs --suite (it scores scenes in "
                              "parallel); for one scene use --envs")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; 0 on success, 2 on an invalid option (with the reason on stderr)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from actors.memory import tune_allocator

    tune_allocator()
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    err = Console(stderr=True)
    bar = None
    if not args.quiet and err.is_terminal:
        bar = Progress("[bold]evaluate[/]", BarColumn(), MofNCompleteColumn(),
                       TimeElapsedColumn(), console=err)
    task = bar.add_task("episodes", total=args.episodes or 100) if bar is not None else None

    def progress(d: int, n: int) -> None:
        bar.update(task, completed=d, total=n)

    suite_run = args.suite is not None
    try:
        check_cli(args)
        if str(args.policy).endswith(".onnx") and not args.deterministic:
            raise EvaluationError("--stochastic does not apply to an .onnx policy: the robot "
                                  "runtime acts with the Gaussian's mean")
        if args.sensor is not None:
            if not str(args.policy).endswith(".onnx"):
                raise EvaluationError(f"--sensor {args.sensor} needs an exported .onnx "
                                      f"--policy (the robot runtime); got {args.policy!r}")
            args.policy = load_onnx_policy(args.policy, sensor=args.sensor)
        if bar is not None:
            bar.start()
        if suite_run:
            report = run_suite(
                args.policy, args.suite, split=args.split or "test", seed=args.seed,
                episodes=args.episodes, max_steps=args.max_steps, envs=args.envs,
                deterministic=args.deterministic, plot_dir=args.plot_dir,
                scenes=args.scenes.split(",") if args.scenes else None,
                progress=progress if bar is not None else None, goal_input=args.goal_input,
                jobs=1 if args.jobs is None else args.jobs)
        else:
            report = evaluate(
                args.policy, args.scenario, 100 if args.episodes is None else args.episodes,
                n_robots=args.n_robots, jitter=args.jitter,
                max_steps=1000 if args.max_steps is None else args.max_steps,
                seed=0 if args.seed is None else args.seed, deterministic=args.deterministic,
                envs=args.envs, plot_dir=args.plot_dir,
                progress=progress if bar is not None else None, goal_input=args.goal_input)
    except (EvaluationError, envsim.ScenarioError, ckpt.CheckpointError, C.ConfigError) as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.stop()
    if not args.quiet:
        if suite_run:
            print_suite(report)
        else:
            print_report(report)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
        if not args.quiet:
            print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
