"""actors: rollout collection. A RolloutWorker runs K envsim envs with a CPU copy of the policy
and produces msgpack-encoded TrajectoryBatch fragments for the learner.

Importing actors does not import envsim (and so does not choose a GL backend); the worker
imports it when it is constructed.
"""

from actors.batch import BatchFormatError, TrajectoryBatch
from actors.history import gather_history, history_index, rebuild_history
from actors.policy import (
    FrameFeatureCache,
    PolicyConfig,
    PolicyNet,
    load_numpy_state_dict,
    state_dict_to_numpy,
)
from actors.worker import RolloutWorker

__all__ = [
    "BatchFormatError",
    "FrameFeatureCache",
    "PolicyConfig",
    "PolicyNet",
    "RolloutWorker",
    "TrajectoryBatch",
    "gather_history",
    "history_index",
    "load_numpy_state_dict",
    "rebuild_history",
    "state_dict_to_numpy",
]
