"""Why training did not learn: checks on the real pipeline (MuJoCo host, surrogate soil, ONNX
teacher's torch mirror, PyTorch PPO) that each link of the learning signal is what PPO assumes.

- the action the environment applies is the action whose log-probability is stored;
- one update on a frozen batch raises PPO's own surrogate objective on that batch;
- advantages have the sign of the reward surprise, and the critic's explained variance is logged.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir
from softtrack.rl.config import PPOConfig, TrainConfig
from softtrack.rl.ppo import compute_gae, gaussian_log_prob
from softtrack.rl.train import Trainer, value_diagnostics
from softtrack.soil.config import SoilConfig


@pytest.fixture(scope="module")
def trainer(tmp_path_factory):
    out = tmp_path_factory.mktemp("diag")
    env = EnvConfig(families=("sand", "mud"), soil=SoilConfig(backend="surrogate"))
    cfg = TrainConfig(envs=2, rollouts=1, out=out, env=env, profile="cpu", seed=5)
    return Trainer(cfg, RunDir(out, "diag", cfg), progress=False)


def test_the_applied_action_is_the_action_whose_log_probability_is_stored(trainer):
    host = trainer.env.host
    seen, targets = [], []
    real_step = host.step

    def recording_step(action):
        seen.append(np.array(action, copy=True))
        out = real_step(action)
        targets.append(host.targets.copy())
        return out

    host.step = recording_step
    try:
        buf, _ = trainer.collect()
    finally:
        host.step = real_step
    T = trainer.cfg.ppo.steps_per_rollout
    assert len(seen) == T
    std = trainer.cfg.ppo.action_std
    for t in range(T):
        stored = buf["actions"][t]
        # the host got exactly the stored sample (float32 -> float64 is exact) ...
        assert np.array_equal(seen[t], stored.numpy().astype(np.float64))
        # ... and held the joint targets that sample maps to
        assert np.allclose(targets[t], trainer.env.robot.action_to_target(seen[t]), atol=1e-12)
        # the stored log-probability is the sample's under the stored mean, and that mean is the
        # policy's mean for the stored observations (teacher + residual)
        assert torch.allclose(buf["log_prob"][t], gaussian_log_prob(stored, buf["mean"][t], std), atol=1e-5)
        with torch.no_grad():
            mean = trainer.actor(buf["teacher_obs"][t], buf["actor_obs"][t])
        assert torch.allclose(mean, buf["mean"][t], atol=1e-6)
    # exploration is there and of the stated size
    noise = (buf["actions"] - buf["mean"]).reshape(-1)
    assert abs(float(noise.std()) - std) < 0.1 * std


def _surrogate(trainer, flat, adv):
    cfg = trainer.cfg.ppo
    with torch.no_grad():
        mean = trainer.actor(flat["teacher_obs"], flat["actor_obs"])
        ratio = torch.exp(gaussian_log_prob(flat["actions"], mean, cfg.action_std) - flat["log_prob"])
        return float(torch.min(ratio * adv, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv).mean())


def test_one_update_on_a_frozen_batch_raises_the_surrogate_objective(trainer):
    buf, _ = trainer.collect()
    flat = trainer.advantages(buf)
    adv = flat["advantages"]
    adv = (adv - adv.mean()) / (adv.std() + trainer.cfg.ppo.adv_eps)
    before = _surrogate(trainer, flat, adv)
    assert before == pytest.approx(0.0, abs=1e-4)  # ratio 1 on the collected batch, normalised advantages
    saved = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    ppo_cfg = trainer.ppo.cfg
    try:
        trainer.ppo.cfg = replace(ppo_cfg, epochs=1)
        trainer.ppo.update(flat, torch.Generator().manual_seed(0))
        after = _surrogate(trainer, flat, adv)
    finally:
        trainer.ppo.cfg = ppo_cfg
        trainer.actor.load_state_dict(saved)
    assert after > before + 1e-3, (before, after)


def test_advantages_carry_the_sign_of_the_reward_surprise():
    # a perfect critic (values = the discounted returns) gives zero advantages; a reward above what
    # the critic expected gives a positive advantage at that step and a decaying one before it
    gamma, lam, T = 0.99, 0.95, 6
    rewards = torch.full((T, 1), 0.1)
    done = torch.zeros(T, 1)
    done[-1] = 1
    ret = torch.zeros(T, 1)
    acc = torch.zeros(1)
    for t in reversed(range(T)):
        acc = rewards[t] + gamma * acc * (1 - done[t])
        ret[t] = acc
    next_v = torch.cat([ret[1:], torch.zeros(1, 1)])
    adv, _ = compute_gae(rewards, ret, next_v, done, gamma, lam)
    assert torch.allclose(adv, torch.zeros_like(adv), atol=1e-6)
    bumped = rewards.clone()
    bumped[3] += 1.0
    adv, _ = compute_gae(bumped, ret, next_v, done, gamma, lam)
    assert adv[3] == pytest.approx(1.0, abs=1e-6)
    assert float(adv[2]) == pytest.approx(gamma * lam, abs=1e-6) and float(adv[0]) > 0
    assert torch.all(adv[4:].abs() < 1e-6)


def test_explained_variance_by_hand():
    r = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert value_diagnostics(r, r, r)["explained_variance"] == pytest.approx(1.0)
    assert value_diagnostics(torch.full((4,), 2.5), r, r)["explained_variance"] == pytest.approx(0.0)
    # V = R - (0.5, -0.5, 0.5, -0.5): 1 - Var(R - V)/Var(R) = 1 - 0.3333/1.6667 = 0.8
    v = r - torch.tensor([0.5, -0.5, 0.5, -0.5])
    assert value_diagnostics(v, r, r)["explained_variance"] == pytest.approx(0.8, abs=1e-6)


def test_the_training_log_holds_the_value_and_correction_curves(tmp_path):
    from softtrack.rl.train import run_training

    cfg = TrainConfig(rollouts=2, envs=2, out=tmp_path / "t", profile="cpu",
                      env=EnvConfig(families=("sand",), soil=SoilConfig(backend="surrogate")))
    run_training(cfg, progress=False)
    import json

    lines = [json.loads(x) for x in (Path(cfg.out) / "train.jsonl").read_text().splitlines()]
    for ln in lines:
        for k in ("explained_variance", "value_loss", "advantage_std_raw", "return_mean", "rms_normalized_correction",
                  "max_normalized_correction", "failure_criteria", "raw_reward_terms_per_step"):
            assert k in ln, k
        assert np.isfinite(ln["explained_variance"]) and ln["advantage_std_raw"] > 0
    used = json.loads((Path(cfg.out) / "config.json").read_text())
    assert used["profile"] == "cpu" and used["ppo"]["critic_hidden"] == [512, 256, 128] and used["torch_threads"] == 2
    assert PPOConfig().critic_hidden is None  # the report profile's widths come from PROFILES, one place


def test_gradient_agreement_is_one_for_identical_halves_and_small_for_pure_noise():
    from softtrack.env import observations as O
    from softtrack.policy.critic import Critic
    from softtrack.policy.residual import ResidualActor
    from softtrack.rl.ppo import PPO

    torch.manual_seed(0)
    actor = ResidualActor(torch.nn.Sequential(torch.nn.Linear(154, 29)), zero_base=False, seed=1)
    ppo = PPO(actor, Critic(20, (8,)))
    n = 512
    g = torch.Generator().manual_seed(3)
    half_obs = torch.randn(n, 154, generator=g) * 0.1
    half_feats = torch.randn(n, O.ACTOR_SIZE, generator=g)
    with torch.no_grad():
        half_mean = actor(half_obs, half_feats)
    half_act = half_mean + 0.1 * torch.randn(half_mean.shape, generator=g)
    half_adv = torch.randn(n, generator=g)
    twice = {"teacher_obs": torch.cat([half_obs, half_obs]), "actor_obs": torch.cat([half_feats, half_feats]),
             "actions": torch.cat([half_act, half_act]), "env": torch.cat([torch.zeros(n), torch.ones(n)]).long()}
    with torch.no_grad():
        tm = actor.teacher_mean(twice["teacher_obs"])
    assert ppo.gradient_agreement(twice, torch.cat([half_adv, half_adv]), tm) == pytest.approx(1.0, abs=1e-5)
    # independent samples with advantages unrelated to the actions: the two gradients do not agree
    obs = torch.randn(2 * n, 154, generator=g) * 0.1
    feats = torch.randn(2 * n, O.ACTOR_SIZE, generator=g)
    with torch.no_grad():
        mean = actor(obs, feats)
    noise = {"teacher_obs": obs, "actor_obs": feats, "actions": mean + 0.1 * torch.randn(mean.shape, generator=g),
             "env": torch.cat([torch.zeros(n), torch.ones(n)]).long()}
    with torch.no_grad():
        tm = actor.teacher_mean(obs)
    assert abs(ppo.gradient_agreement(noise, torch.randn(2 * n, generator=g), tm)) < 0.2


def test_gradient_snr_script_runs_on_a_real_checkpoint(tmp_path):
    import importlib.util
    import json

    from softtrack.rl.train import run_training

    cfg = TrainConfig(rollouts=1, envs=2, out=tmp_path / "t", profile="cpu",
                      env=EnvConfig(families=("sand", "mud"), soil=SoilConfig(backend="surrogate")))
    res = run_training(cfg, progress=False)
    spec = importlib.util.spec_from_file_location("snr", Path(__file__).parent.parent / "experiments" / "gradient_snr.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main([res["final_checkpoint"], "--envs", "4", "--rollouts", "1", "--lambdas", "0.95", "0.0",
                    "--splits", "3", "--out", str(tmp_path / "snr.json")])
    assert [r["lambda"] for r in out["rows"]] == [0.95, 0.0]
    for r in out["rows"]:
        assert -1.0 <= r["cosine_mean"] <= 1.0 and r["samples_per_half"] == 48
    assert json.loads((tmp_path / "snr.json").read_text())["envs"] == 4


def test_critic_warmup_trains_the_critic_and_leaves_the_residual(tmp_path):
    """--ppo.critic-warmup-rollouts 1: the first rollout's update moves the critic and not the
    residual; the second moves both (the residual's weights compared bit for bit); a later phase
    that starts from that run's critic moves the residual at once."""
    from softtrack.rl.train import run_training

    def weights(path):
        ck = torch.load(path, weights_only=False)
        residual = {f"{part}.{k}": v for part, sd in ck["residual"].items() for k, v in sd.items()}
        return residual, ck["critic"]

    base = dict(envs=2, profile="cpu", env=EnvConfig(families=("sand",), soil=SoilConfig(backend="surrogate")),
                ppo=PPOConfig(steps_per_rollout=8, critic_warmup_rollouts=1), checkpoint_every=1)
    run_training(TrainConfig(rollouts=2, out=tmp_path / "w", **base), progress=False)
    ck = tmp_path / "w" / "checkpoints"
    (r0, c0), (r1, c1), (r2, _) = (weights(ck / n) for n in ("start.pt", "rollout_00001.pt", "final.pt"))
    assert all(torch.equal(r0[k], r1[k]) for k in r0)
    assert any(not torch.equal(c0[k], c1[k]) for k in c0)
    assert any(not torch.equal(r1[k], r2[k]) for k in r1)
    import json

    lines = [json.loads(x) for x in (tmp_path / "w" / "train.jsonl").read_text().splitlines()]
    assert [ln["actor_updated"] for ln in lines] == [False, True]
    # a phase that inherits the critic (--init with one) has no warm-up
    run_training(TrainConfig(rollouts=1, out=tmp_path / "p2", init=ck / "final.pt", **base), progress=False)
    r3, _ = weights(tmp_path / "p2" / "checkpoints" / "final.pt")
    assert any(not torch.equal(r2[k], r3[k]) for k in r2)


def _script(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).parent.parent / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_critic_without_previous_actions_cannot_depend_on_them(trainer, tmp_path):
    """--ppo.no-critic-previous-actions: the value's gradient with respect to the history's previous-action
    inputs is exactly zero while the other inputs still count; the default critic depends on them."""
    from softtrack.env.observations import CRITIC_SIZE, history_term_slice

    sl = history_term_slice("prev_action")
    assert (sl.start, sl.stop) == (640, 930)
    out = tmp_path / "masked"
    cfg = replace(trainer.cfg, out=out, ppo=replace(trainer.cfg.ppo, critic_previous_actions=False))
    masked = Trainer(cfg, RunDir(out, "diag", cfg), progress=False)
    obs = torch.randn(16, CRITIC_SIZE, requires_grad=True)
    for tr, hidden in ((masked, True), (trainer, False)):
        g = torch.autograd.grad(tr.critic(obs).sum(), obs)[0]
        assert float(g[:, :sl.start].abs().sum()) > 0 and float(g[:, sl.stop:].abs().sum()) > 0
        assert (float(g[:, sl].abs().max()) == 0.0) is hidden
    # the weights are the same network: a checkpoint of either loads into the other
    masked.critic.load_state_dict(trainer.critic.state_dict())


def test_the_correction_and_critic_gradient_scripts_run_on_real_checkpoints(tmp_path):
    """experiments/correction_profile.py and experiments/critic_action_gradient.py on two checkpoints of a real
    two-rollout run: the start's correction is zero, the trained one's is not, and the numbers are finite."""
    import math

    from softtrack.rl.train import run_training

    cfg = TrainConfig(rollouts=2, envs=2, out=tmp_path / "t", profile="cpu", checkpoint_every=1,
                      ppo=PPOConfig(steps_per_rollout=8),
                      env=EnvConfig(families=("sand", "mud"), soil=SoilConfig(backend="surrogate")))
    run_training(cfg, progress=False)
    ck = tmp_path / "t" / "checkpoints"
    cks = [str(ck / "start.pt"), str(ck / "final.pt")]
    prof = _script("correction_profile").main([*cks, "--envs", "2", "--steps", "4", "--out", str(tmp_path / "p.json")])
    start, final = (prof["checkpoints"][c] for c in cks)
    assert start["rms_correction"] == 0.0 and start["constant_share"] is None
    assert final["rms_correction"] > 0 and 0.0 <= final["constant_share"] <= 1.0
    crit = _script("critic_action_gradient").main([*cks, "--envs", "2", "--steps", "4", "--out", str(tmp_path / "c.json")])
    assert crit["leak_weight"]["1.0"] == 0.0 and crit["leak_weight"]["0.95"] == pytest.approx(0.381, abs=1e-3)
    row = crit["checkpoints"][cks[1]]
    assert row["dV_dprev_action_summed_norm"] > 0 and math.isfinite(row["cosine_all_joints"])


def test_episode_age_restarts_at_each_reset():
    age = _script("root_error_by_age").episode_age_s(np.array([[0, 5], [0, 5], [1, 5], [1, 6], [1, 6]]), 0.02)
    assert np.allclose(age, np.array([[1, 1], [2, 2], [1, 3], [2, 1], [3, 2]]) * 0.02)


def test_error_by_age_pools_back_to_the_evaluations_numbers(tmp_path):
    """A real surrogate evaluation of the teacher in mud (2 s of one clip): the age bins cover every step, the
    script's own check that the bins pool back to the evaluation's RMSEs passes, and the root error grows
    with age (the reason for the split)."""
    out = _script("root_error_by_age").main(["--families", "mud", "--clips", "dev:dev0_5s", "--duration", "2",
                                             "--edges", "0", "0.5", "1", "4", "--out", str(tmp_path / "age.json")])
    mud = out["families"]["mud"]
    assert sum(mud["robot_seconds"]) == pytest.approx(2.0)
    assert mud["robot_seconds"][0] > 0 and mud["root_rms_m"][1] > mud["root_rms_m"][0]
    assert all(v > 0 for v in mud["planar_velocity_rms_mps"] if v is not None)


def test_mud_feasibility_scores_the_teacher_as_evaluation_does(tmp_path):
    """The direct search's score of a zero correction is the age at which `softtrack evaluate` sees the teacher's
    first mud episode fail (same seed, one environment), and a large correction changes it: the candidate's
    correction is what the environment runs."""
    from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
    from softtrack.motion.library import resolve_clips
    from softtrack.policy.teachers import load_teacher
    from softtrack.robot import G1Spec

    mf = _script("mud_feasibility")
    res = run_evaluation(EvaluateConfig(families=("mud",), clips=("dev:dev0_5s",), duration=3.0, seed=23,
                                        out=tmp_path / "ev", soil=SoilConfig(backend="surrogate")), progress=False)
    first = res["families"]["mud"]["failure_ages_s"][0]
    teacher = load_teacher(None)
    (clip,) = resolve_clips(("dev:dev0_5s",), teacher.name)
    legs = np.flatnonzero(G1Spec().leg_mask)
    params = np.zeros((2, 10, len(legs)))
    params[1] = 0.8  # every leg joint pushed far off the teacher's action
    ages = mf.first_episode_ages(teacher, clip, params[:1], "open", 25, legs, 23, SoilConfig(backend="surrogate"))
    assert first < clip.duration and ages[0] == pytest.approx(first, abs=1e-9)
    both = mf.first_episode_ages(teacher, clip, params, "open", 25, legs, 23, SoilConfig(backend="surrogate"))
    assert both[1] != pytest.approx(both[0], abs=0.05)


def test_an_actor_mode_correction_written_as_a_checkpoint_is_the_same_correction(tmp_path):
    """The direct search's `actor` correction, written into a real start checkpoint's extra branch, is what the
    residual computes from its own 967 inputs (ResidualPolicy, as `softtrack evaluate` runs it), step by step in
    surrogate mud, to float32 precision; and it is not zero."""
    from softtrack.env.observations import ObservationNoise
    from softtrack.env.reference import EnvTask
    from softtrack.eval.policies import ResidualPolicy
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import resolve_clips
    from softtrack.policy.teachers import load_teacher
    from softtrack.rl.train import run_training
    from softtrack.robot import G1Spec
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    mf = _script("mud_feasibility")
    run_training(TrainConfig(rollouts=1, envs=2, out=tmp_path / "t", profile="cpu",
                             ppo=PPOConfig(steps_per_rollout=8),
                             env=EnvConfig(families=("sand", "mud"), soil=SoilConfig(backend="surrogate"))),
                 progress=False)
    legs = np.flatnonzero(G1Spec().leg_mask)
    params = np.random.default_rng(3).normal(0, 0.3, (len(legs), 5))
    ck = mf.write_checkpoint(tmp_path / "t" / "checkpoints" / "start.pt", params, tmp_path / "a.pt", legs)
    teacher = load_teacher(None)
    residual = ResidualPolicy(ck, teacher)
    search = mf.Corrected(teacher, params[None].repeat(2, 0), "actor", 25, legs)
    diffs, sizes = [], []

    class Both:
        def start(self, n):
            residual.start(n)
            search.start(n)

        def reset(self, e):
            residual.reset(e)
            search.reset(e)

        def __call__(self, inp):
            a, b = residual(inp), search(inp)
            diffs.append(float(np.abs(a - b).max()))
            sizes.append(float(np.abs(residual.parts[-1][1]).max()))
            return a

    (clip,) = resolve_clips(("dev:dev0_5s",), teacher.name)
    soil = SoilConfig(backend="surrogate")
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    host, coupling = build_world(soil, ["mud", "mud"], placer, 1, False, drive=teacher.drive)
    TrackingRunner([EnvTask("mud", clip)] * 2, Both(), seed=23, host=host, placer=placer, coupling=coupling,
                   obs_noise=ObservationNoise(), depth=soil.depth).run(1.0)
    assert len(diffs) == 50 and max(diffs) < 1e-4 and min(sizes) > 0.01


def test_the_mirrored_right_leg_flips_roll_yaw_and_the_lateral_values():
    mf = _script("mud_feasibility")
    left = np.arange(30, dtype=float).reshape(6, 5) + 1
    full = mf.mirror_expand(left)
    assert np.array_equal(full[:6], left)
    # hip pitch (row 0) keeps its sign except on gravity y and angular velocity x; hip roll (row 1) the opposite
    assert np.array_equal(full[6], left[0] * [1, 1, -1, -1, 1])
    assert np.array_equal(full[7], left[1] * [-1, -1, 1, 1, -1])
    # mirroring twice is the identity
    assert np.array_equal(mf.mirror_expand(full[6:])[6:], left)


def test_a_rerun_of_a_zero_mean_is_the_teacher_in_every_slot(tmp_path):
    """--params-from with --generations 0 re-runs an earlier search's mean beside the teacher; a zero mean is
    the teacher, so both see the same first episodes, slot by slot."""
    import json

    mf = _script("mud_feasibility")
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({"mean": np.zeros((12, 5)).tolist()}))
    out = mf.main(["--clips", "dev:dev2_6s", "--cap", "1.2", "--mode", "actor", "--params-from", str(earlier),
                   "--generations", "0", "--rerun-seeds", "23", "--batch", "3", "--out", str(tmp_path / "r.json")])
    res = out["rerun"]["results"]
    teacher, mean = res["mud/dev2_6s/teacher"], res["mud/dev2_6s/mean"]
    assert teacher["runs"] == 3 and teacher["ages_s"] == mean["ages_s"]
    assert min(teacher["ages_s"]) < 1.2  # the teacher falls in mud on this clip within the horizon
