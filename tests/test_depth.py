"""Depth images against MuJoCo's ray caster, the camera contract and the GL backends."""

import math
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

import envsim
from envsim import constants as C


def ray_depth(env: envsim.SwarmEnv, i: int, du: float = 0.0, dv: float = 0.0) -> np.ndarray:
    """Depth along the optical axis of the first surface on each pixel's ray (mj_multiRay)."""
    m, d = env.model, env.data
    ds = env.depth_spec
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, f"{env.agents[i]}/depth")
    ty = math.tan(math.radians(m.cam_fovy[cid]) / 2)
    tx = ty * ds.width / ds.height
    u = (np.arange(ds.width) + 0.5 + du) / ds.width * 2 - 1
    v = 1 - (np.arange(ds.height) + 0.5 + dv) / ds.height * 2
    x, y = np.meshgrid(u * tx, v * ty)
    dirs = np.stack([x, y, -np.ones_like(x)], -1).reshape(-1, 3) @ d.cam_xmat[cid].reshape(3, 3).T
    norm = np.linalg.norm(dirs, axis=1)
    n = len(dirs)
    geom = np.zeros(n, np.int32)
    dist = np.zeros(n)
    mujoco.mj_multiRay(m, d, d.cam_xpos[cid].copy(), (dirs / norm[:, None]).ravel(), None, 1, -1,
                       geom, dist, None, n, 100.0)
    z = dist / norm  # |(x, y, -1)| = norm, so t / norm is the distance along the optical axis
    z[geom < 0] = np.inf
    return z.reshape(ds.height, ds.width)


def test_depth_matches_ray_casting_for_random_poses():
    """Every in-range pixel is within 2 cm of the ray through its centre. At a silhouette the
    surface under the pixel centre is ambiguous (a tangent ray), so a pixel that misses there
    must lie between the depths seen across its own footprint; such pixels must be rare."""
    checked = edge = 0
    for seed in range(12):
        env = envsim.SwarmEnv("random", n_robots=8, min_spacing_m=0.8, seed=seed)
        obs = env.reset(seed=seed)
        mujoco.mj_forward(env.model, env.data)
        ds = env.depth_spec
        for i in range(env.n_agents):
            z = ray_depth(env, i)
            img = envsim.depth_mm_to_m(obs.depth_mm[i, -1]).astype(np.float64)
            in_range = (z > ds.min_range_m) & (z < ds.max_range_m)
            ok = np.abs(img - z) <= 0.02
            miss = in_range & ~ok
            if miss.any():
                zs = [np.clip(ray_depth(env, i, du, dv), ds.min_range_m, ds.max_range_m)
                      for du in (-0.5, 0, 0.5) for dv in (-0.5, 0, 0.5)]
                lo, hi = np.min(zs, axis=0) - 0.02, np.max(zs, axis=0) + 0.02
                assert np.all((img[miss] >= lo[miss]) & (img[miss] <= hi[miss])), (seed, i)
                edge += int(miss.sum())
            checked += int(in_range.sum())
        env.close()
    assert checked > 100_000
    assert edge <= checked * 1e-3


def test_clipping_to_the_documented_range():
    env = envsim.SwarmEnv("square", seed=0)
    obs = env.reset(seed=0)
    depth = envsim.depth_mm_to_m(obs.depth_mm)
    ds = env.depth_spec
    assert (ds.width, ds.height, ds.hfov_deg, ds.history) == (80, 64, 60.0, 10)
    assert depth.min() >= ds.min_range_m and depth.max() <= ds.max_range_m
    # Looking across an empty 10 m arena, the far wall is beyond range: the top rows read max.
    assert np.all(depth[:, -1, 0, :] == np.float32(ds.max_range_m))
    # The floor is visible in the bottom rows, nearer than the maximum.
    assert np.all(depth[:, -1, -1, :] < ds.max_range_m)


def place(env: envsim.SwarmEnv, poses: np.ndarray) -> envsim.BatchObs:
    """Reset, then move the robots to ``poses`` and render (through a zero-velocity step)."""
    env.reset(seed=0)
    env._pose[:] = poses
    env._write_poses()
    out = env.step(np.zeros((env.n_agents, 2), np.float32))
    return out.obs


def test_robot_facing_a_wall_sees_its_distance():
    env = envsim.SwarmEnv("square", seed=0)
    half = env.spec.arena_side_m / 2
    for gap in (0.8, 1.5, 2.5, 4.0):
        # robot_2 faces +x; put its camera `gap` metres from the east wall, others far away.
        poses = np.array([[0, 4, 0.0], [0, -4, 0.0], [half - C.CAMERA_FORWARD_M - gap, 0, 0.0],
                          [-4, 0, np.pi]])
        obs = place(env, poses)
        centre = envsim.depth_mm_to_m(obs.depth_mm[2, -1, 20:30, 35:45])
        np.testing.assert_allclose(centre, gap, atol=0.002)


def test_another_robot_in_view_appears_at_its_depth():
    env = envsim.SwarmEnv("square", seed=0)
    for gap in (1.0, 2.0, 3.0):
        # robot_2 at the origin faces +x; robot_0 stands `gap` m ahead of robot_2's camera.
        x0 = C.CAMERA_FORWARD_M + gap + C.ROBOT_RADIUS_M
        poses = np.array([[x0, 0, np.pi], [0, 4, 0.0], [0, 0, 0.0], [0, -4, 0.0]])
        obs = place(env, poses)
        img = envsim.depth_mm_to_m(obs.depth_mm[2, -1])
        # The nearest point of the cylinder is on the optical axis, at the image centre column.
        mid = img[31:37, 39:41]  # rows inside the robot for gaps up to 3 m
        np.testing.assert_allclose(mid, gap, atol=0.003)


def test_paper_render_path_800x640_downsampled():
    env = envsim.SwarmEnv.from_overrides("square", seed=0, render_scale=10)
    obs = env.reset(seed=0)
    fast = envsim.SwarmEnv("square", seed=0).reset(seed=0)
    assert obs.depth_mm.shape == fast.depth_mm.shape == (4, 10, 64, 80)
    diff = np.abs(obs.depth_mm[:, -1].astype(int) - fast.depth_mm[:, -1].astype(int))
    # Block averages differ from centre samples only near edges and grazing floor rows.
    assert np.median(diff) <= 5
    assert not np.array_equal(obs.depth_mm, fast.depth_mm)


def test_camera_config_errors_name_the_value():
    with pytest.raises(ValueError, match="camera.width=0"):
        envsim.CameraConfig(width=0)
    with pytest.raises(ValueError, match="hfov_deg=200"):
        envsim.CameraConfig(hfov_deg=200)
    with pytest.raises(ValueError, match="min_range_m=5"):
        envsim.CameraConfig(min_range_m=5, max_range_m=4)


def _run(code: str, **env_vars: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update(env_vars)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120, cwd=os.path.dirname(os.path.dirname(__file__)))


RENDER = ("import envsim, os; e = envsim.make_env('square'); o, _ = e.reset(seed=0); "
          "print(os.environ['MUJOCO_GL'], o['robot_0']['depth'].shape)")


def test_default_backend_is_egl_without_any_user_setting():
    r = _run(RENDER)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "egl"


def test_osmesa_backend_renders_the_same_depth():
    import ctypes.util

    if ctypes.util.find_library("OSMesa") is None:
        pytest.skip("libosmesa6 is not installed (apt-get install libosmesa6)")
    code = ("import envsim, numpy as np, sys; o = envsim.SwarmEnv('square').reset(seed=0); "
            "np.save(sys.argv[1] if len(sys.argv) > 1 else '/dev/stdout', o.depth_mm)")
    r = _run(code.replace("sys.argv[1] if len(sys.argv) > 1 else '/dev/stdout'", "'/tmp/_o.npy'"),
             MUJOCO_GL="osmesa")
    assert r.returncode == 0, r.stderr
    ref = envsim.SwarmEnv("square").reset(seed=0).depth_mm
    np.testing.assert_allclose(np.load("/tmp/_o.npy").astype(int), ref.astype(int), atol=3)


def test_unknown_backend_error_names_both_backends():
    r = _run(RENDER, MUJOCO_GL="vulkan")
    assert r.returncode != 0
    assert "egl" in r.stderr and "osmesa" in r.stderr and "vulkan" in r.stderr


def test_missing_egl_driver_error_names_both_backends_and_packages():
    # With no EGL vendor library glvnd cannot initialise any display.
    r = _run(RENDER, MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent.json",
             __EGL_VENDOR_LIBRARY_DIRS="/nonexistent")
    assert r.returncode != 0
    assert "GLBackendError" in r.stderr
    assert "osmesa" in r.stderr and "libosmesa6" in r.stderr and "libegl1" in r.stderr
