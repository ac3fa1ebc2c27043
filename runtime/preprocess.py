"""A real sensor's depth frame -> the policy's depth image, made the way envsim makes its depth.

envsim (``envsim/depth.py``, ``DepthCameras._finish``) renders a pinhole depth image, clips
every pixel to ``[min_range_m, max_range_m]`` (no return reads as the far bound) and rounds
to whole millimetres. By default (``render_scale=1``) it renders at the policy's size, which
samples the scene once at each pixel's centre; with ``render_scale=s`` (the paper's 800x640
-> 80x64) it clips an ``s`` times larger render and averages ``s x s`` blocks.
:class:`Resampler` does the same to a frame of another camera:

1. **No return**: 0 (uint16) or NaN / inf / <= 0 (float) reads as ``max_range_m``, as the env
   reads a dropped pixel (``envsim/sensor.py``).
2. **Field of view**: both cameras are pinholes on the same optical axis, so a policy pixel's
   edges and centre map to sensor pixel coordinates by one scale and offset per axis (from
   the focal lengths and principal points). A wider sensor is cropped; where the policy's
   view reaches past a narrower sensor's image it is padded (``pad="edge"``: the nearest
   sensor pixel, the default, since the floor fills the bottom rows; ``pad="far"``: no
   return).
3. **Resample**, as the policy's training camera was made (``method``):

   - ``"point"`` (envsim's default ``render_scale=1``): the depth at each policy pixel's
     centre, interpolated bilinearly between the four nearest sensor pixels, then clipped.
     Only ``4 x H x W`` sensor pixels are read, whatever the sensor's resolution.
   - ``"area"`` (``render_scale > 1``, the paper's path): the sensor frame is clipped first
     (as envsim clips before its block mean), then each policy pixel is the exact area mean
     of the sensor pixels it covers, fractional overlaps weighted (whole pixels summed with
     ``reduceat``). For an integer ratio at the same FOV this *is* envsim's block mean.

   :class:`runtime.Policy` picks the one its contract's ``render_scale`` names. Near the
   floor's far-clip rows depth changes by metres per pixel, so the two methods differ there
   by more than 2 cm: feed a policy the sampling it was trained on.
4. **Round** to whole millimetres and return float32 metres (``mm / 1000``, the same numbers
   as ``envsim.depth_mm_to_m`` of the env's uint16 frame).

Only numpy is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

METHODS = ("point", "area")
PADS = ("edge", "far")
MAX_SIDE_PX = 8192


class FrameError(ValueError):
    """A depth frame has the wrong type or shape; the message names both and what is allowed."""


@dataclass(frozen=True)
class Camera:
    """A depth sensor's pinhole geometry in pixels.

    ``fx``, ``fy``: focal lengths; ``cx``, ``cy``: the principal point in continuous pixel
    coordinates (pixel ``k`` spans ``[k, k + 1)``, so a centred camera has ``cx = width / 2``).
    Rows run top to bottom (ROS ``sensor_msgs/Image`` order, and envsim's).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not (
                    1 <= v <= MAX_SIDE_PX):
                raise ValueError(f"camera {name}={v!r}; allowed integers 1..{MAX_SIDE_PX}")
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not isinstance(v, int | float | np.floating) or not math.isfinite(v):
                raise ValueError(f"camera {name}={v!r}; allowed finite numbers")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"camera focal lengths fx={self.fx!r}, fy={self.fy!r}; must be > 0")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float,
                 vfov_deg: float | None = None) -> Camera:
        """A centred camera of ``hfov_deg`` (and ``vfov_deg``; None = square pixels)."""
        if not isinstance(hfov_deg, int | float) or not 1.0 <= hfov_deg <= 179.0:
            raise ValueError(f"camera hfov_deg={hfov_deg!r}; allowed 1..179 degrees")
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        if vfov_deg is None:
            fy = fx
        else:
            if not isinstance(vfov_deg, int | float) or not 1.0 <= vfov_deg <= 179.0:
                raise ValueError(f"camera vfov_deg={vfov_deg!r}; allowed 1..179 degrees")
            fy = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        return cls(int(width), int(height), fx, fy, width / 2.0, height / 2.0)

    @classmethod
    def from_intrinsics(cls, width: int, height: int, fx: float, fy: float,
                        cx: float | None = None, cy: float | None = None) -> Camera:
        """From a ROS ``CameraInfo`` / OpenCV matrix ``K`` (``cx``, ``cy`` with the first
        pixel's centre at 0, as ROS has them; None = the image centre)."""
        return cls(int(width), int(height), float(fx), float(fy),
                   width / 2.0 if cx is None else float(cx) + 0.5,
                   height / 2.0 if cy is None else float(cy) + 0.5)

    @property
    def hfov_deg(self) -> float:
        return math.degrees(math.atan(self.cx / self.fx)
                            + math.atan((self.width - self.cx) / self.fx))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(math.atan(self.cy / self.fy)
                            + math.atan((self.height - self.cy) / self.fy))


def _edges(dst_n: int, dst_f: float, dst_c: float, src_f: float, src_c: float) -> np.ndarray:
    """The ``dst_n + 1`` pixel edges of the policy's axis in the sensor's pixel coordinates."""
    j = np.arange(dst_n + 1, dtype=np.float64)
    return src_c + (src_f / dst_f) * (j - dst_c)


class Resampler:
    """Turns frames of ``sensor`` into the policy's ``target`` image (see the module doc).

    Args:
        sensor: the sensor's geometry (its frames must be ``(sensor.height, sensor.width)``).
        target: the policy's camera (``Camera.from_fov(contract.width, contract.height,
            contract.hfov_deg)``).
        min_range_m, max_range_m: the policy's clip range.
        method: ``"point"`` (default) or ``"area"``.
        pad: ``"edge"`` (default) or ``"far"``, for the parts of the policy's view the sensor
            does not see.
    """

    def __init__(self, sensor: Camera, target: Camera, min_range_m: float, max_range_m: float,
                 method: str = "point", pad: str = "edge"):
        if method not in METHODS:
            raise ValueError(f"method={method!r}; allowed: {' | '.join(METHODS)}")
        if pad not in PADS:
            raise ValueError(f"pad={pad!r}; allowed: {' | '.join(PADS)}")
        self.sensor, self.target, self.method, self.pad = sensor, target, method, pad
        self.min_mm, self.max_mm = round(min_range_m * 1000), round(max_range_m * 1000)
        if not 0 <= self.min_mm < self.max_mm <= np.iinfo(np.uint16).max:
            raise ValueError(f"depth range {min_range_m}..{max_range_m} m does not fit uint16 mm")
        self._buf: np.ndarray | None = None  # the clipped frame, reused between calls
        self._ey = _edges(target.height, target.fy, target.cy, sensor.fy, sensor.cy)
        self._ex = _edges(target.width, target.fx, target.cx, sensor.fx, sensor.cx)
        self.identity = (sensor.width == target.width and sensor.height == target.height
                         and np.allclose(self._ey, np.arange(target.height + 1), atol=1e-6)
                         and np.allclose(self._ex, np.arange(target.width + 1), atol=1e-6))
        # Fraction of the policy's image the sensor does not see (padded).
        inside_y = np.clip(self._ey, 0, sensor.height)
        inside_x = np.clip(self._ex, 0, sensor.width)
        cover = (np.ptp(inside_y) / np.ptp(self._ey)) * (np.ptp(inside_x) / np.ptp(self._ex))
        self.padded_fraction = float(max(0.0, 1.0 - cover))
        # ... and of its width alone (the bearings it is blind to; what avoidance needs)
        self.padded_width_fraction = float(max(0.0, 1.0 - np.ptp(inside_x) / np.ptp(self._ex)))
        self._plan = {"y": self._axis_plan(self._ey, sensor.height),
                      "x": self._axis_plan(self._ex, sensor.width)}

    @staticmethod
    def _axis_plan(e: np.ndarray, n: int) -> dict[str, np.ndarray]:
        """Indices and weights to integrate an axis of ``n`` pixels between the edges ``e``."""
        xc = np.clip(e, 0.0, float(n))
        i = np.minimum(np.floor(xc).astype(np.intp), n - 1)
        centre = (e[:-1] + e[1:]) / 2.0
        below, above = np.minimum(e, 0.0), np.maximum(e - n, 0.0)
        # Point sampling: sensor pixel k's centre is at k + 0.5; interpolate between the two
        # centres around each policy pixel's centre (clamped at the border: edge padding).
        s = centre - 0.5
        k0 = np.floor(s).astype(np.intp)
        return {"i": i, "frac": xc - i, "empty": i[1:] <= i[:-1],
                "d_below": np.diff(below), "d_above": np.diff(above), "width": np.diff(e),
                "k0": np.clip(k0, 0, n - 1), "k1": np.clip(k0 + 1, 0, n - 1),
                "t": np.clip(s - k0, 0.0, 1.0).astype(np.float32),
                "outside": (centre < 0) | (centre > n)}

    def clipped_mm(self, frame: np.ndarray) -> np.ndarray:
        """Steps 1 and 2: ``frame`` (uint16 mm or float m) as clipped uint16 millimetres."""
        frame = check_frame(frame, (self.sensor.height, self.sensor.width))
        return clip_mm(frame, self.min_mm, self.max_mm)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """The policy's ``(height, width)`` float32 depth image in metres."""
        frame = check_frame(frame, (self.sensor.height, self.sensor.width))
        if self.identity:  # the policy's own camera (envsim's frames): range only
            return clip_mm(frame, self.min_mm, self.max_mm).astype(np.float32) / np.float32(
                1000.0)
        if self.method == "point":
            return self._point(frame)
        if self._buf is None:
            self._buf = np.empty(frame.shape, dtype=np.uint16)
        mm = clip_mm(frame, self.min_mm, self.max_mm, out=self._buf)
        h = self._area(mm, self._plan["x"], axis=1)  # rows are contiguous: columns first
        v = self._area(h, self._plan["y"], axis=0)
        return np.rint(v).astype(np.float32) / np.float32(1000.0)

    def _point(self, frame: np.ndarray) -> np.ndarray:
        """Bilinear depth at each policy pixel's centre, clipped (method ``"point"``)."""
        py, px = self._plan["y"], self._plan["x"]
        ty, tx = py["t"][:, None], px["t"][None, :]
        corners = []
        for ky in (py["k0"], py["k1"]):
            for kx in (px["k0"], px["k1"]):
                v = frame[ky[:, None], kx[None, :]]
                if v.dtype == np.uint16:
                    m = v.astype(np.float32)
                    m[v == 0] = self.max_mm
                else:
                    with np.errstate(invalid="ignore", over="ignore"):
                        ok = np.isfinite(v) & (v > 0)
                        m = np.where(ok, v * 1000.0, self.max_mm).astype(np.float32)
                corners.append(m)
        a, b, c, d = corners
        out = (a * (1 - tx) + b * tx) * (1 - ty) + (c * (1 - tx) + d * tx) * ty
        np.clip(out, self.min_mm, self.max_mm, out=out)
        if self.pad == "far":
            out[py["outside"], :] = self.max_mm
            out[:, px["outside"]] = self.max_mm
        return np.rint(out) / np.float32(1000.0)

    def _area(self, a: np.ndarray, plan: dict[str, np.ndarray], axis: int) -> np.ndarray:
        """Exact area means of ``a`` along ``axis`` between the plan's edges: whole pixels
        summed by ``reduceat``, the cut pixels at both ends weighted by their overlap, and
        the parts beyond the image filled by the pad value."""
        i, frac = plan["i"], plan["frac"]
        n = a.shape[axis]
        acc = np.int64 if a.dtype.kind in "ui" else np.float64
        whole = np.add.reduceat(a, i, axis=axis, dtype=acc)
        shape = [1, 1]
        shape[axis] = -1
        whole = np.take(whole, np.arange(len(i) - 1), axis=axis)
        whole[(slice(None), plan["empty"]) if axis else plan["empty"]] = 0
        cut = np.take(a, i, axis=axis).astype(np.float64)
        fr = frac.reshape(shape)
        part = np.diff(fr * cut, axis=axis)  # + frac_{j+1} a[i_{j+1}] - frac_j a[i_j]
        if self.pad == "edge":
            lo = np.take(a, [0], axis=axis).astype(np.float64)
            hi = np.take(a, [n - 1], axis=axis).astype(np.float64)
            pad = plan["d_below"].reshape(shape) * lo + plan["d_above"].reshape(shape) * hi
        else:
            pad = (plan["d_below"] + plan["d_above"]).reshape(shape) * float(self.max_mm)
        return (whole + part + pad) / plan["width"].reshape(shape)


def clip_mm(frame: np.ndarray, min_mm: int, max_mm: int,
            out: np.ndarray | None = None) -> np.ndarray:
    """A uint16 mm or float m frame as uint16 mm clipped to ``[min_mm, max_mm]``, with no
    return (0; NaN, inf or <= 0 for floats) read as ``max_mm``."""
    if out is None:
        out = np.empty(frame.shape, dtype=np.uint16)
    if frame.dtype == np.uint16:
        # 0 - 1 wraps to 65535, so one clip sends "no return" to the far bound.
        np.subtract(frame, 1, out=out)
        np.clip(out, max(min_mm - 1, 0), max_mm - 1, out=out)
        np.add(out, 1, out=out)
        return out
    with np.errstate(invalid="ignore", over="ignore"):
        valid = np.isfinite(frame) & (frame > 0)
        mm = np.rint(np.where(valid, frame, 0.0) * 1000.0)
    np.clip(mm, min_mm, max_mm, out=mm)
    mm[~valid] = max_mm
    out[...] = mm
    return out


def check_frame(frame: object, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``frame`` as a 2-D uint16 (mm) or float (m) array, or a :class:`FrameError`."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"depth frame must be a numpy array; got {type(frame).__name__}")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if frame.ndim != 2:
        raise FrameError(f"depth frame must be 2-D (height, width) (or (height, width, 1)); "
                         f"got ndim={frame.ndim}, shape {frame.shape}")
    if frame.dtype != np.uint16 and frame.dtype not in (np.float32, np.float64):
        raise FrameError(f"depth frame dtype {frame.dtype} is not supported; allowed: uint16 "
                         "millimetres or float32 / float64 metres (0 or NaN = no return)")
    if shape is not None and frame.shape != shape:
        raise FrameError(f"depth frame shape {frame.shape} does not match the sensor's "
                         f"{shape} (height, width); give the sensor's camera to runtime.load")
    return frame
