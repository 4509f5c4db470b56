"""Batched quaternion helpers in MuJoCo's (w, x, y, z) order; arrays of shape (..., 4)."""

from __future__ import annotations

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4): body -> world frame."""
    q = np.asarray(q, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by the inverse of unit quaternions q (..., 4): world -> body frame."""
    q = np.asarray(q, dtype=float)
    w, u = q[..., :1], -q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Rotations by `yaw` (array, radians) about world z."""
    yaw = np.asarray(yaw, dtype=float)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def rotation_distance(q_obj: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) of the rotation between two orientations, the benchmark's rotation error
    2 asin(min(1, |(q_obj * q_goal^-1)_xyz|))."""
    diff = quat_mul(q_obj, quat_conj(q_goal))
    return 2.0 * np.arcsin(np.minimum(1.0, np.linalg.norm(diff[..., 1:], axis=-1)))


def tilt_cos(q: np.ndarray) -> np.ndarray:
    """cos of the angle between the body's z axis and world z (= R[2, 2])."""
    q = np.asarray(q, dtype=float)
    return 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
