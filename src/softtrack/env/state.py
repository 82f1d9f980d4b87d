"""The typed step state: robot and reference quantities of all N environments after a control step,
consumed by the reward terms (section 7), the terminations (section 8), the observations
(section 6) and the tracking errors (section 11).

Arrays are batched over environments first; ``B`` is the number of tracked bodies
(``softtrack.robot.TRACKED_BODIES``, the anchor ``pelvis`` among them). Positions are world-frame
metres with the placement offset included, quaternions wxyz, velocities world-frame unless noted.
The arrays may be views of the host's gather buffers: read them before the next reset or step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RobotStep:
    """The robot after a control step."""
    qpos: np.ndarray
    """(N, nq) generalized positions: pelvis position (m), pelvis quaternion, 29 joint angles (rad)."""
    qvel: np.ndarray
    """(N, nv) generalized velocities: pelvis linear (m/s, world), pelvis angular (rad/s, pelvis frame), joints."""
    root_pos: np.ndarray
    """(N, 3) m: pelvis (anchor) position."""
    root_quat: np.ndarray
    """(N, 4): pelvis orientation."""
    root_vel: np.ndarray
    """(N, 3) m/s: pelvis linear velocity."""
    ang_vel_b: np.ndarray
    """(N, 3) rad/s: pelvis angular velocity in the pelvis frame."""
    joint_pos: np.ndarray
    """(N, 29) rad, in the teacher's joint order."""
    joint_vel: np.ndarray
    """(N, 29) rad/s."""
    body_pos: np.ndarray
    """(N, B, 3) m: tracked body origins."""
    body_quat: np.ndarray
    """(N, B, 4): tracked body orientations."""
    body_vel: np.ndarray
    """(N, B, 3) m/s: linear velocity of each tracked body origin."""
    body_angvel: np.ndarray
    """(N, B, 3) rad/s: angular velocity of each tracked body (world frame)."""
    ankle_acc: np.ndarray
    """(N, 4) rad/s^2: ankle joint accelerations over the last physics tick."""
    torso_xmat: np.ndarray
    """(N, 3, 3): torso rotation matrix (the teacher's reference body)."""


@dataclass
class ReferenceStep:
    """The reference at the environments' current frames."""
    anchor_pos: np.ndarray
    """(N, 3) m: reference pelvis position."""
    anchor_quat: np.ndarray
    """(N, 4): reference pelvis orientation."""
    anchor_vel: np.ndarray
    """(N, 3) m/s: reference pelvis linear velocity."""
    body_pos: np.ndarray
    """(N, B, 3) m: reference tracked body origins."""
    body_quat: np.ndarray
    """(N, B, 4): reference tracked body orientations."""
    body_vel: np.ndarray
    """(N, B, 3) m/s."""
    body_angvel: np.ndarray
    """(N, B, 3) rad/s."""


@dataclass
class StepState:
    """What the reward terms read at one control step: robot, reference, commands and contacts."""
    robot: RobotStep
    ref: ReferenceStep
    action: np.ndarray
    """(N, 29): this step's normalized command after the +-20 clip."""
    prev_action: np.ndarray
    """(N, 29): the previous step's clipped command."""
    host_force: np.ndarray
    """(N, nbody) N: peak rigid contact force per body over the step's ticks (MuJoCo contacts)."""
    material_force: np.ndarray
    """(N, nbody) N: peak soil force per body over the step's ticks (zero on rigid ground)."""
    contact_selected: np.ndarray
    """(nbody,) bool: bodies whose contacts count as undesired (section 7's exemptions removed)."""
    soft_lower: np.ndarray
    """(29,) rad: soft joint limits, lower."""
    soft_upper: np.ndarray
    """(29,) rad: soft joint limits, upper."""
    torso: int
    """Index of the torso among the tracked bodies."""
    wrists: np.ndarray
    """Indices of the two wrist-yaw links among the tracked bodies."""
