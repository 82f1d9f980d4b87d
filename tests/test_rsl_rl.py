"""rsl_rl (rsl-rl-lib 5.5.1, installed by `make test`) trains on the surrogate soil through softtrack.gym's
VecEnv adapter: two OnPolicyRunner iterations move its weights and its TensorBoard log carries our reward terms."""

from __future__ import annotations

import numpy as np
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from softtrack.env.tracking_env import EnvConfig
from softtrack.gym.rsl_rl_adapter import RslRlVecEnv, make_runner, runner_config


def test_rsl_rl_trains_two_iterations(tmp_path):
    torch.manual_seed(0)
    cfg = EnvConfig()  # the training environment's own config: surrogate soil, the four training families
    env = RslRlVecEnv(cfg, num_envs=4, seed=3)
    obs = env.get_observations()
    assert set(obs.keys()) == {"policy", "critic"} and obs["policy"].shape == (4, 967)
    runner = make_runner(env, tmp_path, runner_config(steps_per_env=8, epochs=2, minibatches=2))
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


def test_train_learner_rsl_rl_refuses_a_softtrack_checkpoint(tmp_path):
    import pytest

    from softtrack.rl.config import TrainConfig
    from softtrack.rl.errors import TrainInputError
    from softtrack.rl.train import run_training

    with pytest.raises(TrainInputError, match="--learner rsl_rl"):
        run_training(TrainConfig(learner="rsl_rl", init=tmp_path / "final.pt", out=tmp_path / "run"))
