"""Deprecated: moved to :mod:`evaluation.compare` (``python -m evaluation.compare``); this alias
goes in the next release. Importing it warns and gives the public names of the old module."""

import sys
import warnings

from evaluation.compare import (
    RATES,
    compare,
    load,
    main,
    paired,
    print_compare,
    rate_difference,
    sign_test_p,
    significant,
    time_difference,
)

MOVED = "learner.compare moved to evaluation.compare; this alias goes in the next release"

__all__ = ["RATES", "compare", "load", "main", "paired", "print_compare", "rate_difference",
           "sign_test_p", "significant", "time_difference"]

if __name__ == "__main__":
    print(MOVED, file=sys.stderr)
    raise SystemExit(main(sys.argv[1:]))
warnings.warn(MOVED, DeprecationWarning, stacklevel=2)
