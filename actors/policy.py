"""The shared policy: a conv head over the depth history and an MLP over velocity and goal.

The paper's Figure 3 (copied there from Long et al.'s collision-avoidance network): two heads,
a convolutional one over the stacked depth maps and linear layers over the previous velocity
and the goal, merged into one hidden layer that outputs the action means. Means go through a
sigmoid (linear velocity, [0, 1] m/s) and tanh * pi/2 (angular velocity, [-pi/2, pi/2] rad/s).
We add a value head on the same merged features (one forward pass gives action and value, which
is what a CPU rollout actor wants) and a state-independent log-std, either learned (default) or
a fixed buffer (the paper's sigma = 0.1: ``learn_std=False, init_log_std=math.log(0.1)``).

Two depth encoders (``encoder``):

- ``"stacked"`` (the paper's): the ``history`` frames are the input channels of one conv
  stack (32/64/64 filters, 8/4, 4/2, 3/1) and a 256-unit layer. Every frame goes through the
  first convolution ``history`` times, once per sample whose history holds it.
- ``"per_frame"``: one small conv stack (16/32/32 filters, same kernels) encodes each frame
  on its own to ``frame_features`` numbers, and an MLP fuses the last ``history`` feature
  vectors (newest last) into the same 256 units. A frame is encoded once: a rollout actor
  keeps each robot's last ``history`` feature vectors (:class:`FrameFeatureCache`) and
  encodes only the new frame per step, and the learner encodes each distinct frame of a
  minibatch once and shares its features among the samples whose history holds it.

Memory (``memory`` = M > 0, per-frame encoder only): a ``GRUCell(256, M)`` after the merge
layer carries each robot's state from step to step; the mean and value heads read its output,
which is also the next step's state (:meth:`PolicyNet.act_memory`). A robot's memory is zeros
at its episode start. Without it (``memory = 0``, the default) the net is the one above, its
state-dict keys and outputs unchanged.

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
from dataclasses import dataclass, fields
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
ENCODERS = ("stacked", "per_frame")
DEFAULT_FRAME_FEATURES = 64
MAX_MEMORY = 1024  # the largest GRU state (learner.config's ppo.memory bound)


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
    ``encoder``: ``"stacked"`` (the paper's network) or ``"per_frame"``.
    ``frame_features``: features per frame of the per-frame encoder.
    ``memory``: the GRU state size of the recurrent core (0 = none; per-frame encoder only).
    """

    learn_std: bool = True
    init_log_std: float = DEFAULT_INIT_LOG_STD
    encoder: str = "stacked"
    frame_features: int = DEFAULT_FRAME_FEATURES
    memory: int = 0

    @classmethod
    def from_any(cls, cfg: PolicyConfig | Mapping[str, Any] | None) -> PolicyConfig:
        """Accept a PolicyConfig, a plain mapping of its fields (e.g. from TOML) or None."""
        if cfg is None:
            return cls()
        if isinstance(cfg, PolicyConfig):
            return cfg
        allowed = {f.name for f in fields(cls)}
        unknown = set(cfg) - allowed
        if unknown:
            raise ValueError(
                f"unknown policy option(s) {sorted(unknown)}; allowed: {', '.join(sorted(allowed))}"
            )
        return cls(**dict(cfg))

    def build(self, depth_spec: DepthSpecLike) -> PolicyNet:
        """The :class:`PolicyNet` these options describe for ``depth_spec``."""
        return PolicyNet(depth_spec, learn_std=self.learn_std, init_log_std=self.init_log_std,
                         encoder=self.encoder, frame_features=self.frame_features,
                         memory=self.memory)


def layer_init(layer: nn.Module, std: float = math.sqrt(2.0), bias_const: float = 0.0):
    """CleanRL's orthogonal init (ppo_continuous_action.py)."""
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class SpaceToDepthConv2d(nn.Conv2d):
    """A ``Conv2d`` whose kernel is a multiple of its stride, computed with gradients as the
    equivalent space-to-depth convolution; the same module, parameters and outputs.

    A k x k convolution with stride r (k = m r) equals a stride-1 m x m convolution over the
    input rearranged into r x r blocks (``pixel_unshuffle``: C channels -> C r^2), with the
    weight rearranged to match. For the per-frame encoder's first layer (one input channel,
    8 x 8, stride 4), oneDNN's weight gradient of the plain convolution takes 5-10x its
    forward pass on an AVX2 CPU, ~75 % of a whole PPO update (``BENCHMARKS.md``, "First
    convolution"); the rearranged one has 16 input channels and a 2 x 2 kernel and takes
    about as long as its forward. Without gradients (acting, evaluation, ONNX export) the
    plain convolution runs: it is the faster forward pass. Outputs agree to float rounding
    (~1e-6), and the state dict is an ordinary ``Conv2d``'s.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int):
        super().__init__(in_channels, out_channels, kernel_size, stride=stride)
        if kernel_size % stride:
            raise ValueError(f"kernel_size={kernel_size} must be a multiple of stride={stride}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (torch.is_grad_enabled() and self.weight.requires_grad):
            return super().forward(x)
        r = self.stride[0]
        m = self.kernel_size[0] // r
        o, c = self.out_channels, self.in_channels
        # Rows and columns past the last multiple of r are never under the kernel.
        h, w = x.shape[-2] // r * r, x.shape[-1] // r * r
        weight = (self.weight.view(o, c, m, r, m, r).permute(0, 1, 3, 5, 2, 4)
                  .reshape(o, c * r * r, m, m))
        # pixel_unshuffle by hand: the same rearrangement, ~3x faster here than the op
        blocks = (x[..., :h, :w].reshape(-1, c, h // r, r, w // r, r).permute(0, 1, 3, 5, 2, 4)
                  .reshape(-1, c * r * r, h // r, w // r))
        return nn.functional.conv2d(blocks, weight, self.bias)


def _conv_stack(in_channels: int, widths: tuple[int, int, int]) -> nn.Sequential:
    """Conv 8/4, 4/2, 3/1 with ReLUs, flattened (the Atari stack Long et al. and the paper use).
    With one input channel (the per-frame encoder) the first layer trains as the equivalent
    space-to-depth convolution (:class:`SpaceToDepthConv2d`); with the stacked encoder's 10
    channels the plain one is faster."""
    a, b, c = widths
    first = SpaceToDepthConv2d if in_channels == 1 else nn.Conv2d
    return nn.Sequential(
        layer_init(first(in_channels, a, 8, stride=4)),
        nn.ReLU(),
        layer_init(nn.Conv2d(a, b, 4, stride=2)),
        nn.ReLU(),
        layer_init(nn.Conv2d(b, c, 3, stride=1)),
        nn.ReLU(),
        nn.Flatten(),
    )


class ActsWithMemory:
    """``act`` as ``act_memory`` without the new state, so a net and its acting views sample
    in one place each."""

    @torch.no_grad()
    def act(self, depth_m, velocity, goal, deterministic: bool = False,
            generator: torch.Generator | None = None, *, frame_features=None, memory=None):
        """Sample (or take the mean of) an action: ``(action (B, 2), logp (B,), value (B,))``.

        The action is the raw, unclipped sample (the env clips); ``logp`` is its log-probability
        summed over both dimensions. Inputs may be tensors or numpy arrays. ``generator`` makes
        the noise reproducible without touching torch's global RNG. ``memory``: each robot's
        recurrent state (None: zeros); ``act_memory`` also returns the new state.
        """
        return self.act_memory(depth_m, velocity, goal, deterministic, generator,
                               frame_features=frame_features, memory=memory)[:3]


class PolicyNet(ActsWithMemory, nn.Module):
    """Gaussian policy and value function over (depth history, velocity, goal).

    Args:
        depth_spec: the env's depth spec (``width``, ``height``, ``history``, ``max_range_m``).
        learn_std: learn the log-std (a parameter) or keep it fixed (a buffer).
        init_log_std: initial (or fixed) log-std, the same for both action dimensions.
        encoder: ``"stacked"`` (frames as channels, the paper's) or ``"per_frame"``.
        frame_features: per-frame feature size of the ``per_frame`` encoder.
        memory: GRU state size of the recurrent core (0 = none; needs ``per_frame``).
    """

    def __init__(
        self,
        depth_spec: DepthSpecLike,
        learn_std: bool = True,
        init_log_std: float = DEFAULT_INIT_LOG_STD,
        encoder: str = "stacked",
        frame_features: int = DEFAULT_FRAME_FEATURES,
        memory: int = 0,
    ):
        super().__init__()
        if not math.isfinite(init_log_std) or not -10.0 <= init_log_std <= 2.0:
            # the same bounds as learner.config's ppo.init_log_std
            raise ValueError(f"init_log_std={init_log_std!r}; allowed finite values in [-10, 2]")
        if encoder not in ENCODERS:
            raise ValueError(f"encoder={encoder!r}; allowed: {' | '.join(ENCODERS)}")
        if isinstance(frame_features, bool) or not isinstance(frame_features, int) or not (
                1 <= frame_features <= 4096):
            raise ValueError(f"frame_features={frame_features!r}; allowed integers 1..4096")
        if isinstance(memory, bool) or not isinstance(memory, int) or not (
                0 <= memory <= MAX_MEMORY):
            raise ValueError(f"memory={memory!r}; allowed integers 0..{MAX_MEMORY}")
        if memory and encoder != "per_frame":
            raise ValueError(f"memory={memory} needs encoder='per_frame' (the recurrent core "
                             f"steps once per new frame); got encoder={encoder!r}")
        self.height, self.width = int(depth_spec.height), int(depth_spec.width)
        self.history = int(depth_spec.history)
        self.max_range_m = float(depth_spec.max_range_m)
        self.learn_std = bool(learn_std)
        self.encoder = encoder
        self.frame_features = int(frame_features) if encoder == "per_frame" else 0
        self.memory = int(memory)
        if self.height < MIN_SIDE_PX or self.width < MIN_SIDE_PX:
            raise ValueError(
                f"depth image {self.width}x{self.height} is too small for the conv head; "
                f"width and height must be >= {MIN_SIDE_PX} px"
            )
        if encoder == "stacked":
            self.conv = _conv_stack(self.history, (32, 64, 64))
            with torch.no_grad():
                n_flat = self.conv(torch.zeros(1, self.history, self.height, self.width)).shape[1]
            self.conv_fc = nn.Sequential(layer_init(nn.Linear(n_flat, 256)), nn.ReLU())
        else:
            self.conv = _conv_stack(1, (16, 32, 32))
            with torch.no_grad():
                n_flat = self.conv(torch.zeros(1, 1, self.height, self.width)).shape[1]
            self.frame_fc = nn.Sequential(layer_init(nn.Linear(n_flat, frame_features)),
                                          nn.ReLU())
            # The fusion: an MLP over the history's feature vectors, newest last.
            self.conv_fc = nn.Sequential(
                layer_init(nn.Linear(self.history * frame_features, 256)), nn.ReLU())
        self.state_fc = nn.Sequential(  # [lin, ang] velocity + [dist, sin, cos] goal
            layer_init(nn.Linear(5, 64)),
            nn.ReLU(),
            layer_init(nn.Linear(64, 64)),
            nn.ReLU(),
        )
        self.merge = nn.Sequential(layer_init(nn.Linear(256 + 64, 256)), nn.ReLU())
        if self.memory:
            # CleanRL's ppo_atari_lstm.py init of its recurrent layer: orthogonal, bias 0
            self.gru = nn.GRUCell(256, self.memory)
            for name, param in self.gru.named_parameters():
                if "bias" in name:
                    nn.init.constant_(param, 0.0)
                else:
                    nn.init.orthogonal_(param, 1.0)
        head_in = self.memory or 256
        self.mean_head = layer_init(nn.Linear(head_in, 2), std=0.01)
        self.value_head = layer_init(nn.Linear(head_in, 1), std=1.0)
        log_std = torch.full((2,), float(init_log_std))
        if self.learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    @property
    def per_frame(self) -> bool:
        return self.encoder == "per_frame"

    def encode_frames(self, frames_m: torch.Tensor) -> torch.Tensor:
        """``(F, H, W)`` depth frames in metres -> ``(F, frame_features)`` (per-frame encoder)."""
        if not self.per_frame:
            raise ValueError("encode_frames() needs encoder='per_frame'; this net is stacked")
        if frames_m.ndim != 3 or tuple(frames_m.shape[1:]) != (self.height, self.width):
            raise ValueError(f"frames_m must have shape (F, {self.height}, {self.width}); "
                             f"got {tuple(frames_m.shape)}")
        x = (frames_m * (1.0 / self.max_range_m)).unsqueeze(1)
        return self.frame_fc(self.conv(x))

    def depth_features(self, depth_m: torch.Tensor | None,
                       frame_features: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 256) features of depth histories ``(B, history, H, W)`` metres, or (per-frame
        encoder) of their frames' features ``(B, history, frame_features)``."""
        if frame_features is not None:
            if not self.per_frame:
                raise ValueError("frame_features need encoder='per_frame'; this net is stacked")
            want = (self.history, self.frame_features)
            if frame_features.ndim != 3 or tuple(frame_features.shape[1:]) != want:
                raise ValueError(f"frame_features must have shape (B, {want[0]}, {want[1]}); "
                                 f"got {tuple(frame_features.shape)}")
            return self.conv_fc(frame_features.flatten(1))
        expected = (self.history, self.height, self.width)
        if depth_m is None or depth_m.ndim != 4 or tuple(depth_m.shape[1:]) != expected:
            raise ValueError(
                f"depth_m must have shape (B, {', '.join(map(str, expected))}); "
                f"got {None if depth_m is None else tuple(depth_m.shape)}"
            )
        if self.per_frame:
            b = depth_m.shape[0]
            f = self.encode_frames(depth_m.reshape(b * self.history, self.height, self.width))
            return self.conv_fc(f.reshape(b, -1))
        return self.conv_fc(self.conv(depth_m * (1.0 / self.max_range_m)))

    def features(self, depth_m: torch.Tensor | None, velocity: torch.Tensor,
                 goal: torch.Tensor, frame_features: torch.Tensor | None = None):
        """Merged (B, 256) features; inputs as in :meth:`forward`."""
        x = self.depth_features(depth_m, frame_features)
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

    def core(self, h: torch.Tensor, memory: torch.Tensor | None) -> torch.Tensor:
        """The recurrent core's step: merged ``h (B, 256)`` and the state ``memory (B, M)``
        (None: zeros, an episode start) -> the new state ``(B, M)``, what the heads read."""
        if not self.memory:
            raise ValueError("core() needs memory > 0; this net has no recurrent core")
        if memory is None:
            return self.gru(h)
        want = (h.shape[0], self.memory)
        if memory.ndim != 2 or tuple(memory.shape) != want:
            raise ValueError(f"memory must have shape (B, {self.memory}) = {want}; "
                             f"got {tuple(memory.shape)}")
        return self.gru(h, memory)

    def heads(self, h: torch.Tensor):
        """``(mean (B, 2), log_std (B, 2), value (B,))`` of the heads' input ``h``: the merged
        features, or with a core its output."""
        raw = self.mean_head(h)
        mean = torch.stack(
            [torch.sigmoid(raw[:, 0]) * LINEAR_MAX, torch.tanh(raw[:, 1]) * ANGULAR_MAX], dim=1
        )
        log_std = self.log_std.expand_as(mean)
        return mean, log_std, self.value_head(h).squeeze(-1)

    def forward_memory(self, depth_m: torch.Tensor | None, velocity: torch.Tensor,
                       goal: torch.Tensor, frame_features: torch.Tensor | None = None,
                       memory: torch.Tensor | None = None):
        """:meth:`forward` and the new state: ``(mean, log_std, value, memory_out (B, M))``
        (``(B, 0)`` without a core)."""
        h = self.features(depth_m, velocity, goal, frame_features)
        if self.memory:
            h = self.core(h, memory)
        elif memory is not None:
            raise ValueError("memory= needs a net with memory > 0; this one has no core")
        mean, log_std, value = self.heads(h)
        return mean, log_std, value, h if self.memory else h[:, :0]

    def forward(self, depth_m: torch.Tensor | None, velocity: torch.Tensor, goal: torch.Tensor,
                frame_features: torch.Tensor | None = None, memory: torch.Tensor | None = None):
        """``depth_m (B, history, H, W)`` metres, ``velocity (B, 2)``, ``goal (B, 2)`` ->
        ``(mean (B, 2), log_std (B, 2), value (B,))``. A per-frame net may be given its
        frames' ``frame_features (B, history, F)`` instead of ``depth_m`` (pass None). A net
        with a core takes each robot's state ``memory (B, M)`` (None: zeros)."""
        return self.forward_memory(depth_m, velocity, goal, frame_features, memory)[:3]

    def _run(self, depth_m, velocity, goal, frame_features, memory=None):
        depth_m, velocity, goal = _tensors(depth_m, velocity, goal)
        if memory is not None:
            (memory,) = _tensors(memory)
        return self.forward_memory(depth_m, velocity, goal, frame_features, memory)

    def distribution(self, depth_m, velocity, goal, *, frame_features=None,
                     memory=None) -> Normal:
        """The action distribution (a diagonal Normal over [linear, angular])."""
        mean, log_std, _, _ = self._run(depth_m, velocity, goal, frame_features, memory)
        return Normal(mean, log_std.exp())

    @torch.no_grad()
    def act_memory(self, depth_m, velocity, goal, deterministic: bool = False,
                   generator: torch.Generator | None = None, *, frame_features=None,
                   memory=None):
        """:meth:`act` and the robots' new state: ``(action, logp, value, memory_out (B, M))``
        (``(B, 0)`` without a core); feed ``memory_out`` as the next step's ``memory``."""
        mean, log_std, value, memory_out = self._run(depth_m, velocity, goal, frame_features,
                                                     memory)
        if deterministic:
            action = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            action = mean + log_std.exp() * noise
        return (action, gaussian_log_prob(action, mean, log_std).sum(-1), value, memory_out)

    def evaluate_actions(self, depth_m, velocity, goal, action, *, frame_features=None,
                         memory=None):
        """``(logp (B,), entropy (B,), value (B,))`` of given actions, with gradients."""
        mean, log_std, value, _ = self._run(depth_m, velocity, goal, frame_features, memory)
        return _logp_entropy(mean, log_std, value, action)

    def evaluate_heads(self, h: torch.Tensor, action):
        """:meth:`evaluate_actions` from the heads' input ``h`` (e.g. the learner's replay of
        the core over a segment)."""
        return _logp_entropy(*self.heads(h), action)

    @torch.no_grad()
    def value(self, depth_m, velocity, goal, *, frame_features=None,
              memory=None) -> torch.Tensor:
        """(B,) state values."""
        return self._run(depth_m, velocity, goal, frame_features, memory)[2]


def _logp_entropy(mean, log_std, value, action):
    """``(logp, entropy, value)`` of ``action`` under the heads' Gaussian."""
    action = torch.as_tensor(action, dtype=mean.dtype, device=mean.device)
    entropy = (0.5 + _HALF_LOG_2PI + log_std).sum(-1)  # Normal.entropy()
    return gaussian_log_prob(action, mean, log_std).sum(-1), entropy, value


class FrameFeatureCache:
    """Each robot's last ``history`` frame features, for a per-frame net acting step by step.

    The twin of the env's depth history: at an episode start the first frame's features fill
    the whole window (the env repeats the reset frame), then every step shifts the window by
    one and appends the new frame's. Only the new frame is encoded. After the weights change
    the cached features are stale: :meth:`refill` re-encodes the robots' depth histories.

    For a net with a recurrent core it also keeps each robot's state (``memory``, ``(M,)``):
    :meth:`memory_in` is what a robot acts from (zeros at a restart), :meth:`store_memory`
    keeps the state after the step. New weights leave it as it is (as CleanRL keeps its LSTM
    state across updates): the learner replays from the stored state that travels with
    every row.

    Args:
        net: a per-frame :class:`PolicyNet` (the features come from its current weights).
        n_slots: robots tracked (e.g. envs x agents), addressed by slot index.
    """

    def __init__(self, net: PolicyNet, n_slots: int):
        if not net.per_frame:
            raise ValueError("FrameFeatureCache needs a per-frame PolicyNet")
        self.net = net
        # numpy: the per-step bookkeeping on a few robots is cheaper there than in torch ops
        self._features = np.zeros((n_slots, net.history, net.frame_features), np.float32)
        self.memory = int(getattr(net, "memory", 0))
        self._memory = np.zeros((n_slots, self.memory), np.float32)

    @property
    def features(self) -> torch.Tensor:
        """(n_slots, history, F): every slot's window, newest last (a view, not a copy)."""
        return torch.from_numpy(self._features)

    @torch.no_grad()
    def refill(self, slots: np.ndarray, histories_m) -> None:
        """Re-encode the ``(n, history, H, W)`` depth histories (metres) of ``slots`` that
        the robots are about to act on: their newest frame is the one the next :meth:`push`
        adds (the window is kept one step back, so that push completes it)."""
        slots = np.asarray(slots, np.int64)
        if len(slots) == 0:
            return
        (h,) = _tensors(histories_m)
        n, L = h.shape[:2]
        f = self.net.encode_frames(h.reshape(n * L, *h.shape[2:])).reshape(n, L, -1).numpy()
        self._features[slots] = np.concatenate([f[:, :1], f[:, :-1]], axis=1)

    def previous(self, slots: np.ndarray) -> np.ndarray:
        """``(n, history - 1, F)``: the slots' windows without their oldest entry (a copy),
        what the next frame's features are appended to."""
        return self._features[np.asarray(slots, np.int64), 1:]

    def store(self, slots: np.ndarray, windows: np.ndarray) -> None:
        """Set the slots' ``(n, history, F)`` windows (computed elsewhere, e.g. in one
        onnxruntime run: ``actors.acting.OrtActingNet.act_step``)."""
        self._features[np.asarray(slots, np.int64)] = windows

    def stored_memory(self, slots: np.ndarray) -> np.ndarray:
        """``(n, M)``: the slots' state after their last step (a copy)."""
        return self._memory[np.asarray(slots, np.int64)]

    def memory_in(self, slots: np.ndarray, restart: np.ndarray) -> np.ndarray:
        """``(n, M)``: the state each slot acts from this step, zeros where ``restart``
        (its episode starts with this step's frame)."""
        m = self.stored_memory(slots)
        m[np.asarray(restart, bool)] = 0.0
        return m

    def store_memory(self, slots: np.ndarray, memory) -> None:
        """Keep the slots' ``(n, M)`` state after this step, within the GRU's [-1, 1] (an
        inference backend's float32 rounding may overshoot it by an ulp or two)."""
        if isinstance(memory, torch.Tensor):
            memory = memory.detach().numpy()
        self._memory[np.asarray(slots, np.int64)] = np.clip(memory, -1.0, 1.0)

    @torch.no_grad()
    def push(self, slots: np.ndarray, frames_m, restart: np.ndarray) -> torch.Tensor:
        """Add each slot's newest ``(n, H, W)`` frame (metres); ``restart`` marks slots whose
        episode starts with this frame. Returns the slots' ``(n, history, F)`` features."""
        slots = np.asarray(slots, np.int64)
        restart = np.asarray(restart, bool)
        (frames,) = _tensors(frames_m)
        f = self.net.encode_frames(frames).numpy()  # (n, F)
        new = np.empty((len(slots), *self._features.shape[1:]), np.float32)
        new[:, :-1] = self._features[slots, 1:]
        new[:, -1] = f
        if restart.any():
            new[restart] = f[restart, None]
        self._features[slots] = new
        return torch.from_numpy(new)


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """``Normal(mean, exp(log_std)).log_prob(x)`` per dimension, without building the
    distribution object (its argument checks cost more than the math at rollout batch
    sizes); the same formula as torch's."""
    var = torch.exp(2.0 * log_std)
    return -((x - mean) ** 2) / (2.0 * var) - log_std - _HALF_LOG_2PI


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
