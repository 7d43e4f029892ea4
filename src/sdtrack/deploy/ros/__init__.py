"""sdtrack's law on a robot: a ROS 2 controller node and a simulated robot (extra ``ros``).

Only this subpackage imports ``rclpy`` and the ROS 2 message packages, and only in its
modules (``controller``, ``robot``, ``demo``, ``messages``); importing
:mod:`sdtrack.deploy.ros` itself needs nothing beyond sdtrack. :func:`require_ros` says
exactly what to install when they are missing. See docs/ros2.md.
"""

from __future__ import annotations

import importlib

ROS_PACKAGES = ("ros-rclpy", "ros-rmw-fastrtps-cpp", "ros-builtin-interfaces",
                "ros-rosgraph-msgs", "ros-std-msgs", "ros-geometry-msgs", "ros-nav-msgs",
                "ros-diagnostic-msgs")
"""The ROS 2 wheels of the extra ``ros`` (from the package index; no ROS distribution)."""

MODULES = ("rclpy", "rmw_fastrtps_cpp", "geometry_msgs.msg", "nav_msgs.msg", "std_msgs.msg",
           "rosgraph_msgs.msg", "builtin_interfaces.msg", "diagnostic_msgs.msg")
"""What the nodes import (``rmw_fastrtps_cpp`` is the middleware they run on)."""

INSTALL = 'pip install "sdtrack[ros]"'

NO_LOG_FILES = ("--ros-args", "--disable-external-lib-logs")
"""ROS arguments every context of sdtrack's nodes starts with: no log file under ``~/.ros``
(the log goes to the console; ``--ros-args --enable-external-lib-logs`` given after them
turns the files on again)."""


class RosMissingError(ImportError):
    """The extra ``ros`` is not installed (the message says what to install)."""


def missing_module() -> str | None:
    """The first of :data:`MODULES` that cannot be imported, or None."""
    for name in MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            return name
    return None


def require_ros() -> None:
    """Raise :class:`RosMissingError` naming what to install when ROS 2 is missing."""
    missing = missing_module()
    if missing is not None:
        raise RosMissingError(
            f"the ROS 2 nodes need the extra 'ros' ({missing} is not installed): "
            f"{INSTALL}  (or: pip install {' '.join(ROS_PACKAGES)})")
