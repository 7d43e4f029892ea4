"""What the nodes read from and write to ROS 2 messages, with the checks of a sample.

The unicycle's state ``x = (px, py, v, theta)`` (DESIGN §1) travels as a
``nav_msgs/Odometry``: ``pose.pose.position.x``/``.y``, the heading as the yaw of
``pose.pose.orientation`` (a rotation about z), the speed as ``twist.twist.linear.x`` (the
body frame's forward speed, as Odometry's ``child_frame_id`` convention has it). Stamps are
``builtin_interfaces/Time``: whole nanoseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from builtin_interfaces.msg import Time

NS = 1_000_000_000


def to_stamp(t: float) -> Time:
    """``t`` seconds (>= 0) as a ROS time, rounded to the nanosecond."""
    return from_ns(round_ns(t))


def round_ns(t: float) -> int:
    """``t`` seconds as whole nanoseconds (what a stamp carries)."""
    return round(t * NS)


def on_wire(t: float) -> float:
    """``t`` as it arrives: rounded to the nanosecond and read back as seconds."""
    return round_ns(t) / 1e9


def stamp_ns(stamp: Time) -> int:
    """A ROS time in whole nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def stamp_seconds(stamp: Time) -> float:
    """A ROS time in seconds: the float64 nearest its whole nanoseconds."""
    return (stamp.sec * NS + stamp.nanosec) / 1e9


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the rotation by ``theta`` about z."""
    return (0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta))


@dataclass(frozen=True)
class Sample:
    """An odometry message read as the unicycle's state, or why it was rejected."""

    stamp: float
    state: tuple[float, float, float, float] | None
    reason: str | None = None  # a counter name (see ``controller.COUNTERS``) when rejected


def read_odometry(msg) -> Sample:
    """The state ``(px, py, v, theta)`` in ``msg`` (a ``nav_msgs/Odometry``).

    Rejected (``state`` None, ``reason`` said): a NaN or infinite field among those read
    (``"nonfinite"``), an orientation quaternion of norm below 1e-9 (``"zero_quaternion"``).
    The heading is ``atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))`` of the normalized quaternion.
    """
    stamp = stamp_seconds(msg.header.stamp)
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    v = msg.twist.twist.linear.x
    values = (p.x, p.y, v, q.x, q.y, q.z, q.w)
    if not all(math.isfinite(a) for a in values):
        return Sample(stamp, None, "nonfinite")
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if norm < 1e-9:
        return Sample(stamp, None, "zero_quaternion")
    qx, qy, qz, qw = q.x / norm, q.y / norm, q.z / norm, q.w / norm
    theta = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return Sample(stamp, (float(p.x), float(p.y), float(v), theta))


def from_ns(ns: int) -> Time:
    """Whole nanoseconds as a ROS time."""
    return Time(sec=ns // NS, nanosec=ns % NS)


def write_odometry(msg, stamp: float | Time, x, frame_id: str = "odom",
                   child_frame_id: str = "base_link") -> None:
    """Fill ``msg`` (a ``nav_msgs/Odometry``) with the state ``x = (px, py, v, theta)``
    sampled at ``stamp`` (s, or a ROS time)."""
    msg.header.stamp = stamp if isinstance(stamp, Time) else to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = float(x[0])
    msg.pose.pose.position.y = float(x[1])
    qx, qy, qz, qw = yaw_quaternion(float(x[3]))
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    msg.twist.twist.linear.x = float(x[2])
