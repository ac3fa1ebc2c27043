"""Deprecated: moved to :mod:`evaluation` (``python -m evaluation``); this alias goes in the
next release. Importing it warns and gives the public names of the old module."""

import sys
import warnings

from evaluation.cli import build_parser, main
from evaluation.core import (
    BUILTIN_SCENARIOS,
    CI_RESAMPLES,
    CONTRACT_KEYS,
    GIF_MAX_FRAMES,
    OUTCOMES,
    EvaluationError,
    Policy,
    ci,
    episode_ci95,
    episode_counts,
    episode_seed,
    load_policy,
    print_report,
    resolve_scenario,
)
from evaluation.evaluate import evaluate, resolve_policy

MOVED = ("learner.evaluate moved to evaluation (python -m evaluation); this alias goes in the "
         "next release")

__all__ = ["BUILTIN_SCENARIOS", "CI_RESAMPLES", "CONTRACT_KEYS", "GIF_MAX_FRAMES", "OUTCOMES",
           "EvaluationError", "Policy", "build_parser", "ci", "episode_ci95", "episode_counts",
           "episode_seed", "evaluate", "load_policy", "main", "print_report", "resolve_policy",
           "resolve_scenario"]

if __name__ == "__main__":
    print(MOVED, file=sys.stderr)
    raise SystemExit(main(sys.argv[1:]))
warnings.warn(MOVED, DeprecationWarning, stacklevel=2)
