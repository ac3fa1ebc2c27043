"""Static geometry for routing round a scene's walls and obstacles: convex polygons of the
obstacles, segment tests, and :class:`Roadmap`, a visibility graph over the obstacles' grown
corners with all-pairs shortest paths (the waypoints privileged ORCA follows, and the
``goal_input = "waypoint"`` observation of :class:`envsim.SwarmEnv`), plus the scene's narrow
gaps ("gates").
"""

from __future__ import annotations

import math

import numpy as np

from envsim import constants as C
from envsim.scenario import BoxObstacle, CylinderObstacle

ROUTE_MARGIN_M = 0.08  # added to the robot radius when planning round obstacles (ORCA's)

# --------------------------------------------------------------------------- geometry


def obstacle_polygon(o: BoxObstacle | CylinderObstacle, inflate: float = 0.0,
                     sides: int = 16) -> np.ndarray:
    """Counter-clockwise vertices (k, 2) of a convex polygon that contains ``o`` grown by
    ``inflate``: a box's 4 corners, a cylinder's circumscribed ``sides``-gon."""
    c = np.asarray(o.center, dtype=np.float64)
    if isinstance(o, CylinderObstacle):
        rad = (o.radius_m + inflate) / math.cos(math.pi / sides)
        a = 2 * np.pi * (np.arange(sides) + 0.5) / sides
        return c + rad * np.stack([np.cos(a), np.sin(a)], axis=1)
    hx, hy = o.half_size[0] + inflate, o.half_size[1] + inflate
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    cs, sn = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
    return c + local @ np.array([[cs, sn], [-sn, cs]])


def surface_distance(o: BoxObstacle | CylinderObstacle, p: np.ndarray) -> np.ndarray:
    """Signed distance (m,) from points ``p`` (m, 2) to the surface of ``o``: negative inside.
    The cheap half of :func:`closest_points` (no normals), for per-step rewards."""
    d = p - np.asarray(o.center, dtype=np.float64)
    if isinstance(o, CylinderObstacle):
        return np.hypot(d[:, 0], d[:, 1]) - o.radius_m
    cs, sn = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
    q = np.abs(np.stack([d[:, 0] * cs + d[:, 1] * sn, d[:, 1] * cs - d[:, 0] * sn],
                        axis=1)) - np.asarray(o.half_size, dtype=np.float64)
    return np.hypot(*np.maximum(q, 0.0).T) + np.minimum(np.maximum(q[:, 0], q[:, 1]), 0.0)


def closest_points(o: BoxObstacle | CylinderObstacle,
                   p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For points ``p`` (m, 2): the distance to the surface of ``o`` (0 inside) and the unit
    normal pointing from ``o`` to each point (the nearest face's outward normal inside)."""
    c = np.asarray(o.center, dtype=np.float64)
    d = p - c
    if isinstance(o, CylinderObstacle):
        r = np.hypot(d[:, 0], d[:, 1])
        n = np.where(r[:, None] > 1e-9, d / np.maximum(r, 1e-9)[:, None], [1.0, 0.0])
        return np.maximum(r - o.radius_m, 0.0), n
    cs, sn = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
    rot = np.array([[cs, -sn], [sn, cs]])  # local -> world
    local = d @ rot
    h = np.asarray(o.half_size, dtype=np.float64)
    q = np.clip(local, -h, h)
    off = local - q
    dist = np.hypot(off[:, 0], off[:, 1])
    n_local = off / np.maximum(dist, 1e-12)[:, None]
    for i in np.flatnonzero(dist < 1e-12):  # inside: out through the nearest face
        axis = int(np.argmin(h - np.abs(local[i])))
        n_local[i] = 0.0
        n_local[i, axis] = 1.0 if local[i, axis] >= 0 else -1.0
    return dist, n_local @ rot.T


def _halfplanes(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward edge normals (k, 2) and offsets (k,) of a CCW convex polygon: inside is
    ``normals @ x < offsets``."""
    e = np.roll(poly, -1, axis=0) - poly
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("kd,kd->k", n, poly)


def _blocked(a: np.ndarray, b: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
             eps: float = 1e-6) -> np.ndarray:
    """Whether segments ``a -> b`` (m, 2) pass through the interior of one convex polygon
    (Cyrus-Beck clipping)."""
    d = b - a
    num = offsets[None, :] - a @ normals.T - eps  # (m, k): >0 where a is inside that edge
    den = d @ normals.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    enter = np.where(den < 0, t, -np.inf).max(axis=1, initial=0.0)
    leave = np.where(den > 0, t, np.inf).min(axis=1, initial=1.0)
    parallel_out = ((np.abs(den) < 1e-12) & (num < 0)).any(axis=1)
    return (enter < leave) & ~parallel_out


def _inside(p: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return (p @ normals.T < offsets[None, :] - 1e-9).all(axis=1)


def _arena_walls(arena_side_m: float) -> list[BoxObstacle]:
    """The four arena walls as boxes just outside the arena (as the MJCF builds them)."""
    half, t = arena_side_m / 2.0, C.WALL_THICKNESS_M
    return [BoxObstacle((half + t / 2, 0.0), (t / 2, half + t)),
            BoxObstacle((-half - t / 2, 0.0), (t / 2, half + t)),
            BoxObstacle((0.0, half + t / 2), (half + t, t / 2)),
            BoxObstacle((0.0, -half - t / 2), (half + t, t / 2))]


def shape_gap(a, b) -> tuple[float, np.ndarray, np.ndarray]:
    """Surface distance between two convex obstacles and the closest points on each."""
    if isinstance(b, CylinderObstacle) and not isinstance(a, CylinderObstacle):
        d, qb, qa = shape_gap(b, a)
        return d, qa, qb
    if isinstance(a, CylinderObstacle):
        ca = np.asarray(a.center, dtype=np.float64)
        if isinstance(b, CylinderObstacle):
            u = np.asarray(b.center, dtype=np.float64) - ca
            dc = float(np.hypot(*u))
            u = u / max(dc, 1e-12)
            return dc - a.radius_m - b.radius_m, ca + a.radius_m * u, ca + (dc - b.radius_m) * u
        dist, n = closest_points(b, ca[None])
        return float(dist[0]) - a.radius_m, ca - a.radius_m * n[0], ca - dist[0] * n[0]
    best = (np.inf, None, None)
    for x, y, flip in ((a, b, False), (b, a, True)):
        verts = obstacle_polygon(x)
        dist, n = closest_points(y, verts)
        k = int(np.argmin(dist))
        if dist[k] < best[0]:
            qx, qy = verts[k], verts[k] - dist[k] * n[k]
            best = (float(dist[k]), qy, qx) if flip else (float(dist[k]), qx, qy)
    return best


def _crossing(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float | None:
    """How far along segment a-b (metres from a) it crosses segment c-d, or None."""
    r, s = b - a, d - c
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) < 1e-12:
        return None
    q = c - a
    t = (q[0] * s[1] - q[1] * s[0]) / den
    u = (q[0] * r[1] - q[1] * r[0]) / den
    if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
        return float(t * np.hypot(*r))
    return None


def _gate_frame(qa: np.ndarray, qb: np.ndarray):
    """A gate's midpoint, unit tangent (along the gap), unit normal (across) and width."""
    w = float(np.hypot(*(qb - qa)))
    t = (qb - qa) / max(w, 1e-9)
    return 0.5 * (qa + qb), t, np.array([-t[1], t[0]]), w


class Roadmap:
    """Visibility graph over a scene's obstacle corners, for waypoints around obstacles, and
    the scene's narrow gaps ("gates").

    Nodes are the corners of every obstacle grown by ``node_clearance_m`` (cylinders as
    octagons) that lie inside the arena and outside every obstacle grown by
    ``check_clearance_m``; two points see each other when the segment between them misses all
    obstacles grown by ``check_clearance_m``. All-pairs shortest paths are computed once.

    A gate is the shortest segment between two obstacles (or an obstacle and an arena wall)
    whose gap is wider than a robot and narrower than ``gate_width_m``: too narrow for two
    robots to pass each other comfortably, so the controller runs it one way at a time.
    """

    def __init__(self, obstacles, arena_side_m: float, node_clearance_m: float,
                 check_clearance_m: float, gate_width_m: float = 1.5):
        self.obstacles = tuple(obstacles)
        self.arena_side_m = float(arena_side_m)
        self.check = check_clearance_m
        self.gate_width_m = gate_width_m
        self._planes: dict = {}
        lim = arena_side_m / 2.0 - check_clearance_m
        nodes = [obstacle_polygon(o, node_clearance_m, sides=8) for o in self.obstacles]
        nodes = np.concatenate(nodes) if nodes else np.zeros((0, 2))
        keep = (np.abs(nodes) <= lim).all(axis=1)
        for k in range(len(self.obstacles)):
            keep &= ~_inside(nodes, *self._hp(k, check_clearance_m))
        self.nodes = nodes[keep]
        n = len(self.nodes)
        ii, jj = np.triu_indices(n, 1)
        vis = np.zeros((n, n), dtype=bool)
        vis[ii, jj] = self.visible(self.nodes[ii], self.nodes[jj])
        vis |= vis.T
        dist = np.hypot(*(self.nodes[:, None] - self.nodes[None]).transpose(2, 0, 1))
        d = np.where(vis, dist, np.inf)
        np.fill_diagonal(d, 0.0)
        self.edges = d.copy()
        for k in range(n):  # Floyd-Warshall; a few dozen nodes
            d = np.minimum(d, d[:, k:k + 1] + d[k:k + 1, :])
        self.dist = d
        self.gates = self._find_gates()

    def _find_gates(self) -> list[tuple[np.ndarray, np.ndarray]]:
        solids = [*self.obstacles, *_arena_walls(self.arena_side_m)]
        n_obs = len(self.obstacles)
        phys = [_halfplanes(obstacle_polygon(o, 0.0, 16)) for o in self.obstacles]
        gates = []
        for a in range(n_obs):
            for b in range(a + 1, len(solids)):
                w, qa, qb = shape_gap(solids[a], solids[b])
                if not 2 * C.ROBOT_RADIUS_M + 0.02 < w < self.gate_width_m:
                    continue
                # A third obstacle inside the gap makes two smaller gaps instead.
                third = [k for k in range(n_obs) if k not in (a, b)]
                if any(_blocked(qa[None], qb[None], *phys[k])[0] for k in third):
                    continue
                gates.append((qa, qb))
        return gates

    def fits(self, obstacles, arena_side_m: float) -> bool:
        """Whether this roadmap was built for these obstacles in this arena."""
        return tuple(obstacles) == self.obstacles and float(arena_side_m) == self.arena_side_m

    def matches(self, spec) -> bool:
        return self.fits(spec.obstacles, spec.arena_side_m)

    def _hp(self, k: int, inflate: float) -> tuple[np.ndarray, np.ndarray]:
        key = (k, round(inflate, 9))
        if key not in self._planes:
            self._planes[key] = _halfplanes(obstacle_polygon(self.obstacles[k], inflate, 8))
        return self._planes[key]

    def visible(self, a: np.ndarray, b: np.ndarray, from_a: bool = False) -> np.ndarray:
        """Segments ``a -> b`` (m, 2) that miss every grown obstacle. With ``from_a`` (one
        start point, as a robot or a goal), an obstacle whose grown polygon holds the start is
        tested grown less (half, then not at all, then skipped), so a robot squeezed against
        an obstacle still sees its way out."""
        if from_a:
            return self.visible_from(a[:1], b[None])[0]
        ok = np.ones(len(a), dtype=bool)
        for k in range(len(self.obstacles)):
            ok &= ~_blocked(a, b, *self._hp(k, self.check))
        return ok

    def visible_from(self, p: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """:meth:`visible` with ``from_a`` for many starts: (m, k) whether segment
        ``p[i] -> ends[i, j]`` misses every obstacle, each start choosing its own inflation
        per obstacle."""
        m, k = ends.shape[:2]
        a = np.repeat(p, k, axis=0)
        b = ends.reshape(-1, 2)
        ok = np.ones(m * k, dtype=bool)
        for o in range(len(self.obstacles)):
            todo = np.ones(m, dtype=bool)  # starts whose inflation level is not chosen yet
            for inflate in (self.check, self.check / 2, 0.0):
                hp = self._hp(o, inflate)
                use = todo & ~_inside(p, *hp)
                todo &= ~use
                if use.any():
                    rows = np.repeat(use, k)
                    ok[rows] &= ~_blocked(a[rows], b[rows], *hp)
                if not todo.any():
                    break
        return ok.reshape(m, k)

    def cost_to(self, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shortest path length from every node to ``goal`` (inf where none), and the length
        of each node's straight edge to ``goal`` (inf where it does not see it)."""
        if not len(self.nodes):
            return np.zeros(0), np.zeros(0)
        seen = self.visible(np.repeat(goal[None], len(self.nodes), 0), self.nodes, from_a=True)
        direct = np.where(seen, np.hypot(*(self.nodes - goal).T), np.inf)
        return (self.dist + direct[None, :]).min(axis=1), direct

    def after(self, k: int, cost: np.ndarray, direct: np.ndarray) -> int:
        """The step after node ``k`` on the shortest path: a node, or -1 for the goal."""
        via = self.edges[k] + cost
        via[k] = np.inf
        j = int(np.argmin(via))
        return -1 if direct[k] <= via[j] + 1e-9 else j

    def waypoint(self, p: np.ndarray, goal: np.ndarray, cost: np.ndarray,
                 prev: int) -> int:
        """Index of the node to aim at from ``p``, or -1 for the goal itself (visible, or no
        path known). ``prev`` (the last choice) is kept while it is nearly as good and not
        yet reached, against flickering between two equal ways round."""
        return self.plan(p, goal, cost, prev)[0]

    def plan(self, p: np.ndarray, goal: np.ndarray, cost: np.ndarray,
             prev: int) -> tuple[int, float]:
        """:meth:`waypoint` and the length of the shortest path from ``p`` to ``goal`` round
        the obstacles (the straight distance where the goal is in sight or no path is known)."""
        k, length = self.plan_many(p[None], goal[None], np.asarray(cost)[None],
                                   np.array([prev]))
        return int(k[0]), float(length[0])

    def plan_many(self, p: np.ndarray, goals: np.ndarray, cost: np.ndarray,
                  prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`plan` for m starts at once: ``p``, ``goals`` (m, 2), each goal's node costs
        (m, K, from :meth:`cost_to`) and last choices ``prev`` (m,); returns the nodes to aim
        at (m,; -1 = the goal) and the path lengths (m,)."""
        direct = np.hypot(*(goals - p).T)
        m, n_nodes = len(p), len(self.nodes)
        if not n_nodes:
            return np.full(m, -1, dtype=np.int64), direct
        ends = np.concatenate([goals[:, None], np.broadcast_to(self.nodes, (m, *self.nodes.shape))],
                              axis=1)  # (m, 1 + K, 2): the goal, then every node
        seen = self.visible_from(p, ends)
        gap = np.hypot(*(self.nodes[None] - p[:, None]).transpose(2, 0, 1))  # (m, K)
        total = np.where(seen[:, 1:], gap + cost, np.inf)
        best = total.min(axis=1)
        rows = np.arange(m)
        prev = np.asarray(prev, dtype=np.int64)
        pk = np.clip(prev, 0, n_nodes - 1)
        keep = ((prev >= 0) & (prev < n_nodes) & (total[rows, pk] <= best + 0.3)
                & (gap[rows, pk] > 0.5))
        # Among (nearly) equal ways, take the node farthest along: at a corner, the next one.
        near = total <= best[:, None] + 1e-3
        far = np.argmax(np.where(near, gap, -np.inf), axis=1)
        k = np.where(keep, prev, far)
        k = np.where(seen[:, 0] | ~np.isfinite(best), -1, k)
        return k, np.where(k >= 0, best, direct)


class Route:
    """Each robot's next waypoint toward its goal round a scene's static obstacles, and the
    length of its shortest path there (:class:`Roadmap` with the clearances privileged ORCA
    plans with). :class:`envsim.SwarmEnv` uses it for ``goal_input = "waypoint"``: what a
    global planner on a map of the walls and obstacles would give a local policy."""

    def __init__(self, obstacles, arena_side_m: float, goals: np.ndarray,
                 margin_m: float = ROUTE_MARGIN_M, roadmap: Roadmap | None = None):
        r = C.ROBOT_RADIUS_M + margin_m
        if roadmap is None or not roadmap.fits(obstacles, arena_side_m):
            roadmap = Roadmap(obstacles, arena_side_m, node_clearance_m=r + 0.15,
                              check_clearance_m=r + 0.03)
        self.roadmap = roadmap
        self.goals = np.asarray(goals, dtype=np.float64).copy()
        # (n, K): each goal's path length from every roadmap node
        self._cost = np.array([roadmap.cost_to(g)[0] for g in self.goals]).reshape(
            len(self.goals), len(roadmap.nodes))
        self._prev = np.full(len(self.goals), -1, dtype=np.int64)

    def plan(self, xy: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Targets (n, 2) and path lengths (n,) for the robots ``which`` (bool, n) at ``xy``
        (n, 2); the others get their goal and the straight distance. The same choice as
        :meth:`Roadmap.plan` per robot, computed for all robots at once."""
        xy = np.asarray(xy, dtype=np.float64)
        target = self.goals.copy()
        length = np.hypot(*(self.goals - xy).T)
        idx = np.flatnonzero(which)
        if len(idx):
            k, length[idx] = self.roadmap.plan_many(xy[idx], self.goals[idx], self._cost[idx],
                                                    self._prev[idx])
            self._prev[idx] = k
            via = k >= 0
            target[idx[via]] = self.roadmap.nodes[k[via]]
        return target, length
