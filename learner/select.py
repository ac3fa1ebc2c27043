"""Deprecated: moved to :mod:`evaluation.select` (``python -m evaluation.select``); this alias
goes in the next release. Importing it warns and gives the public names of the old module."""

import sys
import warnings

from evaluation.select import (
    BAR,
    RULE,
    RULES,
    SPEED_MAX_RULE,
    STRESS,
    bar_key,
    candidates,
    main,
    misses,
    print_select,
    rank_key,
    select,
    speed,
    speed_scenes,
    still_running,
)

MOVED = "learner.select moved to evaluation.select; this alias goes in the next release"

__all__ = ["BAR", "RULE", "RULES", "SPEED_MAX_RULE", "STRESS", "bar_key", "candidates", "main",
           "misses", "print_select", "rank_key", "select", "speed", "speed_scenes",
           "still_running"]

if __name__ == "__main__":
    print(MOVED, file=sys.stderr)
    raise SystemExit(main(sys.argv[1:]))
warnings.warn(MOVED, DeprecationWarning, stacklevel=2)
