"""PPO math as pure functions, CleanRL style (``cleanrl/ppo_continuous_action.py``).

Rows are the agent-steps of a ``TrajectoryBatch``: slot-major, then time. The next row of the
same slot is the next step of the same robot unless the row ends its run of steps:

- ``terminated``: the episode ended for real (goal, collision); the next value is 0.
- ``cut`` (truncated at ``max_steps``, or the last row of its slot in the fragment without
  being terminal): the episode goes on beyond what we see, so the next value is the
  ``bootstrap`` value of the state after the row ("The 37 implementation details of PPO",
  Huang et al. 2022, core detail 5 on GAE's value bootstrap; Pardo et al. 2018 on time
  limits).

``terminated`` wins when a row is both. Returns and advantages are computed in float64 with a
``reversed(range(N))`` loop like CleanRL's, which reads as the recursion it implements.
"""

from __future__ import annotations

import numpy as np
import torch


def _next_value(i: int, values: np.ndarray, terminated: np.ndarray, cut: np.ndarray,
                bootstrap: np.ndarray) -> tuple[float, bool]:
    """Value of the state after row ``i`` and whether the recursion continues into row i+1."""
    if terminated[i]:
        return 0.0, False
    if cut[i]:
        return float(bootstrap[i]), False
    return float(values[i + 1]), True


def gae(rewards: np.ndarray, values: np.ndarray, terminated: np.ndarray,
        truncated_or_fragment_end: np.ndarray, bootstrap_values: np.ndarray,
        gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation (Schulman et al. 2016) over ragged slot-major rows.

    ``delta_t = r_t + gamma * V(s_{t+1}) - V(s_t)`` and
    ``A_t = delta_t + gamma * lam * A_{t+1}``, where ``V(s_{t+1})`` is 0 after a terminal row,
    ``bootstrap_values[t]`` after a truncated or fragment-final row, else ``values[t+1]``; the
    recursion restarts at every episode or fragment end (CleanRL's ``nextnonterminal``).
    Returns ``(advantages, returns)`` as float32 with ``returns = advantages + values``
    (the value target, CleanRL's ``b_returns``).
    """
    n = len(rewards)
    terminated = np.asarray(terminated, bool)
    cut = np.asarray(truncated_or_fragment_end, bool)
    _check_last(terminated, cut)
    adv = np.zeros(n, np.float64)
    last = 0.0
    for t in reversed(range(n)):
        next_v, chained = _next_value(t, values, terminated, cut, bootstrap_values)
        delta = float(rewards[t]) + gamma * next_v - float(values[t])
        last = delta + gamma * lam * (last if chained else 0.0)
        adv[t] = last
    returns = adv + np.asarray(values, np.float64)
    return adv.astype(np.float32), returns.astype(np.float32)


def monte_carlo_returns(rewards: np.ndarray, terminated: np.ndarray,
                        truncated_or_fragment_end: np.ndarray, bootstrap_values: np.ndarray,
                        gamma: float) -> np.ndarray:
    """Discounted returns ``G_t = r_t + gamma * G_{t+1}`` (Algorithm 1's "Monte-Carlo estimate
    of rewards", PPO-PyTorch's reversed loop), float32.

    ``G`` restarts at 0 after a terminal row and at ``bootstrap_values[t]`` after a truncated or
    fragment-final row (PPO-PyTorch treats the buffer end as an episode end; we bootstrap it).
    The advantage is ``G - V``; this equals :func:`gae` with ``lam = 1``.
    """
    n = len(rewards)
    terminated = np.asarray(terminated, bool)
    cut = np.asarray(truncated_or_fragment_end, bool)
    _check_last(terminated, cut)
    out = np.zeros(n, np.float64)
    g = 0.0
    for t in reversed(range(n)):
        if terminated[t]:
            g = 0.0
        elif cut[t]:
            g = float(bootstrap_values[t])
        g = float(rewards[t]) + gamma * g
        out[t] = g
    return out.astype(np.float32)


def _check_last(terminated: np.ndarray, cut: np.ndarray) -> None:
    if len(terminated) and not (terminated[-1] or cut[-1]):
        raise ValueError("the last row must be terminal or cut (truncated / fragment end); "
                         "rows are ragged slot-major and every slot's last row ends its run")


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Advantage normalisation per minibatch (the 37 details, core detail 7): zero mean and
    unit std."""
    if x.numel() < 2:
        return x - x.mean()
    return (x - x.mean()) / (x.std() + eps)


def clipped_surrogate(new_logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor,
                      clip: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """PPO's clipped objective as a loss to minimise (Schulman et al. 2017, Eq. 7; core detail 8):

    ``max(-A * r, -A * clip(r, 1 - eps, 1 + eps)).mean()`` with ``r = exp(new - old)``.
    Returns ``(loss, ratio, logratio)``; the last two feed the diagnostics.
    """
    logratio = new_logp - old_logp
    ratio = logratio.exp()
    pg1 = -advantages * ratio
    pg2 = -advantages * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)
    return torch.max(pg1, pg2).mean(), ratio, logratio


def value_loss(new_values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """``0.5 * (V - R)^2`` averaged. Unclipped: value clipping does not help and can hurt
    (Andrychowicz et al. 2021; the 37 details, core detail 9, say the same)."""
    return 0.5 * ((new_values - returns) ** 2).mean()


def entropy(dist: torch.distributions.Distribution) -> torch.Tensor:
    """Mean over rows of the entropy summed over action dimensions."""
    return dist.entropy().sum(-1).mean()


@torch.no_grad()
def approx_kl(logratio: torch.Tensor) -> torch.Tensor:
    """KL(old || new) estimated as ``((r - 1) - log r).mean()``: unbiased and never negative
    (Schulman, "Approximating KL divergence", 2020; CleanRL's ``approx_kl``; core detail 12)."""
    return ((logratio.exp() - 1.0) - logratio).mean()


@torch.no_grad()
def clipfrac(ratio: torch.Tensor, clip: float) -> torch.Tensor:
    """Fraction of rows whose ratio the clip touched (CleanRL's ``clipfracs``)."""
    return ((ratio - 1.0).abs() > clip).float().mean()


def explained_variance(y_pred: np.ndarray, y_true: np.ndarray) -> float:
    """``1 - Var[y - y_pred] / Var[y]``: 1 is perfect, 0 is no better than a constant, NaN when
    the targets are constant (CleanRL's ``explained_var``)."""
    y_pred = np.asarray(y_pred, np.float64)
    y_true = np.asarray(y_true, np.float64)
    var_y = np.var(y_true)
    return float("nan") if var_y == 0 else float(1.0 - np.var(y_true - y_pred) / var_y)


def linear_lr(lr: float, agent_steps: int, total_steps: int, final_frac: float = 0.0) -> float:
    """CleanRL's ``anneal_lr``, by agent-steps: ``lr`` at the start, ``final_frac * lr`` once
    ``total_steps`` are trained (and after)."""
    frac = 1.0 - min(max(agent_steps / max(total_steps, 1), 0.0), 1.0)
    return lr * (final_frac + (1.0 - final_frac) * frac)
