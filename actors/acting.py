"""An inference-only view of a :class:`~actors.policy.PolicyNet` for acting step by step.

At rollout batch sizes (a few to a few dozen robots per call) a forward pass through
``nn.Module`` layers is bound by per-call costs, not by its multiply-adds: module dispatch,
oneDNN's per-call setup of small convolutions, separate heads, a concatenation before the
merge layer. :class:`ActingNet` computes the same function from the same weights with fewer,
larger calls:

- the first convolution runs in oneDNN (it is the one with a wide, shallow input, where
  oneDNN is fastest); the later ones as one matrix product each over strided patches of a
  channels-last activation (``as_strided`` + ``addmm``), which measured ~1.5-2x faster than
  oneDNN for these 4x4 and 3x3 layers at 8-16 images (the first layer the other way round);
- the layer after the flatten takes channels-last order (its weight columns are permuted
  once, so no activation is transposed);
- the merge layer is split into its depth and state halves (no concatenation), and the mean
  and value heads are one (256 -> 3) product.

Weights are copied from the net by :meth:`refresh` (the worker calls it whenever it loads
new weights); between refreshes the view does not follow the net. Outputs equal
``net.forward`` to float32 rounding (tests/test_acting.py). Speed against the module path:
``benchmarks/acting_batch.py`` (one call, by robots per call) and
``benchmarks/actor_inference.py --also-module`` (in a worker).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from actors.policy import (
    _HALF_LOG_2PI,
    ANGULAR_MAX,
    GOAL_SCALE_M,
    LINEAR_MAX,
    PolicyNet,
    _tensors,
)


class ActingNet:
    """``net``'s action/value function for inference (no autograd), at lower per-call cost.

    Args:
        net: a :class:`PolicyNet` (either encoder); its current weights are copied.
    """

    def __init__(self, net: PolicyNet):
        if not isinstance(net, PolicyNet):
            raise TypeError(f"ActingNet needs a PolicyNet, got {type(net)!r}")
        self.net = net
        self.per_frame = net.per_frame
        self.history, self.frame_features = net.history, net.frame_features
        self.refresh()

    @torch.no_grad()
    def refresh(self) -> None:
        """Copy the net's current weights (call after loading new ones)."""
        net = self.net
        convs = [m for m in net.conv if isinstance(m, nn.Conv2d)]
        first, rest = convs[0], convs[1:]
        self._conv1 = (first.weight.detach().clone(), first.bias.detach().clone(),
                       first.stride[0])
        # later convs as (k*k*C_in, C_out) matrices in (kh, kw, c_in) patch order
        self._convs = [(c.weight.detach().permute(2, 3, 1, 0)
                        .reshape(-1, c.out_channels).contiguous(),
                        c.bias.detach().clone(), c.kernel_size[0], c.stride[0]) for c in rest]
        c_last = rest[-1].out_channels if rest else first.out_channels
        after_flatten = net.frame_fc[0] if self.per_frame else net.conv_fc[0]
        w = after_flatten.weight.detach()
        hw = w.shape[1] // c_last
        # columns from (c, h, w) to (h, w, c) order: the channels-last flatten's
        self._flat_fc = (w.reshape(w.shape[0], c_last, hw).permute(0, 2, 1)
                         .reshape(w.shape[0], -1).t().contiguous(),
                         after_flatten.bias.detach().clone())
        if self.per_frame:
            fc = net.conv_fc[0]
            self._fusion = (fc.weight.detach().t().contiguous(), fc.bias.detach().clone())
        s1, s2 = net.state_fc[0], net.state_fc[2]
        self._state = [(s1.weight.detach().t().contiguous(), s1.bias.detach().clone()),
                       (s2.weight.detach().t().contiguous(), s2.bias.detach().clone())]
        m = net.merge[0].weight.detach()
        n_depth = m.shape[1] - s2.out_features
        self._merge = (m[:, :n_depth].t().contiguous(), m[:, n_depth:].t().contiguous(),
                       net.merge[0].bias.detach().clone())
        self._heads = (torch.cat([net.mean_head.weight, net.value_head.weight]).detach()
                       .t().contiguous(),
                       torch.cat([net.mean_head.bias, net.value_head.bias]).detach().clone())
        self._log_std = net.log_std.detach().clone()
        self._inv_range = 1.0 / net.max_range_m
        self._state_scale = torch.tensor([1.0 / LINEAR_MAX, 1.0 / ANGULAR_MAX, 1.0 / GOAL_SCALE_M])

    # ------------------------------------------------------------------ encoders

    def _conv_features(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` normalised depth -> ``(B, n_flat)`` in channels-last order."""
        w, b, s = self._conv1
        y = F.conv2d(x, w, b, s).relu_().permute(0, 2, 3, 1).contiguous()
        for w2, b2, k, s2 in self._convs:
            n, h, wd, c = y.shape
            ho, wo = (h - k) // s2 + 1, (wd - k) // s2 + 1
            patches = y.as_strided((n, ho, wo, k, k, c),
                                   (h * wd * c, s2 * wd * c, s2 * c, wd * c, c, 1))
            y = torch.addmm(b2, patches.reshape(n * ho * wo, k * k * c), w2).relu_()
            y = y.view(n, ho, wo, -1)
        w, b = self._flat_fc
        return torch.addmm(b, y.reshape(y.shape[0], -1), w).relu_()

    @torch.no_grad()
    def encode_frames(self, frames_m) -> torch.Tensor:
        """``(n, H, W)`` frames in metres -> ``(n, frame_features)``, as ``net.encode_frames``."""
        if not self.per_frame:
            raise ValueError("encode_frames() needs encoder='per_frame'; this net is stacked")
        (x,) = _tensors(frames_m)
        if x.ndim != 3 or tuple(x.shape[1:]) != (self.net.height, self.net.width):
            raise ValueError(f"frames_m must have shape (n, {self.net.height}, "
                             f"{self.net.width}); got {tuple(x.shape)}")
        return self._conv_features((x * self._inv_range).unsqueeze(1))

    # ------------------------------------------------------------------ heads

    def _forward(self, depth_m, velocity, goal, frame_features):
        velocity, goal = _tensors(velocity, goal)
        if frame_features is not None:
            want = (self.history, self.frame_features)
            if not self.per_frame or frame_features.ndim != 3 or \
                    tuple(frame_features.shape[1:]) != want:
                raise ValueError(f"frame_features must have shape (B, {want[0]}, {want[1]}) "
                                 f"and a per-frame net; got {tuple(frame_features.shape)}")
            w, b = self._fusion
            x = torch.addmm(b, frame_features.reshape(frame_features.shape[0], -1), w).relu_()
        else:
            (d,) = _tensors(depth_m)
            want = (self.history, self.net.height, self.net.width)
            if d.ndim != 4 or tuple(d.shape[1:]) != want:
                raise ValueError(f"depth_m must have shape (B, {', '.join(map(str, want))}); "
                                 f"got {tuple(d.shape)}")
            if self.per_frame:
                b_ = d.shape[0]
                f = self.encode_frames(d.reshape(b_ * self.history, *want[1:]))
                w, b = self._fusion
                x = torch.addmm(b, f.reshape(b_, -1), w).relu_()
            else:
                x = self._conv_features(d * self._inv_range)
        s = torch.empty(velocity.shape[0], 5, dtype=velocity.dtype)
        s[:, :2] = velocity
        s[:, 2] = goal[:, 0]
        s[:, :3] *= self._state_scale
        torch.sin(goal[:, 1], out=s[:, 3])
        torch.cos(goal[:, 1], out=s[:, 4])
        (w1, b1), (w2, b2) = self._state
        s = torch.addmm(b2, torch.addmm(b1, s, w1).relu_(), w2).relu_()
        wd, ws, bm = self._merge
        h = torch.addmm(torch.addmm(bm, s, ws), x, wd).relu_()
        w, b = self._heads
        out = torch.addmm(b, h, w)
        mean = torch.empty(out.shape[0], 2, dtype=out.dtype)
        torch.sigmoid(out[:, 0], out=mean[:, 0])
        mean[:, 0] *= LINEAR_MAX
        torch.tanh(out[:, 1], out=mean[:, 1])
        mean[:, 1] *= ANGULAR_MAX
        return mean, out[:, 2]

    @torch.no_grad()
    def act(self, depth_m, velocity, goal, deterministic: bool = False,
            generator: torch.Generator | None = None, *, frame_features=None):
        """As :meth:`PolicyNet.act`: ``(action (B, 2), logp (B,), value (B,))``."""
        mean, value = self._forward(depth_m, velocity, goal, frame_features)
        log_std = self._log_std
        if deterministic:
            action = mean
            logp = (-log_std - _HALF_LOG_2PI).sum().expand(mean.shape[0]).clone()
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            action = torch.addcmul(mean, noise, log_std.exp())
            # log N(a; mean, std) with (a - mean) / std == noise exactly
            logp = (-0.5 * noise.square() - log_std - _HALF_LOG_2PI).sum(-1)
        return action, logp, value

    @torch.no_grad()
    def value(self, depth_m, velocity, goal, *, frame_features=None) -> torch.Tensor:
        return self._forward(depth_m, velocity, goal, frame_features)[1]

