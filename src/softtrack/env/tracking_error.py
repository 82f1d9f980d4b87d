"""Per-step tracking errors between the robot and its reference (report section 11's quantities).

Pure array functions, shared by the environment (critic inputs, the squared root error of a step)
and evaluation's metrics (which pool their sums across steps and clips).
"""

from __future__ import annotations

import numpy as np

from softtrack.rotations import quat_apply_inverse


def squared_root_error(robot_pos, ref_pos) -> np.ndarray:
    return np.sum((robot_pos - ref_pos) ** 2, axis=-1)


def squared_planar_velocity_error(robot_vel, ref_vel) -> np.ndarray:
    return np.sum((robot_vel[..., :2] - ref_vel[..., :2]) ** 2, axis=-1)


def in_anchor_frame(body_pos, anchor_pos, anchor_quat) -> np.ndarray:
    """Body positions (..., B, 3) expressed in their anchor's frame (anchor quaternion wxyz)."""
    return quat_apply_inverse(anchor_quat[..., None, :], body_pos - anchor_pos[..., None, :])


def local_error_from_local(robot_local, ref_local) -> np.ndarray:
    """Mean distance (m) over bodies between two sets of anchor-frame positions."""
    return np.linalg.norm(robot_local - ref_local, axis=-1).mean(axis=-1)


def local_body_error(robot_body_pos, robot_anchor_pos, robot_anchor_quat,
                     ref_body_pos, ref_anchor_pos, ref_anchor_quat) -> np.ndarray:
    """Mean distance (m) over tracked bodies between positions expressed in each one's own anchor frame."""
    return local_error_from_local(in_anchor_frame(robot_body_pos, robot_anchor_pos, robot_anchor_quat),
                                  in_anchor_frame(ref_body_pos, ref_anchor_pos, ref_anchor_quat))
