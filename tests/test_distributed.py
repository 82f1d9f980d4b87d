"""PPO across processes (issue 16, item 5): per-environment random streams make an environment's
experience independent of which environments run beside it, and two torchrun CPU ranks (gloo)
train to the weights of one process with the same environments and seed, within a stated
tolerance (the gradient all-reduce sums in another order than one process's mean)."""

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from softtrack.env.tracking_env import EnvConfig, TrackingEnv
from softtrack.soil.config import SoilConfig
from softtrack.teacher import BatchedTeacher

WEIGHT_TOLERANCE = 1e-5  # absolute, on every residual and critic weight after two rollouts


@pytest.fixture(scope="module")
def row_teacher(teacher):
    act = BatchedTeacher(teacher).act
    # row by row: a batched teacher's float32 results may depend on the batch size
    return lambda obs: np.concatenate([act(obs[i:i + 1]) for i in range(len(obs))])


def test_an_environment_part_steps_exactly_like_those_environments_in_the_whole(row_teacher):
    cfg = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("sand", "mud"), streams="per-env")
    whole = TrackingEnv(cfg, 4, row_teacher, seed=7)
    part = TrackingEnv(cfg, 2, row_teacher, seed=7, part=(2, 4))  # environments 2 and 3 of 4
    assert part.families == whole.families[2:]
    resets = 0
    for _ in range(40):
        for k in ("actor", "teacher", "critic"):
            np.testing.assert_array_equal(part.obs[k], whole.obs[k][2:])
        rw = whole.step(whole.obs["teacher_mean"] + 0.3)  # off the teacher's mean: some episodes end
        rp = part.step(part.obs["teacher_mean"] + 0.3)
        np.testing.assert_array_equal(rp.reward, rw.reward[2:])
        resets += int(rw.failed[2:].sum() + rw.truncated[2:].sum())
    assert [s[1:] for s in part.episode_starts] == [s[1:] for s in whole.episode_starts if s[0] >= 2]
    assert [part.placer.tile_of[e].index for e in (0, 1)] == [whole.placer.tile_of[e].index for e in (2, 3)]
    with pytest.raises(ValueError, match="per-env"):
        TrackingEnv(replace(cfg, streams="shared"), 2, row_teacher, seed=7, part=(2, 4))


def _train(tmp_path, name, ranks: int, *extra: str) -> subprocess.CompletedProcess:
    args = ["train", "--soil", "rigid", "--env.families", "ground", "--envs", "8", "--rollouts", "2",
            "--ppo.steps-per-rollout", "16", "--seed", "5", "--checkpoint-every", "2",
            "--profile", "cpu", "--torch-threads", "1",  # the all-reduce is the same for any critic width
            "--out", str(tmp_path / name), *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if ranks == 1:
        cmd = [sys.executable, "-m", "softtrack.cli", *args]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={ranks}",
               "-m", "softtrack.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


def _weights(path) -> dict[str, torch.Tensor]:
    ck = torch.load(path / "checkpoints" / "final.pt", weights_only=False)
    out = {f"critic.{k}": v for k, v in ck["critic"].items()}
    for part, state in ck["residual"].items():
        out.update({f"residual.{part}.{k}": v for k, v in (state.items() if isinstance(state, dict) else [("", state)])})
    return out


@pytest.mark.long
def test_two_torchrun_cpu_ranks_train_the_weights_of_one_process(tmp_path):
    two = _train(tmp_path, "two", 2, "--env.streams", "per-env")
    assert two.returncode == 0, two.stderr[-3000:]
    one = _train(tmp_path, "one", 1, "--env.streams", "per-env")
    assert one.returncode == 0, one.stderr[-3000:]
    # the same experience: the first rollout's numbers agree exactly, the later ones to float rounding
    logs = [[json.loads(x) for x in (tmp_path / n / "train.jsonl").read_text().splitlines()] for n in ("one", "two")]
    assert len(logs[0]) == len(logs[1]) == 2
    for k in ("mean_reward_per_step", "negative_reward_fraction", "explained_variance", "ends", "episode_starts"):
        assert logs[0][0][k] == logs[1][0][k], k
    assert logs[0][1]["mean_reward_per_step"] == pytest.approx(logs[1][1]["mean_reward_per_step"], rel=1e-5)
    w1, w2 = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    assert w1.keys() == w2.keys()
    diff = max(float((w1[k].double() - w2[k].double()).abs().max()) for k in w1)
    assert diff <= WEIGHT_TOLERANCE
    # not vacuous: training moved the weights far more than the tolerance
    start = torch.load(tmp_path / "one" / "checkpoints" / "start.pt", weights_only=False)
    moved = max(float((v.double() - start["critic"][k].double()).abs().max()) for k, v in torch.load(
        tmp_path / "one" / "checkpoints" / "final.pt", weights_only=False)["critic"].items())
    assert moved > 100 * WEIGHT_TOLERANCE
    # one run directory, written by the first process, recording the split
    receipt = json.loads((tmp_path / "two" / "receipt.json").read_text())
    assert receipt["processes"] == {"world_size": 2, "backend": "gloo", "envs_per_process": 4}
    assert receipt["transitions"] == 2 * 16 * 8
    assert "no resume.pt" in receipt["resume_note"]


def test_torchrun_refuses_shared_streams_with_the_fix(tmp_path):
    r = _train(tmp_path, "shared", 2)
    assert r.returncode != 0
    assert "--env.streams per-env" in r.stderr
    assert not (tmp_path / "shared" / "checkpoints").exists()


def test_twins_share_stream_family_and_tile_and_antithetic_noise_mirrors(row_teacher, tmp_path):
    from softtrack.provenance import RunDir
    from softtrack.rl.config import PPOConfig, TrainConfig
    from softtrack.rl.errors import TrainInputError
    from softtrack.rl.train import Trainer, run_training

    cfg = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("sand", "mud"), streams="twins")
    env = TrackingEnv(cfg, 4, row_teacher, seed=3)
    assert env.families == ["sand", "sand", "mud", "mud"]
    assert env.placer.tile_of[0].index == env.placer.tile_of[1].index != env.placer.tile_of[2].index
    for _ in range(10):  # identical actions: twins stay identical (observation noise and resets included)
        for k in ("actor", "critic"):
            np.testing.assert_array_equal(env.obs[k][0::2], env.obs[k][1::2])
        env.step(env.obs["teacher_mean"])
    # one twin driven to fail: the pair restarts together and is identical again
    for step in range(200):
        a = env.obs["teacher_mean"].astype(np.float64)
        a[0] += 3.0
        r = env.step(a)
        if r.failed[0]:
            break
    assert r.failed[0] and not r.failed[1], "twin 0 should fail alone"
    assert r.partner_end[1] and r.truncated[1] and not r.partner_end[0] and not r.partner_end[2:].any()
    assert np.isfinite(r.terminal_critic[1]).all() and np.abs(r.terminal_critic[1]).sum() > 0
    for k in ("actor", "critic"):
        np.testing.assert_array_equal(env.obs[k][0], env.obs[k][1])
    env.step(env.obs["teacher_mean"])
    np.testing.assert_array_equal(env.obs["actor"][0], env.obs["actor"][1])
    tc = TrainConfig(envs=4, rollouts=1, out=tmp_path / "t", seed=3, profile="cpu",
                     env=replace(cfg, soil=SoilConfig(backend="rigid"), families=("ground",)),
                     ppo=replace(PPOConfig(), antithetic=True, steps_per_rollout=3))
    tr = Trainer(tc, RunDir(tmp_path / "t", "test", tc), progress=False)
    buf, _ = tr.collect()
    noise = buf["actions"] - buf["mean"]
    torch.testing.assert_close(noise[:, 0::2], -noise[:, 1::2])
    assert float(noise.abs().max()) > 0.01
    with pytest.raises(TrainInputError, match="--env.streams twins"):
        run_training(replace(tc, env=replace(tc.env, streams="shared"), out=tmp_path / "refused"))
    assert not (tmp_path / "refused").exists()
