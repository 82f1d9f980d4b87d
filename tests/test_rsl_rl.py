"""rsl_rl (rsl-rl-lib 5.5.1, installed by `make test`) trains on the surrogate soil through softtrack.gym's
VecEnv adapter: two OnPolicyRunner iterations move its weights and its TensorBoard log carries our reward terms."""

from __future__ import annotations

import numpy as np
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from softtrack.env.tracking_env import EnvConfig
from softtrack.gym.rsl_rl_adapter import RslRlVecEnv, make_runner, runner_config
from softtrack.rl.config import PPOConfig


def test_rsl_rl_trains_two_iterations(tmp_path):
    torch.manual_seed(0)
    cfg = EnvConfig()  # the training environment's own config: surrogate soil, the four training families
    env = RslRlVecEnv(cfg, num_envs=4, seed=3)
    obs = env.get_observations()
    assert set(obs.keys()) == {"policy", "critic"} and obs["policy"].shape == (4, 967)
    assert env.max_episode_length == 500  # the 10 s episode at the 50 Hz control rate (section 8)
    runner = make_runner(env, tmp_path, runner_config(PPOConfig(steps_per_rollout=8, epochs=2, minibatches=2)))
    sizes = [(m.in_features, m.out_features) for m in runner.alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)]
    assert sizes == [(967, 128), (128, 128), (128, 29)]  # the residual branch's widths
    with torch.no_grad():  # the output layer at zero: the first policy's mean is the teacher's (zero correction)
        assert torch.count_nonzero(runner.alg.actor(obs)) == 0
    before = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    critic_before = {k: v.clone() for k, v in runner.alg.critic.state_dict().items()}
    runner.learn(2)
    moved = [k for k, v in runner.alg.actor.state_dict().items() if not torch.equal(v, before[k])]
    assert moved, "the actor's weights did not change"
    assert any(not torch.equal(v, critic_before[k]) for k, v in runner.alg.critic.state_dict().items())
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for term in cfg.rewards.weight_dict():
        assert f"Reward/{term}" in tags, term
    assert "Episode_Termination/failed" in tags and any(t.startswith("Loss/") for t in tags)
    steps = [e.step for e in events.Scalars("Reward/action_rate_l2")]
    assert steps == [0, 1]  # one value per iteration
    assert np.isfinite([e.value for e in events.Scalars("Reward/total")]).all()
    assert "model_1.pt" in {p.name for p in tmp_path.glob("model_*.pt")}  # the model after the last iteration


def test_rsl_rls_ppo_is_softtracks_ppo():
    """Every PPO number rsl_rl gets is softtrack's own (rl.config.PPOConfig, the report's section 9), read here
    field by field from a config whose every value differs from the defaults (mutations tried: a field mapped
    from another, a constant in place of a field)."""
    ppo = PPOConfig(steps_per_rollout=7, epochs=3, minibatches=2, gamma=0.97, lam=0.9, clip=0.15, value_coef=0.7,
                    entropy_coef=0.003, action_std=0.2, actor_lr=3e-4, critic_grad_norm=0.6, max_kl=0.05)
    c = runner_config(ppo)
    a = c["algorithm"]
    assert c["num_steps_per_env"] == 7 and c["actor"]["distribution_cfg"]["init_std"] == 0.2
    assert (a["num_learning_epochs"], a["num_mini_batches"], a["learning_rate"], a["gamma"], a["lam"], a["clip_param"],
            a["value_loss_coef"], a["entropy_coef"], a["max_grad_norm"], a["desired_kl"]) == (
        3, 2, 3e-4, 0.97, 0.9, 0.15, 0.7, 0.003, 0.6, 0.05)
    assert a["schedule"] == "fixed" and c["check_for_nan"] is True  # softtrack's learning rate is fixed; NaN stops


def test_train_learner_rsl_rl_refuses_a_softtrack_checkpoint(tmp_path):
    import pytest

    from softtrack.rl.config import TrainConfig
    from softtrack.rl.errors import TrainInputError
    from softtrack.rl.train import run_training

    with pytest.raises(TrainInputError, match="--learner rsl_rl"):
        run_training(TrainConfig(learner="rsl_rl", init=tmp_path / "final.pt", out=tmp_path / "run"))


def test_the_adapter_hands_rsl_rl_the_train_envs_own_rewards_and_episode_ends():
    """Driven through real episode ends (a 1 s time limit; one robot held at a corner of the residual's bound,
    which makes it fall, the others with no correction), the adapter's rewards, dones and time_outs equal a twin
    TrackingVectorEnv's own rewards, terminated | truncated and truncated, step for step. Mutations tried: a zero
    reward, time_outs from terminated, dones without the time limit."""
    from dataclasses import replace

    from softtrack.env.terminations import TerminationConfig
    from softtrack.gym.vector import TrackingVectorEnv

    cfg = replace(EnvConfig(), terminations=TerminationConfig(episode_time_limit_s=1.0))
    env = RslRlVecEnv(cfg, num_envs=3, seed=5)
    twin = TrackingVectorEnv(3, family="train", backend=cfg.soil.backend, env_config=cfg, seed=5)
    twin.reset(seed=5)
    rng = np.random.default_rng(1)
    bound = env._bound.numpy()
    seen = {"term": 0, "trunc": 0}
    push = np.sign(rng.standard_normal((3, 29)))  # robot 0 held at one corner of the bound: it falls;
    push[1:] = 0.0  # the others track with the teacher alone until the time limit
    for _ in range(120):
        a = bound * push
        _, rew, dones, extras = env.step(torch.from_numpy(a.astype(np.float32)))
        _, rew2, term2, trunc2, _ = twin.step(np.clip(a, -bound, bound))
        np.testing.assert_array_equal(rew.numpy(), rew2.astype(np.float32))
        np.testing.assert_array_equal(dones.numpy(), (term2 | trunc2).astype(np.int64))
        np.testing.assert_array_equal(extras["time_outs"].numpy(), trunc2.astype(np.float32))
        seen["term"] += int(term2.sum())
        seen["trunc"] += int(trunc2.sum())
    assert seen["term"] > 0 and seen["trunc"] > 0, seen  # both kinds of episode end happened


def test_train_learner_rsl_rl_trains_into_an_existing_folder(tmp_path):
    """`softtrack train --learner rsl_rl` through run_training: two iterations into an empty folder that already
    exists; it reports the transitions collected (iterations x steps x environments) and the last model."""
    import json

    from softtrack.rl.config import TrainConfig
    from softtrack.rl.train import run_training

    out = tmp_path / "r"
    out.mkdir()
    r = run_training(TrainConfig(learner="rsl_rl", envs=2, rollouts=2, out=out,
                                 ppo=PPOConfig(steps_per_rollout=4, epochs=1, minibatches=1)))
    assert r["transitions"] == 2 * 4 * 2 and r["final_checkpoint"].endswith("model_1.pt")
    assert json.loads((out / "config.json").read_text())["runner"]["num_steps_per_env"] == 4


def test_the_last_model_is_the_highest_iteration(tmp_path):
    """model_100 after model_50 and model_9 (a sort by name would pick model_9; found by mutation testing)."""
    from softtrack.gym.rsl_rl_adapter import last_model

    assert last_model(tmp_path) is None
    for it in (9, 50, 100):
        (tmp_path / f"model_{it}.pt").write_bytes(b"")
    assert last_model(tmp_path).name == "model_100.pt"
