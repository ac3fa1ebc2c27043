"""Privileged ORCA baseline with static obstacles: the controller behind ``--policy orca``.

:class:`OrcaController` sees every neighbour's exact position and velocity (which a depth
camera never gives) and the exact obstacle geometry, and picks velocities with Optimal
Reciprocal Collision Avoidance (van den Berg, Guy, Lin, Manocha, "Reciprocal n-Body Collision
Avoidance", ISRR 2011). Two backends compute the same kind of velocity:

- ``"rvo2"``: the reference RVO2 library through the ``pyrvo`` bindings, with the obstacles
  (cylinders as circumscribed 16-gons, boxes as their 4 corners) and the arena walls (4 boxes
  around the arena) as RVO2 polygon obstacles;
- ``"numpy"``: the project's own ORCA (RVO2's linear programs ported to numpy), where the arena
  walls and every obstacle are hard half-planes: the tangent at the closest point of the
  obstacle, which the robot may approach no faster than its gap allows within
  ``wall_horizon_s``.

``"auto"`` (the default) picks ``rvo2`` when ``pyrvo`` imports and ``numpy`` otherwise.

ORCA alone stalls in front of an obstacle that lies on the straight line to the goal, and a
wall with a door hides the goal entirely, so the preferred velocity aims at a waypoint: the
first corner of the shortest path on a visibility graph over the obstacles' corners, inflated
by the robot radius plus a margin (:class:`Roadmap`). Robots meeting head-on in a gap too
narrow to pass each other comfortably (a door, two close pillars: a "gate", narrower than
``gate_width_m``) gridlock ORCA, so gates run one way at a time: robots in the gate, else the
nearest one coming, set the direction, and robots coming the other way wait
``GATE_HOLD_M`` back. Symmetric crossings deadlock pure ORCA too, so the preferred velocity
keeps right while a neighbour is near and ahead, plus RVO2's tiny random perturbation (seeded
per episode from its starts, so runs are deterministic). The
holonomic ORCA velocity is tracked by the unicycle with a heading controller (:func:`track`),
which is why the radius is inflated a little, and a last filter slows a robot whose next step
would touch a wall or an obstacle.

Everything is read from the env at every ``reset`` / ``act`` (``env.spec``, ``env.alive``,
``env.goals``): the scene may change between episodes and robots that left are ignored.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from envsim import SwarmEnv
from envsim import constants as C
from envsim.route import (
    Roadmap,
    _arena_walls,
    _crossing,
    _gate_frame,
    closest_points,
    obstacle_polygon,
)

try:  # the reference RVO2 library; optional, the numpy ORCA below is the fallback
    import pyrvo
except ImportError:  # pragma: no cover - depends on the install
    pyrvo = None

V_MAX = C.LINEAR_VEL_MAX
W_MAX = C.ANGULAR_VEL_MAX
BACKENDS = ("auto", "rvo2", "numpy")
_PARK_M = 1e4  # where robots that left the episode are put in the RVO2 simulation
GATE_DEPTH_M = 0.8  # a robot this near a gate's line (and between its posts) is in it
GATE_APPROACH_M = 2.5  # robots this near a gate whose path crosses it are coming
GATE_HOLD_M = 1.5  # robots waiting for a gate back off to this far from its line
GUARD_NEAR_M = 0.05  # the guard turns robots this near a wall or an obstacle along it


def track(env: SwarmEnv, v_des: np.ndarray, heading_gain: float = 2.0) -> np.ndarray:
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


def toward(p: np.ndarray, target: np.ndarray, slow: np.ndarray | bool = True) -> np.ndarray:
    """Velocities from ``p`` (n, 2) toward ``target`` at full speed, slowing inside the last
    metre where ``slow`` (the target is the goal, not a waypoint)."""
    d = target - p
    dist = np.hypot(d[:, 0], d[:, 1])[:, None]
    speed = np.where(np.asarray(slow).reshape(-1, 1),
                     np.minimum(V_MAX, np.maximum(dist, 0.05) * 1.5), V_MAX)
    return d / np.maximum(dist, 1e-9) * speed


def preferred(env: SwarmEnv) -> np.ndarray:
    """Velocity toward the goal at full speed, slowing inside the last metre."""
    return toward(env.poses()[:, :2], env.goals)


# --------------------------------------------------------------------------- controller


class OrcaController:
    """ORCA with exact neighbour states and obstacle geometry (privileged).

    Args:
        time_horizon_s: how far ahead collisions with other robots are avoided.
        wall_horizon_s: the same for walls and obstacles.
        radius_margin_m: added to the robot radius to absorb unicycle tracking error.
        right_hand_rad: how far the preferred velocity turns right while a neighbour is ahead.
        seed: seeds the symmetry-breaking perturbation (mixed with each episode's starts).
        backend: ``"auto"`` (RVO2 through ``pyrvo`` if it imports, else numpy), ``"rvo2"`` or
            ``"numpy"`` (see the module docstring).
        waypoints: aim the preferred velocity along the shortest path round the obstacles
            and run narrow gaps one way at a time (off: straight at the goal, as plain ORCA).
        gate_width_m: gaps narrower than this (between obstacles, or an obstacle and a wall)
            are gates, run one way at a time.
    """

    name = "orca"

    def __init__(self, time_horizon_s: float = 1.5, wall_horizon_s: float = 1.0,
                 radius_margin_m: float = 0.08, right_hand_rad: float = 0.35,
                 seed: int = 0, backend: str = "auto", waypoints: bool = True,
                 gate_width_m: float = 1.5):
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r}; allowed: {' | '.join(BACKENDS)}")
        if backend == "rvo2" and pyrvo is None:
            raise ValueError("backend='rvo2' needs the pyrvo package (pip install pyrvo)")
        self.backend = ("rvo2" if pyrvo is not None else "numpy") if backend == "auto" \
            else backend
        self.tau = time_horizon_s
        self.tau_wall = wall_horizon_s
        self.r = C.ROBOT_RADIUS_M + radius_margin_m
        self.right_hand = right_hand_rad
        self.seed = seed
        self.waypoints = waypoints
        self.gate_width_m = gate_width_m
        self._rng = np.random.default_rng(seed)
        self._roadmap: Roadmap | None = None
        self._goals: np.ndarray | None = None
        self._cost: list[tuple[np.ndarray, np.ndarray]] = []
        self._claims = np.zeros(0)
        self._prev = np.zeros(0, dtype=np.int64)
        self._sim = None
        self._sim_key = None

    # ------------------------------------------------------------------ episode state

    def reset(self, env: SwarmEnv) -> None:
        key = zlib.crc32(np.ascontiguousarray(env.poses(), dtype=np.float64).tobytes())
        self._rng = np.random.default_rng([self.seed, key])
        self._goals = None  # re-plan for this episode's goals
        self._sync(env)

    def _sync(self, env: SwarmEnv) -> None:
        """Roadmap, costs to the goals and the RVO2 simulation for the env as it is now."""
        spec = env.spec
        if self._roadmap is None or not self._roadmap.matches(spec):
            self._roadmap = Roadmap(spec.obstacles, spec.arena_side_m,
                                    node_clearance_m=self.r + 0.15,
                                    check_clearance_m=self.r + 0.03,
                                    gate_width_m=self.gate_width_m)
            self._goals = None
        if self._goals is None or not np.array_equal(self._goals, env.goals):
            self._goals = env.goals.copy()
            self._cost = [self._roadmap.cost_to(g) for g in self._goals]
            self._prev = np.full(len(self._goals), -1, dtype=np.int64)
            self._claims = np.zeros(len(self._roadmap.gates))
        if self.backend == "rvo2":
            key = (env.n_agents, spec.obstacles, spec.arena_side_m, env.dt)
            if self._sim is None or self._sim_key != key:
                self._sim = self._build_sim(env)
                self._sim_key = key

    def _build_sim(self, env: SwarmEnv):
        sim = pyrvo.RVOSimulator(float(env.dt), 2.0 * V_MAX * self.tau + 2 * self.r,
                                 max(env.n_agents - 1, 1), self.tau, self.tau_wall, self.r,
                                 V_MAX)
        for i in range(env.n_agents):
            sim.add_agent((_PARK_M + 10.0 * i, _PARK_M))
        walls = _arena_walls(env.spec.arena_side_m)
        for o in (*walls, *env.spec.obstacles):
            sim.add_obstacle([tuple(v) for v in obstacle_polygon(o, 0.01, sides=16)])
        sim.process_obstacles()
        return sim

    # ------------------------------------------------------------------ acting

    def act(self, env: SwarmEnv) -> np.ndarray:
        self._sync(env)
        pose = env.poses()
        p = pose[:, :2]
        vel_cmd = env._vel  # previous [v, w] per robot
        v = np.stack([vel_cmd[:, 0] * np.cos(pose[:, 2]), vel_cmd[:, 0] * np.sin(pose[:, 2])], 1)
        alive = env.alive.copy()
        pref = self._preferred(p, env.goals, alive)
        # Symmetric crossings deadlock pure ORCA (everyone slows to zero at the centre). Two
        # conventions break the symmetry: keep right (rotate the preferred velocity clockwise
        # while a neighbour is near and ahead) and RVO2's tiny random perturbation.
        sees = self.sees(env)
        for i in np.flatnonzero(alive):
            rel = p[alive & sees[i]] - p[i]
            dist = np.hypot(rel[:, 0], rel[:, 1])
            ahead = rel @ (pref[i] / max(np.linalg.norm(pref[i]), 1e-9))
            if np.any((dist > 1e-9) & (dist < 2.5) & (ahead > 0.3 * dist)):
                c, sn = math.cos(-self.right_hand), math.sin(-self.right_hand)
                pref[i] = [c * pref[i, 0] - sn * pref[i, 1], sn * pref[i, 0] + c * pref[i, 1]]
            ang = self._rng.uniform(0, 2 * np.pi)
            if pref[i] @ pref[i] > 1e-12:  # not for a robot told to stand still
                pref[i] += 1e-3 * np.array([math.cos(ang), math.sin(ang)])
        if self.backend == "rvo2":
            out = self._rvo2(p, v, pref, alive)
        else:
            out = self._numpy(env, p, v, pref, alive, sees)
        cmd = track(env, out)
        cmd[~alive] = 0.0
        return self._guard(env, pose, cmd, alive)

    def _preferred(self, p: np.ndarray, goals: np.ndarray, alive: np.ndarray) -> np.ndarray:
        """Toward the goal, or the next waypoint round the obstacles; held back from a gate
        that robots are crossing the other way."""
        target = goals.astype(np.float64).copy()
        is_goal = np.ones(len(p), dtype=bool)
        rm = self._roadmap
        if not self.waypoints or rm is None:
            return toward(p, target, is_goal)
        legs: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(len(p))]
        for i in np.flatnonzero(alive):
            k = rm.waypoint(p[i], goals[i], self._cost[i][0], int(self._prev[i])) \
                if len(rm.nodes) else -1
            self._prev[i] = k
            if k >= 0:
                target[i], is_goal[i] = rm.nodes[k], False
                j = rm.after(k, *self._cost[i])
                legs[i] = [(p[i], target[i]), (target[i], goals[i] if j < 0 else rm.nodes[j])]
            else:
                legs[i] = [(p[i], target[i])]
        if len(self._claims) != len(rm.gates):
            self._claims = np.zeros(len(rm.gates))
        if not rm.gates:
            return toward(p, target, is_goal)
        geo = [_gate_frame(qa, qb) for qa, qb in rm.gates]
        in_zone = np.stack([alive & (np.abs((p - m) @ nrm) < GATE_DEPTH_M)
                            & (np.abs((p - m) @ t) < w / 2 + 0.1) for m, t, nrm, w in geo])
        # Each robot queues only for the first gate on its path, and never while it stands in
        # a gate: waiting for a later gate too, or inside one, lets two robots block each
        # other at two gates.
        first = np.full(len(p), -1, dtype=np.int64)
        for i in np.flatnonzero(alive & ~in_zone.any(axis=0)):
            best = np.inf
            for g, (qa, qb) in enumerate(rm.gates):
                along = 0.0
                for a, b in legs[i]:
                    t = _crossing(a, b, qa, qb)
                    if t is not None:
                        if along + t < best:
                            best, first[i] = along + t, g
                        break
                    along += float(np.hypot(*(b - a)))
        for g, (m, _t, nrm, _w) in enumerate(geo):
            side = (p - m) @ nrm
            heading = np.sign((goals - m) @ nrm)
            dist = np.hypot(*(p - m).T)
            coming = (first == g) & (dist < GATE_APPROACH_M) & (np.sign(side) != heading)
            # Robots in the gate, else the nearest coming, set the direction; it is kept while
            # robots keep coming that way. Robots coming the other way back off and wait.
            claim = 0.0
            for group in (in_zone[g], coming):
                if group.any():
                    idx = np.flatnonzero(group)
                    if self._claims[g] != 0 and np.any(heading[idx] == self._claims[g]):
                        claim = self._claims[g]
                    else:
                        claim = heading[idx[np.argmin(dist[idx])]]
                    break
            self._claims[g] = claim
            for i in np.flatnonzero(coming & (heading != claim)):
                back = max(GATE_HOLD_M - abs(side[i]), 0.0)
                target[i] = p[i] + nrm * np.sign(side[i]) * back if back > 0.1 else p[i]
                is_goal[i] = True
        return toward(p, target, is_goal)

    def _rvo2(self, p, v, pref, alive) -> np.ndarray:
        sim = self._sim
        for i in range(len(p)):
            if alive[i]:
                sim.set_agent_position(i, (float(p[i, 0]), float(p[i, 1])))
                sim.set_agent_velocity(i, (float(v[i, 0]), float(v[i, 1])))
                sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
            else:  # parked far apart, where nobody's neighbourhood reaches
                sim.set_agent_position(i, (_PARK_M + 10.0 * i, _PARK_M))
                sim.set_agent_velocity(i, (0.0, 0.0))
                sim.set_agent_pref_velocity(i, (0.0, 0.0))
        sim.do_step()
        out = np.zeros_like(pref)
        for i in np.flatnonzero(alive):
            out[i] = sim.get_agent_velocity(int(i)).to_tuple()
        return out

    def sees(self, env: SwarmEnv) -> np.ndarray:
        """(n, n) bool: which robots each robot takes into account (all of them; a
        field-of-view-limited controller narrows this)."""
        return np.ones((env.n_agents, env.n_agents), dtype=bool)

    def _numpy(self, env, p, v, pref, alive, sees) -> np.ndarray:
        half = env.spec.arena_side_m / 2.0
        obstacles = env.spec.obstacles
        near = [closest_points(o, p) for o in obstacles]
        out = np.zeros_like(pref)
        for i in np.flatnonzero(alive):
            # Walls and obstacles first: hard constraints that the 3-D fallback never relaxes.
            # Never close on one faster than the gap allows within tau_wall.
            lines = []
            for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
                gap = max(half - sign * p[i, axis] - self.r, 0.0)
                n = np.zeros(2)
                n[axis] = -sign  # the allowed side's normal (points away from the wall)
                lines.append((-n * gap / self.tau_wall, np.array([n[1], -n[0]])))
            for dist, normal in near:
                gap = max(float(dist[i]) - self.r, 0.0)
                if gap < V_MAX * self.tau_wall + 0.5:  # farther ones never bind
                    n = normal[i]
                    lines.append((-n * gap / self.tau_wall, np.array([n[1], -n[0]])))
            n_hard = len(lines)
            for j in np.flatnonzero(alive & sees[i]):
                if j != i:
                    lines.append(self._orca_line(p[j] - p[i], v[i] - v[j], v[i], 2 * self.r,
                                                 env.dt))
            out[i] = _solve(lines, n_hard, pref[i], V_MAX)
        return out

    def _guard(self, env: SwarmEnv, pose: np.ndarray, cmd: np.ndarray,
               alive: np.ndarray) -> np.ndarray:
        """Keep every robot 1 cm off the walls and obstacles, as the unicycle does not drive
        exactly the holonomic velocity ORCA chose: a robot within ``GUARD_NEAR_M`` of one and
        about to head into it turns to run along it instead, and any robot slows so that its
        next step (at either end of its turn) ends no nearer than 1 cm."""
        dt = env.dt
        p = pose[:, :2]
        gaps, normals = [], []
        half = env.spec.arena_side_m / 2.0
        for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            gaps.append(half - sign * p[:, axis])
            n = np.zeros((len(p), 2))
            n[:, axis] = -sign
            normals.append(n)
        for o in env.spec.obstacles:
            d, n = closest_points(o, p)
            gaps.append(d)
            normals.append(n)
        room = np.stack(gaps, 1) - C.ROBOT_RADIUS_M - 0.01  # (n, k)
        nrm = np.stack(normals, 1)  # (n, k, 2)
        th1 = pose[:, 2] + cmd[:, 1] * dt
        h1 = np.stack([np.cos(th1), np.sin(th1)], 1)
        into = np.einsum("nkd,nd->nk", nrm, h1)  # < 0: the turn ends heading into it
        for i in np.flatnonzero(alive):
            near = np.flatnonzero((room[i] < GUARD_NEAR_M) & (into[i] < 0))
            if len(near) and cmd[i, 0] > 0:
                k = near[np.argmin(room[i, near])]
                along = h1[i] - into[i, k] * nrm[i, k]  # the heading turned parallel to it
                err = (math.atan2(along[1], along[0]) - pose[i, 2] + np.pi) % (2 * np.pi) - np.pi
                cmd[i, 1] = np.clip(err / dt, -W_MAX, W_MAX)
        for th in (pose[:, 2], pose[:, 2] + cmd[:, 1] * dt):
            h = np.stack([np.cos(th), np.sin(th)], 1)
            closing = np.maximum(-np.einsum("nkd,nd->nk", nrm, h), 0.0)  # per metre driven
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(closing > 1e-6, np.maximum(room, 0.0) / (closing * dt), np.inf)
            cmd[:, 0] = np.minimum(cmd[:, 0], lim.min(axis=1))
        cmd[~alive] = 0.0
        return cmd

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


# --------------------------------------------------------------------------- linear programs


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


class OrcaFovController(OrcaController):
    """ORCA that knows only the robots its depth camera could see at this step: neighbours
    whose body lies (at least partly) inside the camera's horizontal field of view and range,
    with their exact positions and velocities; walls and obstacles stay known. Not a
    baseline a robot could run (it still reads exact states) but a bound on what a single
    forward camera's *instantaneous* view allows a reciprocal rule to do, against which the
    learned policy (which also remembers its last 10 frames) can be read.

    Args:
        fov_deg: horizontal field of view (default: the env camera's, 60°).
        range_m: sensing range (default: the Kinect's far clip, 4.5 m).
        other arguments as :class:`OrcaController` (the numpy backend is used: RVO2's
        simulator gives every agent every neighbour).
    """

    name = "orca_fov"

    def __init__(self, fov_deg: float | None = None, range_m: float | None = None,
                 **kwargs):
        kwargs.setdefault("backend", "numpy")
        if kwargs["backend"] != "numpy":
            raise ValueError("OrcaFovController runs the numpy backend only (RVO2's simulator "
                             "gives every agent every neighbour)")
        super().__init__(**kwargs)
        self.fov_deg, self.range_m = fov_deg, range_m

    def sees(self, env: SwarmEnv) -> np.ndarray:
        spec = env.depth_spec
        half_fov = math.radians(self.fov_deg or spec.hfov_deg) / 2.0
        rng = self.range_m or spec.max_range_m
        pose = env.poses()
        rel = pose[None, :, :2] - pose[:, None, :2]  # [i, j] = p_j - p_i
        dist = np.hypot(rel[..., 0], rel[..., 1])
        bearing = np.arctan2(rel[..., 1], rel[..., 0]) - pose[:, None, 2]
        bearing = np.abs(np.arctan2(np.sin(bearing), np.cos(bearing)))
        half_width = np.arcsin(np.clip(C.ROBOT_RADIUS_M / np.maximum(dist, 1e-9), 0.0, 1.0))
        out = (bearing - half_width <= half_fov) & (dist - C.ROBOT_RADIUS_M <= rng)
        np.fill_diagonal(out, True)
        return out
