"""What a video or the viewer needs from an evaluation, captured without touching the simulation.

`evaluate --record` (and `--video`, which renders from it) attaches a Recorder to the evaluation
loop. After every control step it reads, and only reads, the robot's generalized state, the
reference pose the robot tracks (its root moved by the placement offset), the tracked bodies'
pose and velocity (for the per-step reward terms of section 7), the feet's contact force and sole
height, and at the video rate the material surface of each soil environment's patch. Nothing is
drawn from a random stream and nothing is written to the host or the soil, so an evaluation gives
the same evaluation.json with and without a recording (tests/test_recording.py checks it).

Files in the run directory: ``recording.npz`` (arrays, steps first) and ``recording.json`` (what the
arrays mean, per environment its family, clip and episodes with their tile and how they ended).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtrack.env.reference import BodyReference
from softtrack.robot import FOOT_LINKS, JOINT_NAMES, TEACHER_REF_BODY, TRACKED_BODIES
from softtrack.terrain.geometry import PATCH_X, PATCH_Y, TOP_Z

RECORDING_NPZ = "recording.npz"
RECORDING_JSON = "recording.json"


@dataclass(frozen=True)
class RecordingConfig:
    """What a recording keeps."""
    surface_every: int = 2
    """Record the soil surface every this many control steps (2: 25 frames per robot-second)."""
    surface_cell: float = 0.02
    """Square size (m) of the recorded surface over the whole patch (the lowest point of each square); a
    multiple of the surrogate's 1 cm cell."""


class Recorder:
    """Per-step capture of an evaluation loop (eval.rollout.TrackingRunner) for rendering and replay."""

    def __init__(self, runner, cfg: RecordingConfig = RecordingConfig()):
        self.runner, self.cfg = runner, cfg
        h = runner.host
        self.n = runner.n
        self.tracked = np.array([h.body_id(b) for b in TRACKED_BODIES])
        self.feet = np.array([h.body_id(b) for b in FOOT_LINKS])
        self.rows: dict[str, list] = {k: [] for k in (
            "qpos", "qvel", "ref_qpos", "joint_pos", "frame", "episode", "action", "body_pos", "body_quat", "body_vel",
            "body_angvel", "foot_force_n", "sole_z_m")}
        self.surface, self.surface_step, self.surface_lo = [], [], []
        self.ends: list[dict] = []
        self.nx = int(round((PATCH_X[1] - PATCH_X[0]) / cfg.surface_cell))
        self.ny = int(round((PATCH_Y[1] - PATCH_Y[0]) / cfg.surface_cell))
        self.step = 0

    def __call__(self, runner) -> None:
        """After one control step, before the terminations and resets (the state the metrics log)."""
        h, core, b = runner.host, runner.core, runner._buf
        rows = runner.refs.offset + core.frame
        r = self.rows
        r["qpos"].append(b["qpos"].copy())
        r["qvel"].append(b["qvel"].copy())
        ref = np.zeros_like(b["qpos"])
        ref[:, 0:3] = runner.refs.root_pos[rows] + core.ref_offset
        ref[:, 3:7] = runner.refs.root_quat[rows]
        ref[:, h.qpos_adr] = runner.refs.command[rows][:, :len(JOINT_NAMES)]
        r["ref_qpos"].append(ref)
        r["joint_pos"].append(b["qpos"][:, h.qpos_adr].copy())
        r["frame"].append(core.frame.copy())
        r["episode"].append(runner.ep_index.copy())
        r["action"].append(np.array(runner.prev_action, float))
        B = len(self.tracked)
        quat, cvel, com = np.zeros((self.n, B, 4)), np.zeros((self.n, B, 6)), np.zeros((self.n, 3))
        for e, d in enumerate(h.datas):
            quat[e], cvel[e], com[e] = d.xquat[self.tracked], d.cvel[self.tracked], d.subtree_com[h.root_body]
        pos = b["xpos"][:, self.tracked].copy()
        ang = cvel[..., :3]
        r["body_pos"].append(pos)
        r["body_quat"].append(quat)
        r["body_vel"].append(cvel[..., 3:] + np.cross(ang, pos - com[:, None]))  # at each body origin
        r["body_angvel"].append(ang)
        force = np.stack([h.contact_force_per_body(e)[self.feet] for e in range(self.n)])
        sole = np.full((self.n, 2), np.nan)
        c = runner.coupling
        if c is not None:
            force = force + c.material_force[:, self.feet]
            for e in c.soil_envs:
                sole[e] = [c.sole_height(e, side) for side in ("left", "right")]
        r["foot_force_n"].append(force)
        r["sole_z_m"].append(sole)
        if self.step % self.cfg.surface_every == 0:
            self._capture_surface(runner)
        self.step += 1

    def _capture_surface(self, runner) -> None:
        c = runner.coupling
        surf = np.full((self.n, self.nx, self.ny), np.nan, np.float32)
        lo = np.full((self.n, 2), np.nan)
        if c is not None:
            for i, e in enumerate(c.soil_envs):
                origin = c.soil.worlds[i].origin_xy
                lo[e] = [origin[0] + PATCH_X[0], origin[1] + PATCH_Y[0]]
                win = c.soil.surface_window(i, lo[e], max(self.nx, self.ny), self.cfg.surface_cell)
                surf[e] = win[:self.nx, :self.ny]
        self.surface.append(surf.astype(np.float16))
        self.surface_step.append(self.step)
        self.surface_lo.append(lo)

    def episode_end(self, rec: dict) -> None:
        self.ends.append(dict(rec, step=self.step - 1))

    def save(self, run_path: Path, tasks, placer, backend: str, depth: float) -> None:
        """recording.npz and recording.json, atomically."""
        from softtrack.provenance import save_npz, write_json

        arrays = {k: np.stack(v) for k, v in self.rows.items()}
        arrays["surface_m"] = np.stack(self.surface) if self.surface else np.zeros((0, self.n, self.nx, self.ny))
        arrays["surface_step"] = np.array(self.surface_step, np.int64)
        arrays["surface_lo_xy"] = np.stack(self.surface_lo) if self.surface_lo else np.zeros((0, self.n, 2))
        save_npz(run_path / RECORDING_NPZ, **arrays)
        receipts = placer.receipts if placer is not None else []
        envs = []
        for e, t in enumerate(tasks):
            ep = arrays["episode"][:, e]
            mine = [rec for rec in receipts if rec["env"] == e]
            ends = [rec for rec in self.ends if rec["family"] == t.family and rec["clip"] == t.clip.name
                    and rec.get("env", e) == e]
            episodes = []
            for k in range(int(ep.max()) + 1 if len(ep) else 0):
                steps = np.flatnonzero(ep == k)
                end = next((x for x in ends if x["episode"] == k), None)
                place = mine[k] if k < len(mine) else None
                episodes.append({
                    "index": k, "first_step": int(steps[0]), "last_step": int(steps[-1]),
                    "end": end["end"] if end else "run_end", "criteria": end["criteria"] if end else [],
                    "age_s": end["age_s"] if end else float(len(steps) * self.runner.host.control_dt),
                    "tile": place["tile"] if place else None,
                    "translation_xy": place["translation_xy"] if place else [0.0, 0.0]})
            envs.append({"env": e, "family": t.family, "clip": t.clip.name, "episodes": episodes})
        write_json(run_path / RECORDING_JSON, {
            "format": "softtrack recording 1", "control_dt_s": self.runner.host.control_dt, "steps": self.step,
            "soil_backend": backend, "depth_m": depth, "surface_every": self.cfg.surface_every,
            "surface_cell_m": self.cfg.surface_cell, "surface_top_z_m": TOP_Z,
            "soft_joint_limits_rad": {"lower": self.runner.robot.soft_lower.tolist(),
                                      "upper": self.runner.robot.soft_upper.tolist()},
            "arrays": {
                "qpos": "robot generalized positions (steps, envs, nq), MuJoCo order",
                "qvel": "robot generalized velocities (steps, envs, nv)",
                "ref_qpos": "the reference pose as generalized positions (root moved by the placement offset)",
                "frame": "reference frame index of each step", "episode": "episode index of each step",
                "joint_pos": "joint angles (steps, envs, 29), teacher joint order",
                "action": "the policy's normalized action (steps, envs, 29), teacher joint order",
                "body_*": f"tracked bodies {list(TRACKED_BODIES)}: world position, wxyz, linear and angular velocity",
                "foot_force_n": f"contact force magnitude on {list(FOOT_LINKS)} (N): rigid contacts + material",
                "sole_z_m": "lowest point of each foot's capsules (m, world z); NaN off soil environments",
                "surface_m": "material surface height over the patch (m, world z; NaN: no material), "
                             "(frames, envs, nx, ny), x outer",
                "surface_step": "the step of each surface frame", "surface_lo_xy": "world xy of the patch corner"},
            "envs": envs})


def load_recording(run_dir: Path) -> tuple[dict, dict]:
    """(meta, arrays) of a run directory's recording; InputError-style refusal is the caller's."""
    import json

    run_dir = Path(run_dir)
    meta = json.loads((run_dir / RECORDING_JSON).read_text())
    with np.load(run_dir / RECORDING_NPZ) as z:
        arrays = {k: z[k] for k in z.files}
    return meta, arrays


def reward_terms(meta: dict, arrays: dict, clip, env: int, steps: np.ndarray) -> dict[str, np.ndarray]:
    """Section 7's reward terms that a recording determines, per step of one environment (its
    ``clip``): the seven tracking terms, pelvis XY velocity, action rate and joint limit, with the
    report's kernel widths. Not recorded: undesired contacts, anti-shake and feet acceleration (they
    need per-tick host data)."""
    from softtrack.env import rewards as R

    bank = BodyReference([clip])
    frames = arrays["frame"][steps, env]
    g = lambda k: arrays[k][steps, env]  # noqa: E731
    root_p, root_q = g("qpos")[:, 0:3], g("qpos")[:, 3:7]
    offset = g("ref_qpos")[:, 0:3] - bank.root_pos[frames]  # the placement offset of each step
    ref_anchor, ref_quat = bank.root_pos[frames] + offset, bank.root_quat[frames]
    ref_body, ref_bq = bank.body_pos[frames] + offset[:, None], bank.body_quat[frames]
    rel_pos, rel_quat = R.relative_reference(root_p, root_q, ref_anchor, ref_quat, ref_body, ref_bq)
    torso = TRACKED_BODIES.index(TEACHER_REF_BODY)
    wrists = [TRACKED_BODIES.index(b) for b in ("left_wrist_yaw_link", "right_wrist_yaw_link")]
    bp, bq = g("body_pos"), g("body_quat")
    robot_pts = R.vr_points(bp[:, torso], bq[:, torso], bp[:, wrists], root_p, root_q)
    ref_pts = R.vr_points(ref_body[:, torso], ref_bq[:, torso], ref_body[:, wrists], ref_anchor, ref_quat)
    act = g("action")
    prev = np.concatenate([act[:1], act[:-1]])  # the step before the first recorded one: taken as equal
    lim = meta["soft_joint_limits_rad"]
    return {
        "tracking_anchor_pos": R.tracking_anchor_pos(root_p, ref_anchor),
        "tracking_anchor_ori": R.tracking_anchor_ori(root_q, ref_quat),
        "tracking_relative_body_pos": R.tracking_relative_body_pos(bp, rel_pos),
        "tracking_relative_body_ori": R.tracking_relative_body_ori(bq, rel_quat),
        "tracking_body_linvel": R.tracking_body_linvel(g("body_vel"), bank.body_vel[frames]),
        "tracking_body_angvel": R.tracking_body_angvel(g("body_angvel"), bank.body_angvel[frames]),
        "tracking_vr_5point_local": R.tracking_vr_5point_local(robot_pts, ref_pts),
        "tracking_pelvis_xy_vel": R.tracking_pelvis_xy_vel(g("qvel")[:, 0:3], bank.root_vel[frames]),
        "action_rate_l2": R.action_rate_l2(act, prev),
        "joint_limit": R.joint_limit(g("joint_pos"), np.array(lim["lower"]), np.array(lim["upper"])),
    }
