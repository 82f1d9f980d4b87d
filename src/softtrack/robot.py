"""The Unitree G1 29-DoF: joint order, groups by name, drive settings, tracked bodies, feet.

Report section 5.1: Kp = armature * (2*pi*f)^2 and Kd = 2 * zeta * armature * (2*pi*f) with
f = 10 Hz and zeta = 2, i.e. Kp = armature * (20*pi)^2, Kd = 4 * armature * 20*pi; action
scale 0.25 * effort_limit / Kp rad per normalized unit; soft joint limits at 90 % of the hard
range. Joint order is the teacher's ``dof_names`` (docs/engine-facts.md §2), not the report's native
interleaved order: every group below is found by name.

One deliberate difference from the report's table: the report lists hip pitch with the knee
(139 N*m, armature 0.0251); the holosoma teacher was trained with hip *roll* in that group
and hip pitch in the 88 N*m group (armature 0.0102). We follow the teacher, whose ONNX
metadata kp/kd the tests check joint by joint.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

NATURAL_FREQUENCY_HZ = 10.0
DAMPING_RATIO = 2.0
ACTION_SCALE_FACTOR = 0.25
SOFT_LIMIT_FRACTION = 0.9
COMMAND_CLIP = 20.0  # combined normalized command clipped to +-20 before scaling (section 5.1)

JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint", "left_knee_joint",
    "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint", "right_knee_joint",
    "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)


@dataclass(frozen=True)
class DriveGroup:
    """One row of the report's section 5.1 table (as the teacher groups the joints)."""
    name: str
    armature: float
    effort_limit: float  # N*m
    velocity_limit: float  # rad/s
    pattern: str  # regex over joint names

    @property
    def kp(self) -> float:
        return self.armature * (2 * math.pi * NATURAL_FREQUENCY_HZ) ** 2

    @property
    def kd(self) -> float:
        return 2 * DAMPING_RATIO * self.armature * (2 * math.pi * NATURAL_FREQUENCY_HZ)

    @property
    def action_scale(self) -> float:
        return ACTION_SCALE_FACTOR * self.effort_limit / self.kp


DRIVE_GROUPS: tuple[DriveGroup, ...] = (
    DriveGroup("hip_roll_knee", 0.025101925, 139.0, 20.0, r"_(hip_roll|knee)_joint$"),
    DriveGroup("hip_pitch_yaw_waist_yaw", 0.01017752004, 88.0, 32.0, r"(_hip_(pitch|yaw)_joint|^waist_yaw_joint)$"),
    DriveGroup("ankle_waist_roll_pitch", 0.00721945, 50.0, 37.0, r"(_ankle_(pitch|roll)_joint|^waist_(roll|pitch)_joint)$"),
    DriveGroup("shoulder_elbow_wrist_roll", 0.003609725, 25.0, 37.0, r"_(shoulder_(pitch|roll|yaw)|elbow|wrist_roll)_joint$"),
    DriveGroup("wrist_pitch_yaw", 0.00425, 5.0, 22.0, r"_wrist_(pitch|yaw)_joint$"),
)

MUJOCO_OF_ISAACLAB = (0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24, 18, 25, 19, 26, 20,
                      27, 21, 28)
"""IsaacLab's G1 joint order (GEAR-SONIC's, its motion files' and Isaac Lab tasks'): entry i is the index in
JOINT_NAMES (the MuJoCo order) of IsaacLab joint i (GR00T-WholeBodyControl, gear_sonic_deploy/.../
policy_parameters.hpp ``mujoco_to_isaaclab``)."""
ISAACLAB_OF_MUJOCO = tuple(MUJOCO_OF_ISAACLAB.index(m) for m in range(29))
"""For each joint of JOINT_NAMES, its IsaacLab index (that file's ``isaaclab_to_mujoco``)."""

DEFAULT_POSE: dict[str, float] = {
    "left_hip_pitch_joint": -0.312, "left_knee_joint": 0.669, "left_ankle_pitch_joint": -0.363,
    "right_hip_pitch_joint": -0.312, "right_knee_joint": 0.669, "right_ankle_pitch_joint": -0.363,
    "left_shoulder_pitch_joint": 0.2, "left_shoulder_roll_joint": 0.2, "left_elbow_joint": 0.6,
    "right_shoulder_pitch_joint": 0.2, "right_shoulder_roll_joint": -0.2, "right_elbow_joint": 0.6,
}  # every other joint 0

# Report section 6: the fourteen tracked bodies.
TRACKED_BODIES: tuple[str, ...] = (
    "pelvis", "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link", "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
)
ANCHOR_BODY = "pelvis"
TEACHER_REF_BODY = "torso_link"  # the teacher's motion_ref_ori_b is about the torso
FOOT_LINKS = ("left_ankle_roll_link", "right_ankle_roll_link")
FOOT_CAPSULE_PATTERN = r"^(left|right)_foot[1-7]_collision$"


def drive_group(joint: str) -> DriveGroup:
    hits = [g for g in DRIVE_GROUPS if re.search(g.pattern, joint)]
    if len(hits) != 1:
        raise ValueError(f"joint {joint!r} matches {len(hits)} drive groups")
    return hits[0]


def _mask(pattern: str) -> np.ndarray:
    return np.array([bool(re.search(pattern, j)) for j in JOINT_NAMES])


@dataclass(frozen=True)
class Capsule:
    name: str
    link: str
    radius: float
    p0: np.ndarray  # endpoints in the link frame (m)
    p1: np.ndarray


@dataclass(frozen=True)
class Drive:
    """A teacher's own PD drive, per joint in ``JOINT_NAMES`` order: stiffness (N*m/rad), damping
    (N*m*s/rad), action scale (rad per normalized unit) and default pose (rad), with where they came
    from. ``None`` on a spec means the report's section 5.1 drive (the table above), which every
    holosoma teacher matches (tested); a teacher exported with other gains brings its own."""
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    action_scale: tuple[float, ...]
    default_pos: tuple[float, ...]
    source: str = ""

    def __post_init__(self):
        for name in ("kp", "kd", "action_scale", "default_pos"):
            v = getattr(self, name)
            if len(v) != len(JOINT_NAMES) or not all(math.isfinite(float(x)) for x in v):
                raise ValueError(f"drive {name}: need {len(JOINT_NAMES)} finite values, got {len(v)}")
        if min(self.kp) <= 0 or min(self.kd) < 0 or min(self.action_scale) <= 0:
            raise ValueError("drive: stiffness and action scale must be > 0, damping >= 0")


@dataclass(frozen=True)
class G1Spec:
    """Everything the rest of the package needs to know about the robot, per joint in ``JOINT_NAMES``
    order (the holosoma teachers' ``dof_names``). ``drive``: a teacher's own gains, action scale and
    default pose (None: the report's)."""
    joint_names: tuple[str, ...] = JOINT_NAMES
    hard_lower: np.ndarray = field(default_factory=lambda: np.zeros(29))
    hard_upper: np.ndarray = field(default_factory=lambda: np.zeros(29))
    foot_capsules: tuple[Capsule, ...] = ()
    drive: Drive | None = None

    @cached_property
    def groups(self) -> tuple[DriveGroup, ...]:
        return tuple(drive_group(j) for j in self.joint_names)

    @cached_property
    def armature(self) -> np.ndarray:
        return np.array([g.armature for g in self.groups])

    @cached_property
    def kp(self) -> np.ndarray:
        return np.array(self.drive.kp if self.drive else [g.kp for g in self.groups])

    @cached_property
    def kd(self) -> np.ndarray:
        return np.array(self.drive.kd if self.drive else [g.kd for g in self.groups])

    @cached_property
    def effort_limit(self) -> np.ndarray:
        return np.array([g.effort_limit for g in self.groups])

    @cached_property
    def velocity_limit(self) -> np.ndarray:
        return np.array([g.velocity_limit for g in self.groups])

    @cached_property
    def action_scale(self) -> np.ndarray:
        return np.array(self.drive.action_scale if self.drive else [g.action_scale for g in self.groups])

    @cached_property
    def default_pos(self) -> np.ndarray:
        return np.array(self.drive.default_pos if self.drive else [DEFAULT_POSE.get(j, 0.0) for j in self.joint_names])

    @cached_property
    def soft_lower(self) -> np.ndarray:
        mid, half = (self.hard_lower + self.hard_upper) / 2, (self.hard_upper - self.hard_lower) / 2
        return mid - SOFT_LIMIT_FRACTION * half

    @cached_property
    def soft_upper(self) -> np.ndarray:
        mid, half = (self.hard_lower + self.hard_upper) / 2, (self.hard_upper - self.hard_lower) / 2
        return mid + SOFT_LIMIT_FRACTION * half

    # Groups by name, never by index range (docs/engine-facts.md §2: the joint order is not the report's).
    @cached_property
    def leg_mask(self) -> np.ndarray:
        return _mask(r"_(hip_(pitch|roll|yaw)|knee|ankle_(pitch|roll))_joint$")

    @cached_property
    def ankle_mask(self) -> np.ndarray:
        return _mask(r"_ankle_(pitch|roll)_joint$")

    @cached_property
    def wrist_mask(self) -> np.ndarray:
        return _mask(r"_wrist_(roll|pitch|yaw)_joint$")

    @cached_property
    def arm_mask(self) -> np.ndarray:
        return _mask(r"_(shoulder_(pitch|roll|yaw)|elbow|wrist_(roll|pitch|yaw))_joint$")

    @cached_property
    def waist_mask(self) -> np.ndarray:
        return _mask(r"^waist_")

    def action_to_target(self, command: np.ndarray) -> np.ndarray:
        """Normalized combined command -> joint position target (clip +-20, scale, offset)."""
        # np.minimum/np.maximum rather than np.clip: same result, no Python wrapper in the 50 Hz loop
        return self.default_pos + self.action_scale * np.minimum(np.maximum(command, -COMMAND_CLIP), COMMAND_CLIP)


def read_spec_from_model(model, drive: Drive | None = None) -> G1Spec:
    """Build the spec from a compiled ``mujoco.MjModel`` of the G1 (joint ranges, foot capsules), with
    a teacher's ``drive`` (None: the report's)."""
    import mujoco

    lo, hi = np.zeros(29), np.zeros(29)
    for i, name in enumerate(JOINT_NAMES):
        j = model.joint(name)
        if not model.jnt_limited[j.id]:
            raise ValueError(f"joint {name} has no range in the MJCF")
        lo[i], hi[i] = model.jnt_range[j.id]
    caps = []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if not re.match(FOOT_CAPSULE_PATTERN, name):
            continue
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            raise ValueError(f"{name} is not a capsule")
        link = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g])
        pos, half = model.geom_pos[g].copy(), model.geom_size[g][1]
        axis = np.zeros(3)
        mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, 1.0]), model.geom_quat[g])
        caps.append(Capsule(name, link, float(model.geom_size[g][0]), pos - half * axis, pos + half * axis))
    return G1Spec(hard_lower=lo, hard_upper=hi, foot_capsules=tuple(caps), drive=drive)
