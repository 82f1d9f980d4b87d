"""rsl_rl (rsl-rl-lib 5.5.1) on the training environment: a ``rsl_rl.env.VecEnv`` adapter and a runner.

``RslRlVecEnv`` wraps ``TrackingVectorEnv`` (softtrack.gym.vector: the TrackingEnv that `softtrack
train` steps, built from the same EnvConfig). Observations are a TensorDict of groups, ``policy``
(the residual's 967 inputs) and ``critic`` (the privileged group); the runner's ``obs_groups`` map
rsl_rl's ``actor`` set to ``policy`` and ``critic`` to ``critic``. The action is the residual's
correction (the teacher's mean is added inside the environment), clipped to the residual's bound
(1.0 on the legs, 0.25 elsewhere). ``dones`` = failure, reference end or time limit;
``extras["time_outs"]`` = the time limit only (rsl_rl bootstraps those); ``extras["log"]`` carries
each weighted reward term (``Reward/<term>``, mean over environments per step), the episode ends
(``Episode_Termination/<kind>``) and the failure criteria, which rsl_rl writes to its TensorBoard
log and prints each iteration.

``train_rsl_rl`` runs rsl_rl's ``OnPolicyRunner`` (its PPO, its MLP actor and critic) for
``iterations`` iterations and writes its logs and model files into ``out``; its actor's output
layer starts at zero, so the first policy is the teacher itself, as softtrack's residual starts.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from softtrack.env.tracking_env import EnvConfig
from softtrack.gym.vector import TrackingVectorEnv, correction_bound
from softtrack.teacher import DEFAULT_TEACHER

CONTROL_DT = 0.02


class RslRlVecEnv(VecEnv):
    """The tracking environment behind rsl_rl's VecEnv interface (see the module docstring)."""

    def __init__(self, cfg: EnvConfig, num_envs: int, seed: int = 0, teacher: str = DEFAULT_TEACHER,
                 device: str = "cpu"):
        self.vec = TrackingVectorEnv(num_envs, family="train", backend=cfg.soil.backend, env_config=cfg,
                                     teacher=teacher, seed=seed)
        self._obs, _ = self.vec.reset(seed=seed)
        self.num_envs, self.num_actions = num_envs, 29
        self.device = device
        self.max_episode_length = int(round(cfg.terminations.episode_time_limit_s / CONTROL_DT))
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.cfg = json.loads(json.dumps(_asdict(cfg), default=str))
        self._bound = torch.from_numpy(correction_bound())

    def _tensordict(self, obs: dict) -> TensorDict:
        return TensorDict({"policy": torch.from_numpy(obs["policy"]), "critic": torch.from_numpy(obs["critic"])},
                          batch_size=[self.num_envs], device=self.device)

    def get_observations(self) -> TensorDict:
        return self._tensordict(self._obs)

    def step(self, actions: torch.Tensor):
        a = torch.clamp(actions.detach().cpu(), -self._bound, self._bound).numpy()
        obs, rew, term, trunc, info = self.vec.step(a)
        self._obs = obs
        self.episode_length_buf = torch.from_numpy(info["episode_step"].astype(np.int64))
        log = {f"Reward/{k}": float(np.mean(v)) for k, v in info["reward_terms"].items()}
        log["Reward/total"] = float(np.mean(rew))
        for kind in ("failed", "reference_end", "time_limit"):
            log[f"Episode_Termination/{kind}"] = float(np.mean(info[kind]))
        for k, v in info["termination_criteria"].items():
            log[f"Episode_Termination/criterion_{k}"] = float(np.mean(v))
        extras = {"time_outs": torch.from_numpy(trunc.astype(np.float32)), "log": log}
        dones = torch.from_numpy((term | trunc).astype(np.int64))
        return self._tensordict(obs), torch.from_numpy(rew.astype(np.float32)), dones, extras


def _asdict(cfg) -> dict:
    from dataclasses import asdict

    return asdict(cfg)


def runner_config(ppo) -> dict:
    """rsl_rl's OnPolicyRunner configuration (its PPO, MLP actor and critic) from softtrack's PPO settings ``ppo``
    (an rl.config.PPOConfig: the report's section-9 values, one place for each): steps per rollout, epochs,
    minibatches, learning rate (fixed), discount, GAE lambda, clip, entropy and value coefficients, gradient
    norm and the fixed action std; the actor and critic MLPs have the residual branch's widths
    (policy.residual.HIDDEN). rsl_rl's own choices: ELU, no observation normalization."""
    from softtrack.policy.residual import HIDDEN

    mlp = {"class_name": "MLPModel", "hidden_dims": list(HIDDEN), "activation": "elu", "obs_normalization": False}
    return {
        "num_steps_per_env": ppo.steps_per_rollout, "save_interval": 50, "check_for_nan": True,
        "logger": "tensorboard", "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": {**mlp, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": ppo.action_std}},
        "critic": dict(mlp),
        "algorithm": {"class_name": "PPO", "num_learning_epochs": ppo.epochs, "num_mini_batches": ppo.minibatches,
                      "learning_rate": ppo.actor_lr, "schedule": "fixed", "desired_kl": ppo.max_kl,
                      "gamma": ppo.gamma, "lam": ppo.lam, "clip_param": ppo.clip, "entropy_coef": ppo.entropy_coef,
                      "value_loss_coef": ppo.value_coef, "max_grad_norm": ppo.critic_grad_norm},
    }


def make_runner(env: RslRlVecEnv, out: Path | None, train_cfg: dict):
    """rsl_rl's OnPolicyRunner on ``env``, its actor's output layer at zero (the teacher is the start)."""
    from rsl_rl.runners import OnPolicyRunner

    runner = OnPolicyRunner(env, train_cfg, None if out is None else str(out), device="cpu")
    last = [m for m in runner.alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    return runner


def train_rsl_rl(cfg: EnvConfig, envs: int, iterations: int, out: Path, ppo, seed: int = 0,
                 teacher: str = DEFAULT_TEACHER) -> dict:
    """Train with rsl_rl's OnPolicyRunner for ``iterations`` with softtrack's PPO settings ``ppo``; logs and
    model_*.pt in ``out``."""
    from softtrack.provenance import git_revision, write_json

    torch.manual_seed(seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = RslRlVecEnv(cfg, envs, seed, teacher)
    train_cfg = runner_config(ppo)
    write_json(out / "config.json", {"learner": "rsl_rl", "rsl_rl_lib": _version(), "envs": envs, "seed": seed,
                                     "iterations": iterations, "teacher": teacher, "env": env.cfg,
                                     "runner": train_cfg, "git": git_revision()})
    runner = make_runner(env, out, train_cfg)
    runner.learn(iterations)
    last = last_model(out)
    return {"out": str(out), "iterations": iterations, "transitions": iterations * ppo.steps_per_rollout * envs,
            "model": None if last is None else str(last)}


def last_model(out: Path) -> Path | None:
    """rsl_rl's newest model_<iteration>.pt in ``out``, by iteration number (model_100 after model_50, which a
    sort by name puts last)."""
    models = [(int(p.stem.split("_")[1]), p) for p in Path(out).glob("model_*.pt") if p.stem.split("_")[1].isdigit()]
    return max(models)[1] if models else None


def _version() -> str:
    from importlib.metadata import version

    return version("rsl-rl-lib")
