"""`softtrack export`: the shipped residual as one ONNX graph matches what `softtrack evaluate` computes.

The evaluation is the evaluate command's own loop (eval.rollout.TrackingRunner over the shipped
ResidualPolicy, rigid ground, dev clips, observation noise on, seed 23) with a reader that records
each step's robot-side inputs and the action the policy returned; the exported file, under
onnxruntime and fed only those inputs plus its own history state, must give the same actions.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from softtrack.env import observations as O
from softtrack.robot import JOINT_NAMES

POLICY = "soil-residual-v1"
pytestmark = pytest.mark.xdist_group("export")  # one worker builds the module's shared fixture
STEPS = 334  # x 3 dev clips = 1,002 recorded environment-steps


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from softtrack import cli

    out = tmp_path_factory.mktemp("export") / "policy.onnx"
    assert cli.main(["export", POLICY, "--out", str(out)]) == 0  # the command, in this process
    return out


class Recorder:
    """Wraps an evaluation policy: records its robot-side inputs and its actions (changes nothing)."""

    def __init__(self, policy):
        self.policy, self.rows = policy, []

    def start(self, n):
        self.policy.start(n)
        self.fresh = np.ones(n, bool)

    def reset(self, e):
        self.policy.reset(e)
        self.fresh[e] = True

    def __call__(self, inp):
        q = inp.qpos
        feeds = {"obs": inp.teacher.copy(), "projected_gravity": O.gravity_in_body(q[:, 3:7]) + inp.gravity_noise,
                 "base_quat_w": q[:, 3:7].copy(), "base_lin_vel_w": inp.qvel[:, 0:3].copy(),
                 "anchor_pos_error_w": inp.ref_anchor_pos - q[:, 0:3], "ref_anchor_lin_vel_w": inp.ref_anchor_vel.copy(),
                 "reset": self.fresh[:, None].astype(np.float32)}
        a = self.policy(inp)
        self.rows.append(({k: np.asarray(v, np.float32) for k, v in feeds.items()}, np.array(a)))
        self.fresh[:] = False
        return a


def evaluate_recorded(steps: int):
    from softtrack.env.terminations import TerminationConfig
    from softtrack.eval.evaluate import make_policy, make_tasks
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import resolve_clips
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    policy, _, teacher = make_policy(POLICY)
    rec = Recorder(policy)
    tasks = make_tasks(("ground",), resolve_clips(("dev",)))
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    host, coupling = build_world(SoilConfig(), [t.family for t in tasks], placer, 1, drive=teacher.drive)
    runner = TrackingRunner(tasks, rec, TerminationConfig(), None, 23, host=host, placer=placer, coupling=coupling,
                            obs_noise=O.ObservationNoise(), depth=0.14)
    for _ in range(steps):
        runner.step()
    return rec.rows, runner


def test_export_matches_evaluate(exported):
    sess = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    md = sess.get_modelmeta().custom_metadata_map
    assert json.loads(md["dof_names"]) == list(JOINT_NAMES)
    for key, value in md.items():  # holosoma-inference's loaders json.loads every value
        json.loads(value)
    assert "robot_urdf" in md  # its WBT loader builds its kinematics from it
    for key in ("kp", "kd", "action_scale", "default_dof_angles"):
        assert len(json.loads(md[key])) == 29, key
    assert json.loads(md["obs_layout"])["motion_ref_ori_b"] == [148, 154]
    side = json.loads(Path(str(exported) + ".json").read_text())
    assert len(side["checkpoint_sha256"]) == 64 and len(side["teacher_sha256"]) == 64
    assert side["export_check"]["max_abs_diff_vs_torch"] < 1e-5

    rows, runner = evaluate_recorded(STEPS)
    n = runner.n
    assert n * len(rows) >= 1000
    history = np.zeros((n, O.HISTORY_SIZE), np.float32)
    worst, resets = 0.0, 0
    for feeds, want in rows:
        resets += int(feeds["reset"].sum())
        actions, target, history = sess.run(None, {**feeds, "history": history})
        worst = max(worst, float(np.abs(actions - want).max()))
    assert worst < 1e-5, f"exported actions differ from evaluate's by {worst:.3g}"
    # the targets follow the metadata's drive
    scale, default = np.array(json.loads(md["action_scale"])), np.array(json.loads(md["default_dof_angles"]))
    np.testing.assert_allclose(target, default + scale * np.clip(actions, -20, 20), atol=1e-5)
    assert resets >= n  # every environment's first step, at least
    # the history matters: without the state threaded through, the actions are not evaluate's
    blank = np.zeros((n, O.HISTORY_SIZE), np.float32)
    stateless = max(float(np.abs(sess.run(["actions"], {**f, "history": blank, "reset": np.ones_like(f["reset"])})[0]
                                 - want).max()) for f, want in rows[50:60])
    assert stateless > 1e-3


def test_a_loop_built_from_the_metadata_alone_tracks_every_dev_clip_to_its_end(exported, tmp_path):
    """examples/deploy_onnx_mujoco.py builds its scene from the MJCF and the file's metadata alone (joints, drives,
    observation layout, `robot_side`: physics tick, integrator, joint friction, the floor; `terminations`: the
    evaluation's failure rule) and runs each dev clip from its first frame to its end on rigid ground, as
    `softtrack evaluate --no-obs-noise` runs the same policy there: no failure on any clip (evaluate has none), and
    the pelvis tracks as evaluate's does, root RMSE within 0.1 mm of evaluate's on the same clip (measured: 2e-6 m).
    A loop that drops the history state or reads the kinematics one tick late (plain mj_step) misses that by
    centimetres (tried by hand: 0.174 against 0.208 m on dev1_8s with mj_step)."""
    from softtrack import assets, cli
    from softtrack.motion.library import resolve_clips

    md = {k: json.loads(v) for k, v in ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
          .get_modelmeta().custom_metadata_map.items() if k in ("robot_side", "terminations", "command_clip_applies_to")}
    assert md["robot_side"]["joint_frictionloss"] == 0.0 and md["robot_side"]["floor"]["name"] == "floor"
    assert md["terminations"]["anchor_ori_threshold_rad"] == 0.8 and "actions" in md["command_clip_applies_to"]
    script = Path(__file__).resolve().parents[1] / "examples" / "deploy_onnx_mujoco.py"
    for clip in resolve_clips(("dev",)):
        clip.save(tmp_path / f"{clip.name}.npz")
        r = subprocess.run([sys.executable, str(script), "--onnx", str(exported), "--mjcf",
                            str(assets.asset_path(assets.G1_MJCF)), "--clip", str(tmp_path / f"{clip.name}.npz")],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        res = json.loads(r.stdout.strip().splitlines()[-1])
        assert res["failure"] is None, (clip.name, res)
        assert res["steps"] == clip.num_frames - 1, (clip.name, res)  # to the clip's end
        assert res["mean_joint_error_rad"] < 0.2, (clip.name, res)
        ev_dir = tmp_path / f"ev_{clip.name}"
        assert cli.main(["evaluate", "--policy", POLICY, "--families", "ground", "--clips", f"dev:{clip.name}",
                         "--no-obs-noise", "--duration", str(clip.duration), "--out", str(ev_dir)]) == 0
        ev = json.loads((ev_dir / "evaluation.json").read_text())["families"]["ground"]
        assert ev["task_failures"] == 0 and ev["control_steps"] == res["steps"]
        assert res["root_rmse_m"] == pytest.approx(ev["root_rmse_m"], abs=1e-4), (clip.name, res, ev["root_rmse_m"])


@pytest.mark.slow
def test_holosoma_inference_loader_accepts_the_file(exported):
    """holosoma-inference's generic policy loader (BasePolicy.setup_policy: onnxruntime session, every metadata
    value json.loads-ed, kp/kd read) takes the file. Its WBT policy class does not run it: that loop feeds only
    `obs` and `time_step` and reads the teacher's embedded motion outputs (docs/ecosystem.md). It runs in
    holosoma-inference's own venv (`make test-slow` builds .venv-holosoma and names its python in
    SOFTTRACK_HOLOSOMA_PYTHON): the package is not in .[test] (it pulls the robot side's pin, wandb, evdev,
    netifaces and zmq). Mutation tried: text metadata values written without JSON quoting fail it (the loader
    json.loads every value)."""
    import os
    import subprocess

    py = os.environ.get("SOFTTRACK_HOLOSOMA_PYTHON")
    if not py:
        pytest.skip("needs holosoma-inference's venv: run `make test-slow` (it builds .venv-holosoma)")
    code = ("import sys; from holosoma_inference.policies.base import BasePolicy; o = object.__new__(BasePolicy); "
            "BasePolicy.setup_policy(o, sys.argv[1]); print(list(o.onnx_kp.shape), 'history' in o.onnx_input_names)")
    r = subprocess.run([py, "-c", code, str(exported)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-1] == "[29] True", r.stdout


def test_export_refuses_unknown_policy(tmp_path, capsys):
    from softtrack import cli

    assert cli.main(["export", "no-such-policy", "--out", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert "no-such-policy" in err and err.count("\n") == 1 and not (tmp_path / "x.onnx").exists()
