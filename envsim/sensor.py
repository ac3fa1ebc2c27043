"""Sensor realism: range-dependent depth noise, missing pixels and camera mounting jitter.

Off by default (the paper's perfect renderer); the training preset turns on mild values so a
policy does not depend on a perfect depth image to work on a robot.

- **Noise** (``noise_scale``): Gaussian axial noise whose standard deviation grows with the
  square of the range, as a structured-light Kinect's does: sigma(z) = noise_scale *
  (1.2 mm + 1.9 mm * (z - 0.4 m)^2 / m^2) (Nguyen, Izadi and Lovell 2012, "Modeling Kinect
  Sensor Noise for Improved 3D Reconstruction and Tracking", Eq. 7 at small incidence angles):
  2 mm at 1 m, 33 mm at 4.5 m with ``noise_scale = 1``. Pixels with no return stay no return.
- **Missing pixels** (``dropout``): each pixel independently has no return with this
  probability. A real sensor reports those as 0 (or NaN); the env, like the robot runtime's
  preprocessing, reads "no return" as the far clip ``max_range_m``.
- **Mounting jitter** (``height_jitter_m``, ``pitch_jitter_deg``): every episode each camera's
  height and pitch are drawn uniformly within +- these half-widths around the nominal mount.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

NOISE_A_M = 0.0012
NOISE_B_PER_M = 0.0019
NOISE_Z0_M = 0.4
BANK_FRAMES = 64  # pre-drawn noise frames; each robot-step picks one at random


def kinect_sigma_m(z_m: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Axial noise standard deviation (m) at range ``z_m`` (Nguyen et al. 2012)."""
    return scale * (NOISE_A_M + NOISE_B_PER_M * (z_m - NOISE_Z0_M) ** 2)


class SensorModel:
    """Applies a ``CameraConfig``'s noise settings; its random stream is its own, so turning
    noise on does not change which episodes an env draws."""

    def __init__(self, camera, seed: int | None = None):
        self.cam = camera
        self.reseed(seed)
        self.active = camera.noise_scale > 0 or camera.dropout > 0
        self._min_mm = round(camera.min_range_m * 1000)
        self._max_mm = round(camera.max_range_m * 1000)

    def reseed(self, seed: int | None) -> None:
        ss = np.random.SeedSequence(None if seed is None else [int(seed), 0x5E115])
        self._rng = np.random.default_rng(ss)
        # Drawing 5k normals per robot-step cost 20 % of the env's time; a bank of frames
        # drawn once, picked at random per robot and step, costs almost nothing.
        shape = (BANK_FRAMES, self.cam.height, self.cam.width)
        self._eps = self._rng.standard_normal(shape, dtype=np.float32)
        self._drop = self._rng.random(shape, dtype=np.float32) < self.cam.dropout

    def jitter_cameras(self, model: mujoco.MjModel, cam_ids: list[int],
                       nominal: tuple[np.ndarray, np.ndarray]) -> None:
        """Draw every robot's camera height and pitch for a new episode (``cam_ids`` robot-
        major; the ``camera.views`` cameras of one rig move together, as one mount)."""
        h, p = self.cam.height_jitter_m, self.cam.pitch_jitter_deg
        if h <= 0 and p <= 0:
            return
        pos0, quat0 = nominal
        v = self.cam.views
        n = len(cam_ids) // v
        dz = self._rng.uniform(-h, h, n) if h > 0 else np.zeros(n)
        pitch = np.radians(self._rng.uniform(-p, p, n)) if p > 0 else np.zeros(n)
        dz, pitch = np.repeat(dz, v), np.repeat(pitch, v)
        q = np.empty(4)
        for k, cid in enumerate(cam_ids):
            model.cam_pos[cid] = pos0[k]
            model.cam_pos[cid, 2] += dz[k]
            # The camera's own x axis (image right) is horizontal: turning about it is pitch.
            half = pitch[k] / 2.0
            mujoco.mju_mulQuat(q, quat0[k], np.array([math.cos(half), math.sin(half), 0, 0]))
            model.cam_quat[cid] = q

    def corrupt(self, frame_mm: np.ndarray, which: np.ndarray) -> None:
        """Add noise and drop pixels in the rows ``which`` of ``frame_mm`` (in place)."""
        if not self.active:
            return
        rows = np.flatnonzero(which)
        if not len(rows):
            return
        f = frame_mm[rows]
        cam = self.cam
        pick = self._rng.integers(BANK_FRAMES, size=len(rows))
        if cam.noise_scale > 0:
            z = f.astype(np.float32) / np.float32(1000.0)
            eps = self._eps[pick]
            noisy = z + kinect_sigma_m(z, cam.noise_scale).astype(np.float32) * eps
            noisy = np.clip(np.rint(noisy * 1000.0), self._min_mm, self._max_mm)
            f = np.where(f >= self._max_mm, f, noisy.astype(np.uint16))
        if cam.dropout > 0:
            f[self._drop[self._rng.permutation(pick)]] = self._max_mm
        frame_mm[rows] = f
