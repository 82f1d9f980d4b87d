"""The MuJoCo Warp host (host/mjwarp_host.py) on Warp's CPU device against the MuJoCo C host: same
scene, PD drives, decimation and wrench API. MuJoCo Warp computes in float32, the C host in float64;
the tolerances below are what that allows (measured 2026-12-17: 3e-7 m for 100 ticks, 3 cm over 600)."""

import numpy as np
import pytest

from softtrack.env.reference import reference_state
from softtrack.host.mujoco_host import MujocoHost, RobotState
from softtrack.motion.library import resolve_clips, window_set
from softtrack.soil.config import SoilConfig, SoilConfigError
from softtrack.soil.setup import build_world


def test_mjwarp_host_refuses_soil_tiles():
    with pytest.raises(SoilConfigError, match="rigid ground only"):
        build_world(SoilConfig(backend="surrogate"), ["sand"], None, host="mjwarp")


@pytest.mark.slow
def test_mjwarp_host_matches_the_mujoco_c_host_on_the_cpu_device():
    from softtrack.env.terminations import TerminationConfig
    from softtrack.eval.evaluate import make_tasks
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.host.mjwarp_host import MjWarpHost
    from softtrack.policy.teachers import load_teacher

    # open loop with a one-tick wrench: the same response
    clip = window_set("dev")[1]
    sts = [reference_state(clip, f) for f in (0, 100)]
    state = RobotState(*[np.concatenate([np.atleast_2d(getattr(s, f)) for s in sts])
                         for f in RobotState.__dataclass_fields__])
    state.root_pos[1, :2] += 3.0
    c, w = MujocoHost(2), MjWarpHost(2, device="cpu")
    for h in (c, w):
        h.reset([0, 1], state)
    for k in range(12):
        cmd = (clip.joint_pos[np.array([1, 101]) + k] - c.robot.default_pos) / c.robot.action_scale
        if k == 10:
            for h in (c, w):
                h.apply_link_wrenches(0, ["pelvis"], np.array([[0.0, 0.0, 300.0, 0.0, 0.0, 0.0]]))
        bc, bw = c.step(cmd), w.step(cmd)
    assert np.abs(bc["qpos"] - bw["qpos"]).max() < 1e-5  # 48 ticks, the wrench included
    assert np.abs(bc["xpos"] - bw["xpos"]).max() < 1e-5
    # closed loop with the teacher on the three dev clips: 400 ticks
    tasks = make_tasks(["ground"], resolve_clips(("dev",)))
    roots = {}
    for name, host in (("c", MujocoHost(len(tasks))), ("w", MjWarpHost(len(tasks), device="cpu"))):
        r = TrackingRunner(tasks, TeacherPolicy(load_teacher()), TerminationConfig(), None, 23, host=host)
        out = []
        for _ in range(100):
            r.step()
            out.append(r._buf["qpos"][:, :3].copy())
        roots[name] = np.array(out)
    dist = np.linalg.norm(roots["c"] - roots["w"], axis=-1)
    assert dist[:25].max() < 1e-5  # the first 100 ticks
    assert dist.max() < 0.05  # 400 ticks


@pytest.mark.slow  # MuJoCo Warp compiles its CPU kernels: about a minute on a fresh machine
def test_mjwarp_host_stops_a_diverged_or_overflowed_world_naming_it():
    """The CPU host's divergence check on MuJoCo Warp (which resets and warns of nothing by itself): a world
    whose velocity became huge, and contacts dropped for want of buffer space, each stop the run naming the
    environment."""
    from softtrack.host.mjwarp_host import MjWarpHost
    from softtrack.host.mujoco_host import NonFiniteStateError

    st = reference_state(window_set("dev")[0], 0)
    state = RobotState(*[np.repeat(np.atleast_2d(getattr(st, f)), 2, 0) for f in RobotState.__dataclass_fields__])
    h = MjWarpHost(2, device="cpu")
    h.reset([0, 1], state)
    h.step(np.zeros((2, 29)))  # a sane step passes
    qvel = h.wd.qvel.numpy()
    qvel[1, 0] = 1e12
    h.wd.qvel.assign(qvel)
    with pytest.raises(NonFiniteStateError, match="NaN or huge in env 1"):
        h.step(np.zeros((2, 29)))
    tight = MjWarpHost(2, device="cpu", nconmax_per_env=1)
    tight.reset([0, 1], state)
    with pytest.raises(NonFiniteStateError, match=r"overflowed \(.*\) in env 0"):
        for _ in range(3):
            tight.step(np.zeros((2, 29)))
