"""Shared camera models and the virtual depth renderer (see README.md)."""
from .frames import (look_down_pose, quaternion_from_rotation, rotation_from_quaternion,
                     rotation_from_rpy, rpy_from_rotation)
from .pinhole import PinholeCamera, d435_depth, zed2i
from .virtual import Cylinders, render_depth

__all__ = [
    "PinholeCamera", "d435_depth", "zed2i", "Cylinders", "render_depth", "look_down_pose",
    "rotation_from_rpy", "rpy_from_rotation", "rotation_from_quaternion", "quaternion_from_rotation",
]
