"""Settings of `softtrack train` (kept free of torch so the CLI starts fast)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from softtrack.env.tracking_env import EnvConfig
from softtrack.teacher import DEFAULT_TEACHER

ACTION_STD = 0.10  # fixed diagonal Gaussian around teacher + residual (section 9)
REPORT_CRITIC_HIDDEN = (2048, 2048, 1024, 1024, 512, 512)  # section 6: 11.5 M parameters at 1,645 inputs

# Training profiles: how the compute is spent, not what is learned. "report" is section 6/9 as
# written; "cpu" is this project's 2-core profile (benchmarks/bench_train.py measures both side by
# side): a 512/256/128 critic (rsl_rl's usual locomotion size) instead of the report's 11.5 M
# parameters, whose four epochs were 70 % of the wall time at 64 environments, and two PyTorch threads.
PROFILES = {
    "report": {"critic_hidden": REPORT_CRITIC_HIDDEN, "torch_threads": 1},
    "cpu": {"critic_hidden": (512, 256, 128), "torch_threads": 2},
}
ProfileName = Literal["report", "cpu"]


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings (report section 9's values)."""
    steps_per_rollout: int = 24
    """Control steps each environment collects per rollout (section 9: 24 x 4 environments = 96 transitions)."""
    epochs: int = 4
    """Passes over each rollout's batch, reshuffled every pass (section 9: four)."""
    minibatches: int = 1
    """Minibatches each epoch's shuffled batch is cut into, one optimizer step each (section 9: one)."""
    gamma: float = 0.99
    """Discount factor of the returns and of the GAE, also of the truncation bootstrap (section 9)."""
    lam: float = 0.95
    """GAE lambda (section 9)."""
    clip: float = 0.2
    """Policy clip: the likelihood ratio is clipped to [1 - clip, 1 + clip] in the surrogate (section 9)."""
    value_clip: float = 0.2
    """Value clip: the new value may move at most this far from the stored one in the clipped value loss
    (section 9)."""
    value_coef: float = 1.0
    """Weight of the clipped value loss in the total loss (section 9)."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (section 9); the action std is fixed, so it is a constant with no gradient."""
    explore: Literal["all", "legs"] = "all"
    """Which actions are sampled around the mean: `all` 29 (section 9) or `legs`, the twelve leg actions
    only (arms and waist at the teacher's mean; their corrections get no gradient and stay zero): less
    exploration cost and a policy gradient over 12 dimensions instead of 29."""
    antithetic: bool = False
    """Mirror the action noise of twin environments (2k draws e, 2k+1 gets -e; needs --env.streams twins, which
    gives each pair one random stream, family and tile): the part of the advantage the twins share (the state,
    the observation noise, the resets) cancels from the policy gradient. Off: the report's independent noise."""
    critic_previous_actions: bool = True
    """The critic sees the history's previous-action term (the last ten actions, as the actor does). Off: those
    290 inputs are zeroed after normalisation, so an action's exploration noise cannot reach its advantage
    through the critic's inputs of the next ten states (with GAE lambda < 1 it does, with weight 0.38 at lambda
    0.95; experiments/critic_action_gradient.py measures what the critic makes of them). Which inputs the report's
    critic had is not published."""
    action_std: float = ACTION_STD
    """Fixed std of the diagonal Gaussian around teacher + residual, per normalized action (section 9: 0.10);
    used to sample actions and in the log-probabilities and the KL."""
    actor_lr: float = 1e-4
    """Learning rate of the actor's (residual's) AdamW group, constant (section 9)."""
    critic_lr: float = 1e-4
    """Learning rate of the critic's AdamW group, constant (section 9)."""
    betas: tuple[float, float] = (0.9, 0.999)
    """AdamW beta1 and beta2 (section 9)."""
    eps: float = 1e-8
    """AdamW epsilon (section 9)."""
    weight_decay: float = 0.0
    """AdamW weight decay (section 9: 0)."""
    actor_grad_norm: float = 0.1
    """Largest gradient norm of the actor's parameters, clipped separately from the critic's (section 9)."""
    critic_grad_norm: float = 1.0
    """Largest gradient norm of the critic's parameters, clipped separately from the actor's (section 9)."""
    adv_eps: float = 1e-8
    """Epsilon added to the std when advantages are normalized over rollout time and environments (section 9)."""
    max_kl: float = 0.10
    """Largest mean KL divergence from the collected policy allowed after any optimizer step; above it
    the run aborts (section 9's post-update guard)."""
    replay_mean_tol: float = 5e-4
    """Replay check before each update: largest |mean action recomputed - collected| allowed, per normalized
    action; above it the run aborts (section 9)."""
    replay_logp_tol: float = 0.02
    """Replay check before each update: largest |log-probability recomputed - collected| allowed; above it
    the run aborts (section 9)."""
    critic_hidden: tuple[int, ...] | None = None
    """Critic hidden widths; None: the training profile's (report: 2048/2048/1024/1024/512/512)."""
    critic_warmup_rollouts: int = 0
    """With a fresh critic (no --init, or one that carries none), the first rollouts in which only the
    critic learns (the residual stays where it started); a phase that inherits a critic has none.
    0: the report (actor and critic from the first rollout, when a fresh critic's explained variance
    is about 0 and its advantages are noise)."""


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
    teacher: str = DEFAULT_TEACHER
    """The frozen tracking teacher under the residual: a registered name (holosoma-ppo, holosoma-fastsac)
    or the path of an ONNX export in the holosoma or mjlab convention (policy/teachers.py), or sonic:DIR (your
    GEAR-SONIC folder: docs/teachers.md); window-set
    --env.clips are that teacher's clip sets."""
    teacher_ankle_offset: float = 0.0
    """Diagnostic handicap: add this constant to the teacher's ankle-pitch outputs (learning tests)."""
    profile: ProfileName = "report"
    """Training profile: report (section 6/9 as written) or cpu (small critic, two threads; see docs)."""
    torch_threads: int | None = None
    """Intra-op threads for PyTorch (results are reproducible for a fixed count); None: the profile's."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""
    learner: Literal["softtrack", "rsl_rl"] = "softtrack"
    """Who learns: softtrack's PPO with the report's guards (the bounded residual, checkpoints, resume), or
    rsl_rl's OnPolicyRunner (rsl-rl-lib 5.5.1: its PPO and MLP actor learn the correction on the same
    environment; --rollouts iterations of --ppo.steps-per-rollout steps; its logs and model_*.pt in --out;
    of the other options only --envs, --seed, --teacher, --env.* and --force apply; docs/ecosystem.md)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)


def effective(cfg: TrainConfig) -> TrainConfig:
    """The config a run uses: every setting left to the profile (None) filled from PROFILES."""
    prof = PROFILES[cfg.profile]
    ppo = cfg.ppo if cfg.ppo.critic_hidden is not None else replace(cfg.ppo, critic_hidden=tuple(prof["critic_hidden"]))
    threads = cfg.torch_threads if cfg.torch_threads is not None else prof["torch_threads"]
    return replace(cfg, ppo=ppo, torch_threads=threads)
