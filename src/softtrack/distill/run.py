"""`softtrack distill`: DAgger from the privileged planner into the bounded residual, then the protocol.

    for round r = 0 .. rounds - 1:
        for each family: a label chunk (labels.py): the acting policy (round 0: the planner; later:
            the student of round r - 1) runs the TRAINING clips; the planner labels every state
        fit (fit.py) a fresh residual on every label of rounds 0 .. r, held-out windows apart
        checkpoint checkpoints/round{r}.pt (softtrack-residual-v1 format: `softtrack evaluate
            --policy checkpoints/round{r}.pt` runs it)
    protocol (protocol.py): the five gates at --gate-seed, the multi-seed readout

Pre-registered: plan.json (every option, its hash, the clips' names and sources) is written before
any label; --resume refuses a run whose options differ. Every chunk, fit and evaluation is written
atomically and recorded with its SHA256 in distill.json, so an interrupted run repeats only the
part it was in. Label files stay in the run directory (runs/ is not in git).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from softtrack.distill.config import CHAIN_SEED_STRIDE, DistillConfig, DistillInputError
from softtrack.distill.fit import fit
from softtrack.distill.labels import LABEL_FILE, LabelingPolicy
from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.eval.policies import ResidualPolicy
from softtrack.hashing import sha256_file, sha256_json
from softtrack.planner.sampling import PlannerPolicy
from softtrack.policy.checkpoint import CHECKPOINT_FORMAT, build_actor, load_checkpoint, save_bytes
from softtrack.provenance import git_revision, versions, write_json

STATE_FILE = "distill.json"


def registration(cfg: DistillConfig, clips) -> dict:
    options = json.loads(json.dumps(asdict(cfg), default=str))
    for k in ("out", "resume", "protocol", "host_threads"):  # where, whether and how fast: not what is registered
        options.pop(k)
    if cfg.labels_from is not None:
        other = json.loads((Path(cfg.labels_from) / STATE_FILE).read_text())
        options["labels_from_chunks"] = [c["labels_sha256"] for r in other["rounds"] for c in r["chunks"]]
    return {"what": "softtrack distill: the planner's corrections (privileged) distilled into the residual",
            "options": options, "options_sha256": sha256_json(options),
            "clips": {c.name: c.source for c in clips}, "registered_unix": time.time(), "git": git_revision()}


def register(cfg: DistillConfig, clips) -> dict:
    """Write plan.json (a new run) or check it (``--resume``); returns the state of distill.json."""
    out = cfg.out
    plan = registration(cfg, clips)
    plan_file, state_file = out / "plan.json", out / STATE_FILE
    if plan_file.exists():
        if not cfg.resume:
            raise DistillInputError(f"--out {out} already holds a distillation run; add --resume to continue it "
                                    "or give another --out")
        old = json.loads(plan_file.read_text())
        if old["options_sha256"] != plan["options_sha256"]:
            defaults = json.loads(json.dumps(asdict(DistillConfig()), default=str))
            changed = sorted(k for k in plan["options"]
                             if not _same(old["options"].get(k, _MISSING), plan["options"][k], defaults.get(k)))
            if not changed:
                pass  # only settings added since, at their defaults
            elif changed == ["rounds"] and plan["options"]["rounds"] > old["options"]["rounds"]:
                # DAgger goes on: more rounds extend a registered run (recorded); nothing else may change
                old.setdefault("extensions", []).append({"rounds": [old["options"]["rounds"], plan["options"]["rounds"]],
                                                         "unix": time.time(), "git": git_revision()})
                old["options"]["rounds"] = plan["options"]["rounds"]
                old["options_sha256"] = sha256_json(old["options"])
                write_json(plan_file, old)
            else:
                raise DistillInputError(f"--resume {out}: the options differ from the registered ones "
                                        f"({', '.join(changed)}); a registered run continues with its own options "
                                        "(only --rounds may grow)")
        return json.loads(state_file.read_text()) if state_file.exists() else {"rounds": []}
    if cfg.resume:
        raise DistillInputError(f"--resume: {out} holds no distillation run (no plan.json)")
    if out.exists() and any(out.iterdir()):
        raise DistillInputError(f"--out {out} exists and is not empty; give a new directory")
    out.mkdir(parents=True, exist_ok=True)
    write_json(plan_file, plan)
    write_json(out / "config.json", cfg)
    return {"rounds": []}


_MISSING = object()


def _same(old, new, default) -> bool:
    """A registered option equals the new one; a setting added to the code after the registration (absent
    from it) counts as equal when the new value is its default, so a new option cannot lock a run out."""
    if old is _MISSING:
        return new == default
    if isinstance(old, dict) and isinstance(new, dict):
        d = default if isinstance(default, dict) else {}
        return all(_same(old.get(k, _MISSING), v, d.get(k)) for k, v in new.items()) and set(old) <= set(new)
    return old == new


def save_state(cfg: DistillConfig, state: dict) -> None:
    state["versions"] = versions()
    write_json(cfg.out / STATE_FILE, state)


def label_chunk(cfg: DistillConfig, teacher, actor, r: int, family: str, clips, progress: bool) -> dict:
    """One chunk: run the acting policy on the training clips of one family, labelled by the planner."""
    from softtrack.provenance import save_npz

    d = cfg.out / "labels" / f"round{r}_{family}"
    student = ResidualPolicy.with_actor(actor, teacher, {"distill_round": r})
    planners = [PlannerPolicy(teacher, cfg.planner, cfg.seed + r + CHAIN_SEED_STRIDE * i) for i in range(cfg.chains)]
    lab = LabelingPolicy(student, planners, expert_acts=(r == 0), center=cfg.label_center)
    ecfg = EvaluateConfig(policy="distill-labeling", teacher=cfg.teacher, families=(family,), clips=cfg.clips,
                          seed=cfg.seed + r, duration=cfg.seconds, out=d, soil=cfg.soil, planner=cfg.planner, force=True,
                          host_threads=cfg.host_threads)
    t0 = time.perf_counter()
    res = run_evaluation(ecfg, progress, given=(lab, lab.info(), teacher))
    wall = time.perf_counter() - t0
    arrays = lab.arrays([c.name for c in clips])
    save_npz(d / LABEL_FILE, **arrays)
    fam = res["families"][family]
    n = len(arrays["label"])
    return {"round": r, "family": family, "dir": str(d.relative_to(cfg.out)), "acting": lab.info()["acting"],
            "labels": n, "labels_sha256": sha256_file(d / LABEL_FILE), "wall_s": wall, "labels_per_s": n / wall,
            "failures": fam["task_failures"], "robot_seconds": fam["robot_seconds"],
            "root_rmse_m": fam["root_rmse_m"], "planar_velocity_rmse_mps": fam["planar_velocity_rmse_mps"],
            "planner": res["planner"]}


def imported_rounds(cfg: DistillConfig) -> list[dict]:
    """The label chunks of another run (--labels-from) as this run's first rounds, without their fits:
    each chunk keeps its file (an absolute path) and SHA256 and says where it came from."""
    src = Path(cfg.labels_from).resolve()
    other = json.loads((src / STATE_FILE).read_text())
    rounds = []
    for r in other["rounds"][:cfg.rounds]:
        chunks = [{**c, "dir": str(src / c["dir"]), "imported_from": str(src)} for c in r["chunks"]]
        rounds.append({"round": r["round"], "chunks": chunks, "imported_from": str(src)})
    if not rounds:
        raise DistillInputError(f"--labels-from {src}: no labelled round there")
    return rounds


def load_labels(cfg: DistillConfig, chunks: list[dict]) -> dict[str, np.ndarray]:
    parts = []
    for c in chunks:
        path = cfg.out / c["dir"] / LABEL_FILE
        if sha256_file(path) != c["labels_sha256"]:
            raise DistillInputError(f"{path} does not match the SHA256 recorded in {STATE_FILE}; it changed after "
                                    "it was written; start a new run")
        with np.load(path) as z:
            parts.append({k: z[k] for k in ("inputs", "label", "clip")})
    return {k: np.concatenate([p[k] for p in parts]) for k in ("inputs", "label", "clip")}


def checkpoint(cfg: DistillConfig, teacher, actor, r: int, chunks: list[dict], fitted: dict) -> tuple[Path, str]:
    from softtrack.env.observations import ACTOR_SIZE

    path = cfg.out / "checkpoints" / f"round{r}.pt"
    path.parent.mkdir(exist_ok=True)
    sha = save_bytes({"format": CHECKPOINT_FORMAT, "residual": actor.residual_state(), "critic": {}, "rollout": 0,
                      "teacher": cfg.teacher, "teacher_sha256": teacher.sha256,
                      "teacher_tensor_digest": actor.teacher_digest, "teacher_ankle_offset": 0.0,
                      "actor_inputs": ACTOR_SIZE, "profile": "distill",
                      "distill": {"round": r, "labels": [{k: c[k] for k in ("dir", "labels", "labels_sha256")}
                                                         for c in chunks],
                                  "clips": list(cfg.clips), "families": list(cfg.families),
                                  "planner": asdict(cfg.planner), "chains": cfg.chains,
                                  "label_center": cfg.label_center,
                                  "heldout_loss": fitted["heldout"]["loss"]}}, path)
    return path, sha


def run_distill(cfg: DistillConfig, progress: bool = True) -> dict:
    from softtrack.motion.library import resolve_clips
    from softtrack.policy.teachers import load_teacher, record_identity, windows_teacher

    cfg.check()
    teacher = load_teacher(cfg.teacher)
    clips = resolve_clips(cfg.clips, windows_teacher(teacher, cfg.teacher))
    state = register(cfg, clips)
    record_identity(cfg.out / "config.json", teacher)
    say = print if progress else (lambda *a, **k: None)
    actor = build_actor(teacher.torch_module(), seed=cfg.seed)  # round 0's student is the teacher itself
    if cfg.labels_from is not None and not state["rounds"]:
        state["rounds"] = imported_rounds(cfg)
        save_state(cfg, state)
    for r in range(cfg.rounds):
        if r < len(state["rounds"]) and state["rounds"][r].get("checkpoint"):
            rec = state["rounds"][r]
            ck = load_checkpoint(cfg.out / rec["checkpoint"])
            if sha256_file(cfg.out / rec["checkpoint"]) != rec["checkpoint_sha256"]:
                raise DistillInputError(f"{rec['checkpoint']} does not match {STATE_FILE}; start a new run")
            actor.load_residual(ck["residual"])
            say(f"round {r}: kept (checkpoint {rec['checkpoint']})")
            continue
        if r == len(state["rounds"]):
            state["rounds"].append({"round": r, "chunks": []})
        rec = state["rounds"][r]
        for family in cfg.families:
            if any(c["family"] == family for c in rec["chunks"]):
                continue
            say(f"round {r}: labelling {family} ({'planner' if r == 0 else 'student'} acting, "
                f"{len(clips)} training clips x {cfg.seconds:g} s)")
            c = label_chunk(cfg, teacher, actor, r, family, clips, progress)
            rec["chunks"].append(c)
            save_state(cfg, state)
            say(f"  {c['labels']} labels in {c['wall_s']:.0f} s ({c['labels_per_s']:.1f}/s); acting policy's failures "
                f"{c['failures']} in {c['robot_seconds']:.0f} robot-s")
        chunks = [c for rr in state["rounds"][:r + 1] for c in rr["chunks"]]
        data = load_labels(cfg, chunks)
        base = np.array([n.split("@")[0] for n in data["clip"]])
        held_out = np.isin(base, cfg.holdout)
        student = build_actor(teacher.torch_module(), seed=cfg.seed)
        fitted = fit(student, data["inputs"], data["label"], ~held_out, held_out, cfg.epochs, cfg.batch, cfg.lr,
                     cfg.weight_decay, cfg.seed + 1000 * r, select=cfg.select)
        student.verify_teacher(f"distillation round {r}")
        path, sha = checkpoint(cfg, teacher, student, r, chunks, fitted)
        rec.update({"fit": fitted, "checkpoint": str(path.relative_to(cfg.out)), "checkpoint_sha256": sha,
                    "labels_total": int(len(data["label"]))})
        save_state(cfg, state)
        h = fitted["heldout"]
        say(f"round {r}: fit on {fitted['held_in_labels']} labels in {fitted['fit_s']:.0f} s; held-out loss "
            f"{h['loss'] if h['loss'] is None else round(h['loss'], 5)} (zero correction {h['zero_loss']}), "
            f"R^2 legs {h['r2_legs']}")
        actor = student
    final = cfg.out / state["rounds"][-1]["checkpoint"]
    state["final_checkpoint"] = str(final.relative_to(cfg.out))
    state["final_checkpoint_sha256"] = sha256_file(final)
    save_state(cfg, state)
    if cfg.protocol:
        from softtrack.distill.protocol import run_protocol

        state["protocol"] = run_protocol(cfg, final, progress)
        save_state(cfg, state)
    from softtrack.distill.page import write_page

    state["page"] = str(write_page(cfg.out))
    return state

