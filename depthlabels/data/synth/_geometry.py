"""Small vectorized rotation helpers for the synthetic generator (quaternions are (w, x, y, z)).

The quaternion algebra is :mod:`depthlabels.geometry`'s (imported from there by its users); what is
left is specific to the generator.
"""

from __future__ import annotations

import numpy as np

from ...geometry import quaternion_about_axis, quaternion_multiply, quaternion_to_rotation

__all__ = ["quat_from_yaw", "yaw_matrix", "small_rotation"]


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) (w, x, y, z) of rotations by ``yaw`` (..., rad) about +z."""
    return quaternion_about_axis(2, yaw)


def yaw_matrix(yaw: np.ndarray) -> np.ndarray:
    """2D rotation matrices (..., 2, 2) for ``yaw`` (..., rad)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def small_rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    """A random 3x3 rotation with independent roll/pitch/yaw perturbations of std ``sigma_rad``."""
    angles = rng.normal(0.0, sigma_rad, size=3)
    q = quaternion_multiply(quaternion_about_axis(2, angles[2]),
                            quaternion_multiply(quaternion_about_axis(1, angles[1]), quaternion_about_axis(0, angles[0])))
    return quaternion_to_rotation(q)
