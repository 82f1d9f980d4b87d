"""softtrack.gym: the training environment as a Gymnasium vector env, on the real simulation and teacher.

One 4-environment vector env (sand, surrogate soil) is shared by the tests of this module: the
step-for-step comparison with `softtrack train`'s own environment runs first (from reset(seed=5)),
then 100 random corrections.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import softtrack.gym  # noqa: F401  (registers the ids)
from softtrack.env.observations import ACTOR_SIZE, CRITIC_SIZE

ID = "softtrack/G1Track-sand-surrogate-v0"
pytestmark = pytest.mark.xdist_group("gym_vec")  # one worker builds the module's shared fixture


@pytest.fixture(scope="module")
def vec():
    env = gymnasium.make_vec(ID, num_envs=4)
    yield env
    env.close()


def test_registered_ids_and_spaces(vec):
    ids = [i for i in gymnasium.registry if i.startswith("softtrack/")]
    assert {"softtrack/G1Track-sand-surrogate-v0", "softtrack/G1Track-mud-mpm-v0",
            "softtrack/G1Track-ground-rigid-v0", "softtrack/G1Track-train-surrogate-v0"} <= set(ids)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    assert vec.observation_space["policy"].shape == (4, ACTOR_SIZE)
    assert vec.observation_space["critic"].shape == (4, CRITIC_SIZE)
    hi = vec.single_action_space.high
    assert hi.shape == (29,) and np.isclose(hi.max(), 1.0) and np.isclose(hi.min(), 0.25)  # the residual's bound
    np.testing.assert_array_equal(vec.single_action_space.low, -hi)
    from softtrack.gym.vector import id_config

    assert id_config("".join(["tr", "ain"]), "surrogate").families == vec.unwrapped.cfg.__class__().families
    assert vec.unwrapped.cfg.families == ("sand",) and vec.unwrapped.cfg.soil.backend == "surrogate"


def test_same_transitions_as_the_train_env(vec):
    """`softtrack train`'s Trainer builds its TrackingEnv; the gym env with the same EnvConfig and seed, fed
    the same corrections, gives the same observations, rewards, terms and episode ends, step for step."""
    import torch

    from softtrack.rl.config import TrainConfig
    from softtrack.rl.train import Trainer

    seed = 5
    threads = torch.get_num_threads()  # the Trainer sets its profile's count for the process: restored below
    trainer = Trainer(TrainConfig(envs=4, seed=seed, env=vec.unwrapped.cfg, profile="cpu"), None, progress=False)
    ref = trainer.env
    obs, _ = vec.reset(seed=seed)
    np.testing.assert_array_equal(obs["policy"], ref.obs["actor"])
    np.testing.assert_array_equal(obs["critic"], ref.obs["critic"])
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(20):
        corr = rng.uniform(-1, 1, (4, 29)).astype(np.float32) * vec.single_action_space.high
        full = ref.obs["teacher_mean"].astype(np.float64) + corr
        r = ref.step(full)
        obs, rew, term, trunc, info = vec.step(corr)
        np.testing.assert_array_equal(rew, r.reward, err_msg=f"step {t}")
        np.testing.assert_array_equal(obs["policy"], ref.obs["actor"], err_msg=f"step {t}")
        np.testing.assert_array_equal(obs["critic"], ref.obs["critic"], err_msg=f"step {t}")
        np.testing.assert_array_equal(term, r.failed | r.reference_end)
        np.testing.assert_array_equal(trunc, r.truncated)
        for k, v in r.terms.items():
            np.testing.assert_array_equal(info["reward_terms"][k], v)
        ends += int(term.sum() + trunc.sum())
    # the comparison is not vacuous: another seed gives another start (compared with seed 5's own start, not
    # with a stepped observation, which differs whatever reset does); the same seed again gives that start
    obs5 = {k: v.copy() for k, v in vec.reset(seed=seed)[0].items()}
    obs6, _ = vec.reset(seed=6)
    assert not np.array_equal(obs6["policy"], obs5["policy"])
    np.testing.assert_array_equal(vec.reset(seed=seed)[0]["policy"], obs5["policy"])
    torch.set_num_threads(threads)


def test_episode_ends_through_the_door_are_the_train_envs_own():
    """Driven through real episode ends (a 1 s time limit; robot 0 held at a corner of the residual's bound,
    which makes it fall, robot 1 with no correction until the time limit), the door's rewards, terminated,
    truncated, autoreset observations and ``final_obs`` equal those of a TrackingEnv built as `softtrack train`
    builds it and stepped with the same commands. Mutations tried: terminated without the failures (only the
    reference end), truncated from the failures, ``final_obs`` the post-reset critic observation, ``_final_obs``
    set on every environment, the autoreset observation one step old."""
    from dataclasses import replace

    from softtrack.env.terminations import TerminationConfig
    from softtrack.env.tracking_env import EnvConfig
    from softtrack.gym.vector import TrackingVectorEnv, make_tracking_env

    cfg = replace(EnvConfig(), terminations=TerminationConfig(episode_time_limit_s=1.0))
    env = TrackingVectorEnv(2, family="sand", backend="surrogate", env_config=cfg, seed=3)
    obs, _ = env.reset(seed=3)
    ref, _, _ = make_tracking_env(env.cfg, 2, 3)
    np.testing.assert_array_equal(obs["critic"], ref.obs["critic"])
    bound = env.single_action_space.high
    push = np.zeros((2, 29), np.float32)
    push[0] = bound * np.sign(np.random.default_rng(1).standard_normal(29))
    seen = {"failed": 0, "trunc": 0}
    for t in range(110):
        full = ref.obs["teacher_mean"].astype(np.float64) + push
        r = ref.step(full)
        obs, rew, term, trunc, info = env.step(push)
        msg = f"step {t}"
        np.testing.assert_array_equal(rew, r.reward, err_msg=msg)
        np.testing.assert_array_equal(term, r.failed | r.reference_end, err_msg=msg)
        np.testing.assert_array_equal(trunc, r.truncated, err_msg=msg)
        np.testing.assert_array_equal(info["failed"], r.failed, err_msg=msg)
        for k in ("policy", "critic", "teacher", "teacher_mean"):  # after an end: the next episode's first
            np.testing.assert_array_equal(obs[k], ref.obs[{"policy": "actor"}.get(k, k)], err_msg=msg)
        if trunc.any():
            assert info["_final_obs"].tolist() == trunc.tolist(), msg
            i = np.flatnonzero(trunc)
            np.testing.assert_array_equal(info["final_obs"]["critic"][i], r.terminal_critic[i], err_msg=msg)
            assert not np.array_equal(info["final_obs"]["critic"][i], obs["critic"][i])  # not the reset state
            assert (info["episode_step"][i] == 0).all(), msg  # reset in the same step
        for k, v in info["termination_criteria"].items():  # each criterion: a bool, true only where it ended one
            assert v.dtype == bool and not (v & ~r.failed).any() and np.array_equal(v, r.criteria[k] & r.failed), k
        seen["failed"] += int(r.failed.sum())
        seen["trunc"] += int(trunc.sum())
        assert not (term & trunc).any()
    assert seen["failed"] > 0 and seen["trunc"] > 0, seen  # both kinds of episode end happened


def test_make_vec_steps_100_random_corrections(vec):
    obs, info = vec.reset(seed=1)
    assert vec.observation_space.contains(obs)
    ends, terms = 0, set()
    for _ in range(100):
        obs, rew, term, trunc, info = vec.step(vec.action_space.sample())
        assert rew.shape == (4,) and np.isfinite(rew).all()
        assert not (term & trunc).any()  # a truncation is never a failure
        ends += int(term.sum() + trunc.sum())
        terms |= set(info["reward_terms"])
        assert {"anchor_pos", "anchor_ori_full"} <= set(info["termination_criteria"])
        assert (info["failed"] <= term).all()
    assert {"action_rate_l2", "joint_limit"} <= terms and len(terms) >= 8
    assert vec.observation_space.contains(obs)


def test_single_view_passes_check_env():
    env = gymnasium.make(ID).unwrapped  # the plain gymnasium.Env (no passive checker wrapper)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=2)
    obs, rew, term, trunc, info = env.step(env.action_space.sample())
    assert obs["policy"].shape == (ACTOR_SIZE,) and np.ndim(info["failed"]) == 0 and isinstance(rew, float)
    env.close()


def test_full_action_mode_applies_the_command_as_given():
    from softtrack.gym.vector import TrackingVectorEnv

    mode = "".join(["fu", "ll"])  # a mode read from a file is not an interned literal
    env = TrackingVectorEnv(2, "ground", "rigid", action_mode=mode, seed=0)
    env.reset(seed=[0, 1])  # a list of seeds: its first
    assert env._seed == 0
    assert np.isclose(env.single_action_space.high, 20.0).all() and np.isclose(env.single_action_space.low, -20.0).all()
    assert env.single_action_space.shape == (29,) and env.action_space.shape == (2, 29)
    mean = env.env.obs["teacher_mean"].copy()
    np.testing.assert_array_equal(env.full_action(mean), mean)  # the teacher's own action, nothing added
    env.step(mean)
