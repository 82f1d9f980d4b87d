"""The MPC's state estimate: where its trials start, built from what a robot measures.

Per environment and control step (``--mpc.estimate noisy``):

- joint angles and velocities and the base angular velocity are read off the teacher's observation, i.e. with
  section 6's corruption (the very draws the real observation got at this step);
- the base tilt is the one whose gravity direction is the observation's corrupted projected gravity, and the
  heading drifts by the integral of the gyro's noise about the body's vertical since the episode's start;
- the base linear velocity is the world's plus Gaussian noise of ``velocity_noise`` per axis (drawn from the
  MPC's own stream, never the world's), and the base position is the world's start position plus the integral of
  that noise since the episode's start: a drift that grows as a random walk.

``filtered``: as ``noisy``, but the base orientation is a complementary filter's (Mahony-style attitude filter): it
integrates the corrupted gyro (trapezoid over the control step) from the episode's start and pulls the tilt a
fraction ``tilt_gain`` of the way toward the corrupted gravity reading each control step; the heading, which
gravity does not observe, drifts with the integrated gyro noise. A robot's attitude estimate is such a filter, not a
single gravity reading: the reading's white error (section 6's +-0.05 per component, tilts of up to ~0.05 rad) is
averaged over about 1 / tilt_gain steps, against a gyro random walk of about 0.002 rad a step.

``exact``: the world's state, unchanged (the check that, with everything else equal, the MPC reproduces the
oracle planner). Either way the estimate carries no contact warm start and no soil state: those the trials build
from their own model (planner/trials.py, ``TrialWorld.load_estimate``).

The sustained-height counter of section 8's anchor criterion is the MPC's own, run on the estimate.
"""

from __future__ import annotations

import numpy as np

from softtrack.env.observations import gravity_in_body
from softtrack.env.terminations import AnchorPosTermination
from softtrack.rotations import quat_mul
from softtrack.teacher import OBS_SLICES as S

ESTIMATE_STREAM = 0x657374  # "est": the velocity noise, apart from every other stream of the seed


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) of the shortest rotations taking unit vectors a (N, 3) onto b (N, 3)."""
    q = np.concatenate([1.0 + np.sum(a * b, axis=-1, keepdims=True), np.cross(a, b)], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


class StateEstimate:
    """The estimate of N environments' generalized state (qpos, qvel in MuJoCo's layout)."""

    def __init__(self, runner, mode: str, velocity_noise: float, seed: int, exact_parts=(), tilt_gain: float = 0.1):
        """``exact_parts``: parts of the noisy estimate taken from the world's state (MPCConfig.exact_parts; the
        draws are made all the same, so every other part sees the same noise)."""
        h = runner.host
        self.mode, self.sigma_v = mode, float(velocity_noise)
        self.exact = frozenset(exact_parts)
        self.tilt_gain = float(tilt_gain)
        self.q_hat = np.tile([1.0, 0.0, 0.0, 0.0], (runner.n, 1))  # the filter's orientation (mode filtered)
        self.gyro_prev = np.zeros((runner.n, 3))
        self.fresh = np.ones(runner.n, bool)  # no filter state yet: it starts from the placement's orientation
        nq, nv = h.model.nq, h.model.nv
        self.qa = np.arange(nq)[h.qpos_adr]
        self.da = np.arange(nv)[h.dof_adr]
        self.default = h.robot.default_pos
        self.dt = h.control_dt
        keys = getattr(runner, "keys", None) or [(e,) for e in range(runner.n)]
        # each robot's own stream, from (seed, its family and clip): its noise is the same whatever runs beside it
        self.rngs = [np.random.default_rng([int(seed), ESTIMATE_STREAM, *key]) for key in keys]
        self.term = AnchorPosTermination(runner.n, runner.core.term_cfg)
        self.drift = np.zeros((runner.n, 3))  # base position error (m), integrated velocity noise
        self.yaw_drift = np.zeros(runner.n)  # heading error (rad), integrated gyro noise
        self.qpos = self.qvel = None

    def reset(self, env: int) -> None:
        """A new episode: the robot starts where it is placed (the reference's start), so no drift yet."""
        self.drift[env] = 0.0
        self.yaw_drift[env] = 0.0
        self.fresh[env] = True
        self.term.reset([env])

    def snapshot(self) -> dict:
        return {"rngs": [r.bit_generator.state for r in self.rngs], "over_s": self.term.over_s.copy(),
                "drift": self.drift.copy(), "yaw_drift": self.yaw_drift.copy(), "q_hat": self.q_hat.copy(),
                "gyro_prev": self.gyro_prev.copy(), "fresh": self.fresh.copy(),
                "qpos": None if self.qpos is None else self.qpos.copy(),
                "qvel": None if self.qvel is None else self.qvel.copy()}

    def restore(self, snap: dict) -> None:
        for r, st in zip(self.rngs, snap["rngs"], strict=True):
            r.bit_generator.state = st
        self.term.over_s[:] = snap["over_s"]
        self.drift[:], self.yaw_drift[:] = snap["drift"], snap["yaw_drift"]
        if "q_hat" in snap:  # absent from a snapshot of before the filter (mode noisy then)
            self.q_hat[:], self.gyro_prev[:], self.fresh[:] = snap["q_hat"], snap["gyro_prev"], snap["fresh"]
        self.qpos = None if snap["qpos"] is None else snap["qpos"].copy()
        self.qvel = None if snap["qvel"] is None else snap["qvel"].copy()

    def update(self, inp, ref_pos: np.ndarray, age_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """This control step's estimate (qpos (N, nq), qvel (N, nv)); also steps the estimate's own
        sustained-height counter against the reference pelvis ``ref_pos`` at episode age ``age_s``."""
        qpos, qvel = inp.qpos.copy(), inp.qvel.copy()
        if self.mode in ("noisy", "filtered"):
            obs = inp.teacher.astype(np.float64)
            gyro = obs[:, S["base_ang_vel"]]
            gyro_noise = gyro - qvel[:, 3:6]
            ex = self.exact
            if "joint_pos" not in ex:
                qpos[:, self.qa] = obs[:, S["dof_pos"]] + self.default
            if "joint_vel" not in ex:
                qvel[:, self.da] = obs[:, S["dof_vel"]]
            if "gyro" not in ex:
                qvel[:, 3:6] = gyro
            noise_v = self.sigma_v * np.stack([r.standard_normal(3) for r in self.rngs])
            if "velocity" not in ex:
                qvel[:, 0:3] += noise_v
                self.drift += self.dt * noise_v
            qpos[:, 0:3] += self.drift
            if "heading" not in ex:
                self.yaw_drift += self.dt * gyro_noise[:, 2]
            q = qpos[:, 3:7]
            g_true = gravity_in_body(q)
            g_seen = g_true + inp.gravity_noise
            g_seen /= np.linalg.norm(g_seen, axis=-1, keepdims=True)
            if self.mode == "filtered":
                qpos[:, 3:7] = self._filter(q, gyro, g_seen)
            else:
                tilt = rotation_between(g_seen, g_true)  # E: body-frame error, E g_seen = g_true, so E^T g_true = g_seen
                if "tilt" in ex:
                    tilt = np.tile([1.0, 0.0, 0.0, 0.0], (len(q), 1))
                half = 0.5 * self.yaw_drift
                yaw = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], axis=-1)
                q_est = quat_mul(yaw, quat_mul(q, tilt))
                qpos[:, 3:7] = q_est / np.linalg.norm(q_est, axis=-1, keepdims=True)
        self.term(qpos[:, 0:3], ref_pos, age_s, self.dt)
        self.qpos, self.qvel = qpos, qvel
        return qpos, qvel

    def _filter(self, q_true: np.ndarray, gyro: np.ndarray, g_seen: np.ndarray) -> np.ndarray:
        """One control step of the attitude filter (mode ``filtered``): predict with the gyro readings (body frame,
        the mean of this step's and the last), correct the tilt ``tilt_gain`` of the way toward the gravity reading.
        An episode's first step starts from the world's orientation (the robot is placed: no error yet)."""
        q = self.q_hat
        fresh = self.fresh
        q[fresh] = q_true[fresh]
        w = np.where(fresh[:, None], gyro, 0.5 * (gyro + self.gyro_prev))
        angle = np.linalg.norm(w, axis=-1) * self.dt
        axis = np.divide(w, np.linalg.norm(w, axis=-1, keepdims=True), out=np.zeros_like(w),
                         where=np.linalg.norm(w, axis=-1, keepdims=True) > 1e-12)
        dq = np.concatenate([np.cos(0.5 * angle)[:, None], axis * np.sin(0.5 * angle)[:, None]], axis=-1)
        pred = np.where(fresh[:, None], q, quat_mul(q, dq))
        c = rotation_between(g_seen, gravity_in_body(pred))  # pred * c sees gravity as the reading does
        theta = 2.0 * np.arctan2(np.linalg.norm(c[:, 1:], axis=-1), c[:, 0])
        c_axis = np.divide(c[:, 1:], np.linalg.norm(c[:, 1:], axis=-1, keepdims=True), out=np.zeros_like(c[:, 1:]),
                           where=np.linalg.norm(c[:, 1:], axis=-1, keepdims=True) > 1e-12)
        k = np.where(fresh, 0.0, self.tilt_gain) * theta
        part = np.concatenate([np.cos(0.5 * k)[:, None], c_axis * np.sin(0.5 * k)[:, None]], axis=-1)
        out = quat_mul(pred, part)
        out /= np.linalg.norm(out, axis=-1, keepdims=True)
        self.q_hat = out
        self.gyro_prev = gyro.copy()
        self.fresh[:] = False
        return out.copy()

    def errors(self, inp) -> dict:
        """This step's estimate against the world's state (for the log; the MPC itself never reads it)."""
        g_est, g_true = gravity_in_body(self.qpos[:, 3:7]), gravity_in_body(inp.qpos[:, 3:7])
        return {"position_m": np.linalg.norm(self.qpos[:, 0:3] - inp.qpos[:, 0:3], axis=-1),
                "velocity_mps": np.linalg.norm(self.qvel[:, 0:3] - inp.qvel[:, 0:3], axis=-1),
                "tilt_rad": np.arccos(np.clip(np.sum(g_est * g_true, axis=-1), -1.0, 1.0))}
