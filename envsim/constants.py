"""Physical constants of the simulated robot and its depth camera, with their sources.

Everything geometric that the env, the MJCF builder and the tests agree on lives here, so a
number is changed in one place.

Sources
-------
- Kobuki base (Turtlebot 2): 354 mm diameter, maximum translational velocity 0.7 m/s,
  maximum rotational velocity 180 deg/s. Yujin Robot, "Kobuki User Guide" (2013), and
  http://kobuki.yujinrobot.com/about2/ (specifications).
- Turtlebot 2 stack height: about 420 mm with the standard plates. Clearpath Robotics,
  https://clearpathrobotics.com/turtlebot-2-open-source-robot/ (the paper's footnote 1).
- Kinect mount on Turtlebot 2: the ``camera_rgb_frame`` joint of ``turtlebot_description``
  (``kinect.urdf.xacro`` / ``sensors/kinect.urdf.xacro``) sits at about 287 mm above the
  floor. We place the optical centre on the front edge of the cylinder (see CAMERA_FORWARD_M)
  so the robot never sees its own body.
- Depth range: Kinect for Windows v2 (the paper's footnote 2) measures 0.5 m to 4.5 m.
- Field of view and resolution: the paper, Section 2.1 (60 degrees horizontal, 800x640
  downsampled to 80x64).
- Velocity bounds: the paper, Section 2.1 (linear 0..1 m/s, angular -pi/2..pi/2 rad/s). These
  exceed the Kobuki's 0.7 m/s on purpose: the paper's task is the reference.
"""

from __future__ import annotations

import math

# Robot body (Kobuki base + Turtlebot 2 stack), modelled as one upright cylinder.
ROBOT_RADIUS_M = 0.354 / 2.0
ROBOT_HEIGHT_M = 0.42

# Camera: optical centre just in front of the cylinder, at the Kinect's height.
CAMERA_HEIGHT_M = 0.287
CAMERA_FORWARD_M = ROBOT_RADIUS_M + 0.005

# Depth image (the paper's defaults).
DEPTH_WIDTH = 80
DEPTH_HEIGHT = 64
DEPTH_HFOV_DEG = 60.0
DEPTH_MIN_RANGE_M = 0.5
DEPTH_MAX_RANGE_M = 4.5
DEPTH_HISTORY = 10
PAPER_RENDER_WIDTH = 800
PAPER_RENDER_HEIGHT = 640

# Action bounds (the paper).
LINEAR_VEL_MIN = 0.0
LINEAR_VEL_MAX = 1.0
ANGULAR_VEL_MAX = math.pi / 2.0

# Control.
CONTROL_DT_S = 0.1  # 10 Hz, a common rate for Turtlebot velocity commands.
PHYSICS_SUBSTEPS = 4  # collision checks per control period (2.5 cm apart at 1 m/s).
MAX_STEPS = 1000  # the paper's "Max Timesteps".

# Reward (the paper, Equations 1-4).
GOAL_RADIUS_M = 0.1
GOAL_REWARD = 15.0
COLLISION_REWARD = -15.0

# Arena.
ARENA_SIDE_M = 10.0
WALL_THICKNESS_M = 0.5
WALL_HEIGHT_M = 1.0


def vertical_fov_deg(hfov_deg: float, width: int, height: int) -> float:
    """Vertical field of view of a pinhole camera with square pixels."""
    half = math.radians(hfov_deg) / 2.0
    return math.degrees(2.0 * math.atan(math.tan(half) * height / width))
