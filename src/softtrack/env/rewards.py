"""Section 7's reward: twelve terms (a thirteenth, pelvis XY velocity, for the terrain_task
package), each a small pure function, and the reward profile that weights them (``RewardConfig``,
part of the environment config, so config.json records the profile a run used and its effective
weights; the default is the report's terrain recovery profile). Section 7 also names two earlier
packages, ``compliance`` and ``terrain_task``, selectable by name (REWARD_PROFILES).

reward = 0.02 * sum_i(weight_i * raw_term_i), no clipping of the total. Every raw term takes
batched arrays (N, ...) and returns (N,). Positions are world-frame metres, quaternions wxyz.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Literal

import numpy as np

from softtrack.env.state import StepState
from softtrack.rotations import quat_apply, quat_apply_inverse, quat_error_angle, quat_mul, yaw_of
from softtrack.soil.coupling import undesired_contacts  # the fused host/material count, one copy

REWARD_SCALE = 0.02  # the report's factor: one 50 Hz control step
VR_TORSO_OFFSET = np.array([0.0, 0.0, 0.5])  # local reward point on the torso (section 6)
ANTI_SHAKE_THRESHOLD = 1.5  # rad/s

@dataclass(frozen=True)
class RewardWeights:
    """Weight of each term (section 7's table; negative terms are penalties)."""
    tracking_anchor_pos: float = 0.5
    """Pelvis (anchor) position kernel, XY and Z widths apart (section 7: +0.5)."""
    tracking_anchor_ori: float = 0.5
    """Pelvis (anchor) orientation kernel (section 7: +0.5)."""
    tracking_relative_body_pos: float = 1.0
    """Body position kernel against the heading-aligned relative reference (section 7: +1.0)."""
    tracking_relative_body_ori: float = 1.0
    """Body orientation kernel against the relative reference (section 7: +1.0)."""
    tracking_body_linvel: float = 0.75
    """World-frame body linear-velocity kernel (section 7: +0.75)."""
    tracking_body_angvel: float = 0.75
    """World-frame body angular-velocity kernel (section 7: +0.75)."""
    tracking_vr_5point_local: float = 2.0
    """Torso and wrist reward points in the anchor frame (three points despite the name; section 7: +2.0)."""
    action_rate_l2: float = -0.1
    """Penalty on the squared change of the applied normalized action, summed over 29 joints (section 7: -0.1)."""
    joint_limit: float = -10.0
    """Penalty on the joint-position excess beyond the soft limits, not squared (section 7: -10.0)."""
    undesired_contacts: float = -0.1
    """Penalty per selected body above 5 N of host or material contact force (section 7: -0.1)."""
    anti_shake_ang_vel: float = -0.005
    """Penalty on the wrists' angular speed above the threshold, squared (section 7: -0.005)."""
    feet_acc: float = -2.5e-6
    """Penalty on the summed squared ankle-joint accelerations (section 7: -2.5e-6)."""
    tracking_pelvis_xy_vel: float = 0.0
    """Not in the recovery profile (section 7: "no explicit pelvis planar-velocity term"); terrain_task: 1.0."""


@dataclass(frozen=True)
class KernelWidths:
    """Kernel widths of the tracking terms (m, rad, m/s, rad/s): reward sensitivity, not thresholds."""
    anchor_xy: float = 0.30
    """Width (m) of the anchor position kernel along X and along Y (section 7: 0.30)."""
    anchor_z: float = 0.45
    """Width (m) of the anchor position kernel along Z, wider than XY (section 7: 0.45)."""
    anchor_ori: float = 0.40
    """Width (rad) of the anchor orientation kernel (section 7: 0.40)."""
    body_pos: float = 0.30
    """Width (m) of the relative body position kernel (section 7: 0.30; terrain_task 0.4)."""
    body_ori: float = 0.40
    """Width (rad) of the relative body orientation kernel (section 7: 0.40; terrain_task 0.6)."""
    body_linvel: float = 1.50
    """Width (m/s) of the body linear-velocity kernel (section 7: 1.50)."""
    body_angvel: float = 3.14
    """Width (rad/s) of the body angular-velocity kernel (section 7: 3.14)."""
    vr_local: float = 0.10
    """Width (m) of the local torso/wrist reward-point kernel (section 7: 0.10; terrain_task 0.18)."""
    pelvis_xy_vel: float = 0.75
    """Width (m/s) of the pelvis XY velocity kernel (terrain_task only, section 7: 0.75)."""


# Section 7's "reward changes already tested", as changes to the recovery profile (weights, widths).
_COMPLIANCE = {"action_rate_l2": -0.03, "feet_acc": -5e-7, "anti_shake_ang_vel": 0.0}
REWARD_PROFILES: dict[str, tuple[dict, dict]] = {
    "terrain_recovery": ({}, {}),
    "compliance": (_COMPLIANCE, {}),
    # "additionally": the compliance changes plus these
    "terrain_task": ({**_COMPLIANCE, "tracking_relative_body_pos": 0.5, "tracking_relative_body_ori": 0.5,
                      "tracking_vr_5point_local": 1.0, "tracking_body_linvel": 0.5, "tracking_body_angvel": 0.25,
                      "tracking_pelvis_xy_vel": 1.0},
                     {"body_pos": 0.4, "body_ori": 0.6, "vr_local": 0.18, "pelvis_xy_vel": 0.75}),
}
RewardProfile = Literal["terrain_recovery", "compliance", "terrain_task", "custom"]


def profile_weights(name: str) -> tuple[RewardWeights, KernelWidths]:
    w, k = REWARD_PROFILES[name]
    return replace(RewardWeights(), **w), replace(KernelWidths(), **k)


@dataclass(frozen=True)
class RewardConfig:
    """A reward profile: its name, the weights and the kernel widths (default: the report's terrain
    recovery profile, section 7). A named profile fills in its own weights and widths; to change
    single weights or widths, name the profile ``custom`` (the recovery profile plus your flags)."""
    profile: RewardProfile = "terrain_recovery"
    """terrain_recovery (section 7's table), compliance, terrain_task (section 7's earlier packages) or custom."""
    weights: RewardWeights = field(default_factory=RewardWeights)
    widths: KernelWidths = field(default_factory=KernelWidths)
    anti_shake_threshold_radps: float = 1.5
    """Angular speed above which anti_shake_ang_vel penalises (rad/s)."""
    nonnegative_total: bool = False
    """Clip each step's total reward at zero (legged_gym's only_positive_rewards). Off, as in the report
    (section 7: terms are not clipped to a nonnegative total); there, with no terminal penalty, the last
    steps of a fall carry negative reward, so a fall that ends sooner has the higher return."""

    def __post_init__(self):
        if self.profile == "custom":
            return
        if self.profile not in REWARD_PROFILES:
            raise ValueError(f"reward profile {self.profile!r}: one of {', '.join(REWARD_PROFILES)} or custom")
        want_w, want_k = profile_weights(self.profile)
        for got, want, default in ((self.weights, want_w, RewardWeights()), (self.widths, want_k, KernelWidths())):
            if got not in (want, default):
                changed = [f.name for f in fields(got) if getattr(got, f.name) != getattr(want, f.name)]
                raise ValueError(f"reward profile {self.profile!r} sets its own weights and widths ({', '.join(changed)} "
                                 "given); use --env.rewards.profile custom to set them yourself")
        object.__setattr__(self, "weights", want_w)
        object.__setattr__(self, "widths", want_k)

    def weight_dict(self) -> dict[str, float]:
        return asdict(self.weights)


W = KernelWidths()
WEIGHTS = RewardConfig().weight_dict()  # the default profile's weights, for code that only needs the names


def tracking_anchor_pos(robot_anchor, ref_anchor, w: KernelWidths = W):
    d = robot_anchor - ref_anchor
    return np.exp(-d[:, 0] ** 2 / w.anchor_xy ** 2 - d[:, 1] ** 2 / w.anchor_xy ** 2 - d[:, 2] ** 2 / w.anchor_z ** 2)


def tracking_anchor_ori(robot_quat, ref_quat, w: KernelWidths = W):
    return np.exp(-quat_error_angle(robot_quat, ref_quat) ** 2 / w.anchor_ori ** 2)


def _yaw_quat(yaw):
    q = np.zeros((*np.shape(yaw), 4))
    q[..., 0], q[..., 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    return q


def relative_reference(robot_anchor_pos, robot_anchor_quat, ref_anchor_pos, ref_anchor_quat, ref_body_pos,
                       ref_body_quat):
    """The native relative-body reference: reference bodies translated to the robot's XY anchor
    (keeping the reference anchor height) and rotated by the robot/reference heading difference."""
    dq = _yaw_quat(yaw_of(robot_anchor_quat) - yaw_of(ref_anchor_quat))  # (N, 4)
    base = robot_anchor_pos.copy()
    base[:, 2] = ref_anchor_pos[:, 2]
    B = ref_body_pos.shape[1]
    dqb = np.repeat(dq[:, None], B, axis=1)
    pos = base[:, None] + quat_apply(dqb, ref_body_pos - ref_anchor_pos[:, None])
    return pos, quat_mul(dqb, ref_body_quat)


def tracking_relative_body_pos(body_pos, rel_ref_pos, w: KernelWidths = W):
    return np.exp(-np.mean(np.sum((body_pos - rel_ref_pos) ** 2, axis=-1), axis=-1) / w.body_pos ** 2)


def tracking_relative_body_ori(body_quat, rel_ref_quat, w: KernelWidths = W):
    return np.exp(-np.mean(quat_error_angle(body_quat, rel_ref_quat) ** 2, axis=-1) / w.body_ori ** 2)


def tracking_body_linvel(body_vel, ref_body_vel, w: KernelWidths = W):
    return np.exp(-np.mean(np.sum((body_vel - ref_body_vel) ** 2, axis=-1), axis=-1) / w.body_linvel ** 2)


def tracking_body_angvel(body_angvel, ref_body_angvel, w: KernelWidths = W):
    return np.exp(-np.mean(np.sum((body_angvel - ref_body_angvel) ** 2, axis=-1), axis=-1) / w.body_angvel ** 2)


def vr_points(torso_pos, torso_quat, wrist_pos, anchor_pos, anchor_quat):
    """The three local reward points (torso + R_torso [0, 0, 0.5], both wrist-yaw origins) in the anchor frame."""
    torso_pt = torso_pos + quat_apply(torso_quat, np.broadcast_to(VR_TORSO_OFFSET, torso_pos.shape))
    pts = np.concatenate([torso_pt[:, None], wrist_pos], axis=1)  # (N, 3, 3)
    aq = np.repeat(anchor_quat[:, None], pts.shape[1], axis=1)
    return quat_apply_inverse(aq, pts - anchor_pos[:, None])


def tracking_vr_5point_local(robot_local_pts, ref_local_pts, w: KernelWidths = W):
    return np.exp(-np.mean(np.sum((robot_local_pts - ref_local_pts) ** 2, axis=-1), axis=-1) / w.vr_local ** 2)


def tracking_pelvis_xy_vel(root_vel, ref_anchor_vel, w: KernelWidths = W):
    """terrain_task's pelvis planar-velocity kernel: exp(-|v_xy - v_ref_xy|^2 / width^2) (world frame)."""
    d = root_vel[:, :2] - ref_anchor_vel[:, :2]
    return np.exp(-np.sum(d ** 2, axis=-1) / w.pelvis_xy_vel ** 2)


def action_rate_l2(action, prev_action):
    """Squared change of the applied (+-20-clipped) normalized command, summed over the 29 joints."""
    return np.sum((action - prev_action) ** 2, axis=-1)


def joint_limit(joint_pos, soft_lower, soft_upper):
    """Sum of joint-position excess beyond the soft limits (not squared)."""
    return np.sum(np.maximum(soft_lower - joint_pos, 0.0) + np.maximum(joint_pos - soft_upper, 0.0), axis=-1)


def anti_shake_ang_vel(link_angvel, threshold: float = ANTI_SHAKE_THRESHOLD):
    """Mean over the selected links (the two wrists) of max(|omega| - 1.5, 0)^2."""
    return np.mean(np.maximum(np.linalg.norm(link_angvel, axis=-1) - threshold, 0.0) ** 2, axis=-1)


def feet_acc(ankle_joint_acc):
    """Sum of squared ankle-joint accelerations (joint space, not Cartesian)."""
    return np.sum(ankle_joint_acc ** 2, axis=-1)


def total_reward(raw: dict[str, np.ndarray], weights: dict[str, float] | None = None,
                 nonnegative: bool = False) -> tuple[np.ndarray, dict]:
    """0.02 * sum(weight * raw), clipped at zero with ``nonnegative``; also each weighted term (what the
    logs show, never clipped)."""
    weights = WEIGHTS if weights is None else weights
    weighted = {k: REWARD_SCALE * weights[k] * raw[k] for k in weights}
    total = np.zeros_like(next(iter(raw.values())), dtype=float)
    for v in weighted.values():
        total = total + v
    return (np.maximum(total, 0.0) if nonnegative else total), weighted


def compute_raw_terms(s: StepState, cfg: RewardConfig | None = None) -> dict[str, np.ndarray]:
    """All raw terms (section 7's twelve and pelvis XY velocity) from one step's state (env.state.StepState),
    with the profile's kernel widths."""
    cfg = cfg or RewardConfig()
    w = cfg.widths
    r, ref = s.robot, s.ref
    rel_pos, rel_quat = relative_reference(r.root_pos, r.root_quat, ref.anchor_pos, ref.anchor_quat, ref.body_pos,
                                           ref.body_quat)
    robot_pts = vr_points(r.body_pos[:, s.torso], r.body_quat[:, s.torso], r.body_pos[:, s.wrists], r.root_pos,
                          r.root_quat)
    ref_pts = vr_points(ref.body_pos[:, s.torso], ref.body_quat[:, s.torso], ref.body_pos[:, s.wrists],
                        ref.anchor_pos, ref.anchor_quat)
    return {
        "tracking_anchor_pos": tracking_anchor_pos(r.root_pos, ref.anchor_pos, w),
        "tracking_anchor_ori": tracking_anchor_ori(r.root_quat, ref.anchor_quat, w),
        "tracking_relative_body_pos": tracking_relative_body_pos(r.body_pos, rel_pos, w),
        "tracking_relative_body_ori": tracking_relative_body_ori(r.body_quat, rel_quat, w),
        "tracking_body_linvel": tracking_body_linvel(r.body_vel, ref.body_vel, w),
        "tracking_body_angvel": tracking_body_angvel(r.body_angvel, ref.body_angvel, w),
        "tracking_vr_5point_local": tracking_vr_5point_local(robot_pts, ref_pts, w),
        "action_rate_l2": action_rate_l2(s.action, s.prev_action),
        "joint_limit": joint_limit(r.joint_pos, s.soft_lower, s.soft_upper),
        "undesired_contacts": undesired_contacts(s.host_force, s.material_force, s.contact_selected),
        "anti_shake_ang_vel": anti_shake_ang_vel(r.body_angvel[:, s.wrists], cfg.anti_shake_threshold_radps),
        "feet_acc": feet_acc(r.ankle_acc),
        "tracking_pelvis_xy_vel": tracking_pelvis_xy_vel(r.root_vel, ref.anchor_vel, w),
    }
