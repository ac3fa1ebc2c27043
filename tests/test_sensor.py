"""Sensor realism: range-dependent noise, missing pixels and per-episode camera jitter."""

from __future__ import annotations

import numpy as np
import pytest

import envsim
from envsim.sensor import kinect_sigma_m


def one_robot_facing_wall(**camera) -> envsim.SwarmEnv:
    """One robot looking at the east wall from 3 m: the image holds floor pixels near the
    bottom (close) and wall pixels (far)."""
    spec = envsim.ScenarioSpec("wall", (envsim.RobotSpec((1.5, 0.0, 0.0), (-3.0, 0.0)),))
    return envsim.SwarmEnv(spec, seed=0, **camera)


def frames(env: envsim.SwarmEnv, n: int) -> np.ndarray:
    out = []
    for i in range(n):
        out.append(env.reset(seed=i).depth_mm[0, -1].astype(np.float64))
    return np.array(out)


def test_noise_grows_with_range_like_a_kinect():
    clean = one_robot_facing_wall()
    noisy = one_robot_facing_wall(noise_scale=1.0)
    ref = frames(clean, 1)[0]
    got = frames(noisy, 30)
    assert np.all(frames(clean, 3) == ref)  # the renderer itself is exact and repeatable
    err = (got - ref) / 1000.0
    for lo, hi in ((0.5, 1.5), (3.0, 3.6)):
        sel = (ref / 1000.0 >= lo) & (ref / 1000.0 < hi)
        assert sel.sum() > 50
        want = kinect_sigma_m(ref[sel] / 1000.0).mean()
        assert err[:, sel].std() == pytest.approx(want, rel=0.25)
    # pixels with no return stay no return; every value stays inside the clip range
    assert np.all(got[:, ref >= 4500] == 4500)
    assert got.min() >= 500 and got.max() <= 4500
    clean.close()
    noisy.close()


def test_missing_pixels_read_as_no_return():
    env = one_robot_facing_wall(dropout=0.05)
    ref = frames(one_robot_facing_wall(), 1)[0]
    got = frames(env, 20)
    changed = got != ref
    assert np.all(got[changed] == 4500)
    assert changed[:, ref < 4500].mean() == pytest.approx(0.05, abs=0.01)
    env.close()


def test_camera_height_and_pitch_jitter_per_episode_deterministic_by_seed():
    env = one_robot_facing_wall(height_jitter_m=0.03, pitch_jitter_deg=5.0)
    cid = env._cam_ids[0]
    z0 = env._cam_pose0[0][0, 2]
    poses = []
    for s in range(8):
        env.reset(seed=s)
        poses.append((env.model.cam_pos[cid, 2] - z0, *env.model.cam_quat[cid]))
    poses = np.array(poses)
    assert np.all(np.abs(poses[:, 0]) <= 0.03) and poses[:, 0].std() > 0.005
    assert len({tuple(np.round(p, 6)) for p in poses}) == 8
    env.reset(seed=3)
    np.testing.assert_allclose(env.model.cam_quat[cid], poses[3, 1:])
    env.close()


def test_sensor_values_are_checked():
    for key, bad in (("noise_scale", -1.0), ("dropout", 0.9), ("pitch_jitter_deg", 40.0)):
        with pytest.raises(ValueError, match=key):
            envsim.CameraConfig(**{key: bad})
