"""The shared policy: a conv head over the depth history and an MLP over velocity and goal.

The paper's Figure 3 (copied there from Long et al.'s collision-avoidance network): two heads,
a convolutional one over the stacked depth maps and linear layers over the previous velocity
and the goal, merged into one hidden layer that outputs the action means. Means go through a
sigmoid (linear velocity, [0, 1] m/s) and tanh * pi/2 (angular velocity, [-pi/2, pi/2] rad/s).
We add a value head on the same merged features (one forward pass gives action and value, which
is what a CPU rollout actor wants) and a state-independent log-std, either learned (default) or
a fixed buffer (the paper's sigma = 0.1: ``learn_std=False, init_log_std=math.log(0.1)``).

Inputs:

- depth: ``history`` frames in metres as channels (newest last), scaled by
  ``1 / depth_spec.max_range_m`` into (0, 1];
- velocity: ``[linear / 1 m/s, angular / (pi/2) rad/s]``, both in [-1, 1];
- goal: ``[distance / GOAL_SCALE_M, sin(bearing), cos(bearing)]``; sin/cos keep the bearing
  continuous across +-pi, and the distance is divided by the arena side so it is O(1).

Initialisation follows CleanRL's ``layer_init``: orthogonal weights with gain sqrt(2) on hidden
layers, 0.01 on the policy mean head (initial means near the middle of the box) and 1.0 on the
value head; biases zero.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from torch.distributions import Normal

ANGULAR_MAX = math.pi / 2.0  # rad/s, the paper's bound
LINEAR_MAX = 1.0  # m/s, the paper's bound
GOAL_SCALE_M = 10.0  # the default arena side; goal distances become O(1)
DEFAULT_INIT_LOG_STD = -1.0  # sigma ~ 0.37 at the start of learning; the paper fixes 0.1
MIN_SIDE_PX = 36  # the smallest image the 8/4, 4/2, 3/1 conv stack accepts


class DepthSpecLike(Protocol):
    """What the policy needs from ``envsim.DepthSpec``."""

    width: int
    height: int
    max_range_m: float
    history: int


@dataclass(frozen=True)
class PolicyConfig:
    """How the policy's action noise is set up (the network shape follows the depth spec).

    ``learn_std``: a learned state-independent log-std (default) or a fixed buffer.
    ``init_log_std``: its starting (or fixed) value; the paper preset uses log(0.1).
    """

    learn_std: bool = True
    init_log_std: float = DEFAULT_INIT_LOG_STD

    @classmethod
    def from_any(cls, cfg: PolicyConfig | Mapping[str, Any] | None) -> PolicyConfig:
        """Accept a PolicyConfig, a plain mapping of its fields (e.g. from TOML) or None."""
        if cfg is None:
            return cls()
        if isinstance(cfg, PolicyConfig):
            return cfg
        unknown = set(cfg) - {"learn_std", "init_log_std"}
        if unknown:
            raise ValueError(
                f"unknown policy option(s) {sorted(unknown)}; allowed: learn_std, init_log_std"
            )
        return cls(**dict(cfg))


def layer_init(layer: nn.Module, std: float = math.sqrt(2.0), bias_const: float = 0.0):
    """CleanRL's orthogonal init (ppo_continuous_action.py)."""
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class PolicyNet(nn.Module):
    """Gaussian policy and value function over (depth history, velocity, goal).

    Args:
        depth_spec: the env's depth spec (``width``, ``height``, ``history``, ``max_range_m``).
        learn_std: learn the log-std (a parameter) or keep it fixed (a buffer).
        init_log_std: initial (or fixed) log-std, the same for both action dimensions.
    """

    def __init__(
        self,
        depth_spec: DepthSpecLike,
        learn_std: bool = True,
        init_log_std: float = DEFAULT_INIT_LOG_STD,
    ):
        super().__init__()
        if not math.isfinite(init_log_std) or not -20.0 <= init_log_std <= 2.0:
            raise ValueError(f"init_log_std={init_log_std!r}; allowed finite values in [-20, 2]")
        self.height, self.width = int(depth_spec.height), int(depth_spec.width)
        self.history = int(depth_spec.history)
        self.max_range_m = float(depth_spec.max_range_m)
        self.learn_std = bool(learn_std)
        if self.height < MIN_SIDE_PX or self.width < MIN_SIDE_PX:
            raise ValueError(
                f"depth image {self.width}x{self.height} is too small for the conv head; "
                f"width and height must be >= {MIN_SIDE_PX} px"
            )
        self.conv = nn.Sequential(
            layer_init(nn.Conv2d(self.history, 32, 8, stride=4)),
            nn.ReLU(),
            layer_init(nn.Conv2d(32, 64, 4, stride=2)),
            nn.ReLU(),
            layer_init(nn.Conv2d(64, 64, 3, stride=1)),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.conv(torch.zeros(1, self.history, self.height, self.width)).shape[1]
        self.conv_fc = nn.Sequential(layer_init(nn.Linear(n_flat, 256)), nn.ReLU())
        self.state_fc = nn.Sequential(  # [lin, ang] velocity + [dist, sin, cos] goal
            layer_init(nn.Linear(5, 64)),
            nn.ReLU(),
            layer_init(nn.Linear(64, 64)),
            nn.ReLU(),
        )
        self.merge = nn.Sequential(layer_init(nn.Linear(256 + 64, 256)), nn.ReLU())
        self.mean_head = layer_init(nn.Linear(256, 2), std=0.01)
        self.value_head = layer_init(nn.Linear(256, 1), std=1.0)
        log_std = torch.full((2,), float(init_log_std))
        if self.learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    def features(self, depth_m: torch.Tensor, velocity: torch.Tensor, goal: torch.Tensor):
        """Merged (B, 256) features; inputs as in :meth:`forward`."""
        expected = (self.history, self.height, self.width)
        if depth_m.ndim != 4 or tuple(depth_m.shape[1:]) != expected:
            raise ValueError(
                f"depth_m must have shape (B, {', '.join(map(str, expected))}); "
                f"got {tuple(depth_m.shape)}"
            )
        x = self.conv_fc(self.conv(depth_m * (1.0 / self.max_range_m)))
        state = torch.stack(
            [
                velocity[:, 0] / LINEAR_MAX,
                velocity[:, 1] / ANGULAR_MAX,
                goal[:, 0] / GOAL_SCALE_M,
                torch.sin(goal[:, 1]),
                torch.cos(goal[:, 1]),
            ],
            dim=1,
        )
        return self.merge(torch.cat([x, self.state_fc(state)], dim=1))

    def forward(self, depth_m: torch.Tensor, velocity: torch.Tensor, goal: torch.Tensor):
        """``depth_m (B, history, H, W)`` metres, ``velocity (B, 2)``, ``goal (B, 2)`` ->
        ``(mean (B, 2), log_std (B, 2), value (B,))``."""
        h = self.features(depth_m, velocity, goal)
        raw = self.mean_head(h)
        mean = torch.stack(
            [torch.sigmoid(raw[:, 0]) * LINEAR_MAX, torch.tanh(raw[:, 1]) * ANGULAR_MAX], dim=1
        )
        log_std = self.log_std.expand_as(mean)
        return mean, log_std, self.value_head(h).squeeze(-1)

    def distribution(self, depth_m, velocity, goal) -> Normal:
        """The action distribution (a diagonal Normal over [linear, angular])."""
        mean, log_std, _ = self(*_tensors(depth_m, velocity, goal))
        return Normal(mean, log_std.exp())

    @torch.no_grad()
    def act(
        self,
        depth_m,
        velocity,
        goal,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ):
        """Sample (or take the mean of) an action: ``(action (B, 2), logp (B,), value (B,))``.

        The action is the raw, unclipped sample (the env clips); ``logp`` is its log-probability
        summed over both dimensions. Inputs may be tensors or numpy arrays. ``generator`` makes
        the noise reproducible without touching torch's global RNG.
        """
        mean, log_std, value = self(*_tensors(depth_m, velocity, goal))
        dist = Normal(mean, log_std.exp())
        if deterministic:
            action = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            action = mean + dist.stddev * noise
        return action, dist.log_prob(action).sum(-1), value

    def evaluate_actions(self, depth_m, velocity, goal, action):
        """``(logp (B,), entropy (B,), value (B,))`` of given actions, with gradients."""
        mean, log_std, value = self(*_tensors(depth_m, velocity, goal))
        dist = Normal(mean, log_std.exp())
        action = torch.as_tensor(action, dtype=mean.dtype, device=mean.device)
        return dist.log_prob(action).sum(-1), dist.entropy().sum(-1), value

    @torch.no_grad()
    def value(self, depth_m, velocity, goal) -> torch.Tensor:
        """(B,) state values."""
        return self(*_tensors(depth_m, velocity, goal))[2]


def _tensors(*xs):
    """Numpy inputs become float32 tensors (the weights' dtype); tensors pass through."""
    return tuple(
        x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float32))
        for x in xs
    )


def state_dict_to_numpy(module: nn.Module) -> dict[str, np.ndarray]:
    """Every parameter and buffer as a fresh CPU numpy array (what the object store carries)."""
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def load_numpy_state_dict(module: nn.Module, d: Mapping[str, np.ndarray]) -> None:
    """Load numpy arrays into ``module``; names and shapes must match exactly."""
    own = module.state_dict()
    missing, unknown = sorted(set(own) - set(d)), sorted(set(d) - set(own))
    if missing or unknown:
        raise ValueError(f"state dict keys differ: missing {missing}, unexpected {unknown}")
    tensors = {}
    for k, ref in own.items():
        arr = np.asarray(d[k])
        if tuple(arr.shape) != tuple(ref.shape):
            raise ValueError(f"state dict {k!r} has shape {arr.shape}, expected {tuple(ref.shape)}")
        # Arrays from Ray's object store are read-only; torch wants memory it may write.
        tensors[k] = torch.from_numpy(np.array(arr, copy=True)).to(ref.dtype)
    module.load_state_dict(tensors, strict=True)
