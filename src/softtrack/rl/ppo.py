"""Guarded PPO, report section 9 (settings in ``PPOConfig``; every number there is the report's).

Written here rather than taken from rsl_rl because the report's safeguards change its core
loop: the first-epoch replay check before any update, the post-update KL abort, separate
gradient-norm limits for actor and critic, and truncation bootstrapping from the pre-reset
successor state (not the preceding state, as rsl_rl's timeout handling does).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from softtrack.policy.critic import Critic
from softtrack.policy.residual import ResidualActor
from softtrack.rl.config import PPOConfig
from softtrack.rl.distributed import Ranks
from softtrack.rl.errors import TrainingGuardError


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, std: float,
                      explored: torch.Tensor | None = None) -> torch.Tensor:
    """Log-density of the fixed-std diagonal Gaussian; ``explored`` (29,) 0/1: only the actions that are
    sampled count (the others are the mean itself, a point mass, whose factor is the same for any
    policy and drops out of every ratio)."""
    terms = -((actions - mean) ** 2) / (2 * std * std) - math.log(std) - 0.5 * math.log(2 * math.pi)
    return (terms if explored is None else terms * explored).sum(-1)


def gaussian_entropy(dim: int, std: float) -> float:
    return dim * (0.5 + 0.5 * math.log(2 * math.pi) + math.log(std))


def mean_kl(old_mean: torch.Tensor, new_mean: torch.Tensor, std: float,
            explored: torch.Tensor | None = None, ranks: Ranks | None = None, count: int = 0) -> torch.Tensor:
    """Mean over samples of KL(old || new) for diagonal Gaussians with the same fixed std (over the
    explored actions only, when given); with ``ranks`` this rank's share of the mean over ``count``."""
    terms = ((new_mean - old_mean) ** 2) / (2 * std * std)
    per_sample = (terms if explored is None else terms * explored).sum(-1)
    return per_sample.mean() if ranks is None else ranks.mean_part(per_sample, count)


def explored_actions(cfg: PPOConfig) -> torch.Tensor | None:
    """The actions PPO samples around the mean: all 29 (None, the report) or the twelve leg actions
    (``--ppo.explore legs``: the arms and waist stay at the teacher's mean, so their exploration costs
    nothing and adds no noise to the policy gradient; their corrections get no gradient and stay 0)."""
    if cfg.explore == "all":
        return None
    from softtrack.robot import G1Spec

    return torch.tensor(G1Spec().leg_mask, dtype=torch.float32)


def compute_gae(rewards, values, next_values, done, gamma: float, lam: float):
    """GAE over (T, N) tensors.

    ``next_values[t]`` is the value of the state after step t: the next step's value, or, where
    the step ended in a truncation, the value of the pre-reset successor (already put there by
    the caller); ``done[t]`` is 1 where the step ended an episode of any kind. Truncated steps
    are therefore bootstrapped through ``rewards + gamma * V(successor)``; failure and reference
    end contribute no bootstrap. Returns advantages and returns (T, N).
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * next_values[t] * (1 - done[t]) - values[t]
        last = delta + gamma * lam * (1 - done[t]) * last
        adv[t] = last
    return adv, adv + values


def bootstrap_truncation(rewards, truncated, successor_values, gamma: float):
    """The report's timeout repair: add gamma * V(pre-reset successor) to truncated steps only."""
    return rewards + gamma * successor_values * truncated


def check_finite(name: str, x: torch.Tensor) -> None:
    if not torch.isfinite(x).all():
        raise TrainingGuardError(f"non-finite {name}")


class PPO:
    """PPO over the residual and the critic (report section 9): clipped surrogate and value losses,
    separate AdamW groups, and the hand-written guards no library has (replay checks of the mean
    and log-probability, KL stop, gradient norms)."""

    def __init__(self, actor: ResidualActor, critic: Critic, cfg: PPOConfig = PPOConfig(), ranks: Ranks | None = None):
        """``ranks``: the processes sharing the batch (rl/distributed.py; None: this one alone): each
        holds its environments' samples, and every mean below is over all ranks' samples."""
        self.actor, self.critic, self.cfg = actor, critic, cfg
        self.ranks = ranks if ranks is not None else Ranks()
        self.explored = explored_actions(cfg)
        if self.explored is not None:
            self.explored = self.explored.to(actor.leg_mask.device)  # the networks' device
        # a fresh optimizer each phase: separate AdamW groups, constant learning rate
        self.optimizer = torch.optim.AdamW([
            {"params": actor.residual_parameters(), "lr": cfg.actor_lr, "name": "actor"},
            {"params": list(critic.net.parameters()), "lr": cfg.critic_lr, "name": "critic"},
        ], betas=cfg.betas, eps=cfg.eps, weight_decay=cfg.weight_decay)

    def replay_check(self, batch: dict, teacher_mean: torch.Tensor | None = None) -> dict:
        """Recompute the collected behaviour before any update; stop on mismatch (section 9).
        ``teacher_mean``: the teacher's output for ``batch["teacher_obs"]``, when already computed."""
        cfg = self.cfg
        with torch.no_grad():
            mean = self.actor(batch["teacher_obs"], batch["actor_obs"], teacher_mean)
            logp = gaussian_log_prob(batch["actions"], mean, cfg.action_std, self.explored)
        mean_err = self.ranks.maximum(float((mean - batch["mean"]).abs().max()))
        logp_err = self.ranks.maximum(float((logp - batch["log_prob"]).abs().max()))
        if not (mean_err <= cfg.replay_mean_tol and logp_err <= cfg.replay_logp_tol):
            raise TrainingGuardError(f"replay check failed: mean-action mismatch {mean_err:.3g} (limit "
                                     f"{cfg.replay_mean_tol}), log-prob mismatch {logp_err:.3g} (limit {cfg.replay_logp_tol})")
        return {"replay_mean_mismatch": mean_err, "replay_logp_mismatch": logp_err}

    def gradient_agreement(self, batch: dict, adv: torch.Tensor, teacher_mean: torch.Tensor) -> float:
        """Cosine between the policy gradients of two halves of the batch split by environment
        (a diagnostic, no update): near 1 when the batch's gradient is mostly signal, near 0 when it
        is mostly sampling noise (for equal halves, cos ~ SNR^2 / (1 + SNR^2)). ``batch["env"]``: each
        sample's environment, by global index."""
        env = batch.get("env")
        if env is None:
            return float("nan")
        n_envs = int(self.ranks.maximum(float(env.max()))) + 1
        if n_envs < 2:
            return float("nan")
        params = self.actor.residual_parameters()
        grads = []
        for half in (env < n_envs // 2, env >= n_envs // 2):
            mean = teacher_mean[half] + self.actor.correction(batch["actor_obs"][half])
            logp = gaussian_log_prob(batch["actions"][half], mean, self.cfg.action_std, self.explored)
            count = int(self.ranks.total(int(half.sum())))
            g = torch.autograd.grad(self.ranks.mean_part(adv[half] * logp, count), params, allow_unused=True)
            grads.append(torch.cat([(x if x is not None else torch.zeros_like(p)).reshape(-1) for x, p in zip(g, params)]))
        if self.ranks.world > 1:
            both = torch.stack(grads)
            self.ranks.all_reduce(both)
            grads = list(both)
        a, b = grads
        denom = float(a.norm() * b.norm())
        return float(a @ b) / denom if denom > 0 else float("nan")

    def update(self, batch: dict, generator: torch.Generator, diagnose: bool = True, actor: bool = True,
               adv_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> dict:
        """Four epochs of one shuffled minibatch over the flattened (T*N) batch; with ``diagnose`` also
        the gradient agreement of the batch's two environment halves (two extra half-batch passes).
        ``actor=False`` (critic warm-up): the policy loss is logged but not followed. Over several
        ranks, ``batch["sample"]`` holds each local sample's global index t*N + n, ``adv_stats`` the
        mean and std of all ranks' advantages."""
        cfg, ranks = self.cfg, self.ranks
        with torch.no_grad():
            teacher_mean = self.actor.teacher_mean(batch["teacher_obs"])
        stats = self.replay_check(batch, teacher_mean)
        adv = batch["advantages"]
        mu, sd = adv_stats if adv_stats is not None else (adv.mean(), adv.std())
        adv = (adv - mu) / (sd + cfg.adv_eps)  # over time and environments
        n = adv.shape[0]
        local_of = None  # global sample index -> this rank's row (-1: another rank's)
        if ranks.world > 1:
            n = int(ranks.total(n))
            local_of = torch.full((n,), -1, dtype=torch.long, device=adv.device)
            local_of[batch["sample"]] = torch.arange(adv.shape[0], device=adv.device)
        actor_params = self.actor.residual_parameters()
        critic_params = list(self.critic.net.parameters())
        bound = self.actor.bound()
        log = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "clip_fraction": 0.0, "kl": 0.0,
               "max_kl": 0.0, "actor_grad_norm": 0.0, "critic_grad_norm": 0.0}
        steps = 0
        stats["gradient_half_cosine"] = self.gradient_agreement(batch, adv, teacher_mean) if diagnose else None
        for epoch in range(cfg.epochs):
            perm = torch.randperm(n, generator=generator)
            for mb in perm.chunk(cfg.minibatches):
                size = len(mb)  # the minibatch over all ranks
                if local_of is not None:
                    mb = local_of[mb]
                    mb = mb[mb >= 0]
                mean = teacher_mean[mb] + self.actor.correction(batch["actor_obs"][mb])
                logp = gaussian_log_prob(batch["actions"][mb], mean, cfg.action_std, self.explored)
                ratio = torch.exp(logp - batch["log_prob"][mb])
                a = adv[mb]
                surrogate = -ranks.mean_part(torch.min(ratio * a, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * a), size)
                value = self.critic(batch["critic_obs"][mb])
                v_old, ret = batch["values"][mb], batch["returns"][mb]
                v_clipped = v_old + torch.clamp(value - v_old, -cfg.value_clip, cfg.value_clip)
                value_loss = ranks.mean_part(torch.max((value - ret) ** 2, (v_clipped - ret) ** 2), size)
                # the std is fixed, so the entropy is a constant: logged, and it carries no gradient
                dims = mean.shape[-1] if self.explored is None else int(self.explored.sum())
                entropy = torch.tensor(gaussian_entropy(dims, cfg.action_std))
                loss = (surrogate if actor else 0.0) + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
                check_finite("loss", loss)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                ranks.sum_gradients(actor_params + critic_params)
                for name, params in (("actor", actor_params), ("critic", critic_params)):
                    for p in params:
                        if p.grad is not None:
                            check_finite(f"{name} gradient", p.grad)
                ga = nn.utils.clip_grad_norm_(actor_params, cfg.actor_grad_norm)
                gc = nn.utils.clip_grad_norm_(critic_params, cfg.critic_grad_norm)
                self.optimizer.step()
                for name, params in (("actor", actor_params), ("critic", critic_params)):
                    for p in params:
                        check_finite(f"{name} parameter after the update", p.data)
                with torch.no_grad():
                    new_mean = teacher_mean + self.actor.correction(batch["actor_obs"])
                    kl = ranks.total(mean_kl(batch["mean"], new_mean, cfg.action_std, self.explored, ranks, n))
                if not kl <= cfg.max_kl:
                    raise TrainingGuardError(f"post-update mean KL {kl:.4g} exceeds {cfg.max_kl} (epoch {epoch})")
                log["policy_loss"] += ranks.total(surrogate.item())
                log["value_loss"] += ranks.total(value_loss.item())
                log["entropy"] += float(entropy)
                log["clip_fraction"] += ranks.total(ranks.mean_part(((ratio - 1).abs() > cfg.clip).float(), size))
                log["kl"] += kl
                log["max_kl"] = max(log["max_kl"], kl)
                log["actor_grad_norm"] += float(ga)
                log["critic_grad_norm"] += float(gc)
                steps += 1
        for k in log:
            if k != "max_kl":
                log[k] /= steps
        with torch.no_grad():
            corr = self.actor.correction(batch["actor_obs"])
            log["max_normalized_correction"] = ranks.maximum(float((corr.abs() / bound).max()))
            log["rms_normalized_correction"] = math.sqrt(ranks.total(ranks.mean_part((corr / bound) ** 2,
                                                                                     n * corr.shape[-1])))
        return {**stats, **log, "actor_updated": actor}
