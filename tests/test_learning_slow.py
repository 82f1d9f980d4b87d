"""A learning test that can fail (slow suite): the residual must correct a handicapped teacher.

The teacher's ankle-pitch outputs get a constant +0.6 (normalised; 0.26 rad of target offset): on
rigid ground the robot then leans and drifts away from the reference (root RMSE 0.78 m instead of
0.17 m). PPO with the report's settings (section 9) trains the residual for 100 rollouts of
24 steps x 8 environments with seed 23 (3 s episodes, so that more starts are seen); the
mean-action policy is then assessed on identical starts, noise off. Measured when written:
root RMSE 0.776 -> 0.679 m (-12.6 %), tracking reward 0.0894 -> 0.0921 per step (+3.1 %).
Stated margins: root RMSE at least 6 % lower and tracking reward at least 1 % higher.
"""

import pytest

from softtrack.env.terminations import TerminationConfig
from softtrack.env.tracking_env import EnvConfig
from softtrack.rl.assess import assess_checkpoint
from softtrack.rl.config import TrainConfig
from softtrack.rl.train import run_training

ROOT_MARGIN = 0.06
TRACKING_MARGIN = 0.01


@pytest.mark.slow
def test_residual_corrects_a_handicapped_teacher(tmp_path):
    env = EnvConfig(families=("ground",), soil="rigid", terminations=TerminationConfig(episode_time_limit_s=3.0))
    cfg = TrainConfig(soil="rigid", rollouts=100, envs=8, seed=23, out=tmp_path, teacher_ankle_offset=0.6, env=env,
                      checkpoint_every=1000)
    run_training(cfg, progress=False)
    start = assess_checkpoint(tmp_path / "checkpoints" / "start.pt", env, 8, 150, seed=5)
    final = assess_checkpoint(tmp_path / "checkpoints" / "final.pt", env, 8, 150, seed=5)
    print(start, final)
    assert final["root_rmse_m"] <= (1 - ROOT_MARGIN) * start["root_rmse_m"]
    assert final["tracking_reward_per_step"] >= (1 + TRACKING_MARGIN) * start["tracking_reward_per_step"]
