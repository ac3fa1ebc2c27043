"""Off-screen depth cameras: every robot's camera rendered in one GL pass.

Depth is the distance along the optical axis, in metres, clipped to
``[min_range_m, max_range_m]``: a pixel nearer than the minimum reads the minimum and a pixel
beyond the maximum (or seeing nothing) reads the maximum. Frames are quantised to whole
millimetres (uint16), the Kinect's own unit, so what the env observes and what crosses the wire
are the same numbers; :func:`depth_mm_to_m` is the one conversion back to metres.

All cameras of one env are drawn into tiles of one off-screen framebuffer and read back with a
single ``mjr_readPixels``: one scene update, one read, ``n`` draws.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field, fields

import mujoco
import numpy as np

from envsim import constants as C
from envsim import gl, world

MAX_RENDER_SIDE_PX = 4096  # per camera: one 4096x4096 render is 64 MiB of depth
MAX_RIG_HFOV_DEG = 200.0  # a rig's views share one centre on the front of the body


def _field(default: float, help: str) -> float:
    """A config field with its one-line help (``learner.config`` shows it as ``env.camera.*``)."""
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class DepthSpec:
    """What a depth observation is: image size, field of view, range and history length."""

    width: int = _field(C.DEPTH_WIDTH, "image columns the policy sees (all views together)")
    height: int = _field(C.DEPTH_HEIGHT, "image rows the policy sees")
    hfov_deg: float = _field(C.DEPTH_HFOV_DEG, "horizontal field of view in degrees, of the "
                             "whole rig when views > 1")
    min_range_m: float = _field(C.DEPTH_MIN_RANGE_M, "nearer pixels read this (the sensor's "
                                "minimum range, metres)")
    max_range_m: float = _field(C.DEPTH_MAX_RANGE_M, "farther pixels, and pixels that see "
                                "nothing, read this (metres)")
    history: int = _field(C.DEPTH_HISTORY, "frames stacked into one observation (motion from "
                          "depth alone)")
    views: int = _field(1, "pinhole cameras side by side that tile hfov_deg (a rig on one "
                        "robot); 1 = one camera")
    """Pinhole cameras side by side that tile ``hfov_deg`` (a rig of several depth cameras on
    one robot, at one optical centre, each turned by its share of the view): each covers
    ``hfov_deg / views`` over ``width / views`` columns, the leftmost columns the leftmost
    camera; 1 = one camera. Each view's depth is along its own axis, as each camera measures
    it; a rig spans at most ``MAX_RIG_HFOV_DEG`` (beyond, the robot's own body is in view)."""

    @property
    def view_width(self) -> int:
        """Columns of one view."""
        return self.width // self.views

    @property
    def view_hfov_deg(self) -> float:
        """Horizontal field of view of one view."""
        return self.hfov_deg / self.views

    def view_yaws_deg(self) -> list[float]:
        """Each view's yaw from the robot's heading, left (counter-clockwise) positive, in
        column order (leftmost view first)."""
        return [((self.views - 1) / 2.0 - v) * self.view_hfov_deg for v in range(self.views)]


@dataclass(frozen=True)
class CameraConfig(DepthSpec):
    """Depth camera settings: the :class:`DepthSpec` fields plus how to render them.

    ``render_scale`` renders at ``scale`` times the output size and block-averages down
    (``render_scale=10`` is the paper's 800x640 render downsampled to 80x64); 1 renders the
    output size directly (the default and the fast path).
    """

    render_scale: int = _field(1, "render at this many times the output size and "
                               "block-average down (10 = the paper's 800x640 render)")
    noise_scale: float = _field(0.0, "range-dependent Kinect depth noise, in units of the "
                                "Nguyen et al. model (envsim/sensor.py); 0 = a perfect renderer")
    dropout: float = _field(0.0, "probability that a pixel has no return (reads max_range_m)")
    height_jitter_m: float = _field(0.0, "half-width of the per-episode uniform jitter of the "
                                    "camera height, metres")
    pitch_jitter_deg: float = _field(0.0, "half-width of the per-episode uniform jitter of the "
                                     "camera pitch, degrees")

    def __post_init__(self) -> None:
        checks = [
            ("width", self.width, 8, 1024),
            ("height", self.height, 8, 1024),
            ("history", self.history, 1, 64),
            ("render_scale", self.render_scale, 1, 16),
            ("views", self.views, 1, 4),
        ]
        for name, v, lo, hi in checks:
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(
                    f"camera.{name}={v!r} is out of range; allowed integers {lo}..{hi}")
        rw, rh = self.width * self.render_scale, self.height * self.render_scale
        if max(rw, rh) > MAX_RENDER_SIDE_PX:
            raise ValueError(
                f"camera renders {rw}x{rh} px (width x render_scale, height x render_scale = "
                f"{self.width}x{self.height} x {self.render_scale}); allowed at most "
                f"{MAX_RENDER_SIDE_PX} px per side")
        if self.width % self.views:
            raise ValueError(f"camera.width={self.width!r} does not split into views="
                             f"{self.views!r} equal views; allowed: a multiple of views")
        if isinstance(self.hfov_deg, bool) or not isinstance(self.hfov_deg, numbers.Real) or \
                not 10.0 <= self.hfov_deg / self.views <= 170.0 or \
                (self.views > 1 and self.hfov_deg > MAX_RIG_HFOV_DEG):
            raise ValueError(f"camera.hfov_deg={self.hfov_deg!r} is out of range; allowed "
                             f"10..170 per view (views={self.views}), at most "
                             f"{MAX_RIG_HFOV_DEG:g} in all for a rig (its cameras sit on the "
                             "front of the body, which fills the view beyond +-100 degrees)")
        if not 0.01 <= self.min_range_m < self.max_range_m <= 60.0:
            raise ValueError(
                f"camera range min_range_m={self.min_range_m!r}, max_range_m="
                f"{self.max_range_m!r} is invalid; need 0.01 <= min < max <= 60 m")
        for name, v, hi in (("noise_scale", self.noise_scale, 10.0),
                            ("dropout", self.dropout, 0.5),
                            ("height_jitter_m", self.height_jitter_m, 0.1),
                            ("pitch_jitter_deg", self.pitch_jitter_deg, 15.0)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v <= hi:
                raise ValueError(f"camera.{name}={v!r} is out of range; allowed 0..{hi}")
        if self.max_range_m * 1000 > np.iinfo(np.uint16).max:
            raise ValueError(f"camera.max_range_m={self.max_range_m!r} does not fit uint16 mm")

    @property
    def spec(self) -> DepthSpec:
        """The observation contract (``env.depth_spec``), without rendering details."""
        return DepthSpec(**{f.name: getattr(self, f.name) for f in fields(DepthSpec)})

    @property
    def render_width(self) -> int:
        """Rendered columns of one view."""
        return self.view_width * self.render_scale

    @property
    def render_height(self) -> int:
        return self.height * self.render_scale

    @property
    def near_m(self) -> float:
        # The GL near plane sits well inside the minimum range so clipping is ours, not GL's.
        return min(0.01, self.min_range_m / 2)

    @property
    def far_m(self) -> float:
        return self.max_range_m * 4.0


MM_PER_M = np.float32(1000.0)


def depth_mm_to_m(depth_mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres to float32 metres. The env and the learner both use this one."""
    # Division (not multiplication by 0.001) is exact at whole metres: 4500 mm -> 4.5 m.
    return depth_mm.astype(np.float32) / MM_PER_M


def tile_grid(n: int, w: int, h: int, max_w: int = 4096) -> tuple[int, int]:
    """Columns and rows of the framebuffer tiling for ``n`` cameras of ``w`` x ``h``."""
    cols = max(1, min(n, max_w // w))
    rows = -(-n // cols)
    return cols, rows


class DepthCameras:
    """Renders the depth cameras ``camera_ids`` of ``model`` into uint16 millimetres.

    With ``cfg.views > 1`` the ids are robot-major, ``views`` per robot in column order, and
    robot ``k``'s views fill the column blocks of its image ``out[k]``."""

    def __init__(self, model: mujoco.MjModel, camera_ids: list[int], cfg: CameraConfig):
        self._model = model
        self._cfg = cfg
        self._ids = list(camera_ids)
        if len(self._ids) % cfg.views:
            raise ValueError(f"{len(self._ids)} camera ids do not split into views={cfg.views} "
                             "per robot")
        n = len(self._ids)
        rw, rh = cfg.render_width, cfg.render_height
        self._cols, rows = tile_grid(n, rw, rh)
        self._buf_w, self._buf_h = self._cols * rw, rows * rh
        if self._buf_w > model.vis.global_.offwidth or self._buf_h > model.vis.global_.offheight:
            raise ValueError(
                f"offscreen buffer {model.vis.global_.offwidth}x{model.vis.global_.offheight} "
                f"is smaller than the camera tiling {self._buf_w}x{self._buf_h}")
        gl.context()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 4 * model.ngeom))
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG",
                     "mjRND_HAZE"):
            self._scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self._opt = mujoco.MjvOption()
        self._opt.sitegroup[:] = 0  # goal markers never appear in depth
        self._opt.geomgroup[world.PARKED_GEOM_GROUP] = 0  # nor robots out of the episode
        self._cams = []
        for cid in self._ids:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = cid
            self._cams.append(cam)
        self._rects = [
            mujoco.MjrRect((k % self._cols) * rw, (k // self._cols) * rh, rw, rh)
            for k in range(n)
        ]
        self._full = mujoco.MjrRect(0, 0, self._buf_w, self._buf_h)
        # Small images: draw every camera into its own tile and read back once. Large ones
        # (the paper's 800x640): one camera at a time, which llvmpipe reads back faster.
        self._tiled = rw * rh <= 160 * 128
        self._one = np.empty((rh, rw), dtype=np.float32)
        self._zbuf = np.empty((self._buf_h, self._buf_w), dtype=np.float32)
        extent = model.stat.extent
        near = np.float64(model.vis.map.znear * extent)
        far = np.float64(model.vis.map.zfar * extent)
        # Same linearisation as mujoco.Renderer for a perspective camera (mjDEPTH_ZEROFAR).
        c = -(far + near) / (far - near)
        d = -(2.0 * far * near) / (far - near)
        self._c = np.float32(-0.5 * c - 0.5)
        self._d = np.float32(-0.5 * d)

    @property
    def n(self) -> int:
        """Robots (images) rendered: camera ids / views."""
        return len(self._ids) // self._cfg.views

    def render_mm(self, data: mujoco.MjData, out: np.ndarray | None = None,
                  which: np.ndarray | None = None) -> np.ndarray:
        """Render the cameras selected by the bool mask ``which`` (default all) into ``out``,
        (n, height, width) uint16 millimetres; rows not selected are left as they were."""
        cfg = self._cfg
        n, rw, rh, v, w = self.n, cfg.render_width, cfg.render_height, cfg.views, cfg.view_width
        if out is None:
            out = np.empty((n, cfg.height, cfg.width), dtype=np.uint16)
        gl.context()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        robots = range(n) if which is None else np.flatnonzero(which).tolist()
        if not len(robots):
            return out
        # camera k = robot k // v, view k % v: columns (k % v) * w .. + w of out[k // v]
        ks = [r * v + j for r in robots for j in range(v)]
        tiles = [out[k // v, :, (k % v) * w:(k % v + 1) * w] for k in range(len(self._ids))]
        m = self._model
        # Depth needs no lighting; switching it off saves about a third of llvmpipe's time.
        headlight, lights = m.vis.headlight.active, m.light_active.copy()
        m.vis.headlight.active = 0
        m.light_active[:] = 0
        try:
            mujoco.mjv_updateScene(m, data, self._opt, None, self._cams[ks[0]],
                                   mujoco.mjtCatBit.mjCAT_ALL, self._scene)
            for i, k in enumerate(ks):
                if i:
                    mujoco.mjv_updateCamera(m, data, self._cams[k], self._scene)
                if self._tiled:
                    mujoco.mjr_render(self._rects[k], self._scene, self._con)
                else:
                    mujoco.mjr_render(self._rects[0], self._scene, self._con)
                    mujoco.mjr_readPixels(None, self._one, self._rects[0], self._con)
                    self._finish(self._one, tiles[k])
            if self._tiled:
                mujoco.mjr_readPixels(None, self._zbuf, self._full, self._con)
        finally:
            m.vis.headlight.active = headlight
            m.light_active[:] = lights
        if self._tiled:
            for k in ks:
                x0, y0 = (k % self._cols) * rw, (k // self._cols) * rh
                self._finish(self._zbuf[y0:y0 + rh, x0:x0 + rw], tiles[k])
        return out

    def _finish(self, zbuf: np.ndarray, out: np.ndarray) -> None:
        """GL depth buffer tile -> clipped, downsampled uint16 millimetres in ``out``."""
        cfg = self._cfg
        s = cfg.render_scale
        z = zbuf[::-1]  # GL rows run bottom-up
        # float32 is enough: the depth buffer's own resolution at 4.5 m is ~0.1 mm.
        depth = self._d / (z + self._c)
        np.clip(depth, cfg.min_range_m, cfg.max_range_m, out=depth)
        if s > 1:  # the paper's path: render large, average blocks of s x s pixels
            depth = depth.reshape(cfg.height, s, cfg.view_width, s).mean(axis=(1, 3))
        np.rint(depth * MM_PER_M, out=out, casting="unsafe")

    def close(self) -> None:
        if self._con is not None:
            gl.context()
            self._con.free()
            self._con = None
