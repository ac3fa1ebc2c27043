"""ROS 2 messages -> numpy and floats, by field name only.

The functions read the attributes that ``sensor_msgs/Image``, ``sensor_msgs/CameraInfo``,
``nav_msgs/Odometry`` and ``geometry_msgs/PoseStamped`` have in every ROS 2 distribution, so
they take the message objects of ``rosbags`` (the replay) and of ``rclpy`` (the node) alike
(``nav_msgs/Path`` too).
"""

from __future__ import annotations

import math

import numpy as np

from runtime.preprocess import Camera, FrameError

ENCODINGS = {"16UC1": np.uint16, "mono16": np.uint16, "32FC1": np.float32}


def stamp_s(header) -> float:
    """A ``std_msgs/Header``'s stamp in seconds."""
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def image_to_array(msg) -> np.ndarray:
    """A depth ``sensor_msgs/Image`` as ``(height, width)`` uint16 mm (``16UC1``, ``mono16``)
    or float32 m (``32FC1``), in native byte order, honouring ``step`` and ``is_bigendian``."""
    enc = str(msg.encoding)
    if enc not in ENCODINGS:
        raise FrameError(f"depth image encoding {enc!r} is not supported; allowed: "
                         f"{' | '.join(ENCODINGS)} (uint16 mm or float32 m)")
    base = np.dtype(ENCODINGS[enc])
    dt = base.newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(memoryview(msg.data).cast("B") if not isinstance(msg.data, np.ndarray)
                         else msg.data.view(np.uint8), dtype=np.uint8)
    if step < w * base.itemsize or data.size < h * step:
        raise FrameError(f"depth image {w}x{h} {enc}: step {step} and {data.size} bytes do not "
                         f"hold {h} rows of {w * base.itemsize} bytes")
    rows = data[:h * step].reshape(h, step)[:, :w * base.itemsize]
    return np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(base, copy=False)


def yaw_of(q) -> float:
    """Heading (rad) of a ``geometry_msgs/Quaternion`` (rotation about z)."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry(msg) -> tuple[float, float, float, float, float]:
    """``(x, y, yaw, linear m/s, angular rad/s)`` of a ``nav_msgs/Odometry``."""
    p = msg.pose.pose
    t = msg.twist.twist
    return (float(p.position.x), float(p.position.y), yaw_of(p.orientation),
            float(t.linear.x), float(t.angular.z))


def goal_xy(msg) -> tuple[float, float]:
    """The position of a ``geometry_msgs/PoseStamped`` goal."""
    return float(msg.pose.position.x), float(msg.pose.position.y)


def camera_from_info(msg) -> Camera:
    """A :class:`runtime.Camera` from a ``sensor_msgs/CameraInfo``'s ``k`` matrix."""
    k = [float(v) for v in msg.k]
    if len(k) != 9 or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"CameraInfo k={k!r} has no focal lengths (k[0], k[4] must be > 0)")
    return Camera.from_intrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5])


def path_xy(msg) -> list[tuple[float, float]]:
    """The positions of a ``nav_msgs/Path``'s poses, in order."""
    return [(float(p.pose.position.x), float(p.pose.position.y)) for p in msg.poses]
