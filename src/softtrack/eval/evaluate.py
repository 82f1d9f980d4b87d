"""`softtrack evaluate`: run each clip for `duration` robot-seconds per family, with resets.

All inputs (policy, families, clips, assets) are checked before the run directory is made,
so a bad input never leaves a partial ``evaluation.json``; results are written atomically
only once the run completed.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from softtrack import assets
from softtrack.env.observations import ObservationNoise
from softtrack.env.reference import EnvTask
from softtrack.env.terminations import TerminationConfig
from softtrack.errors import InputError, RunError
from softtrack.eval.metrics import pool
from softtrack.eval.policies import TeacherPolicy
from softtrack.eval.rollout import TrackingRunner
from softtrack.host.mujoco_host import ResetNoise
from softtrack.motion.library import resolve_clips
from softtrack.planner.config import MPCConfig, PlannerConfig
from softtrack.progress import LogProgress, on_terminal, stop_requests
from softtrack.provenance import RunDir, append_jsonl, save_npz, write_json
from softtrack.soil.config import SoilConfig
from softtrack.soil.coupling import isolation_receipt
from softtrack.soil.setup import build_world
from softtrack.teacher import DEFAULT_TEACHER
from softtrack.terrain.families import Family, check_families
from softtrack.terrain.map import build_map
from softtrack.terrain.placement import PlacementConfig, Placer


@dataclass(frozen=True)
class EvaluateConfig:
    """Evaluate a policy on reference clips (report sections 10.3 and 11)."""
    policy: str = "teacher"
    """`teacher` (the frozen --teacher itself), `planner` (teacher-guided sampling on the simulator, --planner.*;
    PRIVILEGED: it plans on the simulator's own state, an upper bound, not a deployable policy), `mpc` (the same
    sampling on the MPC's own soil model and state estimate, --planner.* and --mpc.*; not privileged), the name of a
    policy shipped in the package (data/policies, e.g. soil-residual-v1) or a checkpoint file from `softtrack
    train` (teacher + residual, mean actions)."""
    teacher: str = DEFAULT_TEACHER
    """The frozen tracking teacher: a registered name (holosoma-ppo, holosoma-fastsac; `softtrack clips`
    lists their clip sets) or the path of an ONNX export in the holosoma or mjlab convention
    (policy/teachers.py), or sonic:DIR, a folder with your copy of GEAR-SONIC's files (docs/teachers.md). A
    residual checkpoint must have been trained over the same teacher file."""
    families: tuple[Family, ...] = ("ground",)
    """Terrain families: ground, sand, mud, sand_mud, mixed_rocks."""
    clips: tuple[str, ...] = ("dev",)
    """A named window set (dev, train, reserved), one window as SET:WINDOW (e.g. dev:dev1_8s) or paths to npz clip files;
    @RATE after any of them plays it RATE times as fast (a diagnostic: the protocol's evaluation keeps the original timing)."""
    seed: int = 23
    """Evaluation seed (reset noise, if enabled, is drawn from it)."""
    duration: float = 10.0
    """Robot-seconds per clip and family; a reset restarts the clip from time zero."""
    out: Path = Path("runs/evaluate")
    """Run directory to write."""
    reset_noise: bool = False
    """Apply the report's training reset noise at every reset (evaluation disables it by default)."""
    obs_noise: bool = True
    """Section 6's observation corruption, drawn from --seed (same seed, same bytes). The report's
    evaluation kept it on; --no-obs-noise turns it off."""
    soil: SoilConfig = field(default_factory=SoilConfig)
    """The ground: --soil rigid|surrogate|mpm, --depth, --voxel, --mpm.*, --surrogate.* (soil/config.py)."""
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    terrain_seed: int = 0
    """Seed of the tiled terrain map (families, levels, rocks)."""
    host_threads: int = 1
    """Threads stepping the MuJoCo environments (results are identical for any count)."""
    host: Literal["mujoco", "mjwarp"] = "mujoco"
    """The physics host: `mujoco` (MuJoCo C on the CPU, every soil) or `mjwarp` (MuJoCo Warp, batched
    over environments on --device; flat rigid ground only, no --record/--video; float32, see
    host/mjwarp_host.py). Needs the mujoco-warp package (`make test` installs it)."""
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    action_noise_std: float = 0.0
    """Add Gaussian noise of this std to every normalized action, as training explores (0.10); a
    diagnostic of the exploration noise's own cost. 0: mean actions, the protocol's evaluation."""
    record_soil: bool = False
    """Write soil_trace.npz: per tick, material force on and sole height of each foot (soil backends)."""
    record: bool = False
    """Write recording.npz/.json (robot, reference, feet, soil surface per step) for `softtrack render`
    and `softtrack view`. Reading only: evaluation.json is the same with or without it."""
    video: bool = False
    """Record, then render MP4 videos into OUT/videos (`softtrack render`'s defaults: the first episode
    of each family and clip). Needs OpenGL (EGL or OSMesa); `--video-episodes` picks others."""
    video_episodes: Literal["first", "failures", "all"] = "first"
    """With --video: the first episode of each family and clip, every failed episode, or all."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""
    checkpoint_every_s: float = 60.0
    """Wall-clock seconds between resume points (OUT/resume.pkl, its SHA256 in OUT/resume.json, written atomically),
    and one when interrupted (SIGTERM, SIGINT: then a partial evaluation.json, marked partial, with the episodes
    ended so far). 0: a resume point only when interrupted. Not possible while recording, nor on MPM soil on a
    sparse grid (CUDA; the CPU's fixed grid resumes): those write the partial evaluation only."""
    resume: Path | None = None
    """Continue the interrupted evaluation in this folder from its last resume point, with its recorded settings
    (leave the other options out; --host-threads and --checkpoint-every-s may change). It ends byte-identical to
    the uninterrupted run."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """With --policy planner: its samples, horizon, knots, replanning interval, mode, temperature, noise scale
    and score weights (planner/config.py, docs/planner.md). PRIVILEGED: it uses the simulator as its model.
    With --policy mpc: the same options of the MPC's sampling and scoring."""
    mpc: MPCConfig = field(default_factory=MPCConfig)
    """With --policy mpc: its model soil's prior, state estimate, on-line identification and robust scoring
    (planner/config.py, docs/mpc.md)."""




class EvaluationInputError(InputError):
    pass


def make_tasks(families, clips) -> list[EnvTask]:
    """One environment per (family, clip), families outermost."""
    return [EnvTask(f, c) for f in families for c in clips]


def make_policy(name: str, teacher_spec: str | None = None, device: str = "cpu",
                planner: PlannerConfig | None = None, seed: int = 0, mpc: MPCConfig | None = None):
    """(policy, its info for evaluation.json, the teacher) for a --policy over a --teacher; ``planner``, ``mpc``
    and ``seed``: the options and seed of --policy planner and --policy mpc."""
    from softtrack.policy.teachers import load_teacher

    teacher = load_teacher(teacher_spec)
    if name == "teacher":
        return TeacherPolicy(teacher, record=True), {"policy": "teacher", **teacher.info()}, teacher
    if name == "planner":
        from softtrack.planner.sampling import PlannerPolicy

        policy = PlannerPolicy(teacher, planner or PlannerConfig(), seed)
        return policy, policy.info(), teacher
    if name == "mpc":
        from softtrack.planner.mpc import MPCPolicy

        policy = MPCPolicy(teacher, planner or PlannerConfig(), mpc or MPCConfig(), seed)
        return policy, policy.info(), teacher
    from softtrack.policy.checkpoint import shipped_policies, shipped_policy_path

    shipped = shipped_policies()
    if name in shipped or Path(name).is_file():
        from softtrack.eval.policies import ResidualPolicy

        path = shipped_policy_path(name) if name in shipped else Path(name)
        try:
            policy = ResidualPolicy(path, teacher, device)
        except (ValueError, KeyError, RuntimeError) as e:
            raise EvaluationInputError(f"--policy {name}: {e}") from e
        info = {**policy.info, "shipped_policy": name} if name in shipped else policy.info
        return policy, info, teacher
    raise EvaluationInputError(f"unknown policy {name!r}: use `teacher`, `planner`, `mpc`, a shipped policy "
                               f"({', '.join(shipped) or 'none shipped'}) or the path of a checkpoint (.pt) from softtrack train")


def prepare(cfg: EvaluateConfig, given=None):
    """Everything that can fail on bad input, before anything is written; ``given``: (policy, info,
    teacher) built by the caller (distillation's labelling policy) in place of --policy."""
    families = check_families(cfg.families)
    cfg.soil.check()
    if cfg.soil.backend == "rigid" and set(families) - {"ground"}:
        # allowed (the families' layouts on flat ground, recorded as soil_backend "rigid"), but easy to do unmeant:
        # two experiment scripts labelled "mud" for a day on rigid ground because their config left the soil out
        print(f"note: {', '.join(f for f in families if f != 'ground')} run on flat rigid ground here (--soil rigid, "
              "the default); give --soil surrogate or --soil mpm for the soil", file=sys.stderr)
    from softtrack.soil.setup import check_host

    check_host(cfg.soil, cfg.host)
    if cfg.host == "mjwarp" and (cfg.record or cfg.video or cfg.record_soil):
        raise EvaluationInputError("--host mjwarp does not record (--record, --video, --record-soil need the CPU host)")
    if not (cfg.duration > 0 and np.isfinite(cfg.duration)):
        raise EvaluationInputError(f"--duration must be a positive number of seconds, got {cfg.duration}")
    if not (cfg.checkpoint_every_s >= 0 and np.isfinite(cfg.checkpoint_every_s)):
        raise EvaluationInputError(f"--checkpoint-every-s must be >= 0 seconds, got {cfg.checkpoint_every_s}")
    assets.asset_path(assets.G1_MJCF)
    if cfg.policy in ("planner", "mpc"):
        cfg.planner.check()
        if cfg.policy == "mpc":
            cfg.mpc.check()
        if cfg.host != "mujoco":
            raise EvaluationInputError(f"--policy {cfg.policy} runs its trials on the CPU MuJoCo host: use --host mujoco")
        if cfg.action_noise_std > 0:
            raise EvaluationInputError(f"--policy {cfg.policy} takes no --action-noise-std")
    policy, policy_info, teacher = given or make_policy(cfg.policy, cfg.teacher, cfg.soil.device, cfg.planner, cfg.seed,
                                                        cfg.mpc)
    from softtrack.policy.teachers import windows_teacher

    clips = resolve_clips(cfg.clips, windows_teacher(teacher, cfg.teacher))
    if not (cfg.action_noise_std >= 0 and np.isfinite(cfg.action_noise_std)):
        raise EvaluationInputError(f"--action-noise-std must be >= 0, got {cfg.action_noise_std}")
    if cfg.action_noise_std > 0:
        from softtrack.eval.policies import NoisyPolicy

        policy = NoisyPolicy(policy, cfg.action_noise_std, cfg.seed)
        policy_info = {**policy_info, "action_noise_std": cfg.action_noise_std}
    return families, clips, policy, policy_info, teacher


class EvaluationInterrupted(RunError):
    """SIGTERM or SIGINT stopped an evaluation: what it did so far is on disk, marked partial."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class Interruption:
    """Within ``with``: SIGTERM and SIGINT stop the loop after the current step instead of killing it, and
    resume points are written every ``cfg.checkpoint_every_s`` seconds and on the interruption."""

    def __init__(self, cfg: EvaluateConfig, run_path: Path, episodes: list, resumable: bool, note=print):
        self.cfg, self.path, self.episodes, self.resumable, self.note = cfg, run_path, episodes, resumable, note
        self.signum: int | None = None
        self.last = time.monotonic()
        self.saved_at_step: int | None = None
        self.why_not: str | None = None if resumable else "recording runs have no resume point"
        self.said = False

    def __enter__(self):
        self._requests = stop_requests(lambda signum: setattr(self, "signum", signum))
        self._requests.__enter__()
        return self

    def __exit__(self, *exc):
        return self._requests.__exit__(*exc)

    def save(self, runner) -> None:
        if self.resumable and self.saved_at_step == runner.steps_done:
            return
        snap = None
        if self.resumable:
            try:
                snap = runner.snapshot()
            except NotImplementedError as e:  # MPM on a sparse grid (CUDA), a planner recording its trials
                self.resumable, self.why_not = False, str(e)
        if snap is None:  # said once, at the first resume point it could not write
            if not self.said:
                self.said = True
                self.note(f"note: no resume points for this run ({self.why_not}); an interruption keeps a partial "
                          "evaluation only", file=sys.stderr)
            return
        from softtrack.eval import resume

        resume.save(self.path, self.cfg, snap, self.episodes)
        self.saved_at_step = runner.steps_done

    def after_step(self, runner) -> bool:
        every = self.cfg.checkpoint_every_s
        if self.signum is not None:
            self.save(runner)
            return True
        if every > 0 and time.monotonic() - self.last >= every:
            self.save(runner)
            self.last = time.monotonic()
        return False


def run_evaluation(cfg: EvaluateConfig, progress: bool = True, record_soil: bool = False, given=None) -> dict:
    """``given``: (policy, info, teacher) in place of --policy (see ``prepare``)."""
    resume_state = None
    if cfg.resume is not None:
        from softtrack.eval import resume

        resume_state = resume.load(cfg.resume)
        cfg = resume.resumed_config(cfg, resume_state["config"], EvaluateConfig())
    record_soil = record_soil or cfg.record_soil
    families, clips, policy, policy_info, teacher = prepare(cfg, given)
    run = RunDir(cfg.out, "evaluate", cfg)
    from softtrack.policy.teachers import record_identity

    record_identity(run.path / "config.json", teacher)
    tasks = make_tasks(families, clips)
    terrain = build_map(cfg.terrain_seed)
    placer = Placer(terrain, cfg.placement, seed=cfg.seed, keys=[t.stream_key for t in tasks])
    try:
        host, coupling = build_world(cfg.soil, [t.family for t in tasks], placer, cfg.host_threads, record_soil,
                                     drive=teacher.drive, host=cfg.host)
        if coupling is not None:
            write_json(run.path / "soil_readback.json", coupling.soil.describe())
        recorder = None
        episodes = list(resume_state["episodes"]) if resume_state else []  # the episodes ended so far

        def episode_end(rec):
            episodes.append(rec)
            append_jsonl(episodes_log, rec)
            if recorder is not None:
                recorder.episode_end(rec)

        with open(run.log_path("episodes.jsonl"), "w") as episodes_log:
            for rec in episodes:  # a resumed run's episodes before its resume point
                append_jsonl(episodes_log, rec)
            runner = TrackingRunner(tasks, policy, cfg.terminations, ResetNoise() if cfg.reset_noise else None,
                                    cfg.seed, host=host, on_episode_end=episode_end,
                                    placer=placer, coupling=coupling,
                                    obs_noise=ObservationNoise() if cfg.obs_noise else None, depth=cfg.soil.depth,
                                    teacher_view=teacher.observer(len(tasks)))
            if resume_state is not None:
                runner.restore(resume_state["runner"])
            if cfg.record or cfg.video:
                from softtrack.eval.recording import Recorder

                recorder = runner.on_step = Recorder(runner)
            guard = Interruption(cfg, run.path, episodes, resumable=not (cfg.record or cfg.video or record_soil))
            with guard:
                finished = drive(runner, cfg, len(tasks), progress, guard.after_step)
        if not finished:
            partial(cfg, run, tasks, runner, families, policy_info, guard)
        teacher.verify_unchanged()
        with open(run.log_path("placements.jsonl"), "w") as f:
            for rec in placer.receipts:
                append_jsonl(f, rec)
        result = summarize(tasks, runner, families, cfg, policy_info)
        if getattr(policy, "privileged", False):  # the planner: its numbers use the simulator as the model
            result["privileged"] = True
            result["planner"] = policy.summary()
        elif getattr(policy, "mpc", None) is not None:  # --policy mpc: its model, estimate and identification
            result["privileged"] = False
            result["mpc"] = policy.summary()
            if coupling is not None:
                result["mpc"]["identification_truth"] = identification_truth(coupling.soil.describe(), cfg.mpc,
                                                                             result["mpc"])
        if getattr(policy, "parts", None):
            from softtrack.eval.accounting import action_accounting

            T = np.stack([p[0] for p in policy.parts])
            R = np.stack([p[1] for p in policy.parts])
            ep = runner.log.view()["episode"]
            for f in families:
                idx = [i for i, t in enumerate(tasks) if t.family == f]
                result["families"][f]["action_accounting"] = action_accounting(T[:, idx], R[:, idx], ep[:, idx])
        if coupling is not None:
            result["soil"] = coupling.soil.describe()
        result["isolation"] = isolation_receipt(coupling)
        result["terrain"] = {"seed": cfg.terrain_seed, "map_sha256": terrain.digest, "depth_m": cfg.soil.depth,
                             "placements": len(placer.receipts),
                             "fallback_fraction": float(np.mean([r["fallback"] for r in placer.receipts]))}
        if coupling is not None and record_soil:
            tr = coupling.trace
            save_npz(run.path / "soil_trace.npz", t=np.array(tr["t"]), foot_force_n=np.array(tr["foot_force_n"]),
                                sole_z_m=np.array(tr["sole_z_m"]),
                                family=np.array([tasks[e].family for e in coupling.soil_envs]),
                                clip=np.array([tasks[e].clip.name for e in coupling.soil_envs]))
        if recorder is not None:
            recorder.save(run.path, tasks, placer, cfg.soil.backend, cfg.soil.depth)
        write_json(run.path / "evaluation.json", result)
    except EvaluationInterrupted:
        raise  # its receipt says interrupted
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    from softtrack.eval import resume

    resume.remove(run.path)  # finished: nothing to continue (nor a stale point of an earlier, interrupted run)
    run.finish("ok", seed=cfg.seed, assets=assets.receipt(), policy=policy_info,
               resumed_from_step=None if resume_state is None else resume_state["runner"]["steps_done"],
               clips={c.name: c.source for c in clips}, terrain_map_sha256=terrain.digest,
               observation_noise=cfg.obs_noise, isolation=isolation_receipt(coupling))
    result["_runner"] = runner
    result["_coupling"] = coupling
    return result


def drive(runner, cfg: EvaluateConfig, n_tasks: int, progress: bool, after_step) -> bool:
    """Step the runner to the end (progress as a bar on a terminal, a line a minute in a log); False when
    interrupted."""
    total = n_tasks * cfg.duration
    done = runner.steps_done * n_tasks * runner.host.control_dt  # a resumed run's robot-seconds so far
    if progress and not on_terminal():  # a log file: a line a minute, not a bar drawn only at the end
        bar = LogProgress("evaluate", total, "robot-s")
        bar.done = done
        return runner.run(cfg.duration, bar, after_step) is not None
    if progress:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(TextColumn("[bold]evaluate"), BarColumn(),
                      TextColumn("{task.completed:.1f}/{task.total:.1f} robot-s"), TimeRemainingColumn()) as bar:
            tid = bar.add_task("eval", total=total, completed=done)
            return runner.run(cfg.duration, lambda ds: bar.advance(tid, ds), after_step) is not None
    return runner.run(cfg.duration, None, after_step) is not None


def partial(cfg: EvaluateConfig, run: RunDir, tasks, runner, families, policy_info, guard: Interruption) -> None:
    """An interrupted run: evaluation.json from the steps done so far, marked partial; the receipt says
    interrupted; EvaluationInterrupted says how to continue."""
    name = signal.Signals(guard.signum).name
    result = summarize(tasks, runner, families, cfg, policy_info)
    steps = int(round(cfg.duration / runner.host.control_dt))
    can = guard.saved_at_step is not None
    result["partial"] = {"signal": name, "steps_done": runner.steps_done, "steps": steps,
                         "robot_seconds_per_clip": runner.steps_done * runner.host.control_dt,
                         "resume": f"softtrack evaluate --resume {cfg.out}" if can else None,
                         "why_no_resume": None if can else guard.why_not}
    write_json(run.path / "evaluation.json", result)
    run.finish("interrupted", signal=name, steps_done=runner.steps_done)
    raise EvaluationInterrupted(
        f"interrupted by {name} at step {runner.steps_done} of {steps}: a partial evaluation (marked partial) is in "
        f"{run.path / 'evaluation.json'}; " + (f"continue with `softtrack evaluate --resume {cfg.out}`" if can else
                                               f"it cannot be resumed ({guard.why_not}); run it again"),
        guard.signum)


def identification_truth(world: dict, mpc: MPCConfig, summary: dict) -> dict:
    """The MPC's logged scales against the world's, where the world has them (written by the evaluation from the
    world's own soil description after the run; the MPC never reads it): a preset written as the prior's materials
    times a scale (``scaled_from``, ``scale``), or the prior itself (scale 1). Elsewhere: none (the world is not
    a scaling of the prior)."""
    info = world.get("preset") or {}
    name = info.get("preset")
    if world.get("backend") == "surrogate" and name == mpc.prior:
        truth = {"stiffness": 1.0, "damping": 1.0}
    elif world.get("backend") == "surrogate" and info.get("scaled_from") == mpc.prior and "scale" in info:
        truth = {k: float(info["scale"][k]) for k in ("stiffness", "damping")}
    else:
        return {"world": name, "backend": world.get("backend"), "truth": None,
                "note": f"the world is not a scaling of the prior {mpc.prior}: no true scale"}
    want = np.array([truth["stiffness"], truth["damping"], 1.0, 1.0] * 2)  # friction and lateral: unscaled
    rows = []
    for rec in summary.get("identification_log", []):
        sc = np.asarray(rec["scales"])
        rows.append({"t_s": rec["t_s"], "contact_s": rec["contact_s"],
                     "relative_error": (sc / want - 1.0).round(5).tolist(),
                     **({"form": rec["form"]} if "form" in rec else {})})
    out = {"world": name, "truth": truth, "scale_names": summary.get("scale_names"), "log": rows}
    if mpc.identify == "bank":
        out["note"] = ("a bank's scales are its chosen form's: the truth holds for a robot's row where its form is 0 "
                       "(the prior's own)")
    return out


def summarize(tasks, runner, families, cfg, policy_info) -> dict:
    fam_out = {}
    for f in families:
        idx = [i for i, t in enumerate(tasks) if t.family == f]
        fam = pool([runner.stats[i] for i in idx]).summary()
        stats = runner.stats
        fam["clips"] = {tasks[i].clip.name: stats[i].summary() for i in idx}
        recs = [r for r in runner.placer.receipts if r["env"] in idx] if runner.placer else []
        fam["placement"] = {"resets": len(recs), "fallbacks": sum(r["fallback"] for r in recs),
                            "mean_soil_occupancy": float(np.mean([r["soil_occupancy"] for r in recs])) if recs else None}
        fam_out[f] = fam
    return {
        "soil_backend": cfg.soil.backend,
        "observation_noise": cfg.obs_noise,
        "policy": policy_info,
        "seed": cfg.seed,
        "duration_per_clip_s": cfg.duration,
        "clips": {t.clip.name: {"duration_s": t.clip.duration, "source": t.clip.source} for t in tasks},
        "families": fam_out,
        "pooling": "per family, clips pooled through squared errors (sum of squared errors / steps)",
    }
