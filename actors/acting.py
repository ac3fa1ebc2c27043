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
  and value heads are one (256 -> 3) product;
- a recurrent core (``net.memory`` > 0) is torch's ``GRUCell`` formula from two products
  (input and state, the gates in torch's [r | z | n] weight order); ``act_memory`` also
  returns the new state.

Weights are copied from the net by :meth:`refresh` (the worker calls it whenever it loads
new weights); between refreshes the view does not follow the net. Outputs equal
``net.forward`` to float32 rounding (tests/test_acting.py). Speed against the module path:
``benchmarks/acting_batch.py`` (one call, by robots per call) and
``benchmarks/actor_inference.py --also-module`` (in a worker).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from actors.policy import (
    _HALF_LOG_2PI,
    ANGULAR_MAX,
    GOAL_SCALE_M,
    LINEAR_MAX,
    ActsWithMemory,
    PolicyNet,
    _tensors,
)


class ActingNet(ActsWithMemory):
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
        self.memory = net.memory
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
        if self.memory:
            gru = net.gru
            self._gru = (gru.weight_ih.detach().t().contiguous(), gru.bias_ih.detach().clone(),
                         gru.weight_hh.detach().t().contiguous(), gru.bias_hh.detach().clone())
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

    def _check_features(self, frame_features) -> None:
        want = (self.history, self.frame_features)
        if not self.per_frame or frame_features.ndim != 3 or \
                tuple(frame_features.shape[1:]) != want:
            raise ValueError(f"frame_features must have shape (B, {want[0]}, {want[1]}) "
                             f"and a per-frame net; got {tuple(frame_features.shape)}")

    def _check_depth(self, d) -> None:
        want = (self.history, self.net.height, self.net.width)
        if d.ndim != 4 or tuple(d.shape[1:]) != want:
            raise ValueError(f"depth_m must have shape (B, {', '.join(map(str, want))}); "
                             f"got {tuple(d.shape)}")

    def _check_memory(self, memory, b: int):
        """``memory`` as a float32 ``(b, M)`` array/tensor, zeros for None."""
        if not self.memory:
            if memory is not None:
                raise ValueError("memory= needs a net with memory > 0; this one has no core")
            return None
        if memory is None:
            return np.zeros((b, self.memory), np.float32)
        if tuple(memory.shape) != (b, self.memory):
            raise ValueError(f"memory must have shape (B, {self.memory}) = {(b, self.memory)}; "
                             f"got {tuple(memory.shape)}")
        return memory

    def _forward(self, depth_m, velocity, goal, frame_features, memory=None):
        velocity, goal = _tensors(velocity, goal)
        memory = self._check_memory(memory, velocity.shape[0])
        if frame_features is not None:
            self._check_features(frame_features)
            w, b = self._fusion
            x = torch.addmm(b, frame_features.reshape(frame_features.shape[0], -1), w).relu_()
        else:
            (d,) = _tensors(depth_m)
            self._check_depth(d)
            if self.per_frame:
                b_ = d.shape[0]
                f = self.encode_frames(d.reshape(b_ * self.history, *d.shape[2:]))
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
        if self.memory:
            (m,) = _tensors(memory)
            w_ih, b_ih, w_hh, b_hh = self._gru
            gi, gh = torch.addmm(b_ih, h, w_ih), torch.addmm(b_hh, m, w_hh)
            k = self.memory
            rz = torch.sigmoid(gi[:, :2 * k] + gh[:, :2 * k])
            n = torch.tanh(gi[:, 2 * k:] + rz[:, :k] * gh[:, 2 * k:])
            h = n + rz[:, k:] * (m - n)  # (1 - z) * n + z * h
        w, b = self._heads
        out = torch.addmm(b, h, w)
        mean = torch.empty(out.shape[0], 2, dtype=out.dtype)
        torch.sigmoid(out[:, 0], out=mean[:, 0])
        mean[:, 0] *= LINEAR_MAX
        torch.tanh(out[:, 1], out=mean[:, 1])
        mean[:, 1] *= ANGULAR_MAX
        return mean, out[:, 2], (h if self.memory else h[:, :0])

    @torch.no_grad()
    def act_memory(self, depth_m, velocity, goal, deterministic: bool = False,
                   generator: torch.Generator | None = None, *, frame_features=None,
                   memory=None):
        """As :meth:`PolicyNet.act_memory`: ``(action, logp, value, memory_out (B, M))``."""
        mean, value, memory_out = self._forward(depth_m, velocity, goal, frame_features,
                                                memory)
        log_std = self._log_std
        if deterministic:
            action = mean
            logp = (-log_std - _HALF_LOG_2PI).sum().expand(mean.shape[0]).clone()
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            action = torch.addcmul(mean, noise, log_std.exp())
            # log N(a; mean, std) with (a - mean) / std == noise exactly
            logp = (-0.5 * noise.square() - log_std - _HALF_LOG_2PI).sum(-1)
        return action, logp, value, memory_out

    @torch.no_grad()
    def value(self, depth_m, velocity, goal, *, frame_features=None,
              memory=None) -> torch.Tensor:
        return self._forward(depth_m, velocity, goal, frame_features, memory)[1]



# --------------------------------------------------------------------------- onnxruntime

ACTING_BACKENDS = ("onnxruntime", "torch")
_OPSET = 18


def make_acting(net: PolicyNet, backend: str = "onnxruntime") -> ActingNet:
    """The acting view of ``net`` for ``backend`` (``rollout.inference``): ``"onnxruntime"``
    (:class:`OrtActingNet`) or ``"torch"`` (:class:`ActingNet`)."""
    if backend == "torch":
        return ActingNet(net)
    if backend == "onnxruntime":
        return OrtActingNet(net)
    raise ValueError(f"inference={backend!r}; allowed: {' | '.join(ACTING_BACKENDS)}")


class OrtActingNet(ActingNet):
    """:class:`ActingNet`'s function run by ONNX Runtime: one ``session.run`` per call.

    At the few to few dozen robots per call of a rollout step, the torch path still makes
    ~40 operator calls, each with its own dispatch and setup; ONNX Runtime runs the same
    graph from one call with pre-packed weights and fused conv + ReLU (measured 2.5-4x faster
    than the torch path per call for the per-frame net, 1.5-2x for the stacked one:
    ``benchmarks/acting_batch.py``). The graphs are built here, layer by layer, from the
    net's weights (no exporter, a few milliseconds); :meth:`refresh` rebuilds the sessions
    from the net's current weights (~10-20 ms, once per weights update in a worker).
    The noise is drawn in torch, from the same generator as the torch path, and fed to the
    graph, which adds it and computes the log-probability: both backends draw the same
    actions up to float32 rounding, and a step is one ``torch.randn`` and one run.

    Graphs: ``encode`` (per-frame net): ``frames_m (n, H, W)`` -> ``features (n, F)``;
    ``heads``: ``frame_features (B, history, F)`` (per-frame) or ``depth_m (B, history, H, W)``
    (stacked), ``velocity (B, 2)``, ``goal (B, 2)``, ``noise (B, 2)`` -> ``mean (B, 2)``,
    ``value (B,)``, ``action (B, 2)``, ``logp (B,)``; with a recurrent core also
    ``memory_in (B, M)`` -> ``memory_out (B, M)``.
    Threads: the calling process's torch intra-op threads at refresh (1 in a worker).
    """

    def __init__(self, net: PolicyNet):
        try:
            import onnx  # noqa: F401
            import onnxruntime  # noqa: F401
        except ImportError as e:  # a core dependency; say which option avoids it
            raise ImportError(f"rollout.inference = 'onnxruntime' needs onnx and onnxruntime "
                              f"({e}); install them or set rollout.inference = 'torch'") from e
        super().__init__(net)

    @torch.no_grad()
    def refresh(self) -> None:
        import onnxruntime as ort

        # (not ActingNet.refresh: the torch path's weight copies are never used here)
        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, torch.get_num_threads())
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # no busy-waiting pool threads between calls: they would take CPU from rendering
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.log_severity_level = 3
        sessions = {k: ort.InferenceSession(m.SerializeToString(), so,
                                            providers=["CPUExecutionProvider"])
                    for k, m in _onnx_graphs(self.net).items()}
        self._encode_sess = sessions.get("encode")
        self._heads_sess = sessions["heads"]
        self._step_sess = sessions.get("step")

    @torch.no_grad()
    def encode_frames(self, frames_m) -> torch.Tensor:
        if not self.per_frame:
            raise ValueError("encode_frames() needs encoder='per_frame'; this net is stacked")
        x = _f32(frames_m)
        if x.ndim != 3 or tuple(x.shape[1:]) != (self.net.height, self.net.width):
            raise ValueError(f"frames_m must have shape (n, {self.net.height}, "
                             f"{self.net.width}); got {tuple(x.shape)}")
        if x.shape[0] == 0:
            return torch.zeros(0, self.frame_features)
        (f,) = self._encode_sess.run(None, {"frames_m": x})
        return torch.from_numpy(f)

    def _feeds(self, depth_m, velocity, goal, frame_features) -> dict[str, np.ndarray]:
        feeds = {"velocity": _f32(velocity), "goal": _f32(goal)}
        if frame_features is not None:
            self._check_features(frame_features)
            feeds["frame_features"] = _f32(frame_features)
        else:
            d = _f32(depth_m)
            self._check_depth(d)
            if self.per_frame:
                b_ = d.shape[0]
                f = self.encode_frames(d.reshape(b_ * self.history, *d.shape[2:]))
                feeds["frame_features"] = f.numpy().reshape(b_, self.history, -1)
            else:
                feeds["depth_m"] = d
        return feeds

    def _feeds_memory(self, feeds: dict[str, np.ndarray], memory) -> list[str]:
        """Add ``memory_in`` to ``feeds`` (a net with a core); the extra output names."""
        memory = self._check_memory(memory, feeds["velocity"].shape[0])
        if memory is None:
            return []
        feeds["memory_in"] = _f32(memory)
        return ["memory_out"]

    def _memory_out(self, outs: list[np.ndarray], b: int) -> torch.Tensor:
        return torch.from_numpy(outs[0]) if outs else torch.zeros(b, 0)

    def _forward(self, depth_m, velocity, goal, frame_features, memory=None):
        feeds = self._feeds(depth_m, velocity, goal, frame_features)
        b = feeds["velocity"].shape[0]
        extra = self._feeds_memory(feeds, memory)
        if b == 0:
            return torch.zeros(0, 2), torch.zeros(0), torch.zeros(0, self.memory)
        feeds["noise"] = np.zeros((b, 2), np.float32)
        mean, value, *rest = self._heads_sess.run(["mean", "value", *extra], feeds)
        return torch.from_numpy(mean), torch.from_numpy(value), self._memory_out(rest, b)

    def _noise(self, b: int, deterministic: bool, generator) -> np.ndarray:
        return (np.zeros((b, 2), np.float32) if deterministic else
                torch.randn((b, 2), generator=generator).numpy())

    @torch.no_grad()
    def act_step(self, cache, slots, frames_m, restart, velocity, goal,
                 deterministic: bool = False, generator: torch.Generator | None = None):
        """:func:`act_on_new_frames` in one run of the ``step`` graph (per-frame net); a
        core's state comes from and goes back to ``cache``."""
        if not self.per_frame:
            raise ValueError("act_step() needs encoder='per_frame'; this net is stacked")
        slots = np.asarray(slots, np.int64)
        n = len(slots)
        if n == 0:
            return torch.zeros(0, 2), torch.zeros(0), torch.zeros(0)
        frames = _f32(frames_m)
        if frames.shape != (n, self.net.height, self.net.width):
            raise ValueError(f"frames_m must have shape ({n}, {self.net.height}, "
                             f"{self.net.width}); got {tuple(frames.shape)}")
        feeds = {"frames_m": frames, "previous": cache.previous(slots),
                 "restart": np.asarray(restart, bool).reshape(n, 1, 1),
                 "velocity": _f32(velocity), "goal": _f32(goal),
                 "noise": self._noise(n, deterministic, generator)}
        extra = self._feeds_memory(feeds, cache.memory_in(slots, restart)
                                   if self.memory else None)
        window, action, logp, value, *rest = self._step_sess.run(
            ["window", "action", "logp", "value", *extra], feeds)
        cache.store(slots, window)
        if rest:
            cache.store_memory(slots, rest[0])
        return torch.from_numpy(action), torch.from_numpy(logp), torch.from_numpy(value)

    @torch.no_grad()
    def act_memory(self, depth_m, velocity, goal, deterministic: bool = False,
                   generator: torch.Generator | None = None, *, frame_features=None,
                   memory=None):
        """As :meth:`ActingNet.act_memory`, with the sampling inside the graph: the noise is
        drawn here, from ``generator`` as the torch path draws it, and fed in."""
        feeds = self._feeds(depth_m, velocity, goal, frame_features)
        b = feeds["velocity"].shape[0]
        extra = self._feeds_memory(feeds, memory)
        if b == 0:
            return (torch.zeros(0, 2), torch.zeros(0), torch.zeros(0),
                    torch.zeros(0, self.memory))
        feeds["noise"] = self._noise(b, deterministic, generator)
        action, logp, value, *rest = self._heads_sess.run(
            ["action", "logp", "value", *extra], feeds)
        return (torch.from_numpy(action), torch.from_numpy(logp), torch.from_numpy(value),
                self._memory_out(rest, b))


def act_on_new_frames(net, cache, slots, frames_m, restart, velocity, goal,
                      deterministic: bool = False, generator: torch.Generator | None = None):
    """One rollout step of a per-frame net: each robot's newest ``(n, H, W)`` frame (metres)
    goes into its window in ``cache`` (a :class:`~actors.policy.FrameFeatureCache`; ``restart``
    marks robots whose episode starts with it) and the robots act on their windows. Returns
    ``(action, logp, value)`` as :meth:`ActingNet.act`. A net with a recurrent core acts
    from each robot's state in ``cache`` (:meth:`~actors.policy.FrameFeatureCache.memory_in`:
    zeros at a restart) and the new state goes back there. An :class:`OrtActingNet` does it
    all in one run; any other view (or the net itself) pushes, then acts."""
    step = getattr(net, "act_step", None)
    if step is not None:
        return step(cache, slots, frames_m, restart, velocity, goal, deterministic, generator)
    feats = cache.push(slots, frames_m, restart)
    if not cache.memory:
        return net.act(None, velocity, goal, deterministic=deterministic, generator=generator,
                       frame_features=feats)
    action, logp, value, memory = net.act_memory(
        None, velocity, goal, deterministic=deterministic, generator=generator,
        frame_features=feats, memory=cache.memory_in(slots, restart))
    cache.store_memory(slots, memory)
    return action, logp, value


def _f32(x) -> np.ndarray:
    """A C-contiguous float32 numpy array of a tensor or array (no copy when it is one)."""
    if isinstance(x, torch.Tensor):
        x = x.detach().numpy()
    return np.ascontiguousarray(x, dtype=np.float32)


def _onnx_graphs(net: PolicyNet) -> dict[str, Any]:
    """ONNX models of ``net``'s current weights, node for node as ``PolicyNet``:

    - ``encode`` (per-frame): ``frames_m (n, H, W)`` -> ``features (n, F)``;
    - ``heads``: ``frame_features (B, history, F)`` or ``depth_m (B, history, H, W)``,
      ``velocity``, ``goal``, ``noise (B, 2)`` -> ``mean``, ``value``, ``action``, ``logp``;
    - ``step`` (per-frame): one rollout step, ``frames_m (n, H, W)`` (each robot's new
      frame), ``previous (n, history - 1, F)`` (its cached window without the oldest
      entry), ``restart (n, 1, 1)`` (bool: the episode starts with this frame, so the
      window is the new frame's features ``history`` times), velocity, goal, noise ->
      ``window (n, history, F)`` and the heads' outputs.

    With a recurrent core (``net.memory`` = M > 0) ``heads`` and ``step`` also take
    ``memory_in (B, M)`` and give ``memory_out (B, M)``: torch's ``GRUCell`` from Gemm,
    Sigmoid, Tanh, Mul, Add and Sub (torch's order), and the mean and value heads read
    ``memory_out``.
    """
    from onnx import TensorProto, helper, numpy_helper

    f32 = TensorProto.FLOAT
    H, W, L = net.height, net.width, net.history

    class G:  # one graph's nodes and initializers
        def __init__(self):
            self.nodes: list = []
            self.inits: dict[str, Any] = {}

        def const(self, name: str, t) -> str:
            a = t.detach().float().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)
            dtype = np.int64 if a.dtype.kind in "iu" else np.float32  # shapes and axes: int
            self.inits[name] = numpy_helper.from_array(np.ascontiguousarray(a, dtype), name)
            return name

        def node(self, op: str, inputs: list[str], output: str, **attrs) -> str:
            self.nodes.append(helper.make_node(op, inputs, [output], **attrs))
            return output

        def dense(self, x: str, layer: nn.Linear, name: str, relu: bool = True) -> str:
            w, b = self.const(f"{name}_w", layer.weight), self.const(f"{name}_b", layer.bias)
            y = self.node("Gemm", [x, w, b], f"{name}_y" if relu else name, transB=1)
            return self.node("Relu", [y], name) if relu else y

        def conv_stack(self, x: str, prefix: str) -> str:
            convs = [m for m in net.conv if isinstance(m, nn.Conv2d)]
            for k, c in enumerate(convs):
                w, b = self.const(f"{prefix}w{k}", c.weight), self.const(f"{prefix}b{k}", c.bias)
                x = self.node("Conv", [x, w, b], f"{prefix}c{k}",
                              kernel_shape=list(c.kernel_size), strides=list(c.stride))
                x = self.node("Relu", [x], f"{prefix}r{k}")
            return self.node("Flatten", [x], f"{prefix}flat", axis=1)

        def model(self, inputs, outputs, name):
            g = helper.make_graph(self.nodes, name, inputs, outputs, list(self.inits.values()))
            m = helper.make_model(g, opset_imports=[helper.make_opsetid("", _OPSET)],
                                  producer_name="depthswarm.actors.acting")
            m.ir_version = 8
            return m

    def encode(g: G) -> str:
        """frames_m -> features"""
        x = g.node("Mul", ["frames_m", g.const("inv_range", np.float32(1.0 / net.max_range_m))],
                   "x_scaled")
        x = g.node("Unsqueeze", [x, g.const("axis1", np.array([1], np.int64))], "x_img")
        return g.dense(g.conv_stack(x, "enc_"), net.frame_fc[0], "features")

    def heads(g: G, depth: str) -> None:
        """depth (frame_features or depth_m), velocity, goal, noise -> the four outputs"""
        if net.per_frame:
            x = g.dense(g.node("Flatten", [depth], "ff_flat", axis=1), net.conv_fc[0], "depth_x")
        else:
            x = g.node("Mul", [depth, g.const("inv_range", np.float32(1.0 / net.max_range_m))],
                       "d_scaled")
            x = g.dense(g.conv_stack(x, "st_"), net.conv_fc[0], "depth_x")
        # state: [v_lin / LINEAR_MAX, v_ang / ANGULAR_MAX, dist / GOAL_SCALE_M, sin, cos]
        vel = g.node("Mul", ["velocity", g.const("vel_scale", np.array(
            [1.0 / LINEAR_MAX, 1.0 / ANGULAR_MAX], np.float32))], "vel_s")
        g.nodes.append(helper.make_node("Split", ["goal", g.const("split11", np.array(
            [1, 1], np.int64))], ["goal_d", "goal_b"], axis=1))
        dist = g.node("Mul", ["goal_d", g.const("goal_scale", np.float32(1.0 / GOAL_SCALE_M))],
                      "goal_ds")
        state = g.node("Concat", [vel, dist, g.node("Sin", ["goal_b"], "goal_sin"),
                                  g.node("Cos", ["goal_b"], "goal_cos")], "state", axis=1)
        s = g.dense(g.dense(state, net.state_fc[0], "state_h1"), net.state_fc[2], "state_h2")
        h = g.dense(g.node("Concat", [x, s], "merged_in", axis=1), net.merge[0], "merged")
        if net.memory:
            h = gru(g, h)
        raw = g.dense(h, net.mean_head, "raw_mean", relu=False)
        raw_value = g.dense(h, net.value_head, "raw_value", relu=False)
        g.nodes.append(helper.make_node("Split", [raw, g.const("split11", np.array(
            [1, 1], np.int64))], ["raw_lin", "raw_ang"], axis=1))
        lin = g.node("Mul", [g.node("Sigmoid", ["raw_lin"], "sig_lin"),
                             g.const("lin_max", np.float32(LINEAR_MAX))], "mean_lin")
        ang = g.node("Mul", [g.node("Tanh", ["raw_ang"], "tanh_ang"),
                             g.const("ang_max", np.float32(ANGULAR_MAX))], "mean_ang")
        mean = g.node("Concat", [lin, ang], "mean", axis=1)
        g.node("Reshape", [raw_value, g.const("shape_b", np.array([-1], np.int64))], "value")
        # sampling from fed noise: action = mean + noise * std, and its Gaussian
        # log-probability sum(-noise^2 / 2 - log_std - log(2 pi) / 2) ((a - mean) / std == noise)
        log_std = net.log_std.detach()
        g.node("Add", [mean, g.node("Mul", ["noise", g.const("std", log_std.exp())], "scaled")],
               "action")
        half_sq = g.node("Mul", [g.node("Mul", ["noise", "noise"], "noise_sq"),
                                 g.const("minus_half", np.float32(-0.5))], "half_sq")
        terms = g.node("Sub", [half_sq, g.const("log_norm", log_std + _HALF_LOG_2PI)],
                       "logp_terms")
        g.node("ReduceSum", [terms, g.const("axes1", np.array([1], np.int64))], "logp",
               keepdims=0)

    def gru(g: G, h: str) -> str:
        """h, memory_in -> memory_out: r = sigmoid(x_r + h_r), z = sigmoid(x_z + h_z),
        n = tanh(x_n + r * h_n), out = (1 - z) * n + z * memory_in (torch's GRUCell)."""
        c, k = net.gru, net.memory
        gi = g.node("Gemm", [h, g.const("gru_wih", c.weight_ih), g.const("gru_bih", c.bias_ih)],
                    "gru_gi", transB=1)
        gh = g.node("Gemm", ["memory_in", g.const("gru_whh", c.weight_hh),
                             g.const("gru_bhh", c.bias_hh)], "gru_gh", transB=1)
        sizes = g.const("split_gates", np.array([k, k, k], np.int64))
        g.nodes.append(helper.make_node("Split", [gi, sizes], ["gi_r", "gi_z", "gi_n"], axis=1))
        g.nodes.append(helper.make_node("Split", [gh, sizes], ["gh_r", "gh_z", "gh_n"], axis=1))
        r = g.node("Sigmoid", [g.node("Add", ["gi_r", "gh_r"], "gate_r_in")], "gate_r")
        z = g.node("Sigmoid", [g.node("Add", ["gi_z", "gh_z"], "gate_z_in")], "gate_z")
        n = g.node("Tanh", [g.node("Add", ["gi_n", g.node("Mul", [r, "gh_n"], "gate_rh")],
                                   "gate_n_in")], "gate_n")
        # n + z * (memory_in - n): torch's own order of the same sum
        step = g.node("Mul", [z, g.node("Sub", ["memory_in", n], "gru_diff")], "gru_step")
        # onnxruntime's float32 Tanh and Sigmoid reach 1 + 2 ulp for large inputs (torch's
        # stay <= 1); the state is a convex mix of tanh outputs, in [-1, 1] as the wire asks
        return g.node("Clip", [g.node("Add", [n, step], "gru_out"),
                               g.const("minus_one", np.float32(-1.0)),
                               g.const("plus_one", np.float32(1.0))], "memory_out")

    def info(name, shape):
        return helper.make_tensor_value_info(name, f32, shape)

    state_in = [info("velocity", ["B", 2]), info("goal", ["B", 2]), info("noise", ["B", 2])]
    outs = [info("mean", ["B", 2]), info("value", ["B"]), info("action", ["B", 2]),
            info("logp", ["B"])]
    if net.memory:
        state_in.append(info("memory_in", ["B", net.memory]))
        outs.append(info("memory_out", ["B", net.memory]))
    out: dict[str, Any] = {}
    g = G()
    if net.per_frame:
        heads(g, "frame_features")
        out["heads"] = g.model([info("frame_features", ["B", L, net.frame_features]),
                                *state_in], outs, "heads")
        g = G()
        encode(g)
        out["encode"] = g.model([info("frames_m", ["B", H, W])],
                                [info("features", ["B", net.frame_features])], "encode")
        g = G()
        f = g.node("Unsqueeze", [encode(g), g.const("axis1", np.array([1], np.int64))],
                   "new_feature")
        shifted = g.node("Concat", ["previous", f], "shifted", axis=1)
        tiled = g.node("Expand", [f, g.const("window_shape", np.array(
            [1, L, 1], np.int64))], "tiled")
        g.node("Where", ["restart", tiled, shifted], "window")
        heads(g, "window")
        out["step"] = g.model(
            [info("frames_m", ["B", H, W]), info("previous", ["B", L - 1, net.frame_features]),
             helper.make_tensor_value_info("restart", TensorProto.BOOL, ["B", 1, 1]),
             *state_in], [info("window", ["B", L, net.frame_features]), *outs], "step")
    else:
        heads(g, "depth_m")
        out["heads"] = g.model([info("depth_m", ["B", L, H, W]), *state_in], outs, "heads")
    return out
