"""``python -m evaluation``: the evaluation command line of :mod:`evaluation.cli`."""

from evaluation.cli import main

raise SystemExit(main())
