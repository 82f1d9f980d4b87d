"""`softtrack train` end to end at a small scale: real MuJoCo host, ONNX teacher (torch mirror),
surrogate soil, PyTorch PPO; checkpoints, logs, a SIGTERM and an exact resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from softtrack.env.tracking_env import EnvConfig
from softtrack.hashing import sha256_file as file_sha256
from softtrack.policy.checkpoint import load_checkpoint
from softtrack.rl.config import TrainConfig
from softtrack.rl.train import run_training
from softtrack.soil.config import SoilConfig, SoilConfigError

SOFTTRACK = [sys.executable, "-m", "softtrack.cli"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    cfg = TrainConfig(rollouts=3, envs=2, out=out, checkpoint_every=2)
    return out, run_training(cfg, progress=False)


def test_run_writes_checkpoints_logs_and_receipt(small_run):
    out, res = small_run
    lines = [json.loads(x) for x in (out / "checkpoints.jsonl").read_text().splitlines()]
    names = [x["name"] for x in lines]
    assert names == ["start.pt", "rollout_00002.pt", "final.pt"]
    for x in lines:
        assert file_sha256(out / "checkpoints" / x["name"]) == x["sha256"]
    assert res["final_sha256"] == lines[-1]["sha256"]
    log = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    assert [x["rollout"] for x in log] == [1, 2, 3]
    for x in log:
        assert set(x["reward_terms_per_step"]) >= {"tracking_anchor_pos", "feet_acc", "undesired_contacts"}
        assert 0 <= x["max_kl"] <= 0.10 and 0 <= x["clip_fraction"] <= 1
        assert x["replay_mean_mismatch"] <= 5e-4 and x["replay_logp_mismatch"] <= 0.02
        assert 0 <= x["max_normalized_correction"] <= 1
        assert x["transitions"] == 24 * 2 * x["rollout"]
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())
    receipt = json.loads((out / "receipt.json").read_text())
    assert receipt["exit_status"] == "ok" and receipt["trainable_parameters"]["base"] == 144_157
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["ppo"]["steps_per_rollout"] == 24 and cfg["env"]["soil"]["backend"] == "surrogate"
    ck = load_checkpoint(out / "checkpoints" / "final.pt")
    assert ck["rollout"] == 3 and ck["actor_inputs"] == 967


def test_start_checkpoint_evaluates_exactly_like_the_teacher(small_run, tmp_path):
    from softtrack.eval.evaluate import EvaluateConfig, run_evaluation

    out, _ = small_run
    common = dict(families=("ground",), clips=("dev",), duration=1.0)
    a = run_evaluation(EvaluateConfig(policy="teacher", out=tmp_path / "t", **common), progress=False)
    b = run_evaluation(EvaluateConfig(policy=str(out / "checkpoints" / "start.pt"), out=tmp_path / "s", **common),
                       progress=False)
    assert a["families"]["ground"]["root_rmse_m"] == b["families"]["ground"]["root_rmse_m"]
    assert b["policy"]["policy"] == "residual" and b["policy"]["checkpoint_sha256"]
    c = run_evaluation(EvaluateConfig(policy=str(out / "checkpoints" / "final.pt"), out=tmp_path / "f", **common),
                       progress=False)
    assert c["families"]["ground"]["root_rmse_m"] != a["families"]["ground"]["root_rmse_m"]  # the residual acts


def test_bad_arguments_fail_before_anything_is_written(tmp_path):
    from softtrack.errors import InputError

    with pytest.raises(SoilConfigError, match="lava"):
        run_training(TrainConfig(env=EnvConfig(soil=SoilConfig(backend="lava")), out=tmp_path / "x"), progress=False)
    with pytest.raises(InputError):
        run_training(TrainConfig(init=tmp_path / "missing.pt", out=tmp_path / "y"), progress=False)
    from softtrack.terrain.geometry import DepthError
    from softtrack.terrain.placement import NoFreeTileError

    with pytest.raises(DepthError):
        bad_depth = EnvConfig(soil=SoilConfig(backend="surrogate", depth=0.5))
        run_training(TrainConfig(env=bad_depth, out=tmp_path / "z"), progress=False)
    with pytest.raises(NoFreeTileError, match="8 sand_mud tiles"):
        run_training(TrainConfig(envs=20, env=EnvConfig(families=("sand_mud",)), out=tmp_path / "w"), progress=False)
    assert not any((tmp_path / d).exists() for d in ("x", "y", "z", "w"))


MPM_SOIL = ("--soil", "mpm", "--voxel", "0.08", "--depth", "0.06", "--env.families", "mud", "sand")


def _train_cmd(out: Path, rollouts: int = 3, soil=("--soil", "surrogate")) -> list[str]:
    # the cpu profile's small critic (the report's writes 46 MB per checkpoint): resume is the same code
    return SOFTTRACK + ["train", *soil, "--rollouts", str(rollouts), "--envs", "2",
                        "--checkpoint-every", "16", "--profile", "cpu", "--torch-threads", "1", "--out", str(out)]


@pytest.mark.parametrize("soil", [pytest.param(("--soil", "surrogate"), marks=pytest.mark.long, id="surrogate"),
                                  pytest.param(MPM_SOIL, marks=pytest.mark.slow, id="mpm")])
def test_sigterm_checkpoint_and_resume_end_bit_identical(tmp_path, soil):
    """Newton MPM (the CPU's fixed grid) as well: its particles and solver warm starts are in resume.pt (about
    3 minutes here (155 s), so a slow check; tests/test_evaluate_resume.py runs the same snapshot in the default suite)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    a = subprocess.run(_train_cmd(tmp_path / "a", soil=soil), capture_output=True, text=True, env=env, timeout=900)
    assert a.returncode == 0, a.stderr[-2000:]
    p = subprocess.Popen(_train_cmd(tmp_path / "b", soil=soil), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env)
    log = tmp_path / "b" / "train.jsonl"
    t0 = time.time()
    while not (log.exists() and log.read_text().count("\n") >= 1):
        assert p.poll() is None and time.time() - t0 < 600
        time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "--resume" in err
    receipt = json.loads((tmp_path / "b" / "receipt.json").read_text())
    assert receipt["exit_status"] == "interrupted" and receipt["rollout"] < 3
    c = subprocess.run(SOFTTRACK + ["train", "--resume", str(tmp_path / "b")], capture_output=True, text=True,
                       env=env, timeout=900)
    assert c.returncode == 0, c.stderr[-2000:]
    ra = json.loads((tmp_path / "a" / "result.json").read_text())
    rb = json.loads((tmp_path / "b" / "result.json").read_text())
    assert rb["resumed_at_rollout"] == receipt["rollout"]
    assert ra["final_sha256"] == rb["final_sha256"]
    assert [json.loads(x)["rollout"] for x in log.read_text().splitlines()] == [1, 2, 3]


def test_leg_only_exploration_leaves_arms_and_waist_at_the_teacher(tmp_path):
    """--ppo.explore legs: only the twelve leg actions are sampled; after updates the residual's
    correction on the other 17 actions is exactly zero and on the legs it is not."""
    import numpy as np
    import torch

    from softtrack.policy.checkpoint import build_actor
    from softtrack.policy.teachers import load_teacher
    from softtrack.rl.config import PPOConfig
    from softtrack.robot import G1Spec

    out = tmp_path / "legs"
    run_training(TrainConfig(rollouts=3, envs=2, out=out, checkpoint_every=3, profile="cpu",
                             ppo=PPOConfig(explore="legs")), progress=False)
    assert json.loads((out / "config.json").read_text())["ppo"]["explore"] == "legs"
    ck = load_checkpoint(out / "checkpoints" / "final.pt")
    actor = build_actor(load_teacher().torch_module())
    actor.load_residual(ck["residual"])
    feats = torch.from_numpy(np.random.default_rng(0).standard_normal((32, 967)).astype(np.float32))
    with torch.no_grad():
        corr = actor.correction(feats).numpy()
    legs = G1Spec().leg_mask
    assert np.array_equal(corr[:, ~legs], np.zeros_like(corr[:, ~legs]))
    assert np.abs(corr[:, legs]).max() > 0


def test_device_given_explicitly_gives_the_same_run_and_is_recorded(small_run, tmp_path):
    """--device cpu, given explicitly: the same final weights as the default run, every part's device in
    the receipt; a CUDA device this machine lacks is refused before anything is written."""
    import torch

    from softtrack.errors import InputError

    out0, _ = small_run
    out = tmp_path / "cpu"
    from dataclasses import replace

    env = EnvConfig()
    run_training(TrainConfig(rollouts=3, envs=2, out=out, checkpoint_every=2,
                             env=replace(env, soil=replace(env.soil, device="cpu"))), progress=False)
    a = load_checkpoint(out0 / "checkpoints" / "final.pt")
    b = load_checkpoint(out / "checkpoints" / "final.pt")
    for branch in ("base", "extra"):
        for k, v in a["residual"][branch].items():
            assert torch.equal(v, b["residual"][branch][k])
    assert all(torch.equal(v, b["critic"][k]) for k, v in a["critic"].items())
    devices = json.loads((out / "receipt.json").read_text())["devices"]
    assert devices["residual_critic_teacher_mirror"] == "cpu" and devices["soil"] == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="CUDA device"):
            run_training(TrainConfig(out=tmp_path / "gpu", env=EnvConfig(soil=SoilConfig(device="cuda:0"))),
                         progress=False)
        assert not (tmp_path / "gpu").exists()
