"""Observation groups, the residual actor, the critic and PPO's safeguards (sections 5.2, 6, 9)."""

import math

import numpy as np
import pytest
import torch

from softtrack.env import observations as O
from softtrack.policy.critic import Critic, RunningNorm, critic_mlp
from softtrack.policy.residual import ResidualActor, branch, check_start_preserved, parameter_count
from softtrack.rl.config import REPORT_CRITIC_HIDDEN, PPOConfig
from softtrack.rl.errors import TrainingGuardError
from softtrack.rl.ppo import PPO, bootstrap_truncation, compute_gae, gaussian_log_prob, mean_kl
from softtrack.robot import G1Spec
from softtrack.teacher import TeacherIntegrityError, torch_teacher_from_onnx


# ---- observation layout ------------------------------------------------------------------
def test_actor_and_critic_sizes_follow_the_documented_layouts():
    per_sample = sum(d for _, d in O.HISTORY_TERMS)
    assert O.HISTORY_SIZE == O.HISTORY_LENGTH * per_sample == 930
    assert O.ACTOR_SIZE == 930 + 29 + 8 == 967
    assert O.CRITIC_SIZE == sum(s for _, s in O.CRITIC_LAYOUT)
    sl = O.CRITIC_SLICES
    assert sl["history"] == slice(0, 930) and sl[O.CRITIC_LAYOUT[-1][0]].stop == O.CRITIC_SIZE


def test_history_fills_on_reset_shifts_and_is_term_major():
    h = O.History(2)
    mk = lambda v: {name: np.full((2, d), float(v)) for name, d in O.HISTORY_TERMS}  # noqa: E731
    h.push(mk(1))
    flat = h.flat()
    assert flat.shape == (2, 930) and np.all(flat == 1.0)  # a fresh history is filled with the first sample
    h.push(mk(2))
    g = h.flat()[0, :30].reshape(10, 3)  # gravity: ten samples of 3, oldest first
    assert np.all(g[:-1] == 1.0) and np.all(g[-1] == 2.0)
    h.reset([1])
    h.push(mk(3))
    assert np.all(h.flat()[1] == 3.0) and h.flat()[0, 21] == 1.0 and h.flat()[0, 24] == 2.0 and h.flat()[0, 27] == 3.0
    big = mk(50)
    h.push(big)
    assert h.flat().max() == O.PROPRIO_CLIP  # proprioception clipped to +-10


def test_feedback_features_clip_and_scale_in_the_heading_frame():
    yaw = math.pi / 2
    q = np.array([[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]])
    root, ref = np.zeros((1, 3)), np.array([[0.0, 2.0, -1.0]])  # 2 m ahead (world +y = heading +x), 1 m low
    f = O.feedback_features(root, q, np.array([[0.0, 6.0, -1.5]]), ref, np.array([[1.5, 0.0, 0.0]]))[0]
    np.testing.assert_allclose(f[0:2], [1.0, 0.0], atol=1e-12)  # clipped to 1 m
    np.testing.assert_allclose(f[2:4], [0.0, -0.5], atol=1e-12)  # reference velocity /3 in the heading frame
    np.testing.assert_allclose(f[4:6], [1.0, 0.0], atol=1e-12)  # measured 6 m/s clipped to 3, /3
    assert f[6] == pytest.approx(-1.0) and f[7] == pytest.approx(-0.5)


def test_corruption_stays_in_its_bounds_and_spares_previous_actions():
    rng = np.random.default_rng(0)
    s = {name: np.zeros((500, d)) for name, d in O.HISTORY_TERMS}
    c = O.corrupt(s, O.ObservationNoise(), rng)
    # the report's section 6 half-widths, the tokenizer's anchor orientation included
    for name, half in (("gravity", 0.05), ("base_ang_vel", 0.2), ("joint_pos", 0.01), ("joint_vel", 0.5),
                       ("anchor_ori", 0.05)):
        assert 0.9 * half < np.abs(c[name]).max() <= half
    assert np.all(c["prev_action"] == 0.0)
    clean = O.corrupt(s, None, rng)
    assert all(clean[k] is s[k] for k in s) and not clean["anchor_ori"].any()


# ---- residual actor ----------------------------------------------------------------------
def test_branch_and_critic_parameter_counts_match_the_report():
    assert parameter_count(branch()) == 144_157  # report section 5.2, per 967-input branch
    assert sum(p.numel() for p in critic_mlp(1645, REPORT_CRITIC_HIDDEN).parameters()) == 11_503_105  # report, 1,645 inputs


def test_leg_mask_and_bounds_found_by_name():
    from softtrack.robot import JOINT_NAMES

    mask = G1Spec().leg_mask
    legs = [j for j, m in zip(JOINT_NAMES, mask) if m]
    # twelve leg actions, by name (the report's interleaved indices 0, 1, 3, ... are for its native order;
    # the teacher's order here differs, which is why nothing selects joints by index)
    assert len(legs) == 12 and all(any(k in j for k in ("hip", "knee", "ankle")) for j in legs)
    assert not any(any(k in j for k in ("hip", "knee", "ankle")) for j, m in zip(JOINT_NAMES, mask) if not m)
    actor = ResidualActor(torch.nn.Identity())
    b = actor.bound().numpy()
    assert np.all(b[mask] == 1.0) and np.all(b[~mask] == 0.25)
    with torch.no_grad():
        for p in actor.parameters():
            p.fill_(10.0)  # saturate every tanh
    c = actor.correction(torch.ones(3, O.ACTOR_SIZE)).detach().numpy()
    np.testing.assert_allclose(np.abs(c[0]), b, rtol=1e-6)


@pytest.fixture(scope="module")
def torch_teacher(teacher):
    return torch_teacher_from_onnx(teacher.path)


def test_residual_at_start_is_the_teacher_bit_for_bit(torch_teacher):
    actor = ResidualActor(torch_teacher)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(6, 154)).astype(np.float32)
    feats = rng.normal(size=(6, O.ACTOR_SIZE)).astype(np.float32)
    with torch.no_grad():
        t = torch_teacher(torch.from_numpy(obs)).numpy()
    check_start_preserved(actor, obs, feats, t)  # exact equality
    with torch.no_grad():
        actor.extra[-1].bias[0] += 1e-3
    with pytest.raises(TeacherIntegrityError):
        check_start_preserved(actor, obs, feats, t)


def test_teacher_tensors_are_frozen_and_checked(torch_teacher):
    actor = ResidualActor(torch_teacher)
    assert not any(p.requires_grad for p in actor.teacher.parameters())
    actor.verify_teacher("test")
    saved = actor.teacher_digest
    actor.teacher_digest = "0" * 64
    with pytest.raises(TeacherIntegrityError):
        actor.verify_teacher("test")
    actor.teacher_digest = saved


# ---- PPO pieces --------------------------------------------------------------------------
def test_truncated_step_bootstraps_and_reference_end_does_not():
    gamma, lam = 0.99, 0.95
    rewards = torch.tensor([[1.0, 1.0]])
    values = torch.tensor([[0.5, 0.5]])
    next_values = torch.tensor([[0.0, 0.0]])  # after a reset the next value belongs to a new episode
    done = torch.tensor([[1.0, 1.0]])
    truncated = torch.tensor([[1.0, 0.0]])  # env 0: time limit; env 1: reference end
    successor = torch.tensor([[2.0, 2.0]])  # V(pre-reset successor)
    r = bootstrap_truncation(rewards, truncated, successor, gamma)
    adv, ret = compute_gae(r, values, next_values, done, gamma, lam)
    assert float(ret[0, 0]) == pytest.approx(1.0 + gamma * 2.0)
    assert float(ret[0, 1]) == pytest.approx(1.0)
    # an ongoing step bootstraps from the next value through GAE
    adv, ret = compute_gae(torch.tensor([[1.0], [0.0]]), torch.tensor([[0.0], [1.0]]), torch.tensor([[1.0], [3.0]]),
                           torch.zeros(2, 1), gamma, lam)
    d1 = 0.0 + gamma * 3.0 - 1.0
    d0 = 1.0 + gamma * 1.0 - 0.0
    assert float(adv[1, 0]) == pytest.approx(d1) and float(adv[0, 0]) == pytest.approx(d0 + gamma * lam * d1)


def test_running_norm_matches_the_pooled_statistics():
    rng = np.random.default_rng(2)
    a, b = rng.normal(3.0, 2.0, size=(50, 4)), rng.normal(-1.0, 0.5, size=(70, 4))
    n = RunningNorm(4)
    n.update(torch.tensor(a))
    n.update(torch.tensor(b))
    both = np.concatenate([a, b])
    np.testing.assert_allclose(n.mean.numpy(), both.mean(0), rtol=1e-10)
    np.testing.assert_allclose(n.var.numpy(), both.var(0), rtol=1e-10)


def _ppo_batch(actor, n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    teacher_obs = torch.randn(n, 154, generator=g) * 0.1
    feats = torch.randn(n, O.ACTOR_SIZE, generator=g)
    with torch.no_grad():
        mean = actor(teacher_obs, feats)
    actions = mean + 0.1 * torch.randn(mean.shape, generator=g)
    return {"teacher_obs": teacher_obs, "actor_obs": feats, "critic_obs": torch.randn(n, 20, generator=g),
            "actions": actions, "mean": mean, "log_prob": gaussian_log_prob(actions, mean, 0.1),
            "values": torch.zeros(n), "advantages": torch.randn(n, generator=g), "returns": torch.randn(n, generator=g)}


def _small_actor(seed=0):
    teacher = torch.nn.Sequential(torch.nn.Linear(154, 29))
    return ResidualActor(teacher, seed=seed)


def test_replay_check_passes_on_the_collected_batch_and_fails_on_a_perturbed_one():
    actor = _small_actor()
    ppo = PPO(actor, Critic(20, (64, 64)))
    batch = _ppo_batch(actor)
    stats = ppo.update(batch, torch.Generator().manual_seed(0))
    assert stats["replay_mean_mismatch"] == 0.0 and stats["max_kl"] <= 0.10
    bad = _ppo_batch(actor, seed=1)
    bad["mean"] = bad["mean"].clone()
    bad["mean"][3, 5] += 1e-3  # over the 5e-4 mean-action tolerance
    with pytest.raises(TrainingGuardError, match="replay"):
        PPO(actor, Critic(20, (64, 64))).replay_check(bad)
    bad = _ppo_batch(actor, seed=2)
    bad["log_prob"] = bad["log_prob"] + 0.05
    with pytest.raises(TrainingGuardError, match="log-prob"):
        PPO(actor, Critic(20, (64, 64))).replay_check(bad)


def test_kl_guard_aborts_an_excessive_update():
    actor = _small_actor()
    ppo = PPO(actor, Critic(20, (64, 64)), PPOConfig(actor_lr=0.5, actor_grad_norm=1e6))
    batch = _ppo_batch(actor)
    with pytest.raises(TrainingGuardError, match="KL"):
        ppo.update(batch, torch.Generator().manual_seed(0))
    kl = mean_kl(torch.zeros(1, 29), torch.full((1, 29), 0.1), 0.1)
    assert float(kl) == pytest.approx(29 * 0.5)


def test_non_finite_values_abort_naming_them():
    actor = _small_actor()
    batch = _ppo_batch(actor)
    batch["returns"] = batch["returns"].clone()
    batch["returns"][0] = float("nan")
    with pytest.raises(TrainingGuardError, match="non-finite"):
        PPO(actor, Critic(20, (64, 64))).update(batch, torch.Generator().manual_seed(0))


def test_actor_and_critic_gradients_are_clipped_separately():
    actor = _small_actor()
    ppo = PPO(actor, Critic(20, (64, 64)), PPOConfig(epochs=1))
    stats = ppo.update(_ppo_batch(actor), torch.Generator().manual_seed(0))
    groups = {g["name"]: g for g in ppo.optimizer.param_groups}
    assert groups["actor"]["lr"] == 1e-4 and groups["critic"]["lr"] == 1e-4
    assert groups["actor"]["weight_decay"] == 0.0 and groups["actor"]["betas"] == (0.9, 0.999)
    assert stats["actor_grad_norm"] > 0.1 and stats["critic_grad_norm"] > 0  # norms before clipping
    norm = lambda ps: float(torch.norm(torch.stack([p.grad.norm() for p in ps if p.grad is not None])))  # noqa: E731
    assert norm(actor.residual_parameters()) <= 0.1 + 1e-6  # gradients left after the step: clipped
    assert norm(ppo.critic.net.parameters()) <= 1.0 + 1e-6
    teacher_ids = {id(p) for p in actor.teacher.parameters()}
    assert not teacher_ids & {id(p) for g in ppo.optimizer.param_groups for p in g["params"]}
