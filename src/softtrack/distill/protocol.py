"""The protocol on a distilled student: the five gates, and a multi-seed readout beside them.

- Gates (section 10.3, the study's own functions, study.gates.usefulness_gates, thresholds of the
  built-in `report` plan, not loosened): the student against the teacher on the dev clips at the gate
  seed (23), families ground, sand, mud, mixed_rocks, 10 s, observation corruption on.
- Readout (never instead of the gates): the same evaluation at each readout seed (24-31) for both
  policies, paired per seed; the reduction of pooled soil failures 1 - sum(student) / sum(teacher)
  over the seeds with a 95 % bootstrap interval (seeds resampled with replacement, 10,000 draws, a
  fixed generator), and per-seed, per-family root and planar-velocity RMSE.

Writes comparison.json (atomically) and returns it. The reserved windows, the paired seed-41
evaluation and the MPM confirmation follow only for a candidate that passes every gate; a failing
one says so in comparison.json's ``next``.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np

from softtrack.distill.config import DistillConfig
from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.provenance import finished_run, write_json
from softtrack.study.gates import pooled_soil_failures, soil_families, usefulness_gates

BOOTSTRAP_DRAWS = 10_000


def report_gates() -> dict:
    return tomllib.loads(resources.files("softtrack").joinpath("data", "plans", "report.toml").read_text())["gates"]


def bootstrap_reduction(teacher: np.ndarray, student: np.ndarray, draws: int = BOOTSTRAP_DRAWS,
                        seed: int = 0) -> dict:
    """Pooled reduction 1 - sum(student) / sum(teacher) over paired seeds and its 95 % percentile
    interval from resampling the seeds (pairs kept together)."""
    teacher, student = np.asarray(teacher, float), np.asarray(student, float)
    point = None if teacher.sum() == 0 else float(1 - student.sum() / teacher.sum())
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(teacher), size=(draws, len(teacher)))
    t, s = teacher[idx].sum(1), student[idx].sum(1)
    ok = t > 0
    red = 1 - s[ok] / t[ok]
    lo, hi = (np.percentile(red, [2.5, 97.5]).tolist() if len(red) else [None, None])
    return {"reduction": point, "ci95": [lo, hi], "draws": draws, "draws_with_teacher_failures": int(ok.sum()),
            "above_zero": bool(lo is not None and lo > 0)}


def family_numbers(ev: dict) -> dict:
    keep = ("task_failures", "root_rmse_m", "planar_velocity_rmse_mps", "full_references",
            "full_references_with_contact", "robot_seconds", "soil_contact_s")
    return {f: {k: fam.get(k) for k in keep} for f, fam in ev["families"].items()}


def evaluation(cfg: DistillConfig, name: str, policy: str, seed: int, progress: bool) -> dict:
    """One protocol evaluation (dev clips, the protocol's families), kept when already finished."""
    d = cfg.out / "protocol" / f"{name}_s{seed}"
    if finished_run(d) and (d / "evaluation.json").is_file():
        return json.loads((d / "evaluation.json").read_text())
    ecfg = EvaluateConfig(policy=policy, teacher=cfg.teacher, families=cfg.eval_families, clips=("dev",), seed=seed,
                          duration=cfg.eval_duration, out=d, soil=replace(cfg.soil), force=True,
                          host_threads=cfg.host_threads)
    res = run_evaluation(ecfg, progress)
    return {k: v for k, v in res.items() if not k.startswith("_")}


def run_protocol(cfg: DistillConfig, candidate: Path, progress: bool = True) -> dict:
    g = report_gates()
    ev = {}
    for seed in (cfg.gate_seed, *cfg.readout_seeds):
        ev[("teacher", seed)] = evaluation(cfg, "teacher", "teacher", seed, progress)
        ev[("student", seed)] = evaluation(cfg, f"student-{Path(candidate).stem}", str(candidate), seed, progress)
    t23, s23 = ev[("teacher", cfg.gate_seed)]["families"], ev[("student", cfg.gate_seed)]["families"]
    gates = usefulness_gates(t23, s23, g)
    seeds = list(cfg.readout_seeds)
    t_fail = [pooled_soil_failures(ev[("teacher", s)]["families"]) for s in seeds]
    s_fail = [pooled_soil_failures(ev[("student", s)]["families"]) for s in seeds]
    readout = {"seeds": seeds, "teacher_pooled_soil_failures": t_fail, "student_pooled_soil_failures": s_fail,
               "per_seed": {s: {"teacher": family_numbers(ev[("teacher", s)]),
                                "student": family_numbers(ev[("student", s)])} for s in seeds},
               "bar": "paired pooled soil failures at least 20 % below the teacher's, 95 % interval above zero"}
    if seeds:
        b = bootstrap_reduction(np.array(t_fail), np.array(s_fail))
        readout.update(b)
        readout["passes_bar"] = bool(b["reduction"] is not None and b["reduction"] >= 0.20 and b["above_zero"])
    all_pass = all(v["pass"] for v in gates)
    doc = {"what": "the distilled student against the frozen teacher (the student's labels came from the privileged "
                   "planner on training windows only)", "candidate": str(candidate), "gate_seed": cfg.gate_seed,
           "gate_thresholds": g, "gates": gates, "gates_passed": sum(v["pass"] for v in gates), "all_gates_pass": all_pass,
           "pooled_soil_failures": {"teacher": pooled_soil_failures(t23), "student": pooled_soil_failures(s23)},
           "soil_families": soil_families(t23),
           "gate_seed_families": {"teacher": family_numbers(ev[("teacher", cfg.gate_seed)]),
                                  "student": family_numbers(ev[("student", cfg.gate_seed)])},
           "readout": readout,
           "next": ("the reserved windows, the paired seed-41 evaluation and the MPM confirmation (section 10.3)"
                    if all_pass else "none: the candidate fails a gate, so the protocol stops here (the report's rule)")}
    write_json(cfg.out / "protocol" / f"comparison-{Path(candidate).stem}.json", doc)  # each candidate's, kept
    write_json(cfg.out / "comparison.json", doc)  # the newest candidate's
    return doc
