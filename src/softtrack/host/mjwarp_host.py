"""MuJoCo Warp host: N G1 environments as the N worlds of one MuJoCo Warp model (batched kernels).

The same scene as the CPU host (``scene.build_model``: the holosoma MJCF, the rigid floor, the PD
drives set as MuJoCo actuator gains with the effort limits), the same 200 Hz tick split into
``step2`` (actuation, contacts, integration of the prepared tick) then ``step1`` (kinematics of the
new state), decimation 4, and the same wrench API (world-frame [force, torque] per body, acting for
exactly one tick). It runs on any Warp device: ``device="cpu"`` is what this project can run (no
GPU was lent); ``cuda:N`` is the device it exists for, never run here.

What it does not do (refused rather than approximated): per-environment rigid tiles (the soil
backends' pits, strips and rocks need per-world geometry; MuJoCo Warp shares one model), exact
resume snapshots, and the per-tick host contact-force history of the undesired-contact reward.
MuJoCo Warp computes in float32; the CPU host in float64 (the parity test states the tolerance).
"""

from __future__ import annotations

import numpy as np

from softtrack.errors import RunError
from softtrack.host.mujoco_host import HostBase, NonFiniteStateError, ResetNoise, RobotState
from softtrack.host.scene import DECIMATION, SceneConfig, build_model
from softtrack.robot import JOINT_NAMES
from softtrack.rotations import quat_apply_inverse

MAX_STATE = 1e10  # MuJoCo's mjMAXVAL-style bound: a larger position or velocity is a diverged simulation


class MjWarpHostError(RunError):
    """A request the MuJoCo Warp host does not serve."""


class MjWarpHost(HostBase):
    """N environments on one MuJoCo Warp model; ``step(command)`` = targets, four ticks, gather."""

    def __init__(self, n_envs: int, cfg: SceneConfig = SceneConfig(), device: str = "cpu",
                 nconmax_per_env: int = 64, njmax_per_env: int = 400):
        import mujoco
        import mujoco_warp as mjw
        import warp as wp

        if cfg.terrain_slots:
            raise MjWarpHostError("the mjwarp host runs flat rigid ground only (one model for all worlds): "
                                  "per-environment tiles need the CPU host")
        self.cfg, self.n_envs, self.device = cfg, int(n_envs), device
        self.model, self.robot = build_model(cfg)
        self._mj, self._mjw, self._wp = mujoco, mjw, wp
        m = self.model
        self.qpos_adr = np.array([m.jnt_qposadr[m.joint(j).id] for j in JOINT_NAMES])
        self.dof_adr = np.array([m.jnt_dofadr[m.joint(j).id] for j in JOINT_NAMES])
        self.act_id = np.array([m.actuator(j).id for j in JOINT_NAMES])
        self.root_body = m.body("pelvis").id
        wp.init()
        d0 = mujoco.MjData(m)
        mujoco.mj_forward(m, d0)
        with wp.ScopedDevice(device):
            self.wm = mjw.put_model(m)
            self.wd = mjw.put_data(m, d0, nworld=self.n_envs, nconmax=nconmax_per_env * self.n_envs,
                                   njmax=njmax_per_env)
        self.targets = np.tile(self.robot.default_pos, (self.n_envs, 1))
        self._ctrl = np.zeros((self.n_envs, m.nu))
        self._pending = np.zeros((self.n_envs, m.nbody, 6))
        self._has_pending = False
        self.ticks = 0
        self.on_tick = None
        self.buffers: dict | None = None
        self.qvel_before_last_tick = None
        self.models = [m] * self.n_envs  # what readers of the CPU host's per-environment models expect
        ot = mjw.OverflowType if hasattr(mjw, "OverflowType") else None
        # the overflows that drop contacts or constraints (not the solver's iteration limits, as on the CPU host)
        self._serious = 0 if ot is None else (ot.NEFC | ot.NJMAX_NNZ | ot.BROADPHASE | ot.NARROWPHASE | ot.CCD
                                              | ot.HFIELD | ot.NVMAX | ot.EPA_HORIZON)

    # ---- the CPU host's interface ---------------------------------------------------------
    @property
    def has_tiles(self) -> bool:
        return False  # one flat rigid floor for every world

    def set_command(self, command: np.ndarray) -> np.ndarray:
        t = self._command_targets(command)
        self._ctrl[:, self.act_id] = t
        self.wd.ctrl.assign(self._ctrl.astype(np.float32))
        return t

    def _mark_pending(self, env: int) -> None:
        self._has_pending = True

    def tick(self) -> None:
        """One physics tick of every world: step2 finishes the prepared tick, step1 prepares the next
        (so the kinematics describe the current state, as on the CPU host)."""
        wp, mjw = self._wp, self._mjw
        with wp.ScopedDevice(self.device):
            if self._has_pending:
                self.wd.xfrc_applied.assign(self._pending.astype(np.float32))
            mjw.step2(self.wm, self.wd)
            if self._has_pending:
                self.wd.xfrc_applied.zero_()
                self._pending[:] = 0.0
                self._has_pending = False
            mjw.step1(self.wm, self.wd)
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(self)

    def step(self, command: np.ndarray) -> dict:
        self.set_command(command)
        for _ in range(DECIMATION):
            self.tick()
        b = self.gather(self.buffers)
        self._check_divergence(b)
        return self._check_finite(b, "MuJoCo Warp")

    def _check_divergence(self, b: dict) -> None:
        """The CPU host's check on MuJoCo Warp, which resets nothing and warns of nothing by itself: a world whose
        positions or velocities became NaN or huge (|x| >= 1e10, MuJoCo's own threshold for a bad state), or
        whose contacts or constraints overflowed their buffers (contacts dropped: the step is not the model's),
        stops the run naming the environment and the tick."""
        q = b["qstate"]
        bad = np.flatnonzero(~(np.abs(q) < MAX_STATE).all(1))  # NaN compares false
        if len(bad):
            raise NonFiniteStateError(f"MuJoCo Warp's state became NaN or huge in env {bad[0]} by tick {self.ticks}; "
                                      "an unstable simulation, not a result")
        overflow = getattr(self.wd, "overflow", None)
        if overflow is not None:
            ov = overflow.numpy() & int(self._serious)
            if ov.any():
                e = int(np.flatnonzero(ov)[0])
                names = [f.name for f in type(self._serious) if f & int(ov[e]) and f.name]
                raise NonFiniteStateError(
                    f"MuJoCo Warp overflowed ({', '.join(names)}) in env {e} by tick {self.ticks}: contacts or "
                    "constraints were dropped; raise the host's nconmax_per_env / njmax_per_env")

    def reset(self, env_ids, state: RobotState, noise: ResetNoise | None = None,
              rng: np.random.Generator | None = None) -> RobotState:
        """Reset a subset of worlds to the given state (optionally noised); the others are untouched
        (their positions, velocities and solver warm start)."""
        env_ids = np.atleast_1d(env_ids)
        state = self._reset_state(state, noise, rng)
        qpos, qvel = self.wd.qpos.numpy(), self.wd.qvel.numpy()
        for k, e in enumerate(env_ids):
            q = state.root_quat[k] / np.linalg.norm(state.root_quat[k])
            qpos[e, 0:3], qpos[e, 3:7] = state.root_pos[k], q
            qpos[e, self.qpos_adr] = state.joint_pos[k]
            qvel[e, :] = 0.0
            qvel[e, 0:3] = state.root_lin_vel[k]
            qvel[e, 3:6] = quat_apply_inverse(q, state.root_ang_vel[k])
            qvel[e, self.dof_adr] = state.joint_vel[k]
            self._pending[e] = 0.0
            self.targets[e] = state.joint_pos[k]
            self._ctrl[e, self.act_id] = self.targets[e]
        with self._wp.ScopedDevice(self.device):
            self.wd.qpos.assign(qpos)
            self.wd.qvel.assign(qvel)
            self.wd.ctrl.assign(self._ctrl.astype(np.float32))
            self._mjw.step1(self.wm, self.wd)  # kinematics of the new state for the next step2
        return state

    def gather(self, out: dict | None = None) -> dict:
        m, n = self.model, self.n_envs
        if out is None:
            qstate = np.zeros((n, m.nq + m.nv))
            out = {"qstate": qstate, "qpos": qstate[:, :m.nq], "qvel": qstate[:, m.nq:],
                   "xpos": np.zeros((n, m.nbody, 3)), "xmat": np.zeros((n, m.nbody, 9))}
        out["qpos"][:] = self.wd.qpos.numpy()
        out["qvel"][:] = self.wd.qvel.numpy()
        out["xpos"][:] = self.wd.xpos.numpy()
        out["xmat"][:] = self.wd.xmat.numpy().reshape(n, m.nbody, 9)
        self.buffers = out
        return out

    def state(self) -> RobotState:
        return self._robot_state(self.wd.qpos.numpy().astype(float), self.wd.qvel.numpy().astype(float))

    def snapshot(self) -> dict:
        raise MjWarpHostError("exact resume snapshots are not supported on the mjwarp host")

    def restore(self, snap: dict) -> None:
        raise MjWarpHostError("exact resume snapshots are not supported on the mjwarp host")

    def watch_contacts(self, body_mask: np.ndarray) -> None:
        raise MjWarpHostError("the per-tick host contact history (undesired-contact reward) is not kept on "
                              "the mjwarp host")
