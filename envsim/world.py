"""MJCF for a scenario: floor, four walls, obstacles and one body per robot.

The model is kept as data (an MJCF string built from the :class:`ScenarioSpec`) and every
element is named, so code looks things up by name, never by index:

- ``floor``, ``wall_east`` / ``wall_north`` / ``wall_west`` / ``wall_south``, ``obstacle_<i>``;
- per robot ``robot_<i>``: body ``robot_<i>``, joints ``robot_<i>/x``, ``robot_<i>/y``,
  ``robot_<i>/yaw``, geom ``robot_<i>/body``, camera ``robot_<i>/depth`` (a rig of
  ``camera.views`` > 1: ``robot_<i>/depth0`` ..), goal marker site ``robot_<i>/goal``;
- camera ``top`` (orthographic, looking down on the arena) for :meth:`SwarmEnv.render`.

Robots are kinematic: the env writes their planar pose into ``qpos`` and asks MuJoCo for
contacts (``mj_kinematics`` + ``mj_collision``); no forces are simulated. Robots and static
geometry share collision bit 1, the floor has none, so every contact is a collision we count.
"""

from __future__ import annotations

import math

from envsim import constants as C
from envsim.scenario import BoxObstacle, CylinderObstacle, ScenarioSpec

ROBOT_RGBA = "0.15 0.35 0.75 1"
GOAL_RGBA = "0.1 0.8 0.2 0.6"
WALL_RGBA = "0.6 0.6 0.6 1"
OBSTACLE_RGBA = "0.75 0.45 0.2 1"
TOP_VIEW_PX = 480
CYLINDER_SLICES = 32
"""Polygon sides of every drawn cylinder: within 0.9 mm of the true radius, under the 1 mm
depth quantum (benchmarks/render_slices.py measures what 128 would cost)."""
PARKED_GEOM_GROUP = 5
"""The geom group of robots out of the episode (parked outside the arena): no camera draws
it (``mjvOption.geomgroup`` hides groups 3-5 by default; the depth cameras say so
explicitly). A mix env has bodies for its largest scene, on average ~14 of 20 of them parked
in ``generalist_crowds``, and each camera would still draw them (hiding them: 1.1-1.4x env
steps/s on mixes, ``render_slices.py --baseline parked``)."""
CYLINDER_STACKS = 1
"""Bands along a cylinder's height. The side is flat in that direction, so one band draws the
same depth as MuJoCo's default 16 (measured: 0 or 1-2e-6 of the pixels differ, by 1 mm) with
1/16 of the side's triangles: 1.5-2.7x env steps/s (``render_slices.py --baseline stacks``)."""


def agent_name(i: int) -> str:
    return f"robot_{i}"


def build_mjcf(
    spec: ScenarioSpec,
    *,
    hfov_deg: float,
    width: int,
    height: int,
    near_m: float,
    far_m: float,
    offscreen_width: int,
    offscreen_height: int,
    timestep_s: float,
    n_bodies: int | None = None,
    views: int = 1,
) -> str:
    """Return the MJCF text for ``spec`` with cameras of the given intrinsics.

    ``near_m`` / ``far_m`` become MuJoCo's clip planes (``visual/map`` is relative to the
    model extent, which we pin with ``statistic/extent`` so the planes are exact).
    ``n_bodies`` robot bodies are built (default: the scene's robots); a scene mix builds the
    most robots any of its scenes has and parks the unused ones outside the arena.
    ``views`` cameras per robot tile ``hfov_deg`` over ``width`` columns (see
    ``envsim.DepthSpec.views``): ``robot_i/depth`` when 1, else ``robot_i/depth0`` (the
    leftmost) .. ``robot_i/depth{views-1}``, all at one optical centre, each turned by its
    yaw.
    """
    half = spec.arena_side_m / 2.0
    t = C.WALL_THICKNESS_M
    wh = C.WALL_HEIGHT_M / 2.0
    extent = spec.arena_side_m
    fovy = C.vertical_fov_deg(hfov_deg / views, width // views, height)
    yaws = [math.radians(((views - 1) / 2.0 - v) * hfov_deg / views) for v in range(views)]
    lines = [
        f'<mujoco model="depthswarm_{spec.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{timestep_s:.6g}" gravity="0 0 0"/>',
        f'  <statistic extent="{extent:.6g}" center="0 0 0.5"/>',
        "  <visual>",
        f'    <global offwidth="{offscreen_width}" offheight="{offscreen_height}"/>',
        # No multisampling (each pixel is the sample at its centre, as a ray sees it) and
        # CYLINDER_SLICES sides and CYLINDER_STACKS bands per cylinder: n robots see n
        # cylinders, so the triangles drawn per step grow with n^2.
        f'    <quality offsamples="0" shadowsize="0" numslices="{CYLINDER_SLICES}" '
        f'numstacks="{CYLINDER_STACKS}"/>',
        f'    <map znear="{near_m / extent:.9g}" zfar="{far_m / extent:.9g}"/>',
        "  </visual>",
        "  <worldbody>",
        '    <light name="sun" directional="true" pos="0 0 10" dir="0 0 -1" castshadow="false"/>',
        # One grid cell for the whole floor: llvmpipe draws 10k small quads far slower.
        f'    <geom name="floor" type="plane" size="{half + t:.6g} {half + t:.6g} {half + t:.6g}" '
        'contype="0" conaffinity="0" rgba="0.9 0.9 0.85 1"/>',
    ]
    walls = {
        "east": (half + t / 2, 0.0, t / 2, half + t),
        "north": (0.0, half + t / 2, half + t, t / 2),
        "west": (-half - t / 2, 0.0, t / 2, half + t),
        "south": (0.0, -half - t / 2, half + t, t / 2),
    }
    for name, (x, y, sx, sy) in walls.items():
        lines.append(
            f'    <geom name="wall_{name}" type="box" pos="{x:.6g} {y:.6g} {wh:.6g}" '
            f'size="{sx:.6g} {sy:.6g} {wh:.6g}" contype="1" conaffinity="1" rgba="{WALL_RGBA}"/>')
    for i, o in enumerate(spec.obstacles):
        hz = o.height_m / 2.0
        if isinstance(o, BoxObstacle):
            lines.append(
                f'    <geom name="obstacle_{i}" type="box" pos="{o.center[0]:.6g} '
                f'{o.center[1]:.6g} {hz:.6g}" size="{o.half_size[0]:.6g} {o.half_size[1]:.6g} '
                f'{hz:.6g}" euler="0 0 {o.yaw_rad:.9g}" contype="1" conaffinity="1" '
                f'rgba="{OBSTACLE_RGBA}"/>')
        elif isinstance(o, CylinderObstacle):
            lines.append(
                f'    <geom name="obstacle_{i}" type="cylinder" pos="{o.center[0]:.6g} '
                f'{o.center[1]:.6g} {hz:.6g}" size="{o.radius_m:.6g} {hz:.6g}" contype="1" '
                f'conaffinity="1" rgba="{OBSTACLE_RGBA}"/>')
    rh = C.ROBOT_HEIGHT_M / 2.0
    for i in range(spec.n_robots if n_bodies is None else n_bodies):
        a = agent_name(i)
        # Goal markers are sites in group 4: drawn in the top view, never in depth images.
        lines.append(
            f'    <site name="{a}/goal" type="cylinder" pos="0 0 0.002" '
            f'size="{C.GOAL_RADIUS_M:.6g} 0.002" group="4" rgba="{GOAL_RGBA}"/>')
        lines += [
            f'    <body name="{a}">',
            f'      <joint name="{a}/x" type="slide" axis="1 0 0"/>',
            f'      <joint name="{a}/y" type="slide" axis="0 1 0"/>',
            f'      <joint name="{a}/yaw" type="hinge" axis="0 0 1"/>',
            f'      <geom name="{a}/body" type="cylinder" size="{C.ROBOT_RADIUS_M:.6g} {rh:.6g}" '
            f'pos="0 0 {rh + 0.001:.6g}" contype="1" conaffinity="1" rgba="{ROBOT_RGBA}"/>',
            f'      <site name="{a}/front" type="box" pos="{C.ROBOT_RADIUS_M * 0.7:.6g} 0 '
            f'{C.ROBOT_HEIGHT_M + 0.002:.6g}" size="0.05 0.02 0.002" group="4" rgba="1 1 1 1"/>',
        ]
        for v, yaw in enumerate(yaws):
            # The camera looks along its -z with +y up: -z = body +x (forward) turned by yaw
            # (left positive), +x = image right = (sin yaw, -cos yaw, 0), +y = world +z.
            name = f"{a}/depth" if views == 1 else f"{a}/depth{v}"
            # All views share one optical centre on the front of the body, so they meet
            # along one ray (cameras set out along their own axes would leave a blind lane
            # between two views, 0.28 m wide for 100-degree views, straight ahead for 2).
            lines.append(
                f'      <camera name="{name}" pos="{C.CAMERA_FORWARD_M:.6g} 0 '
                f'{C.CAMERA_HEIGHT_M:.6g}" xyaxes="{math.sin(yaw):.9g} {-math.cos(yaw):.9g} 0 '
                f'0 0 1" fovy="{fovy:.9g}"/>')
        lines.append("    </body>")
    top_h = 2 * (half + t)
    lines += [
        f'    <camera name="top" pos="0 0 {extent + 5:.6g}" xyaxes="1 0 0 0 1 0" '
        f'projection="orthographic" fovy="{top_h:.6g}"/>',
        "  </worldbody>",
        "</mujoco>",
    ]
    return "\n".join(lines)


def wrap_angle(a):
    """Wrap radians to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
