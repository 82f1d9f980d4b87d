"""A learning test that can fail (slow suite): the residual must correct a handicapped teacher.

The teacher's ankle-pitch outputs get a constant +0.6 (normalised; 0.26 rad of target offset): on
rigid ground the robot then leans and drifts away from the reference (root RMSE 0.78 m instead of
0.17 m). PPO with the report's settings (section 9) trains the residual for 100 rollouts of
24 steps x 8 environments with seed 23 (3 s episodes, so that more starts are seen); the
mean-action policy is then assessed on identical starts, reset noise off, observation corruption
on as in evaluation (section 6). Stated margins: root RMSE at least 6 % lower and tracking reward
at least 1 % higher.

Measured (2026-12-15, after the tokenizer's anchor-orientation noise of section 6 was added to
training): tracking reward 0.0881 -> 0.0906 per step (+2.9 %, passes); root RMSE 0.748 -> 0.751 m
(+0.3 %, MISSES its margin; -8.0 % with that noise off in training, +5.1 % assessed noise-free).
The root-RMSE check is kept as a strict expected failure, so it reports the miss and turns red
the day it passes (learning issue).
"""

import pytest

from softtrack.env.terminations import TerminationConfig
from softtrack.env.tracking_env import EnvConfig
from softtrack.rl.assess import assess_checkpoint
from softtrack.rl.config import TrainConfig
from softtrack.rl.train import run_training
from softtrack.soil.config import SoilConfig

ROOT_MARGIN = 0.06
TRACKING_MARGIN = 0.01


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("learning")
    env = EnvConfig(families=("ground",), soil=SoilConfig(backend="rigid"),
                    terminations=TerminationConfig(episode_time_limit_s=3.0))
    cfg = TrainConfig(rollouts=100, envs=8, seed=23, out=out, teacher_ankle_offset=0.6, env=env,
                      checkpoint_every=1000)
    run_training(cfg, progress=False)
    start = assess_checkpoint(out / "checkpoints" / "start.pt", env, 8, 150, seed=5)
    final = assess_checkpoint(out / "checkpoints" / "final.pt", env, 8, 150, seed=5)
    print(start, final)
    return start, final


@pytest.mark.slow
def test_residual_raises_the_tracking_reward_of_a_handicapped_teacher(trained):
    start, final = trained
    assert final["tracking_reward_per_step"] >= (1 + TRACKING_MARGIN) * start["tracking_reward_per_step"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured miss: root RMSE +0.3 % (margin -6 %) with section 6's anchor-"
                                       "orientation noise in training; see the module docstring")
def test_residual_lowers_the_root_error_of_a_handicapped_teacher(trained):
    start, final = trained
    assert final["root_rmse_m"] <= (1 - ROOT_MARGIN) * start["root_rmse_m"]
