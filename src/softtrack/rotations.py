"""Batched quaternion helpers in MuJoCo's (w, x, y, z) convention.

Hand-written on purpose: scipy's Rotation uses (x, y, z, w) and costs tens of microseconds
per call, which matters inside the 50 Hz loop; these are plain vectorised numpy.
"""

from __future__ import annotations

import numpy as np


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v by q (world <- body)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), v)


def quat_apply_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Express world vectors v in the frame q (body <- world)."""
    return np.einsum("...ji,...j->...i", quat_to_matrix(q), v)


def quat_error_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Sign-invariant rotation angle (rad) between q1 and q2."""
    d = np.abs(np.sum(q1 * q2, axis=-1) / (np.linalg.norm(q1, axis=-1) * np.linalg.norm(q2, axis=-1)))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def quat_from_rpy(roll, pitch, yaw) -> np.ndarray:
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)


def yaw_of(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def angular_velocity_from_quats(q: np.ndarray, dt: float) -> np.ndarray:
    """World-frame angular velocity of a quaternion sequence (T, 4) by central differences."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    nxt = np.concatenate([q[1:], q[-1:]])
    prv = np.concatenate([q[:1], q[:-1]])
    span = np.full(len(q), 2.0 * dt)
    span[0] = span[-1] = dt
    if len(q) == 1:
        return np.zeros((1, 3))
    d = quat_mul(nxt, quat_conj(prv))
    d = d * np.where(d[..., :1] < 0, -1.0, 1.0)
    vec = d[..., 1:]
    s = np.linalg.norm(vec, axis=-1)
    angle = 2.0 * np.arctan2(s, d[..., 0])
    axis = np.divide(vec, s[..., None], out=np.zeros_like(vec), where=s[..., None] > 1e-12)
    return axis * (angle / span)[..., None]
