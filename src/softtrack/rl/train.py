"""`softtrack train`: guarded PPO of the bounded residual over the frozen teacher (sections 5.2, 9).

A run directory holds config.json, receipt.json, train.jsonl (one line per rollout: weighted
reward terms, episode ends, KL, clip fraction, max normalised correction, replay mismatch),
TensorBoard event files under tb/, checkpoints/ (periodic and final weights with SHA256 in
checkpoints.jsonl) and resume.pt (the exact state at the last checkpoint: weights, optimizer,
random generators and the simulation, so ``--resume DIR`` continues bit for bit).

SIGTERM or Ctrl-C finishes the rollout in progress, writes a checkpoint and resume.pt, and exits
with status 128 + signal number; a second Ctrl-C stops at once.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from softtrack.env.observations import ACTOR_SIZE, CRITIC_SIZE, history_term_slice
from softtrack.env.tracking_env import TrackingEnv
from softtrack.policy.checkpoint import (
    CHECKPOINT_FORMAT,
    RESUME_FORMAT,
    build_actor,
    load_checkpoint,
    load_resume_state,
    save_bytes,
    to_bytes,
)
from softtrack.policy.critic import Critic
from softtrack.policy.residual import check_start_preserved, parameter_count
from softtrack.provenance import (
    RunDir,
    append_jsonl,
    atomic_write_text,
    claim_run_dir,
    finished_run,
    write_json,
    write_verified,
)
from softtrack.rl.config import REPORT_CRITIC_HIDDEN, TrainConfig, effective
from softtrack.rl.distributed import Ranks
from softtrack.rl.errors import TrainingGuardError, TrainInputError
from softtrack.rl.ppo import PPO, bootstrap_truncation, compute_gae, gaussian_log_prob
from softtrack.teacher import TeacherIntegrityError

GRADIENT_DIAGNOSTIC_EVERY = 4  # rollouts between gradient-agreement measurements (each costs ~ one epoch)


class Interrupted(Exception):
    def __init__(self, signum: int):
        self.signum = signum


class Trainer:
    """One training phase (report section 9): rollouts of the TrackingEnv with the residual actor,
    PPO updates with the report's guards, periodic checkpoints and resume points, logs and timers.
    """

    def __init__(self, cfg: TrainConfig, run: RunDir | None, progress: bool = True, init: dict | None = None,
                 ranks: Ranks | None = None):
        """``run``: the run directory (None on every torchrun process but the first, which alone
        writes); ``ranks``: the processes splitting the environments (None: this one alone)."""
        from softtrack.motion.library import resolve_clips
        from softtrack.policy.teachers import load_teacher, windows_teacher

        cfg = effective(cfg)
        self.cfg, self.run, self.progress = cfg, run, progress
        self.ranks = ranks if ranks is not None else Ranks()
        self.offset, n_local = self.ranks.part(cfg.envs)
        # wall time per part (benchmarks/bench_train.py prints the shares)
        self.timers = {"simulation": 0.0, "teacher": 0.0, "residual": 0.0, "critic": 0.0, "optimizer": 0.0}
        torch.set_num_threads(cfg.torch_threads)
        self.teacher = load_teacher(cfg.teacher)
        self.actor = build_actor(self.teacher.torch_module(), cfg.teacher_ankle_offset, cfg.seed)
        torch.manual_seed(cfg.seed + 1)
        self.critic = Critic(CRITIC_SIZE, cfg.ppo.critic_hidden,
                             None if cfg.ppo.critic_previous_actions else history_term_slice("prev_action"))
        self.start_reference = None
        self.init_note: str | None = None
        self.fresh_critic = True  # a critic warm-up (--ppo.critic-warmup-rollouts) only for a fresh critic
        if cfg.init is not None:
            ck = init if init is not None else load_checkpoint(cfg.init, "--init")
            widths = tuple(ck.get("critic_hidden", REPORT_CRITIC_HIDDEN))
            if ck["critic"] and widths != self.critic.hidden:
                raise TrainInputError(f"--init {cfg.init}: its critic is {'/'.join(map(str, widths))}, this run's "
                                      f"(profile {cfg.profile}) is {'/'.join(map(str, self.critic.hidden))}; "
                                      "use the same --profile (or --ppo.critic-hidden) as the run that wrote it")
            self.actor.load_residual(ck["residual"])
            if ck["critic"]:
                self.critic.load_state_dict(ck["critic"], strict=True)
                self.fresh_critic = False
            else:  # a shipped policy carries no critic: the phase starts a fresh one
                self.init_note = "the --init checkpoint carries no critic (a shipped policy): a fresh critic"
            # the starting policy, separately
            ref_actor = build_actor(self.teacher.torch_module(), cfg.teacher_ankle_offset, cfg.seed)
            ref_actor.load_residual(ck["residual"])
            self.start_reference = ref_actor
        # networks on the device, rollout buffers on the host (filled from the simulation's NumPy arrays);
        # a batch moves to the device for its update. On the CPU every .to() is a no-op.
        self.device = torch.device(self.ranks.device(cfg.env.soil.device))
        self.actor.to(self.device)
        self.critic.to(self.device)
        if self.start_reference is not None:
            self.start_reference.to(self.device)
        self.ppo = PPO(self.actor, self.critic, cfg.ppo, self.ranks)
        self.explored_host = None if self.ppo.explored is None else self.ppo.explored.cpu()
        self.gen = torch.Generator().manual_seed(cfg.seed)
        clips = resolve_clips(cfg.env.clips, windows_teacher(self.teacher, cfg.teacher))
        self.env = TrackingEnv(cfg.env, n_local, self._teacher_mean, seed=cfg.seed, clips=clips,
                               drive=self.teacher.drive, teacher_view=self.teacher.observer(n_local),
                               part=None if self.ranks.world == 1 else (self.offset, cfg.envs))
        self.rollout = 0
        self.transitions = 0
        self.stop_signal: int | None = None
        self.resume_note: str | None = None
        if self.ranks.world > 1:
            self.resume_note = ("no resume.pt: a torchrun run's environments live in several processes; "
                                "its checkpoints are weight warm starts (--init)")

    def _teacher_mean(self, obs: np.ndarray) -> np.ndarray:
        t = time.perf_counter()
        out = self.actor.teacher_mean(torch.from_numpy(obs).to(self.device)).cpu().numpy()
        self.timers["teacher"] += time.perf_counter() - t
        return out

    def check_start(self) -> None:
        """The first forward reproduces the starting policy exactly; the run stops if not."""
        obs = self.env.obs
        if self.start_reference is None:
            reference = self._teacher_mean(obs["teacher"])
        else:
            with torch.no_grad():
                reference = self.start_reference(torch.from_numpy(obs["teacher"]).to(self.device),
                                                 torch.from_numpy(obs["actor"]).to(self.device)).cpu().numpy()
        check_start_preserved(self.actor, obs["teacher"], obs["actor"], reference)

    # ---- collection ----------------------------------------------------------------------
    def collect(self) -> tuple[dict, dict]:
        cfg, env = self.cfg.ppo, self.env
        T, N = cfg.steps_per_rollout, self.env.n
        keys = {"teacher_obs": self.teacher.observation_size, "actor_obs": ACTOR_SIZE, "critic_obs": CRITIC_SIZE,
                "actions": 29, "mean": 29}
        buf = {k: torch.zeros(T, N, d) for k, d in keys.items()}
        buf["log_prob"], buf["rewards"] = torch.zeros(T, N), torch.zeros(T, N)
        buf["done"], buf["truncated"] = torch.zeros(T, N), torch.zeros(T, N)
        terminal = torch.zeros(T, N, CRITIC_SIZE)
        terms = {k: 0.0 for k in self.cfg.env.rewards.weight_dict()}
        raw_terms = dict(terms)
        ends = {"failure": 0, "reference_end": 0, "time_limit": 0}
        if self.cfg.env.streams == "twins":
            ends["partner_end"] = 0  # cut because the twin's episode ended (bootstrapped, like the time limit)
        criteria: dict[str, int] = {}
        starts_before = len(env.episode_starts)
        for t in range(T):
            o = env.obs
            teacher_obs, actor_obs = torch.from_numpy(o["teacher"]), torch.from_numpy(o["actor"])
            t0 = time.perf_counter()
            with torch.no_grad():
                mean = torch.from_numpy(o["teacher_mean"]) + self.actor.correction(actor_obs.to(self.device)).cpu()
                # every rank draws all environments' noise and keeps its own rows: the same numbers as one process
                if cfg.antithetic:  # twins 2k, 2k+1: +e and -e
                    half = torch.randn((self.cfg.envs // 2, 1, 29), generator=self.gen)
                    every = torch.cat([half, -half], dim=1).reshape(self.cfg.envs, 29)
                else:
                    every = torch.randn((self.cfg.envs, 29), generator=self.gen)
                noise = cfg.action_std * every[self.offset:self.offset + N]
                action = mean + (noise if self.explored_host is None else noise * self.explored_host)
                logp = gaussian_log_prob(action, mean, cfg.action_std, self.explored_host)
            if not torch.isfinite(action).all():
                raise TrainingGuardError(f"non-finite action at rollout {self.rollout}, step {t}")
            t1 = time.perf_counter()
            teacher_before = self.timers["teacher"]
            r = env.step(action.numpy().astype(np.float64))
            self.timers["residual"] += t1 - t0
            self.timers["simulation"] += time.perf_counter() - t1 - (self.timers["teacher"] - teacher_before)
            buf["teacher_obs"][t], buf["actor_obs"][t] = teacher_obs, actor_obs
            buf["critic_obs"][t] = torch.from_numpy(o["critic"])
            buf["actions"][t], buf["mean"][t], buf["log_prob"][t] = action, mean, logp
            buf["rewards"][t] = torch.from_numpy(r.reward.astype(np.float32))
            buf["done"][t] = torch.from_numpy((r.failed | r.reference_end | r.truncated).astype(np.float32))
            buf["truncated"][t] = torch.from_numpy(r.truncated.astype(np.float32))
            if r.terminal_critic is not None:
                terminal[t] = torch.from_numpy(r.terminal_critic)
            for k, v in r.terms.items():
                terms[k] += float(v.sum())
                raw_terms[k] += float(r.raw_terms[k].sum())
            ends["failure"] += int(r.failed.sum())
            ends["reference_end"] += int(r.reference_end.sum())
            if r.partner_end is None:
                ends["time_limit"] += int(r.truncated.sum())
            else:
                ends["time_limit"] += int((r.truncated & ~r.partner_end).sum())
                ends["partner_end"] += int(r.partner_end.sum())
            for k, v in r.criteria.items():
                criteria[k] = criteria.get(k, 0) + int((v & r.failed).sum())
        buf["last_critic_obs"] = torch.from_numpy(env.obs["critic"])
        buf["terminal_critic_obs"] = terminal
        rk = self.ranks
        counts = rk.sum_counts({**{f"term:{k}": v for k, v in terms.items()}, **{f"raw:{k}": v for k, v in raw_terms.items()},
                                **{f"end:{k}": v for k, v in ends.items()}, **{f"crit:{k}": v for k, v in criteria.items()},
                                "starts_at_zero": sum(1 for _, _, f in env.episode_starts[starts_before:] if f == 0),
                                "starts": len(env.episode_starts) - starts_before})
        rewards = rk.gather_envs(buf["rewards"])
        TN = rewards.numel()
        info = {"reward_terms_per_step": {k: counts[f"term:{k}"] / TN for k in terms},
                "raw_reward_terms_per_step": {k: counts[f"raw:{k}"] / TN for k in raw_terms},
                "mean_reward_per_step": float(rewards.mean()),
                "negative_reward_fraction": float((rewards < 0).float().mean()),
                "ends": {k: counts[f"end:{k}"] for k in ends},
                "failure_criteria": {k[5:]: v for k, v in counts.items() if k.startswith("crit:")},
                "episode_starts_at_zero": counts["starts_at_zero"], "episode_starts": counts["starts"]}
        return buf, info

    def gae(self, buf: dict, lam: float | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Values, advantages and returns (T, N) of a collected rollout under the current critic: the
        truncation bootstrap from the pre-reset successor, then GAE (lambda: the config's unless given)."""
        cfg = self.cfg.ppo
        T, N = buf["rewards"].shape
        t0 = time.perf_counter()
        with torch.no_grad():
            dev = self.device
            values = self.critic(buf["critic_obs"].reshape(T * N, -1).to(dev)).reshape(T, N).cpu()
            last = self.critic(buf["last_critic_obs"].to(dev)).cpu()
            succ = torch.zeros(T, N)
            if buf["truncated"].any():
                idx = buf["truncated"].bool()
                succ[idx] = self.critic(buf["terminal_critic_obs"][idx].to(dev)).cpu()
        self.timers["critic"] += time.perf_counter() - t0
        rewards = bootstrap_truncation(buf["rewards"], buf["truncated"], succ, cfg.gamma)
        next_values = torch.cat([values[1:], last[None]])
        adv, ret = compute_gae(rewards, values, next_values, buf["done"], cfg.gamma, cfg.lam if lam is None else lam)
        return values, adv, ret

    def advantages(self, buf: dict) -> dict:
        """Normaliser update, values, the truncation bootstrap and GAE; then flatten (T*N). Over several
        ranks the normaliser sees all ranks' critic inputs in one process's order, and the advantages'
        mean and std (their normalisation) are those of all ranks' advantages."""
        T, N = buf["rewards"].shape
        rk = self.ranks
        every = rk.gather_envs(buf["critic_obs"])
        self.critic.norm.update(every.reshape(every.shape[0] * every.shape[1], -1).to(self.device))
        values, adv, ret = self.gae(buf)
        flat = {k: buf[k].reshape(T * N, *buf[k].shape[2:]) for k in
                ("teacher_obs", "actor_obs", "critic_obs", "actions", "mean", "log_prob")}
        env = self.offset + torch.arange(N)  # global environment indices
        flat.update(values=values.reshape(-1), advantages=adv.reshape(-1), returns=ret.reshape(-1),
                    env=env.repeat(T),  # flattened t * N + n: the environment of each sample
                    sample=(torch.arange(T)[:, None] * self.cfg.envs + env[None]).reshape(-1))
        all_values, all_adv, all_ret = rk.gather_envs(values), rk.gather_envs(adv), rk.gather_envs(ret)
        self.value_stats = value_diagnostics(all_values, all_ret, all_adv)
        a = all_adv.reshape(-1)
        self.adv_stats = (a.mean().to(self.device), a.std().to(self.device))
        return {k: v.to(self.device) for k, v in flat.items()}

    # ---- checkpoints ---------------------------------------------------------------------
    def weights(self) -> dict:
        return {"format": CHECKPOINT_FORMAT, "residual": self.actor.residual_state(), "critic": self.critic.state_dict(),
                "rollout": self.rollout, "teacher": self.cfg.teacher, "teacher_sha256": self.teacher.sha256,
                "teacher_tensor_digest": self.actor.teacher_digest,
                "teacher_ankle_offset": self.cfg.teacher_ankle_offset, "actor_inputs": ACTOR_SIZE, "critic_inputs": CRITIC_SIZE,
                "critic_hidden": list(self.critic.hidden), "profile": self.cfg.profile}

    def save_checkpoint(self, name: str) -> str | None:
        """Write a checkpoint (the first process only; every process holds the same weights)."""
        if self.run is None:
            return None
        d = self.run.path / "checkpoints"
        d.mkdir(exist_ok=True)
        sha = save_bytes(self.weights(), d / f"{name}.pt")
        with open(self.run.path / "checkpoints.jsonl", "a") as f:
            append_jsonl(f, {"name": f"{name}.pt", "rollout": self.rollout, "sha256": sha,
                             "transitions": self.transitions, "time_unix": time.time()})
        return sha

    def save_resume(self) -> bool:
        """Write resume.pt; False (and a note in the receipt) where the soil cannot snapshot its state."""
        if self.ranks.world > 1:
            return False  # resume_note says why
        try:
            env_state = self.env.snapshot()
        except NotImplementedError as e:
            self.resume_note = f"no resume.pt: {e}; the checkpoints are weight warm starts"
            return False
        state = {"config": self.cfg, "rollout": self.rollout, "transitions": self.transitions,
                 "residual": self.actor.residual_state(), "critic": self.critic.state_dict(),
                 "optimizer": self.ppo.optimizer.state_dict(), "generator": self.gen.get_state(),
                 "torch_rng": torch.get_rng_state(), "env": env_state}
        write_verified(self.run.path / "resume.pt", to_bytes(state), self.run.path / "resume.json",
                       {"format": RESUME_FORMAT, "rollout": self.rollout})
        return True

    def load_resume(self, state: dict) -> None:
        self.rollout, self.transitions = state["rollout"], state["transitions"]
        self.actor.load_residual(state["residual"])
        self.critic.load_state_dict(state["critic"], strict=True)
        self.ppo.optimizer.load_state_dict(state["optimizer"])
        self.gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.env.restore(state["env"])

    # ---- the loop ------------------------------------------------------------------------
    def train(self, log_file, tb=None) -> str:
        cfg = self.cfg
        self.ranks.same_everywhere(self.weight_digest(), "phase start")
        if self.rollout == 0:
            self.check_start()
            self.save_checkpoint("start")  # the starting policy, for evaluation against it
        self.actor.verify_teacher("phase start")
        bar = None
        if self.progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            bar = Progress(TextColumn("[bold]train"), BarColumn(), TextColumn("rollout {task.completed}/{task.total}"),
                           TextColumn("{task.fields[info]}"), TimeRemainingColumn())
            bar.start()
            tid = bar.add_task("train", total=cfg.rollouts, completed=self.rollout, info="")
        try:
            while self.rollout < cfg.rollouts:
                t0 = time.time()
                buf, info = self.collect()
                t1 = time.time()
                flat = self.advantages(buf)
                t2 = time.perf_counter()
                stats = self.ppo.update(flat, self.gen, diagnose=self.rollout % GRADIENT_DIAGNOSTIC_EVERY == 0,
                                        actor=not self.fresh_critic or self.rollout >= cfg.ppo.critic_warmup_rollouts,
                                        adv_stats=self.adv_stats)
                self.timers["optimizer"] += time.perf_counter() - t2
                self.actor.verify_teacher(f"after rollout {self.rollout}")
                self.rollout += 1
                self.transitions += int(buf["rewards"].numel()) * self.ranks.world  # all processes' transitions
                rec = {"rollout": self.rollout, "transitions": self.transitions, **info, **self.value_stats, **stats,
                       "collect_s": round(t1 - t0, 3), "update_s": round(time.time() - t1, 3)}
                append_jsonl(log_file, rec)
                log_file.flush()
                if tb is not None:
                    for k, v in rec.items():
                        if isinstance(v, (int, float)):
                            tb.add_scalar(k, v, self.rollout)
                    for k, v in info["reward_terms_per_step"].items():
                        tb.add_scalar(f"reward/{k}", v, self.rollout)
                if bar is not None:
                    bar.update(tid, completed=self.rollout,
                               info=f"reward/step {rec['mean_reward_per_step']:.4f} kl {stats['max_kl']:.4f}")
                if self.rollout % cfg.checkpoint_every == 0 and self.rollout < cfg.rollouts:
                    self.save_checkpoint(f"rollout_{self.rollout:05d}")
                    self.save_resume()
                if self.ranks.any(self.stop_signal is not None) and self.rollout < cfg.rollouts:
                    self.save_checkpoint(f"interrupted_{self.rollout:05d}")
                    self.save_resume()
                    raise Interrupted(self.stop_signal or signal.SIGTERM)
        finally:
            if bar is not None:
                bar.stop()
        self.actor.verify_teacher("phase end")
        self.teacher.verify_unchanged()
        self.ranks.same_everywhere(self.weight_digest(), "phase end")
        return self.save_checkpoint("final")

    def weight_digest(self) -> str:
        """SHA-256 of the residual's and critic's weights (compared across torchrun processes)."""
        import hashlib
        import io

        if self.ranks.world == 1:
            return ""
        buf = io.BytesIO()
        torch.save({"residual": self.actor.residual_state(), "critic": self.critic.state_dict()}, buf)
        return hashlib.sha256(buf.getvalue()).hexdigest()


def value_diagnostics(values: torch.Tensor, returns: torch.Tensor, adv: torch.Tensor) -> dict:
    """How well the critic predicts the GAE returns before the update: explained variance
    1 - Var(R - V) / Var(R) (1 perfect, 0 no better than a constant, < 0 worse), and the raw
    advantage scale that the per-batch normalisation then hides."""
    var_r = float(returns.var())
    ev = 1.0 - float((returns - values).var()) / var_r if var_r > 0 else float("nan")
    return {"explained_variance": ev, "return_mean": float(returns.mean()), "value_mean": float(values.mean()),
            "advantage_mean_raw": float(adv.mean()), "advantage_std_raw": float(adv.std())}


def _trim_jsonl(path: Path, rollout: int) -> None:
    """Drop log lines past the resume point (work after the last checkpoint is redone)."""
    if not path.exists():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln).get("rollout", 0) <= rollout]
    atomic_write_text(path, "".join(ln + "\n" for ln in keep))


def _train_rsl_rl(cfg: TrainConfig) -> dict:
    """--learner rsl_rl: rsl_rl's OnPolicyRunner on the same environment (softtrack.gym.rsl_rl_adapter)."""
    from softtrack.gym.rsl_rl_adapter import train_rsl_rl
    from softtrack.hashing import sha256_file

    if cfg.resume is not None or cfg.init is not None:
        raise TrainInputError("--learner rsl_rl starts its own actor: it takes no --init or --resume")
    if cfg.teacher_ankle_offset:
        raise TrainInputError("--learner rsl_rl takes no --teacher-ankle-offset (softtrack's learning check)")
    if finished_run(Path(cfg.out)) or (Path(cfg.out).is_dir() and any(Path(cfg.out).glob("model_*.pt"))):
        if not cfg.force:
            raise TrainInputError(f"--out {cfg.out} holds a finished run; give another --out or --force")
    r = train_rsl_rl(cfg.env, cfg.envs, cfg.rollouts, cfg.out, cfg.ppo, cfg.seed, cfg.teacher)
    return {"final_checkpoint": r["model"], "final_sha256": sha256_file(Path(r["model"])), "rollouts": cfg.rollouts,
            "transitions": r["transitions"]}


def run_training(cfg: TrainConfig, progress: bool = True) -> dict:
    resume_state = None
    if cfg.resume is not None:
        if finished_run(Path(cfg.resume)):
            raise TrainInputError(f"--resume {cfg.resume}: that run finished; there is nothing to continue")
        resume_state = load_resume_state(Path(cfg.resume))
        cfg = replace(resume_state["config"], out=Path(cfg.resume), force=False)
    if cfg.rollouts < 1 or cfg.envs < 1:
        raise TrainInputError("--rollouts and --envs must be positive")
    if cfg.ppo.antithetic and cfg.env.streams != "twins":
        raise TrainInputError("--ppo.antithetic mirrors the noise of twin environments: add --env.streams twins")
    if cfg.env.streams == "twins" and cfg.envs % 2:
        raise TrainInputError(f"--env.streams twins pairs the environments: --envs {cfg.envs} is odd")
    if cfg.learner == "rsl_rl":
        return _train_rsl_rl(cfg)
    cfg = effective(cfg)  # config.json records the profile's values, not None
    ranks = Ranks.from_environment(cfg.env.soil.device)
    if ranks.world > 1:
        if cfg.envs % ranks.world:
            raise TrainInputError(f"--envs {cfg.envs} does not split evenly over the {ranks.world} torchrun processes")
        if cfg.env.streams == "shared":
            raise TrainInputError("training over several processes needs --env.streams per-env (each environment its "
                                  "own random stream and tiles; one process with it gives the same run)")
        if resume_state is not None:
            raise TrainInputError("--resume: a torchrun run writes no resume.pt; start a new run with --init instead")
    from softtrack.env.tracking_env import check_tiles, tile_holders
    from softtrack.terrain.families import check_families
    from softtrack.terrain.map import build_map

    cfg.env.soil.check()  # everything that can fail on bad input, before the run directory exists
    check_tiles(tile_holders(check_families(cfg.env.families), cfg.envs, cfg.env.streams), build_map(cfg.env.terrain_seed))
    init = load_checkpoint(cfg.init, "--init") if cfg.init is not None else None
    if resume_state is None and ranks.main:
        claim_run_dir(cfg.out, cfg.force)  # before the (slow) trainer is built
    run = RunDir(cfg.out, "train", cfg) if ranks.main else None  # the first process alone writes
    progress = progress and ranks.main
    trainer = Trainer(cfg, run, progress, init, ranks)
    if run is not None:
        from softtrack.policy.teachers import record_identity

        record_identity(run.path / "config.json", trainer.teacher)
    if resume_state is not None:
        trainer.load_resume(resume_state)
        for log in ("train.jsonl", "checkpoints.jsonl"):
            _trim_jsonl(run.path / log, trainer.rollout)
    info = {"actor_inputs": ACTOR_SIZE, "critic_inputs": CRITIC_SIZE,
            "trainable_parameters": {"base": parameter_count(trainer.actor.base), "extra": parameter_count(trainer.actor.extra),
                                     "critic": parameter_count(trainer.critic)},
            "teacher_tensor_digest": trainer.actor.teacher_digest, **trainer.teacher.info(),
            "resumed_at_rollout": trainer.rollout if resume_state is not None else None, "init_note": trainer.init_note,
            "devices": {"residual_critic_teacher_mirror": str(trainer.device), "soil": cfg.env.soil.device,
                        "host": "cpu (MuJoCo C)", "rollout_buffers": "cpu"},
            "processes": ranks.info(cfg.envs)}
    if progress:
        p = info["trainable_parameters"]
        print(f"trainable parameters: base {p['base']:,}, extra {p['extra']:,}, critic {p['critic']:,}; "
              f"actor inputs {ACTOR_SIZE}, critic inputs {CRITIC_SIZE}")
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}

    def on_signal(signum, frame):
        if trainer.stop_signal is not None:  # second request: stop now
            raise KeyboardInterrupt
        trainer.stop_signal = signum
        print(f"\nsignal {signum}: finishing rollout {trainer.rollout + 1}, then writing a checkpoint "
              f"(again to stop at once)", file=sys.stderr)

    for s in previous:
        signal.signal(s, on_signal)
    def finish(status: str, **kw) -> None:
        if run is not None:
            run.finish(status, **kw)

    tb, finished = None, False
    try:
        try:
            from tensorboardX import SummaryWriter

            if run is not None:
                tb = SummaryWriter(str(run.path / "tb"), purge_step=trainer.rollout + 1 if resume_state else None)
        except ImportError:
            tb = None
        with open(run.path / "train.jsonl" if run is not None else os.devnull, "a") as log_file:
            final_sha = trainer.train(log_file, tb)
        finished = True
    except Interrupted as e:
        finish("interrupted", signal=e.signum, rollout=trainer.rollout, resume_note=trainer.resume_note, **info)
        if run is not None:
            how = (f"continue with `softtrack train --resume {run.path}`" if trainer.resume_note is None
                   else trainer.resume_note)
            print(f"interrupted by signal {e.signum} after rollout {trainer.rollout}: checkpoint in {run.path}; {how}",
                  file=sys.stderr)
        raise SystemExit(128 + e.signum)
    except (TrainingGuardError, TeacherIntegrityError) as e:
        finish("aborted", error=f"{type(e).__name__}: {e}", rollout=trainer.rollout, **info)
        raise
    except BaseException as e:
        finish("failed", error=f"{type(e).__name__}: {e}", rollout=trainer.rollout, **info)
        raise
    finally:
        if tb is not None:
            tb.close()
        for s, h in previous.items():
            signal.signal(s, h)
        ranks.close(finished)
    from softtrack.soil.coupling import isolation_receipt

    info["isolation"] = isolation_receipt(trainer.env.coupling)
    result = {"final_checkpoint": str(Path(cfg.out) / "checkpoints" / "final.pt"), "final_sha256": final_sha,
              "rollouts": trainer.rollout, "transitions": trainer.transitions, "resume_note": trainer.resume_note, **info}
    if run is None:  # another torchrun process: the first one writes the run directory
        # it ends here, without the interpreter's teardown: gloo's worker threads, torn down with it after the
        # group was destroyed, aborted that process now and then ("terminate called without an active
        # exception", 2 of 8 two-rank runs here), though its training had ended and rank 0 had written everything
        sys.stdout.flush(), sys.stderr.flush()
        os._exit(0)
    write_json(run.path / "result.json", result)
    run.finish("ok", **result)
    return result
