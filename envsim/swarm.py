"""The batched multi-robot env: arrays shaped (n_agents, ...) in and out.

This is what rollout actors step. :func:`envsim.make_env` wraps it as a PettingZoo
``ParallelEnv`` (see ``envsim/parallel.py``); both share one implementation.

Kinematics are a unicycle integrated exactly (arcs, not Euler steps) at ``dt_s / substeps``;
after every substep MuJoCo's collision detection (``mj_kinematics`` + ``mj_collision``) is
asked for contacts, so a collision is detected within one substep (2.5 cm at 1 m/s) of the
geometric contact distance and the robot stops there. A robot that reaches its goal or
collides leaves the episode and is parked far outside the arena, where no camera sees it and it
touches nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import mujoco
import numpy as np

from envsim import constants as C
from envsim import gl
from envsim.depth import CameraConfig, DepthCameras, DepthSpec, tile_grid
from envsim.mix import Curriculum, SceneMix, build_source, capacity
from envsim.reward import TERMS, RewardConfig, reward_terms, time_to_collision
from envsim.route import Route, surface_distance
from envsim.scenario import ScenarioSpec
from envsim.sensor import SensorModel
from envsim.world import PARKED_GEOM_GROUP, TOP_VIEW_PX, agent_name, build_mjcf, wrap_angle

ACTION_LOW = np.array([C.LINEAR_VEL_MIN, -C.ANGULAR_VEL_MAX], dtype=np.float32)
ACTION_HIGH = np.array([C.LINEAR_VEL_MAX, C.ANGULAR_VEL_MAX], dtype=np.float32)


@dataclass(frozen=True)
class EnvConfig:
    """Everything about the env except the scene. Defaults reproduce the paper."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    max_steps: int = C.MAX_STEPS
    dt_s: float = C.CONTROL_DT_S
    substeps: int = C.PHYSICS_SUBSTEPS
    collision_ends: Literal["episode", "agent"] = "episode"
    """"episode": any collision ends the episode for everyone (the paper; robots that did not
    collide are truncated). "agent": only the robots that collided leave."""
    goal_input: Literal["goal", "waypoint"] = "goal"
    """What the ``goal`` observation points at. "goal": the robot's goal (the paper).
    "waypoint": the next waypoint of the shortest path to it round the scene's walls and
    obstacles (:class:`envsim.route.Route`, a global planner on a map of the static scene),
    and the progress reward then counts that path's length instead of the straight distance
    (unless ``reward.progress_distance`` says otherwise). Success is reaching the goal either
    way."""

    def __post_init__(self) -> None:
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) \
                or not 1 <= self.max_steps <= 1_000_000:
            raise ValueError(f"max_steps={self.max_steps!r} is out of range; allowed 1..1000000")
        if not 0.001 <= self.dt_s <= 1.0:
            raise ValueError(f"dt_s={self.dt_s!r} is out of range; allowed 0.001..1 s")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) \
                or not 1 <= self.substeps <= 100:
            raise ValueError(f"substeps={self.substeps!r} is out of range; allowed 1..100")
        if self.collision_ends not in ("episode", "agent"):
            raise ValueError(
                f"collision_ends={self.collision_ends!r}; allowed 'episode' or 'agent'")
        if self.goal_input not in ("goal", "waypoint"):
            raise ValueError(f"goal_input={self.goal_input!r}; allowed 'goal' or 'waypoint'")

    @classmethod
    def from_flat(cls, **kw: Any) -> EnvConfig:
        """Build from flat keyword overrides (``max_steps=500, progress_weight=2.5, ...``)."""
        cfg, rest = split_overrides(kw)
        if rest:
            raise ValueError(f"unknown env option(s) {sorted(rest)}; allowed: {allowed_keys()}")
        return cfg


_CAMERA_KEYS = {f.name for f in fields(CameraConfig)}
_REWARD_KEYS = {f.name for f in fields(RewardConfig)}
_ENV_KEYS = {f.name for f in fields(EnvConfig)} - {"camera", "reward"}


def allowed_keys() -> str:
    return ", ".join(sorted(_CAMERA_KEYS | _REWARD_KEYS | _ENV_KEYS | {"config"}))


def split_overrides(kw: dict[str, Any]) -> tuple[EnvConfig, dict[str, Any]]:
    """Split flat overrides into an :class:`EnvConfig` and the rest (scenario options)."""
    kw = dict(kw)
    base = kw.pop("config", None) or EnvConfig()
    cam = {k: kw.pop(k) for k in list(kw) if k in _CAMERA_KEYS}
    rew = {k: kw.pop(k) for k in list(kw) if k in _REWARD_KEYS}
    env = {k: kw.pop(k) for k in list(kw) if k in _ENV_KEYS}
    if "camera" in kw:
        base = replace(base, camera=kw.pop("camera"))
    if "reward" in kw:
        base = replace(base, reward=kw.pop("reward"))
    cfg = replace(base, camera=replace(base.camera, **cam), reward=replace(base.reward, **rew),
                  **env)
    return cfg, kw


@dataclass
class BatchObs:
    """Observations of every robot; fresh arrays on every call."""

    depth_mm: np.ndarray  # (n, history, H, W) uint16, newest frame last
    velocity: np.ndarray  # (n, 2) float32, the previous [linear m/s, angular rad/s]
    goal: np.ndarray  # (n, 2) float32, [distance m, bearing rad] in the robot frame


@dataclass
class StepOut:
    """What one :meth:`SwarmEnv.step` returns; rows of inactive robots are zero / False."""

    obs: BatchObs
    active: np.ndarray  # (n,) bool, robots that acted in this step
    reward: np.ndarray  # (n,) float32
    terminated: np.ndarray  # (n,) bool
    truncated: np.ndarray  # (n,) bool
    reached_goal: np.ndarray  # (n,) bool
    collided: np.ndarray  # (n,) bool
    terms: dict[str, np.ndarray]  # TERMS -> (n,) float32; their sum is reward


class SwarmEnv:
    """N unicycle robots with depth cameras in a MuJoCo scene, stepped as arrays.

    Args:
        scenario: a built-in name (``"square"``, ``"circle"``, ``"random"``), a TOML path or a
            :class:`ScenarioSpec`.
        config: env settings (:class:`EnvConfig`).
        seed: seeds the episode sampler; ``reset(seed=...)`` reseeds.
        overrides: flat :class:`EnvConfig` / camera / reward fields (``max_steps=500``,
            ``progress_weight=2.5``) applied on top of ``config``, and generator options for a
            built-in scenario (``n_robots``, ``jitter``).
    """

    def __init__(
        self,
        scenario: str | ScenarioSpec = "square",
        config: EnvConfig | None = None,
        seed: int | None = None,
        **overrides: Any,
    ):
        self.config, scenario_kwargs = split_overrides({**overrides, "config": config})
        source = build_source(scenario, **scenario_kwargs)
        # A mix may give each episode another robot count: the model has room for the most.
        # A curriculum starts in its first stage, with room for the most robots of any stage.
        self.n_agents = capacity(source)
        self.source: ScenarioSpec | SceneMix = (
            source.stages[0].source if isinstance(source, Curriculum) else source)
        mix = isinstance(self.source, SceneMix)
        self.agents = [agent_name(i) for i in range(self.n_agents)]
        cam = self.config.camera
        self.depth_spec: DepthSpec = cam.spec
        self.dt = float(self.config.dt_s)
        self.max_steps = self.config.max_steps
        self._rng = np.random.default_rng(seed)
        self._sensor = SensorModel(cam, seed)
        self._cameras: DepthCameras | None = None  # GL is created lazily, in the rendering process
        self._top: _TopView | None = None
        first = self.source.sample(np.random.default_rng(seed)) if mix else self.source
        self._build(first)
        n, h = self.n_agents, cam.history
        self._hist = np.zeros((n, h, cam.height, cam.width), dtype=np.uint16)
        self._frame = np.zeros((n, cam.height, cam.width), dtype=np.uint16)
        self._pose = np.zeros((n, 3))
        self.goals = np.zeros((n, 2))
        self._target = self.goals  # what the goal observation points at (see goal_input)
        self._route: Route | None = None
        self._path_m = np.zeros(n)  # each robot's distance to go (its route's with waypoints)
        self._vel = np.zeros((n, 2), dtype=np.float32)
        self.alive = np.zeros(n, dtype=bool)
        self.n_robots = first.n_robots  # robots in the current episode (<= n_agents)
        self.step_count = 0
        self._needs_reset = True
        self.render_s = 0.0  # wall seconds spent rendering depth, for profiles and benchmarks
        self.rebuilds = 0  # models rebuilt because an episode's walls or obstacles changed

    def _build(self, spec: ScenarioSpec) -> None:
        """Build the MuJoCo model of ``spec``'s arena and obstacles with ``n_agents`` robots."""
        cam = self.config.camera
        self.spec: ScenarioSpec = spec
        cols, rows = tile_grid(self.n_agents * cam.views, cam.render_width, cam.render_height)
        xml = build_mjcf(
            spec, hfov_deg=cam.hfov_deg, width=cam.width, height=cam.height,
            near_m=cam.near_m, far_m=cam.far_m,
            offscreen_width=max(cols * cam.render_width, TOP_VIEW_PX),
            offscreen_height=max(rows * cam.render_height, TOP_VIEW_PX),
            timestep_s=self.dt / self.config.substeps, n_bodies=self.n_agents, views=cam.views)
        self.mjcf = xml
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        obj = mujoco.mjtObj
        self._qadr = np.array([[m.jnt_qposadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, f"{a}/{j}")]
                                for j in ("x", "y", "yaw")] for a in self.agents])
        self._geom = np.array([mujoco.mj_name2id(m, obj.mjOBJ_GEOM, f"{a}/body")
                               for a in self.agents])
        self._geom_to_agent = np.full(m.ngeom, -1, dtype=np.int64)
        self._geom_to_agent[self._geom] = np.arange(self.n_agents)
        names = ["depth"] if cam.views == 1 else [f"depth{v}" for v in range(cam.views)]
        self._cam_ids = [mujoco.mj_name2id(m, obj.mjOBJ_CAMERA, f"{a}/{c}")
                         for a in self.agents for c in names]  # robot-major, see DepthCameras
        self._cam_pose0 = (m.cam_pos[self._cam_ids].copy(), m.cam_quat[self._cam_ids].copy())
        self._goal_sites = [mujoco.mj_name2id(m, obj.mjOBJ_SITE, f"{a}/goal") for a in self.agents]

    def set_source(self, source: ScenarioSpec | SceneMix) -> None:
        """Draw the next episodes from ``source`` (a curriculum's next stage); it takes effect
        at the next :meth:`reset` and must fit the model's ``n_agents`` robots."""
        n = capacity(source)
        if n > self.n_agents:
            raise ValueError(f"source {getattr(source, 'name', source)!r} needs {n} robots; "
                             f"this env has room for {self.n_agents}")
        self.source = source

    def _use(self, spec: ScenarioSpec) -> None:
        """Make ``spec`` the current scene, rebuilding the model when its arena or obstacles
        differ from the model's (robot starts and goals need no rebuild)."""
        if (spec.arena_side_m, spec.obstacles) != (self.spec.arena_side_m, self.spec.obstacles):
            self.close()
            self._build(spec)
            self.rebuilds += 1
        self.spec = spec

    @classmethod
    def from_overrides(cls, scenario: str | ScenarioSpec = "square", seed: int | None = None,
                       **overrides: Any) -> SwarmEnv:
        """Flat overrides: env/camera/reward fields go to :class:`EnvConfig`, the rest to the
        scenario generator."""
        return cls(scenario, None, seed=seed, **overrides)

    # ------------------------------------------------------------------ public API

    @property
    def done(self) -> bool:
        """True when no robot is left in the episode; call :meth:`reset`."""
        return self._needs_reset

    def reset(self, seed: int | None = None) -> BatchObs:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._sensor.reseed(seed)
        self._use(self.source.sample(self._rng) if isinstance(self.source, SceneMix)
                  else self.source)
        starts, goals = self.spec.sample(self._rng)
        k = self.n_robots = len(starts)
        self._pose[:] = 0.0
        self._pose[:k] = starts
        self._pose[:, 2] = wrap_angle(self._pose[:, 2])
        self.goals[:] = 0.0
        self.goals[:k] = goals
        self._vel[:] = 0.0
        self.alive[:] = False
        self.alive[:k] = True
        self._sensor.jitter_cameras(self.model, self._cam_ids, self._cam_pose0)
        self.step_count = 0
        self._needs_reset = False
        self.model.site_pos[self._goal_sites, :2] = self.goals
        self._write_poses()
        mujoco.mj_kinematics(self.model, self.data)
        self._render(self.alive)
        self._hist[:] = self._frame[:, None]
        self._plan(self.alive, new_goals=True)
        return self._obs()

    def _plan(self, which: np.ndarray, new_goals: bool = False) -> None:
        """Each robot's target and distance to go (the one progress counts), for the robots
        ``which``."""
        waypoints, route_progress = self.config.goal_input == "waypoint", self._route_progress()
        if not (waypoints or route_progress):
            self._target = self.goals
            self._path_m = self._goal_dist()
            return
        if new_goals or self._route is None:
            old = None if self._route is None else self._route.roadmap
            self._route = Route(self.spec.obstacles, self.spec.arena_side_m, self.goals,
                                roadmap=old)
        target, length = self._route.plan(self._pose[:, :2], which)
        self._target = target if waypoints else self.goals
        self._path_m = np.where(which, length, self._path_m) if route_progress \
            else self._goal_dist()

    def _route_progress(self) -> bool:
        """Whether progress counts the route's length (else the straight distance)."""
        p = self.config.reward.progress_distance
        return p == "route" or (p == "auto" and self.config.goal_input == "waypoint")

    def step(self, actions: np.ndarray) -> StepOut:
        if self._needs_reset:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        act = self.check_actions(actions)
        cfg = self.config
        n = self.n_agents
        active = self.alive.copy()
        v = np.where(active, act[:, 0], 0.0)
        w = np.where(active, act[:, 1], 0.0)
        # distance to go before the move: the straight one, or the route's as the last plan
        # left it (poses change only in step and reset)
        d_prev = self._path_m.copy() if self._route_progress() else self._goal_dist()
        reached = np.zeros(n, dtype=bool)
        collided = np.zeros(n, dtype=bool)
        h = self.dt / cfg.substeps
        r_goal = cfg.reward.goal_radius_m
        for _ in range(cfg.substeps):
            moving = active & ~reached & ~collided
            if not moving.any():
                break
            self._pose[moving] = _unicycle(self._pose[moving], v[moving], w[moving], h)
            self._write_poses()
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_collision(self.model, self.data)
            collided |= self._contacts() & moving
            reached |= (self._goal_dist() < r_goal) & moving & ~collided
        self._plan(active)
        progress = np.where(active, d_prev - self._path_m, 0.0)
        gap = (self._robot_gaps(active) if cfg.reward.uses_proximity
               and cfg.reward.proximity_radius_m > 0 else None)
        static_gap = self._static_gaps() if cfg.reward.uses_static_proximity else None
        ttc = None
        if cfg.reward.uses_ttc_proximity:
            yaw = self._pose[:, 2]
            ttc = time_to_collision(self._pose[:, :2], v[:, None] * np.stack(
                [np.cos(yaw), np.sin(yaw)], axis=1), C.ROBOT_RADIUS_M, active)
        terms = reward_terms(cfg.reward, progress, reached, collided, w, gap, static_gap, ttc)
        for t in TERMS:
            terms[t][~active] = 0.0
        reward = sum(terms[t] for t in TERMS)
        self._vel[active, 0] = v[active]
        self._vel[active, 1] = w[active]
        self.step_count += 1
        terminated = (reached | collided) & active
        truncated = np.zeros(n, dtype=bool)
        if cfg.collision_ends == "episode" and collided.any():
            truncated = active & ~terminated
        if self.step_count >= self.max_steps:
            truncated |= active & ~terminated
        # Everyone who acted sees the world after the step, including robots that just left:
        # the last substep already wrote every pose and ran mj_kinematics (poses change only
        # there, and the first substep always runs), so render as the model stands.
        self._render(active)
        self._hist[active, :-1] = self._hist[active, 1:]
        self._hist[active, -1] = self._frame[active]
        obs = self._obs()
        self.alive &= ~(terminated | truncated)
        self._write_poses()
        if not self.alive.any():
            self._needs_reset = True
        return StepOut(obs, active, reward.astype(np.float32), terminated, truncated,
                       reached & active, collided & active, terms)

    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        """Validate shape and finiteness, clip to the action box; return float64 (n, 2)."""
        a = np.asarray(actions)
        if a.shape != (self.n_agents, 2):
            raise ValueError(
                f"actions must have shape ({self.n_agents}, 2) [linear m/s, angular rad/s]; "
                f"got {a.shape}")
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"actions must be numbers; got dtype {a.dtype}")
        a = a.astype(np.float64)
        bad = ~np.isfinite(a) & self.alive[:, None]
        if bad.any():
            rows = sorted(set(np.nonzero(bad)[0].tolist()))
            raise ValueError(f"actions contain NaN or inf for robot(s) {rows}: {a[rows].tolist()}")
        a = np.nan_to_num(a)
        return np.clip(a, ACTION_LOW, ACTION_HIGH)

    def targets(self) -> np.ndarray:
        """(n, 2) float64 what each robot's goal observation points at: its goal, or with
        ``goal_input = "waypoint"`` its next waypoint (odometry frame, metres)."""
        return np.array(self._target, dtype=np.float64)

    def poses(self) -> np.ndarray:
        """(n, 3) float64 [x m, y m, heading rad]; robots that left keep their last pose."""
        return self._pose.copy()

    def render(self) -> np.ndarray:
        """Top-down RGB picture of the arena, (480, 480, 3) uint8."""
        mujoco.mj_camlight(self.model, self.data)
        if self._top is None:
            self._top = _TopView(self.model)
        return self._top.render(self.data)

    def close(self) -> None:
        if self._cameras is not None:
            self._cameras.close()
            self._cameras = None
        if self._top is not None:
            self._top.close()
            self._top = None

    # ------------------------------------------------------------------ internals

    def _write_poses(self) -> None:
        q = self.data.qpos
        pose = self._pose.copy()
        gone = ~self.alive
        # Robots that left the episode are parked 3 m apart far outside the arena.
        far = 2.0 * self.spec.arena_side_m + self.config.camera.max_range_m
        idx = np.nonzero(gone)[0]
        pose[idx, 0] = far + 3.0 * idx
        pose[idx, 1] = far
        q[self._qadr[:, 0]] = pose[:, 0]
        q[self._qadr[:, 1]] = pose[:, 1]
        q[self._qadr[:, 2]] = pose[:, 2]
        # parked robots leave every camera's view (the geom group no camera draws)
        self.model.geom_group[self._geom] = np.where(gone, PARKED_GEOM_GROUP, 0)

    def _contacts(self) -> np.ndarray:
        hit = np.zeros(self.n_agents, dtype=bool)
        con = self.data.contact
        nc = self.data.ncon
        if nc:
            g = np.concatenate([con.geom1[:nc], con.geom2[:nc]])
            a = self._geom_to_agent[g]
            hit[a[a >= 0]] = True
        return hit

    def _robot_gaps(self, which: np.ndarray) -> np.ndarray:
        """Free space (body to body, metres) from each robot in ``which`` to the nearest other
        robot in ``which``; inf where it has none."""
        xy = self._pose[:, :2]
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        d[~(which[:, None] & which[None, :])] = np.inf
        np.fill_diagonal(d, np.inf)
        return d.min(axis=1) - 2.0 * C.ROBOT_RADIUS_M

    def _static_gaps(self) -> np.ndarray:
        """Free space (metres) from each robot's body to the nearest arena wall or obstacle
        surface (0 when touching)."""
        xy = self._pose[:, :2]
        gap = self.spec.arena_side_m / 2.0 - np.abs(xy).max(axis=1)
        for o in self.spec.obstacles:
            gap = np.minimum(gap, surface_distance(o, xy))
        return np.maximum(gap - C.ROBOT_RADIUS_M, 0.0)

    def set_reward(self, reward: RewardConfig) -> None:
        """Use ``reward`` from the next step on (a curriculum stage's reward overrides)."""
        if not isinstance(reward, RewardConfig):
            raise TypeError(f"set_reward() takes an envsim.RewardConfig, got {type(reward)!r}")
        before = self._route_progress()
        self.config = replace(self.config, reward=reward)
        if self._route_progress() != before and not self._needs_reset:
            # the distance to go changes meaning: re-measure it before the next step's progress
            self._plan(self.alive, new_goals=True)

    def _goal_dist(self) -> np.ndarray:
        return np.hypot(*(self.goals - self._pose[:, :2]).T)

    def _render(self, which: np.ndarray) -> None:
        t0 = time.perf_counter()
        mujoco.mj_camlight(self.model, self.data)  # camera poses; mj_kinematics skips them
        if self._cameras is None:
            self._cameras = DepthCameras(self.model, self._cam_ids, self.config.camera)
        self._cameras.render_mm(self.data, out=self._frame, which=which)
        self._sensor.corrupt(self._frame, which)
        self.render_s += time.perf_counter() - t0

    def _obs(self) -> BatchObs:
        d = self._target - self._pose[:, :2]
        dist = np.hypot(d[:, 0], d[:, 1])
        bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - self._pose[:, 2])
        goal = np.stack([dist, bearing], axis=1).astype(np.float32)
        return BatchObs(self._hist.copy(), self._vel.copy(), goal)


def _unicycle(pose: np.ndarray, v: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
    """Exact unicycle motion over ``h`` seconds at constant (v, w)."""
    x, y, th = pose.T
    th1 = th + w * h
    small = np.abs(w) < 1e-9
    ws = np.where(small, 1.0, w)
    dx = np.where(small, v * h * np.cos(th), v / ws * (np.sin(th1) - np.sin(th)))
    dy = np.where(small, v * h * np.sin(th), -v / ws * (np.cos(th1) - np.cos(th)))
    return np.stack([x + dx, y + dy, wrap_angle(th1)], axis=1)


class _TopView:
    """Orthographic RGB view from the model's ``top`` camera, goals and headings shown."""

    def __init__(self, model: mujoco.MjModel):
        gl.context()
        self._model = model
        # The context bakes visual/quality into its shapes. CYLINDER_STACKS = 1 (the depth
        # cameras' speed-up) leaves MuJoCo's cylinders without caps (numstacks // 2 rings
        # each), and from straight above an open cylinder is an edge-on ring: robots and goal
        # markers vanish. 2 bands is the fewest that close them; the depth context keeps 1.
        q = model.vis.quality
        stacks = int(q.numstacks)
        q.numstacks = max(stacks, 2)
        try:
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        finally:
            q.numstacks = stacks
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 4 * model.ngeom))
        self._opt = mujoco.MjvOption()
        self._opt.sitegroup[:] = 0
        self._opt.sitegroup[4] = 1
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
        self._rect = mujoco.MjrRect(0, 0, TOP_VIEW_PX, TOP_VIEW_PX)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        gl.context()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        mujoco.mjv_updateScene(self._model, data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        rgb = np.empty((TOP_VIEW_PX, TOP_VIEW_PX, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._con)
        return np.ascontiguousarray(rgb[::-1])

    def close(self) -> None:
        if self._con is not None:
            gl.context()
            self._con.free()
            self._con = None
