"""learner: the central PPO learner and the ``python -m learner.main`` command line.

- :mod:`learner.config`: frozen config dataclasses, presets (``paper``, ``default``), TOML
  layering and the resolved ``config.toml``;
- :mod:`learner.ppo`: PPO math as pure functions (GAE, Monte-Carlo returns, losses,
  diagnostics);
- :mod:`learner.samples`: decoded batches -> the flat arrays of one update;
- :mod:`learner.learner`: the plain ``Learner`` (no Ray inside);
- :mod:`learner.collect`, :mod:`learner.trainer`, :mod:`learner.main`: the thin Ray (or serial)
  orchestration around it;
- :mod:`learner.rundir`, :mod:`learner.checkpoint`, :mod:`learner.episodes`,
  :mod:`learner.plots`, :mod:`learner.display`: the run directory and what goes into it.

Evaluation (scoring a policy, the suites, the baselines, checkpoint selection) is the
package :mod:`evaluation`; ``learner.evaluate``, ``learner.select`` and ``learner.compare``
are deprecated aliases of it for one release.

Importing ``learner`` imports nothing heavy; the submodules import torch, Ray and envsim.
"""
