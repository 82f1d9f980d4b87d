"""Settings of `softtrack train` (kept free of torch so the CLI starts fast)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from softtrack.env.tracking_env import EnvConfig

ACTION_STD = 0.10  # fixed diagonal Gaussian around teacher + residual (section 9)


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings (report section 9's values)."""
    steps_per_rollout: int = 24
    epochs: int = 4
    minibatches: int = 1
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    value_clip: float = 0.2
    value_coef: float = 1.0
    entropy_coef: float = 0.01
    action_std: float = ACTION_STD
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 0.0
    actor_grad_norm: float = 0.1
    critic_grad_norm: float = 1.0
    adv_eps: float = 1e-8
    max_kl: float = 0.10
    replay_mean_tol: float = 5e-4
    replay_logp_tol: float = 0.02


@dataclass(frozen=True)
class TrainConfig:
    """Train the residual with PPO on one soil backend (report sections 5.2, 6-9)."""
    rollouts: int = 64
    """Rollouts (24 control steps x envs transitions each) in this phase."""
    envs: int = 4
    """Parallel environments (the report used 4)."""
    seed: int = 23
    """Phase seed: resets, placements, observation noise, action noise, shuffling."""
    init: Path | None = None
    """Starting checkpoint (a previous phase's final.pt); loaded strictly. None: start from the teacher."""
    out: Path = Path("runs/train")
    """Run directory."""
    resume: Path | None = None
    """Continue the interrupted run in this directory (its own config is used; other flags are ignored)."""
    checkpoint_every: int = 16
    """Rollouts between periodic checkpoints (and resume points)."""
    teacher_ankle_offset: float = 0.0
    """Diagnostic handicap: add this constant to the teacher's ankle-pitch outputs (learning tests)."""
    torch_threads: int = 1
    """Intra-op threads for PyTorch (results are reproducible for a fixed count)."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
