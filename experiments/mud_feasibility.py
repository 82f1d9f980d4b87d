"""Is a full mud reference reachable at all? A direct search for leg corrections, no learning.

Gate 5 asks for one full reference in every soil family; in surrogate mud the teacher falls 0.6-2.4 s
after reference time zero, on every dev clip. This probe asks whether any correction of the residual's
own size (at most 1.0 normalized action on each leg joint, the residual's bound) keeps the teacher up
for the whole clip. It searches with the cross-entropy method (CEM: sample candidates from a diagonal
Gaussian, keep the best, refit) over one of two small families of corrections added to the teacher's
mean action on the twelve leg joints:

- ``open``: piecewise constant in time, one offset per leg joint per --segment seconds;
- ``feedback``: a constant offset plus linear feedback on the pelvis orientation error the teacher sees
  (the first column of R_robot^T R_ref, two components) and the pelvis angular velocity (roll, pitch);
- ``actor``: 0.75 tanh(offset + linear feedback) on what the residual's actor sees (projected gravity x, y
  and pelvis angular velocity x, y, the newest history sample): a correction the residual's extra branch
  can represent exactly, so ``--checkpoint-from START.pt --checkpoint-out OUT.pt`` writes the search's
  final mean as a residual checkpoint for `softtrack evaluate --policy OUT.pt` (and `train --init`).

The score is the mean, over every (--families, --clips, --seeds) condition, of the first episode's age
as a fraction of min(clip length, --cap): mud alone by default; with ground in the set a correction that
costs the teacher's rigid-ground tracking scores lower. --symmetric mirrors the left leg's row onto the
right leg (half the parameters, a left-right symmetric balance correction).

Each generation runs its candidates --batch at a time, each batch in a fresh evaluation world with the
same seed, so slot e of every batch meets the same placement and observation noise in every generation
(common random numbers); a candidate runs from reference time zero until its first episode ends. Its
score is that episode's age (s), the clip's length if it reached the reference end. A search that finds no candidate reaching
the end does not prove that none exists; one that finds it shows that the residual's class can.

    python experiments/mud_feasibility.py --clips dev:dev0_5s --mode open --generations 30 --out mud_open.json
    python experiments/mud_feasibility.py --clips train --cap 6 --mode actor --checkpoint-from runs/train/checkpoints/start.pt \\
        --checkpoint-out mud_actor.pt --out mud_actor.json

Journal entries:
    docs/journal/2026-12-19-full-mud-reference-search.md
    docs/journal/2026-12-20-learner-or-training-windows.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from softtrack.env.observations import ObservationNoise
from softtrack.env.reference import EnvTask
from softtrack.env.terminations import TerminationConfig
from softtrack.eval.rollout import TrackingRunner
from softtrack.motion.library import resolve_clips
from softtrack.policy.residual import BASE_BOUND, EXTRA_BOUND
from softtrack.policy.teachers import load_teacher
from softtrack.provenance import write_json
from softtrack.robot import G1Spec
from softtrack.soil.config import SoilConfig
from softtrack.soil.setup import build_world
from softtrack.teacher import OBS_SLICES as S
from softtrack.terrain.families import FAMILIES
from softtrack.terrain.map import build_map
from softtrack.terrain.placement import PlacementConfig, Placer

N_FEEDBACK = 4  # orientation error (2) and pelvis angular velocity roll / pitch (2)
LEG_BOUND = BASE_BOUND + EXTRA_BOUND  # the residual's total bound on a leg joint (policy/residual.py)


def actor_feedback(inp) -> np.ndarray:
    """(n, 4): pelvis-frame gravity x, y and angular velocity x, y as the residual's actor sees them (the newest
    sample of its history: the same noise as the teacher's observation)."""
    from softtrack.env.observations import PROPRIO_CLIP, gravity_in_body

    g = gravity_in_body(inp.qpos[:, 3:7]) + inp.gravity_noise
    f = np.concatenate([g[:, 0:2], inp.teacher[:, S["base_ang_vel"]][:, 0:2]], axis=1)
    return np.clip(f, -PROPRIO_CLIP, PROPRIO_CLIP)  # as History.flat clips it


class Corrected:
    """The teacher's mean action plus candidate e's leg correction in environment e."""

    def __init__(self, teacher, params: np.ndarray, mode: str, segment_steps: int, legs: np.ndarray):
        self.teacher, self.params, self.mode = teacher, params, mode
        self.segment_steps, self.legs = segment_steps, legs
        self.steps = None

    def start(self, n: int) -> None:
        self.steps = np.zeros(n, dtype=np.int64)

    def reset(self, e: int) -> None:
        self.steps[e] = 0

    def __call__(self, inp) -> np.ndarray:
        a = self.teacher.act(inp.teacher)
        n = len(a)
        if len(self.params) != n:  # one candidate for every environment (evaluation)
            self.params = np.broadcast_to(self.params[:1], (n, *self.params.shape[1:]))
        if self.mode == "open":
            k = np.minimum(self.steps // self.segment_steps, self.params.shape[1] - 1)
            corr = self.params[np.arange(n), k]
        elif self.mode == "actor":
            f = actor_feedback(inp)
            corr = EXTRA_BOUND * np.tanh(np.einsum("njf,nf->nj", self.params[:, :, 1:], f) + self.params[:, :, 0])
        else:
            # R_robot^T R_ref's first two columns, row-major: entries (2,0) and (2,1) are the small-angle
            # pitch and roll errors (-w_y, w_x)
            ori = inp.teacher[:, S["motion_ref_ori_b"]][:, [4, 5]]
            ang = inp.teacher[:, S["base_ang_vel"]][:, 0:2]
            feats = np.concatenate([np.ones((n, 1)), ori, ang], axis=1)  # (n, 1 + N_FEEDBACK)
            corr = np.einsum("njf,nf->nj", self.params, feats)
        a[:, self.legs] += np.clip(corr, -LEG_BOUND, LEG_BOUND)
        self.steps += 1
        return a


def first_episode_ages(teacher, clip, params, mode, segment_steps, legs, seed, soil, batch: int = 8,
                       horizon: float | None = None, family: str = "mud") -> np.ndarray:
    """Age (s) at which each candidate's first episode ends from reference time zero in ``family`` (the clip's length
    if it reaches the reference end; ``horizon``: stop at this age). Candidates run ``batch`` at a time, each
    batch in a fresh world with the same seed (environment e of every batch meets the same placement and
    noise); a batch must leave free tiles of its family for the resets that follow a failure."""
    return np.concatenate([_batch_ages(teacher, clip, params[i:i + batch], mode, segment_steps, legs, seed, soil,
                                       horizon or clip.duration, family)
                           for i in range(0, len(params), batch)])


def _batch_ages(teacher, clip, params, mode, segment_steps, legs, seed, soil, horizon, family) -> np.ndarray:
    n = len(params)
    tasks = [EnvTask(family, clip) for _ in range(n)]
    placer = Placer(build_map(0), PlacementConfig(), seed=seed)
    host, coupling = build_world(soil, [t.family for t in tasks], placer, 1, False, drive=teacher.drive)
    policy = Corrected(teacher, params, mode, segment_steps, legs)
    runner = TrackingRunner(tasks, policy, TerminationConfig(), None, seed, host=host,
                            placer=placer, coupling=coupling, obs_noise=ObservationNoise(), depth=soil.depth)
    ages = np.full(n, np.nan)
    for _ in range(int(round(horizon / host.control_dt)) + 1):
        before = runner.ep_index.copy()
        runner.step()
        for e in np.flatnonzero((runner.ep_index > before) & np.isnan(ages)):
            s = runner.episode_stats[e]  # the runner has reset it; its first episode's end is in its stats
            ages[e] = s.failure_ages_s[0] if s.task_failures else clip.duration
        if not np.isnan(ages).any():
            break
    ages[np.isnan(ages)] = horizon
    return ages


def mirror_expand(left: np.ndarray) -> np.ndarray:
    """(6, 5) left-leg rows (offset, gravity x, y, angular velocity x, y) -> (12, 5), the right leg mirrored in
    the sagittal plane: a roll or yaw joint's angle changes sign, and so do gravity y and angular velocity x."""
    names = [n for n, leg in zip(G1Spec().joint_names, G1Spec().leg_mask) if leg]
    assert [n.replace("left_", "") for n in names[:6]] == [n.replace("right_", "") for n in names[6:]], names
    joint_sign = np.array([-1.0 if ("roll" in n or "yaw" in n) else 1.0 for n in names[:6]])
    value_sign = np.array([1.0, 1.0, -1.0, -1.0, 1.0])
    return np.concatenate([left, joint_sign[:, None] * left * value_sign[None, :]])


def write_checkpoint(start: Path, params: np.ndarray, out: Path, legs: np.ndarray, lift: float = 20.0) -> Path:
    """An ``actor``-mode correction (12 leg joints x (offset + 4 gains)) as the extra branch of a residual
    checkpoint: four hidden units of each layer carry the four feedback values, lifted by ``lift`` so SiLU
    passes them unchanged (SiLU(x) = x (1 - e^-x) for x > 0: a relative error of 4e-8 at x ~ 20 for inputs
    of size ~ 1; the others stay zero), and the output layer maps them to offset + gains; the base branch
    stays at zero. ``start``: a start checkpoint of `softtrack train` (zero correction)."""
    import torch

    from softtrack.env.observations import HISTORY_LENGTH, HISTORY_TERMS
    from softtrack.policy.checkpoint import load_checkpoint

    ck = load_checkpoint(start, "--checkpoint-from")  # tensors only, its format and parts checked
    ex = ck["residual"]["extra"]
    if any(float(v.abs().max()) for k, v in ex.items() if k.startswith("4.")) or any(
            float(v.abs().max()) for v in ck["residual"]["base"].values() if v.dim() and v.shape[0] == 29):
        raise SystemExit(f"{start}: not a start checkpoint (its output layers are not zero)")
    cols, offset = {}, 0
    for name, d in HISTORY_TERMS:  # the history is term-major, oldest sample first: the newest sample's columns
        cols[name] = offset + (HISTORY_LENGTH - 1) * d
        offset += HISTORY_LENGTH * d
    feat = [cols["gravity"], cols["gravity"] + 1, cols["base_ang_vel"], cols["base_ang_vel"] + 1]
    for k in ("0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias"):
        ex[k].zero_()
    for j, c in enumerate(feat):
        ex["0.weight"][j, c] = 1.0
        ex["0.bias"][j] = lift
        ex["2.weight"][j, j] = 1.0  # SiLU(x + lift) ~ x + lift, passed on as is
    p = torch.as_tensor(params, dtype=torch.float32)  # (12, 5): offset, gains
    ex["4.weight"][legs, :4] = p[:, 1:]
    ex["4.bias"][legs] = p[:, 0] - lift * p[:, 1:].sum(1)
    ck["rollout"] = 0
    torch.save(ck, out)
    return out


def evaluate_correction(teacher, params: np.ndarray, mode: str, segment_steps: int, legs, seed: int, out: Path) -> dict:
    """`softtrack evaluate`'s protocol run (dev clips, ground / sand / mud / mixed + rocks, 10 s each, the
    surrogate) with one correction in every environment: evaluation.json in ``out``, as for any policy."""
    from softtrack.eval import evaluate as ev

    def make_policy(name, teacher_spec=None, device="cpu"):
        return Corrected(teacher, params[None], mode, segment_steps, legs), {"policy": f"direct search ({mode})",
                                                                             **teacher.info()}, teacher

    real, ev.make_policy = ev.make_policy, make_policy
    try:
        cfg = ev.EvaluateConfig(families=("ground", "sand", "mud", "mixed_rocks"), clips=("dev",), seed=seed,
                                duration=10.0, out=out, soil=SoilConfig(backend="surrogate"), force=True)
        return ev.run_evaluation(cfg, progress=False)
    finally:
        ev.make_policy = real


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", nargs="+", default=["dev:dev0_5s"],
                    help="windows (SET:WINDOW) or a window set, as `softtrack evaluate --clips`")
    ap.add_argument("--cap", type=float, default=None, help="score survival up to this many seconds per clip "
                                                            "(default: each clip's length)")
    ap.add_argument("--mode", choices=("open", "feedback", "actor"), default="open",
                    help="open: piecewise-constant offsets; feedback: offset + linear orientation-error feedback; "
                         "actor: 0.75 tanh(offset + feedback on the actor's gravity and angular velocity)")
    ap.add_argument("--segment", type=float, default=0.5, help="open mode: seconds per constant piece")
    ap.add_argument("--population", type=int, default=32, help="candidates per generation (environments)")
    ap.add_argument("--elite", type=int, default=8, help="best candidates the next Gaussian is fitted to")
    ap.add_argument("--generations", type=int, default=30)
    ap.add_argument("--std", type=float, default=0.3, help="initial std of every parameter")
    ap.add_argument("--families", nargs="+", default=["mud"], choices=FAMILIES,
                    help="terrain families every candidate runs in (each clip in each)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[23],
                    help="evaluation seeds (placement, observation noise); every candidate runs under each")
    ap.add_argument("--symmetric", action="store_true",
                    help="feedback/actor modes: the right leg's row is the left's mirrored (roll and yaw joints and "
                         "the lateral feedback values change sign): half the parameters")
    ap.add_argument("--batch", type=int, default=8, help="candidates per world (the map has 16 mud tiles)")
    ap.add_argument("--checkpoint-from", type=Path, default=None,
                    help="actor mode: a start checkpoint of `softtrack train` to write the final mean into")
    ap.add_argument("--checkpoint-out", type=Path, default=None, help="actor mode: the checkpoint to write")
    ap.add_argument("--params-from", type=Path, default=None,
                    help="an earlier search's JSON: start from its final mean (with --generations 0: only the re-runs "
                         "and evaluations below, on that mean)")
    ap.add_argument("--rerun-seeds", type=int, nargs="*", default=[],
                    help="then re-run the final mean and the teacher in --batch slots at each of these seeds (fresh "
                         "noise and placement) and count the first episodes that reach the horizon")
    ap.add_argument("--evaluate-seeds", type=int, nargs="*", default=[],
                    help="then evaluate the final mean as `softtrack evaluate` does (dev clips, four families, 10 s) "
                         "at these seeds, into OUT's folder eval_<name>/s<seed>")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    if not 0 < a.elite < a.population:
        raise SystemExit("--elite must be between 0 and --population")
    if (a.checkpoint_from is None) != (a.checkpoint_out is None) or (a.checkpoint_from and a.mode != "actor"):
        raise SystemExit("--checkpoint-from and --checkpoint-out go together, in --mode actor")
    teacher = load_teacher(None)
    clips = resolve_clips(tuple(a.clips), teacher.name)
    soil = SoilConfig(backend="surrogate")
    legs = np.flatnonzero(G1Spec().leg_mask)
    control_dt = 0.02
    segment_steps = max(1, int(round(a.segment / control_dt)))
    if a.symmetric and a.mode == "open":
        raise SystemExit("--symmetric is for the feedback and actor modes")
    horizon = {c.name: min(c.duration, a.cap or c.duration) for c in clips}
    n_rows = len(legs) // 2 if a.symmetric else len(legs)
    shape = ((n_rows, 1 + N_FEEDBACK) if a.mode in ("feedback", "actor")
             else (int(np.ceil(max(horizon.values()) / (segment_steps * control_dt))), len(legs)))
    expand = mirror_expand if a.symmetric else (lambda p: p)
    conditions = [(f, c, sd) for f in a.families for c in clips for sd in a.seeds]
    rng = np.random.default_rng([a.seeds[0], 0xCE])
    mean, std = np.zeros(shape), np.full(shape, a.std)
    if a.params_from:  # start from (or, with --generations 0, only re-run) an earlier search's final mean
        mean = np.asarray(json.loads(a.params_from.read_text())["mean"])[:shape[0]]
        if mean.shape != shape:
            raise SystemExit(f"--params-from {a.params_from}: its mean has shape {mean.shape}, this search needs {shape}")
    history = []
    best = {"score": -1.0}

    def summary() -> dict:
        return {"clips": {c.name: c.duration for c in clips}, "horizon_s": horizon, "mode": a.mode,
                "segment_s": a.segment, "population": a.population, "elite": a.elite, "std0": a.std,
                "seeds": a.seeds, "families": a.families, "symmetric": a.symmetric,
                "params_from": str(a.params_from) if a.params_from else None, "soil": "surrogate (default)",
                "leg_bound": LEG_BOUND, "history": history, "best": best, "mean": expand(mean).tolist(),
                "std": std.tolist()}

    out = summary()
    for g in range(a.generations):
        t0 = time.time()
        params = mean + std * rng.standard_normal((a.population, *shape))
        params[0] = 0.0 if g == 0 else mean  # the teacher itself first, then the current mean
        full_params = np.stack([expand(p) for p in params])
        ages = {f"{f}/{c.name}/{sd}": np.minimum(first_episode_ages(
            teacher, c, full_params, a.mode, segment_steps, legs, sd, soil, a.batch, horizon[c.name], f),
            horizon[c.name]) for f, c, sd in conditions}
        frac = np.mean([ages[f"{f}/{c.name}/{sd}"] / horizon[c.name] for f, c, sd in conditions], axis=0)
        order = np.argsort(-frac, kind="stable")
        elite = params[order[:a.elite]]
        mean, std = elite.mean(0), np.maximum(elite.std(0), 0.02)
        if frac[order[0]] > best["score"]:
            best = {"score": float(frac[order[0]]), "generation": g, "params": expand(params[order[0]]).tolist()}
        full = {k: int((v >= horizon[k.split("/")[1]]).sum()) for k, v in ages.items()}
        history.append({"generation": g, "ages_s": {c: v.round(3).tolist() for c, v in ages.items()},
                        "first_is": "teacher" if g == 0 else "mean", "first_score": float(frac[0]),
                        "first_ages_s": {c: float(v[0]) for c, v in ages.items()},
                        "best_score": float(frac[order[0]]), "elite_mean_score": float(frac[order[:a.elite]].mean()),
                        "reached_horizon": full, "wall_s": round(time.time() - t0, 1)})
        h = history[-1]
        print(f"gen {g:3d}: first ({h['first_is']}) {h['first_score']:.3f} "
              f"({' '.join(f'{v:.2f}' for v in h['first_ages_s'].values())} s), best {h['best_score']:.3f}, "
              f"elite mean {h['elite_mean_score']:.3f}, median {np.median(frac):.3f}, reached the horizon "
              f"{sum(full.values())} [{h['wall_s']} s]", flush=True)
        out = summary()
        write_json(a.out, out)
    if a.rerun_seeds:  # the final mean and the teacher, each in --batch slots per seed: fresh noise and placement
        rerun = {}
        for f, c in [(f, c) for f in a.families for c in clips]:
            for label, p in (("teacher", np.zeros_like(mean)), ("mean", mean)):
                ages = np.concatenate([first_episode_ages(teacher, c, np.repeat(expand(p)[None], a.batch, 0), a.mode,
                                                          segment_steps, legs, sd, soil, a.batch, horizon[c.name], f)
                                       for sd in a.rerun_seeds])
                rerun[f"{f}/{c.name}/{label}"] = {"ages_s": ages.round(3).tolist(),
                                                  "reached_horizon": int((ages >= horizon[c.name]).sum()),
                                                  "runs": len(ages)}
                print(f"re-run {f} {c.name} {label}: reached the horizon in {rerun[f'{f}/{c.name}/{label}']['reached_horizon']}"
                      f" of {len(ages)}, median {np.median(ages):.2f} s", flush=True)
        out["rerun"] = {"seeds": a.rerun_seeds, "slots_per_seed": a.batch, "results": rerun}
        write_json(a.out, out)
    if a.checkpoint_out:
        write_checkpoint(a.checkpoint_from, expand(mean), a.checkpoint_out, legs)
        out["checkpoint"] = str(a.checkpoint_out)
        write_json(a.out, out)
        print(f"wrote {a.checkpoint_out}: the final mean as a residual checkpoint")
    for sd in a.evaluate_seeds:
        res = evaluate_correction(teacher, expand(mean), a.mode, segment_steps, legs, sd,
                                  a.out.parent / f"eval_{a.out.stem}" / f"s{sd}")
        fam = res["families"]
        out.setdefault("evaluations", {})[str(sd)] = {f: {k: fam[f][k] for k in (
            "task_failures", "root_rmse_m", "planar_velocity_rmse_mps", "full_references_with_contact")} for f in fam}
        print(f"evaluated at seed {sd}: failures " + ", ".join(f"{f} {fam[f]['task_failures']}" for f in fam))
        write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
