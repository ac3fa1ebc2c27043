"""Baseline controllers that need no learning: what the field used before depth-based RL.

- :class:`StraightController` turns toward the goal and drives at full speed. It has no
  avoidance at all, so its collision rate shows how much avoidance a scene demands.
- :class:`OrcaController` (in :mod:`evaluation.orca`) is privileged: it sees every neighbour's
  exact position and velocity and the exact obstacle geometry (which a depth camera never
  gives) and picks velocities with Optimal Reciprocal Collision Avoidance (van den Berg, Guy,
  Lin, Manocha, "Reciprocal n-Body Collision Avoidance", ISRR 2011): RVO2 itself through
  ``pyrvo`` when installed, else the project's numpy port, with the arena walls and the
  obstacles as static constraints and waypoints round the obstacles. The holonomic ORCA
  velocity is tracked by the unicycle with a heading controller, which is why the radius is
  inflated a little.
- ``orca_fov`` (:class:`OrcaFovController`): the same ORCA told only about the robots inside
  each robot's camera view at that step (60°, 4.5 m): a reference for what a single forward
  camera's instantaneous view leaves a reciprocal rule to work with.

Both take a :class:`envsim.SwarmEnv` and return actions of shape (n, 2).
"""

from __future__ import annotations

import numpy as np

from envsim import SwarmEnv
from evaluation.orca import V_MAX, W_MAX, OrcaController, OrcaFovController, preferred, track

__all__ = ["CONTROLLERS", "V_MAX", "W_MAX", "OrcaController", "OrcaFovController",
           "StraightController"]


class StraightController:
    """Face the goal and drive straight at it, ignoring everyone."""

    name = "straight"

    def reset(self, env: SwarmEnv) -> None:
        pass

    def act(self, env: SwarmEnv) -> np.ndarray:
        return track(env, preferred(env))


CONTROLLERS = {"straight": StraightController, "orca": OrcaController,
               "orca_fov": OrcaFovController}
