"""MuJoCo CPU host: N environments, one MjData each, 200 Hz ticks, decimation 4.

External per-link wrenches (the soil's) are queued with ``apply_link_wrenches`` and act
during the next tick only, then are cleared: the report's one-tick explicit coupling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from softtrack.errors import RunError
from softtrack.host.scene import DECIMATION, SceneConfig, build_model, build_spec
from softtrack.robot import COMMAND_CLIP, JOINT_NAMES, G1Spec
from softtrack.rotations import quat_apply_inverse, quat_from_rpy, quat_mul

# the warnings MuJoCo counts when it resets an unstable environment (mj_checkPos / Vel / Acc)
_BAD_STATE_WARNINGS = tuple((name, int(getattr(mujoco.mjtWarning, f"mjWARN_BAD{name.upper()}")))
                            for name in ("qpos", "qvel", "qacc"))
_BAD_QPOS, _BAD_QVEL, _BAD_QACC = (i for _, i in _BAD_STATE_WARNINGS)


class NonFiniteStateError(RunError):
    """The simulation produced or was given a non-finite value."""


@dataclass(frozen=True)
class ResetNoise:
    """Training reset noise, report section 8 (uniform, +- the given half-widths)."""
    root_xy: float = 0.02
    root_z: float = 0.0
    root_roll_pitch: float = 0.03
    root_yaw: float = 0.10
    root_lin_vel_xy: float = 0.05
    joint_pos: float = 0.03


@dataclass
class RobotState:
    """Root and joint state of k environments (world frame, quaternions wxyz)."""
    root_pos: np.ndarray  # (k, 3)
    root_quat: np.ndarray  # (k, 4)
    root_lin_vel: np.ndarray  # (k, 3) world
    root_ang_vel: np.ndarray  # (k, 3) world
    joint_pos: np.ndarray  # (k, 29) teacher order
    joint_vel: np.ndarray  # (k, 29)

    def take(self, idx) -> "RobotState":
        return RobotState(*(np.atleast_2d(getattr(self, f))[idx] for f in self.__dataclass_fields__))


def apply_reset_noise(state: RobotState, noise: ResetNoise, rng: np.random.Generator) -> RobotState:
    k = len(state.root_pos)

    def u(half, *shape):
        return rng.uniform(-half, half, size=(k, *shape))

    dpos = np.concatenate([u(noise.root_xy, 2), u(noise.root_z, 1)], axis=1)
    dq = quat_from_rpy(u(noise.root_roll_pitch), u(noise.root_roll_pitch), u(noise.root_yaw))
    dv = np.concatenate([u(noise.root_lin_vel_xy, 2), np.zeros((k, 1))], axis=1)
    return RobotState(
        root_pos=state.root_pos + dpos,
        root_quat=quat_mul(dq, state.root_quat),
        root_lin_vel=state.root_lin_vel + dv,
        root_ang_vel=state.root_ang_vel.copy(),
        joint_pos=state.joint_pos + u(noise.joint_pos, 29),
        joint_vel=state.joint_vel.copy(),
    )


def _as_slice(idx: np.ndarray):
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class HostBase:
    """What both hosts (this CPU host and host.mjwarp_host) share: the control rates, body lookup, the
    command -> PD target map, the one-tick wrench queue, and the checks that stop a run on a
    non-finite command, wrench, reset state or simulated state. A host sets ``cfg``, ``model``,
    ``robot``, ``targets`` (N, 29), ``_pending`` (N, nbody, 6), ``ticks`` and ``_mark_pending(env)``."""

    @property
    def dt(self) -> float:
        return self.cfg.physics_dt

    @property
    def control_dt(self) -> float:
        return self.cfg.physics_dt * DECIMATION

    def body_id(self, name: str) -> int:
        return self.model.body(name).id

    def _command_targets(self, command: np.ndarray) -> np.ndarray:
        """Normalized combined command (N, 29) -> joint targets, in place in ``self.targets``."""
        command = np.asarray(command)
        if not math.isfinite(float(command.sum())):  # a sum is finite only if every term is
            bad = np.argwhere(~np.isfinite(command))[0]
            raise NonFiniteStateError(f"non-finite action for env {bad[0]}, joint {JOINT_NAMES[bad[1]]}")
        # in place (no temporaries): clip +-20, scale, add the default offsets; = robot.action_to_target
        t = self.targets
        np.maximum(command, -COMMAND_CLIP, out=t)
        np.minimum(t, COMMAND_CLIP, out=t)
        t *= self.robot.action_scale
        t += self.robot.default_pos
        return t

    def apply_link_wrenches(self, env: int, bodies, wrenches: np.ndarray) -> None:
        """Queue world-frame [force, torque about the body COM] per body for the next tick."""
        wrenches = np.asarray(wrenches, dtype=float).reshape(-1, 6)
        ids = [self.body_id(b) if isinstance(b, str) else int(b) for b in np.atleast_1d(bodies)]
        if not np.all(np.isfinite(wrenches)):
            raise NonFiniteStateError(f"non-finite external wrench for env {env}, bodies {ids}")
        np.add.at(self._pending[env], ids, wrenches)
        self._mark_pending(env)

    def queue_body_wrenches(self, env: int, body_ids: np.ndarray, wrenches: np.ndarray) -> None:
        """Fast path of apply_link_wrenches for the coupling: unique integer body ids, wrenches the
        soil backend has already checked finite (both backends do, naming the link)."""
        self._pending[env, body_ids] += wrenches
        self._mark_pending(env)

    @staticmethod
    def _reset_state(state: RobotState, noise: ResetNoise | None, rng) -> RobotState:
        """The state a reset puts environments in (noised if asked), refused if not finite."""
        if noise is not None:
            state = apply_reset_noise(state, noise, rng or np.random.default_rng())
        for f in state.__dataclass_fields__:
            if not np.all(np.isfinite(getattr(state, f))):
                raise NonFiniteStateError(f"non-finite reset state field {f}")
        return state

    def _check_finite(self, b: dict, what: str = "MuJoCo") -> dict:
        # a sum is finite only if every term is: one reduction instead of a mask
        if not math.isfinite(float(b["qstate"].sum())):
            bad = np.flatnonzero(~(np.isfinite(b["qpos"]).all(1) & np.isfinite(b["qvel"]).all(1)))
            raise NonFiniteStateError(f"non-finite {what} state in env {bad[0]} at tick {self.ticks}")
        return b

    def _robot_state(self, qp: np.ndarray, qv: np.ndarray) -> RobotState:
        from softtrack.rotations import quat_apply

        quat = qp[:, 3:7]
        return RobotState(
            root_pos=qp[:, 0:3].copy(), root_quat=quat.copy(), root_lin_vel=qv[:, 0:3].copy(),
            root_ang_vel=quat_apply(quat, qv[:, 3:6]),
            joint_pos=qp[:, self.qpos_adr], joint_vel=qv[:, self.dof_adr])


class MujocoHost(HostBase):
    """N G1 environments in MuJoCo on the CPU (one MjData each; per-environment models when tiles
    carry rigid parts). ``step(action)`` maps the normalized command to PD targets and runs four
    200 Hz ticks, calling ``on_tick`` (the soil coupling) after each; ``gather`` fills the batched
    state buffers the loops read; ``reset``, ``set_tile``, ``snapshot`` and ``restore`` serve resets
    and exact resume.
    """

    def __init__(self, n_envs: int, cfg: SceneConfig = SceneConfig(), rigid_parts: list | None = None,
                 threads: int = 1, tile_keys: list | None = None):
        """``rigid_parts``: per environment, the tile's rigid boxes (terrain.rigid); each environment
        then gets its own copy of the model with its tile in the terrain slots. ``tile_keys``: which
        tile each environment's parts are (e.g. tile indices), so ``set_tile`` knows when a reset
        moves it and reuses each tile's compiled model."""
        if rigid_parts is not None:
            if len(rigid_parts) != n_envs:
                raise ValueError(f"{len(rigid_parts)} tiles for {n_envs} environments")
            cfg = replace(cfg, terrain_slots=max(cfg.terrain_slots, max(len(b) for b in rigid_parts)))
        self.cfg = cfg
        self.model, self.robot = build_model(cfg)
        self.robot: G1Spec
        self.n_envs = n_envs
        if tile_keys is not None and len(tile_keys) != n_envs:
            raise ValueError(f"{len(tile_keys)} tile keys for {n_envs} environments")
        self.tile_keys: list = list(tile_keys) if tile_keys is not None else [None] * n_envs
        self._tile_models: dict = {}  # compiled models by tile key (a tile is compiled once per run)
        self._spec = None
        if rigid_parts is None:
            self.models = [self.model] * n_envs
        else:
            # one compiled model per tile (its boxes in the slots before compiling, so MuJoCo's
            # midphase culling stays on); the spec is reused, so its meshes are processed once
            self._spec = build_spec(cfg)
            self.models = [build_model(cfg, boxes=boxes, spec=self._spec)[0] for boxes in rigid_parts]
            self._tile_models = {k: m_e for k, m_e in zip(self.tile_keys, self.models) if k is not None}
        self.datas = [mujoco.MjData(m_e) for m_e in self.models]
        m = self.model
        self.qpos_adr = np.array([m.jnt_qposadr[m.joint(j).id] for j in JOINT_NAMES])
        self.dof_adr = np.array([m.jnt_dofadr[m.joint(j).id] for j in JOINT_NAMES])
        self.act_id = np.array([m.actuator(j).id for j in JOINT_NAMES])
        self.root_body = m.body("pelvis").id
        # index as slices when contiguous (they are for the holosoma G1): much cheaper per step
        self.qpos_adr, self.dof_adr, self.act_id = (_as_slice(a) for a in (self.qpos_adr, self.dof_adr, self.act_id))
        self._pending = np.zeros((n_envs, m.nbody, 6))
        self._has_pending = [False] * n_envs
        self.ticks = 0  # ticks since construction (for error messages)
        self.buffers: dict | None = None
        self.on_tick = None  # soil exchange after every tick: on_tick(host) queues next tick's wrenches
        # MuJoCo releases the GIL inside its step: environments can be stepped by a few threads
        self.threads = max(1, min(int(threads), n_envs))
        self._pool = None
        if self.threads > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(self.threads)
            self._chunks = [list(range(k, n_envs, self.threads)) for k in range(self.threads)]
        self.targets = np.tile(self.robot.default_pos, (n_envs, 1))
        # MuJoCo resets an environment whose state became NaN or huge; see _check_divergence
        self.on_divergence = "raise"
        self.diverged = np.zeros(n_envs, bool)
        self._watch = None  # bodies whose host contact force is tracked (see watch_contacts)
        self.contact_peak = np.zeros((n_envs, m.nbody))
        self.qvel_before_last_tick = None  # set to an (N, nv) array to get last-tick accelerations
        for m_e, d in zip(self.models, self.datas):
            mujoco.mj_forward(m_e, d)  # also the mj_step1 that every tick's mj_step2 expects

    @property
    def has_tiles(self) -> bool:
        """Does each environment carry its tile's rigid geometry (soil backends), so that a move to
        another tile needs ``set_tile``?"""
        return self._spec is not None

    def set_tile(self, env: int, key, boxes) -> None:
        """Give environment ``env`` the rigid geometry of another tile (report section 8: every reset
        on a free tile). Its model is compiled once per tile and kept; the environment gets fresh
        MjData, so call ``reset`` for it next. The other environments are untouched."""
        if not self.has_tiles:
            raise ValueError("this host was built without tile geometry (rigid ground everywhere)")
        if len(boxes) > self.cfg.terrain_slots:
            raise ValueError(f"tile {key} has {len(boxes)} rigid boxes but the host has {self.cfg.terrain_slots} slots")
        if self.tile_keys[env] == key:
            return
        m = self._tile_models.get(key)
        if m is None:
            m = self._tile_models[key] = build_model(self.cfg, boxes=boxes, spec=self._spec)[0]
        self.models[env] = m
        self.datas[env] = d = mujoco.MjData(m)
        self.tile_keys[env] = key
        mujoco.mj_forward(m, d)

    # ---- control -------------------------------------------------------------------------
    def set_command(self, command: np.ndarray) -> np.ndarray:
        """Normalized combined command (N, 29) -> joint targets held for the control step."""
        t = self._command_targets(command)
        for e, d in enumerate(self.datas):
            d.ctrl[self.act_id] = t[e]
        return t

    def _mark_pending(self, env: int) -> None:
        self._has_pending[env] = True

    def tick(self) -> None:
        """One physics tick for every environment; PD torques are recomputed inside the step.

        MuJoCo's step is split: ``mj_step2`` (actuation, contacts, integration) finishes the
        tick whose positions and velocities ``mj_step1`` prepared, then ``mj_step1`` prepares
        the next one. So after a tick the kinematics (xpos, xmat, COM, velocities) describe
        the current state without an extra pass, and queued wrenches act in exactly one tick.
        """
        if self._pool is None:
            self._tick_envs(range(self.n_envs))
        else:
            list(self._pool.map(self._tick_envs, self._chunks))
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(self)

    def _tick_envs(self, envs) -> None:
        pending = self._has_pending
        for e in envs:
            m, d = self.models[e], self.datas[e]
            if pending[e]:
                d.xfrc_applied[:] = self._pending[e]
            mujoco.mj_step2(m, d)
            if self._watch is not None:
                self._record_contacts(e, m, d)
            if pending[e]:
                d.xfrc_applied[:] = 0.0
                self._pending[e] = 0.0
                pending[e] = False
            mujoco.mj_step1(m, d)

    def watch_contacts(self, body_mask: np.ndarray) -> None:
        """Track, per body in the mask, the peak over a control step's ticks of its summed host
        contact force (the 'native contact history' of the undesired-contact reward)."""
        self._watch = np.asarray(body_mask, bool)

    def last_tick_acceleration(self) -> np.ndarray:
        """(qvel - qvel one tick earlier) / dt of the last control step's final tick (N, nv): the
        finite-difference joint acceleration an articulation reports per physics step (MuJoCo's own
        qacc differs from it under the implicit integrator's velocity update)."""
        return (self.buffers["qvel"] - self.qvel_before_last_tick) / self.dt

    def _record_contacts(self, e: int, m, d) -> None:
        # contact forces are only valid between mj_step2 and the next mj_step1; contacts of
        # unwatched bodies (the feet, most of the time) are skipped without a Python loop
        if not d.ncon:
            return
        bodies = m.geom_bodyid[d.contact.geom[:d.ncon]]
        hit = np.flatnonzero(self._watch[bodies].any(axis=1))
        if not len(hit):
            return
        f6, tick_force = np.zeros(6), {}
        for i in hit:
            mujoco.mj_contactForce(m, d, int(i), f6)
            mag = float(np.linalg.norm(f6[:3]))
            for b in set(bodies[i].tolist()):
                tick_force[b] = tick_force.get(b, 0.0) + mag
        peak = self.contact_peak[e]
        for b, f in tick_force.items():
            if self._watch[b] and f > peak[b]:
                peak[b] = f

    def step(self, command: np.ndarray) -> dict:
        """One 50 Hz control step: set targets, DECIMATION ticks, gather the state.

        Returns the gathered state arrays (also kept as ``self.buffers``); a non-finite
        state stops the run naming the environment and tick.
        """
        self.set_command(command)
        if self._watch is not None:
            self.contact_peak[:] = 0.0
        for k in range(DECIMATION):
            if k == DECIMATION - 1 and self.qvel_before_last_tick is not None:
                for e, d in enumerate(self.datas):
                    self.qvel_before_last_tick[e] = d.qvel
            self.tick()
        self._check_divergence()
        return self._check_finite(self.gather(self.buffers))

    def _check_divergence(self) -> None:
        """MuJoCo resets an environment whose positions, velocities or accelerations became NaN or huge
        (above 1e10) to the model's default state and counts a warning, so no NaN ever reaches the state
        buffers. A real environment's reset would teleport the robot, so it stops the run naming the
        environment (``on_divergence`` "raise"); a planner trial (``on_divergence`` "mark",
        planner/trials.py) records it in ``diverged``, which the trial world scores as a failure."""
        for e, d in enumerate(self.datas):
            counts = d.warning.number  # a view of MjData's counters
            if counts[_BAD_QPOS] or counts[_BAD_QVEL] or counts[_BAD_QACC]:  # scalar reads: 2 us per env
                which = [name for name, i in _BAD_STATE_WARNINGS if counts[i]]
                counts[[i for _, i in _BAD_STATE_WARNINGS]] = 0
                if self.on_divergence == "raise":
                    raise NonFiniteStateError(
                        f"MuJoCo's {' and '.join(which)} became NaN or huge in env {e} by tick {self.ticks} "
                        "(MuJoCo reset that environment); an unstable simulation, not a result")
                self.diverged[e] = True

    def applied_torque(self) -> np.ndarray:
        """Actuator forces of the last tick (N, 29), already clipped to the effort limits."""
        return np.stack([d.actuator_force[self.act_id] for d in self.datas])

    # ---- state ---------------------------------------------------------------------------
    def reset(self, env_ids, state: RobotState, noise: ResetNoise | None = None,
              rng: np.random.Generator | None = None) -> RobotState:
        """Reset a subset of environments to the given reference state (optionally noised)."""
        env_ids = np.atleast_1d(env_ids)
        state = self._reset_state(state, noise, rng)
        for k, e in enumerate(env_ids):
            d, m_e = self.datas[e], self.models[e]
            mujoco.mj_resetData(m_e, d)
            q = state.root_quat[k] / np.linalg.norm(state.root_quat[k])
            d.qpos[0:3] = state.root_pos[k]
            d.qpos[3:7] = q
            d.qpos[self.qpos_adr] = state.joint_pos[k]
            d.qvel[0:3] = state.root_lin_vel[k]
            d.qvel[3:6] = quat_apply_inverse(q, state.root_ang_vel[k])  # free joint: local frame
            d.qvel[self.dof_adr] = state.joint_vel[k]
            self._pending[e] = 0.0
            self._has_pending[e] = False
            d.xfrc_applied[:] = 0.0
            self.targets[e] = state.joint_pos[k]
            d.ctrl[self.act_id] = self.targets[e]
            mujoco.mj_forward(m_e, d)
        return state

    def snapshot(self) -> dict:
        """Everything a later tick depends on (exact resume): MuJoCo integration state per environment."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        states = []
        for m_e, d in zip(self.models, self.datas):
            buf = np.zeros(mujoco.mj_stateSize(m_e, spec))
            mujoco.mj_getState(m_e, d, buf, spec)
            states.append(buf)
        return {"mj": states, "targets": self.targets.copy(), "pending": self._pending.copy(),
                "has_pending": list(self._has_pending), "ticks": self.ticks, "contact_peak": self.contact_peak.copy()}

    def restore(self, snap: dict) -> None:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        for m_e, d, buf in zip(self.models, self.datas, snap["mj"]):
            mujoco.mj_setState(m_e, d, buf, spec)
            mujoco.mj_step1(m_e, d)  # the derived quantities every tick's mj_step2 expects
        self.targets[:] = snap["targets"]
        self._pending[:] = snap["pending"]
        self._has_pending[:] = snap["has_pending"]
        self.ticks = snap["ticks"]
        self.contact_peak[:] = snap["contact_peak"]
        self.gather(self.buffers)

    def replica(self, envs) -> "MujocoHost":
        """A new host whose environment j is a copy of this host's environment ``envs[j]``: the same
        compiled model (tiles shared, never recompiled), its own MjData, no tick hook. Load states into
        it with ``load_from`` (the planner's trial environments, planner/trials.py)."""
        envs = [int(e) for e in envs]
        h = MujocoHost(len(envs), self.cfg, threads=self.threads)
        h.model = self.model
        h._spec, h._tile_models = self._spec, self._tile_models
        h.models = [self.models[e] for e in envs]
        h.datas = [mujoco.MjData(m_e) for m_e in h.models]
        h.tile_keys = [self.tile_keys[e] for e in envs]
        h.on_divergence = "mark"
        for m_e, d in zip(h.models, h.datas):
            mujoco.mj_forward(m_e, d)
        return h

    def _take_model(self, j: int, src: "MujocoHost", e: int):
        """Environment j takes ``src``'s environment e's model (its tile), with fresh MjData when that changes it."""
        m_e = src.models[e]
        if self.models[j] is not m_e:
            self.models[j], self.datas[j] = m_e, mujoco.MjData(m_e)
            self.tile_keys[j] = src.tile_keys[e]
        return m_e

    def load_from(self, src: "MujocoHost", envs) -> None:
        """Environment j takes the exact state of ``src``'s environment ``envs[j]`` (MuJoCo integration
        state through mj_getState/mj_setState, PD targets, the queued soil wrenches), switching to its
        model when a reset moved it to another tile. The next tick of both is then bit-identical."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        bufs: dict[int, np.ndarray] = {}
        for j, e in enumerate(envs):
            e = int(e)
            m_e = self._take_model(j, src, e)
            buf = bufs.get(e)
            if buf is None:
                buf = bufs[e] = np.empty(mujoco.mj_stateSize(m_e, spec))
                mujoco.mj_getState(m_e, src.datas[e], buf, spec)
            d = self.datas[j]
            mujoco.mj_setState(m_e, d, buf, spec)
            mujoco.mj_step1(m_e, d)  # the derived quantities every tick's mj_step2 expects
        idx = np.asarray(envs, dtype=np.int64)
        self.targets[:] = src.targets[idx]
        self._pending[:] = src._pending[idx]
        self._has_pending[:] = [src._has_pending[int(e)] for e in idx]
        self.gather(self.buffers)

    def load_estimate(self, src: "MujocoHost", envs, qpos: np.ndarray, qvel: np.ndarray, pending: np.ndarray) -> None:
        """Environment j starts from a given state of ``src``'s environment ``envs[j]``: its tile's model (the
        terrain's layout), a fresh MjData (no solver warm start, no applied forces of ``src``), ``qpos[e]`` and
        ``qvel[e]`` (an estimate; e = envs[j]), ``src``'s PD targets (the robot's own last command) and
        ``pending[e]`` (nbody, 6) as the wrench queued for the first tick (the MPC's model soil)."""
        idx = np.asarray(envs, dtype=np.int64)
        for j, e in enumerate(idx):
            e = int(e)
            m_e = self._take_model(j, src, e)
            d = self.datas[j]
            mujoco.mj_resetData(m_e, d)
            d.qpos[:] = qpos[e]
            d.qvel[:] = qvel[e]
            d.ctrl[:] = src.datas[e].ctrl
            mujoco.mj_step1(m_e, d)  # the derived quantities every tick's mj_step2 expects
        self.targets[:] = src.targets[idx]
        self._pending[:] = pending[idx]
        self._has_pending[:] = [bool(pending[int(e)].any()) for e in idx]
        self.gather(self.buffers)

    def state(self) -> RobotState:
        return self._robot_state(np.stack([d.qpos for d in self.datas]), np.stack([d.qvel for d in self.datas]))

    def body_pose(self, body_ids) -> tuple[np.ndarray, np.ndarray]:
        """World positions (N, B, 3) and quaternions (N, B, 4) of bodies, from the last kinematics."""
        return (np.stack([d.xpos[body_ids] for d in self.datas]),
                np.stack([d.xquat[body_ids] for d in self.datas]))

    def gather(self, out: dict | None = None) -> dict:
        """Copy qpos, qvel, body positions and rotation matrices of all environments into arrays."""
        m, n = self.model, self.n_envs
        if out is None:
            qstate = np.zeros((n, m.nq + m.nv))  # qpos and qvel side by side (views below)
            out = {"qstate": qstate, "qpos": qstate[:, :m.nq], "qvel": qstate[:, m.nq:],
                   "xpos": np.zeros((n, m.nbody, 3)), "xmat": np.zeros((n, m.nbody, 9))}
        for e, d in enumerate(self.datas):
            out["qpos"][e] = d.qpos
            out["qvel"][e] = d.qvel
            out["xpos"][e] = d.xpos
            out["xmat"][e] = d.xmat
        self.buffers = out
        return out

    def contact_force_per_body(self, env: int) -> np.ndarray:
        """Magnitude of host (MuJoCo) contact force on every body (nbody,), from the last tick's contacts."""
        m, d = self.models[env], self.datas[env]
        out = np.zeros(m.nbody)
        f6 = np.zeros(6)
        for i in range(d.ncon):
            mujoco.mj_contactForce(m, d, i, f6)
            c = d.contact[i]
            mag = float(np.linalg.norm(f6[:3]))
            for g in (c.geom1, c.geom2):
                b = m.geom_bodyid[g]
                if b:
                    out[b] += mag
        return out

    def local_ang_vel(self) -> np.ndarray:
        """Pelvis angular velocity in the pelvis frame (N, 3)."""
        return np.stack([d.qvel[3:6] for d in self.datas])
