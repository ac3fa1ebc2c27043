"""Baseline controllers that need no learning: what the field used before depth-based RL.

- :class:`StraightController` turns toward the goal and drives at full speed. It has no
  avoidance at all, so its collision rate shows how much avoidance a scene demands.
- :class:`OrcaController` is privileged: it sees every neighbour's exact position and velocity
  (which a depth camera never gives) and picks velocities with Optimal Reciprocal Collision
  Avoidance (van den Berg, Guy, Lin, Manocha, "Reciprocal n-Body Collision Avoidance", ISRR
  2011), with the arena walls as static half-planes. The holonomic ORCA velocity is tracked by
  the unicycle with a heading controller, which is why the radius is inflated a little.

Both take a :class:`envsim.SwarmEnv` and return actions of shape (n, 2).
"""

from __future__ import annotations

import math

import numpy as np

from envsim import SwarmEnv
from envsim import constants as C

V_MAX = C.LINEAR_VEL_MAX
W_MAX = C.ANGULAR_VEL_MAX


def _track(env: SwarmEnv, v_des: np.ndarray, heading_gain: float = 2.0) -> np.ndarray:
    """Unicycle commands that follow desired planar velocities ``v_des`` (n, 2)."""
    pose = env.poses()
    speed = np.hypot(v_des[:, 0], v_des[:, 1])
    want = np.arctan2(v_des[:, 1], v_des[:, 0])
    err = (want - pose[:, 2] + np.pi) % (2 * np.pi) - np.pi
    w = np.clip(heading_gain * err, -W_MAX, W_MAX)
    # Drive only roughly toward the desired direction; turn in place when facing away.
    v = np.clip(speed * np.maximum(np.cos(err), 0.0) ** 2, 0.0, V_MAX)
    v = np.where(speed < 1e-6, 0.0, v)
    return np.stack([v, np.where(speed < 1e-6, 0.0, w)], axis=1).astype(np.float32)


def _preferred(env: SwarmEnv) -> np.ndarray:
    """Velocity toward the goal at full speed, slowing inside the last metre."""
    d = env.goals - env.poses()[:, :2]
    dist = np.hypot(d[:, 0], d[:, 1])[:, None]
    return d / np.maximum(dist, 1e-9) * np.minimum(V_MAX, np.maximum(dist, 0.05) * 1.5)


class StraightController:
    """Face the goal and drive straight at it, ignoring everyone."""

    name = "straight"

    def reset(self, env: SwarmEnv) -> None:
        pass

    def act(self, env: SwarmEnv) -> np.ndarray:
        return _track(env, _preferred(env))


class OrcaController:
    """ORCA with exact neighbour states (privileged), walls as half-planes.

    Args:
        time_horizon_s: how far ahead collisions with other robots are avoided.
        wall_horizon_s: the same for walls and obstacles' bounding half-planes.
        radius_margin_m: added to the robot radius to absorb unicycle tracking error.
    """

    name = "orca"

    def __init__(self, time_horizon_s: float = 1.5, wall_horizon_s: float = 1.0,
                 radius_margin_m: float = 0.08, right_hand_rad: float = 0.35,
                 seed: int = 0):
        self.tau = time_horizon_s
        self.tau_wall = wall_horizon_s
        self.r = C.ROBOT_RADIUS_M + radius_margin_m
        self.right_hand = right_hand_rad
        self._rng = np.random.default_rng(seed)

    def reset(self, env: SwarmEnv) -> None:
        pass

    def act(self, env: SwarmEnv) -> np.ndarray:
        pose = env.poses()
        p = pose[:, :2]
        vel_cmd = env._vel  # previous [v, w] per robot
        v = np.stack([vel_cmd[:, 0] * np.cos(pose[:, 2]), vel_cmd[:, 0] * np.sin(pose[:, 2])], 1)
        pref = _preferred(env)
        alive = env.alive
        # Symmetric crossings deadlock pure ORCA (everyone slows to zero at the centre). Two
        # conventions break the symmetry: keep right (rotate the preferred velocity clockwise
        # while a neighbour is near and ahead) and RVO2's tiny random perturbation.
        for i in np.flatnonzero(alive):
            rel = p[alive] - p[i]
            dist = np.hypot(rel[:, 0], rel[:, 1])
            ahead = rel @ (pref[i] / max(np.linalg.norm(pref[i]), 1e-9))
            if np.any((dist > 1e-9) & (dist < 2.5) & (ahead > 0.3 * dist)):
                c, sn = math.cos(-self.right_hand), math.sin(-self.right_hand)
                pref[i] = [c * pref[i, 0] - sn * pref[i, 1], sn * pref[i, 0] + c * pref[i, 1]]
            ang = self._rng.uniform(0, 2 * np.pi)
            pref[i] += 1e-3 * np.array([math.cos(ang), math.sin(ang)])
        half = env.spec.arena_side_m / 2.0
        out = np.zeros_like(pref)
        for i in np.flatnonzero(alive):
            # Walls first: hard constraints that the 3-D fallback never relaxes. Never close
            # on a wall faster than the gap allows within tau_wall.
            lines = []
            for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
                gap = max(half - sign * p[i, axis] - self.r, 0.0)
                n = np.zeros(2)
                n[axis] = -sign  # the allowed side's normal (points away from the wall)
                lines.append((-n * gap / self.tau_wall, np.array([n[1], -n[0]])))
            n_walls = len(lines)
            for j in np.flatnonzero(alive):
                if j != i:
                    lines.append(self._orca_line(p[j] - p[i], v[i] - v[j], v[i], 2 * self.r,
                                                 env.dt))
            out[i] = _solve(lines, n_walls, pref[i], V_MAX)
        return _track(env, out)

    def _orca_line(self, rel_p, rel_v, v_i, radius, dt):
        dist_sq = rel_p @ rel_p
        r_sq = radius * radius
        inv_tau = 1.0 / self.tau
        if dist_sq > r_sq:
            w = rel_v - inv_tau * rel_p
            w_len_sq = w @ w
            dot = w @ rel_p
            if dot < 0.0 and dot * dot > r_sq * w_len_sq:
                w_len = math.sqrt(w_len_sq)
                unit_w = w / w_len
                direction = np.array([unit_w[1], -unit_w[0]])
                u = (radius * inv_tau - w_len) * unit_w
            else:
                leg = math.sqrt(dist_sq - r_sq)
                if rel_p[0] * w[1] - rel_p[1] * w[0] > 0.0:
                    direction = np.array([rel_p[0] * leg - rel_p[1] * radius,
                                          rel_p[0] * radius + rel_p[1] * leg]) / dist_sq
                else:
                    direction = -np.array([rel_p[0] * leg + rel_p[1] * radius,
                                           -rel_p[0] * radius + rel_p[1] * leg]) / dist_sq
                u = (rel_v @ direction) * direction - rel_v
        else:  # already overlapping: separate within one step
            inv_dt = 1.0 / dt
            w = rel_v - inv_dt * rel_p
            w_len = math.sqrt(w @ w)
            unit_w = w / max(w_len, 1e-9)
            direction = np.array([unit_w[1], -unit_w[0]])
            u = (radius * inv_dt - w_len) * unit_w
        return v_i + 0.5 * u, direction


def _solve(lines, n_hard, pref, v_max):
    """2-D linear program of RVO2 (``linearProgram2``/``3``): the velocity closest to ``pref``
    on the allowed (left) side of every line, within speed ``v_max``; when infeasible, the
    velocity that violates the soft (robot) lines least while keeping the first ``n_hard``."""
    ok, result = _lp2(lines, v_max, pref, False)
    if ok < len(lines):
        result = _lp3(lines, n_hard, ok, v_max, result)
    return result


def _det(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _lp1(lines, k, radius, opt, direction_opt):
    point, direction = lines[k]
    dot = point @ direction
    disc = dot * dot + radius * radius - point @ point
    if disc < 0.0:
        return None
    s = math.sqrt(disc)
    t_left, t_right = -dot - s, -dot + s
    for i in range(k):
        pi, di = lines[i]
        denom = _det(direction, di)
        numer = _det(di, point - pi)
        if abs(denom) <= 1e-9:
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if opt @ direction > 0.0 else t_left
    else:
        t = np.clip(direction @ (opt - point), t_left, t_right)
    return point + t * direction


def _lp2(lines, radius, opt, direction_opt):
    if direction_opt:
        result = opt * radius
    elif opt @ opt > radius * radius:
        result = opt / np.linalg.norm(opt) * radius
    else:
        result = opt.copy()
    for i, (point, direction) in enumerate(lines):
        if _det(direction, point - result) > 0.0:
            new = _lp1(lines, i, radius, opt, direction_opt)
            if new is None:
                return i, result
            result = new
    return len(lines), result


def _lp3(lines, n_hard, begin, radius, result):
    distance = 0.0
    for i in range(begin, len(lines)):
        pi, di = lines[i]
        if _det(di, pi - result) > distance:
            proj = list(lines[:n_hard])
            for j in range(n_hard, i):
                pj, dj = lines[j]
                det = _det(di, dj)
                if abs(det) <= 1e-9:
                    if di @ dj > 0.0:
                        continue
                    point = 0.5 * (pi + pj)
                else:
                    point = pi + (_det(dj, pi - pj) / det) * di
                d = dj - di
                proj.append((point, d / max(np.linalg.norm(d), 1e-12)))
            opt = np.array([-di[1], di[0]])
            ok, new = _lp2(proj, radius, opt, True)
            if ok >= len(proj):
                result = new
            distance = _det(di, pi - result)
    return result


CONTROLLERS = {"straight": StraightController, "orca": OrcaController}
