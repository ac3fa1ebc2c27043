"""evaluation: score policies and baselines in simulation, ``python -m evaluation``.

- :mod:`evaluation.core`: what every evaluation shares: loading a checkpoint as a
  :class:`~evaluation.core.Policy`, the evaluation env, scenarios, the episode loop, the report
  and its bootstrap intervals;
- :mod:`evaluation.plots`: trajectories and GIFs of evaluated episodes;
- :mod:`evaluation.closed_loop`: an exported ``.onnx`` policy driven through the robot runtime;
- :mod:`evaluation.orca`, :mod:`evaluation.baselines`: the straight, ORCA and ``orca_fov``
  controllers;
- :mod:`evaluation.evaluate`: :func:`~evaluation.evaluate.evaluate`, one policy on one
  scenario, and :func:`~evaluation.evaluate.resolve_policy` (a baseline, a checkpoint or an
  exported ``.onnx`` policy);
- :mod:`evaluation.suite`: named suites of scenes (``evaluation/suites/*.toml``) and their
  aggregates;
- :mod:`evaluation.cli` (``python -m evaluation``), :mod:`evaluation.select`
  (``python -m evaluation.select``: pick a checkpoint on validation seeds) and
  :mod:`evaluation.compare` (``python -m evaluation.compare``: two suite results, paired).

A module imports only modules listed before it, so there is no import circle
(``tests/test_import_graph.py``); importing ``evaluation`` imports nothing heavy.
"""
