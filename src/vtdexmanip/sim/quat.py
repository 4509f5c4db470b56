"""Batched quaternion helpers in MuJoCo's (w, x, y, z) order; arrays of shape (..., 4).

Every function takes numpy arrays (or Python data) or torch tensors and returns the same kind, on the
inputs' device (`vtdexmanip.xp`); numpy results are computed in float64 as always.
"""

from __future__ import annotations

import numpy as np

from ..xp import float_array, namespace


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    xp = namespace(a, b)
    a, b = float_array(a, xp), float_array(b, xp)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    xp = namespace(q)
    q = float_array(q, xp)
    # times -1.0 rather than negation: a NaN keeps its sign bit as in the earlier q * [1, -1, -1, -1]
    return xp.concat([q[..., :1], q[..., 1:] * -1.0], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4): body -> world frame."""
    xp = namespace(q, v)
    q = float_array(q, xp)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * xp.linalg.cross(u, v)
    return v + w * t + xp.linalg.cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by the inverse of unit quaternions q (..., 4): world -> body frame."""
    xp = namespace(q, v)
    q = float_array(q, xp)
    w, u = q[..., :1], -q[..., 1:]
    t = 2.0 * xp.linalg.cross(u, v)
    return v + w * t + xp.linalg.cross(u, t)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Rotations by `yaw` (array, radians) about world z."""
    xp = namespace(yaw)
    yaw = float_array(yaw, xp)
    return xp.stack([xp.cos(yaw / 2), xp.zeros_like(yaw), xp.zeros_like(yaw), xp.sin(yaw / 2)], axis=-1)


def rotation_distance(q_obj: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) of the rotation between two orientations, the benchmark's rotation error
    2 asin(min(1, |(q_obj * q_goal^-1)_xyz|))."""
    xp = namespace(q_obj, q_goal)
    diff = quat_mul(q_obj, quat_conj(q_goal))
    return 2.0 * xp.asin(xp.clip(xp.linalg.vector_norm(diff[..., 1:], axis=-1), max=1.0))


def tilt_cos(q: np.ndarray) -> np.ndarray:
    """cos of the angle between the body's z axis and world z (= R[2, 2])."""
    xp = namespace(q)
    q = float_array(q, xp)
    return 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
