"""The protocol on a distilled student: the five gates, and a multi-seed readout beside them.

- Gates (section 10.3, the study's own functions, study.gates.usefulness_gates, thresholds of the
  built-in `report` plan, not loosened): the student against the teacher on the dev clips at the gate
  seed (23), families ground, sand, mud, mixed_rocks, 10 s, observation corruption on.
- Readout (never instead of the gates): the same evaluation at each readout seed (24-31) for both
  policies, paired per seed, read by `softtrack compare`'s own function (study.compare.compare_policy, one
  implementation): the reduction of pooled soil failures 1 - sum(student) / sum(teacher) over the seeds
  with a 95 % bootstrap interval (seeds resampled with replacement, 10,000 draws, a fixed generator),
  per-seed gates, per-family failures, RMSEs with intervals and time to first failure.

Writes comparison.json (atomically) and returns it. The reserved windows, the paired seed-41
evaluation and the MPM confirmation follow only for a candidate that passes every gate; a failing
one says so in comparison.json's ``next``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from softtrack.distill.config import DistillConfig
from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.provenance import finished_run, write_json
from softtrack.study.compare import compare_policy, load_evaluation, report_gates
from softtrack.study.gates import pooled_soil_failures, soil_families, usefulness_gates

READOUT_BAR = 0.20
"""The readout's bar: pooled soil failures at least this fraction below the teacher's, interval above zero."""


def readout_passes(reduction: float | None, above_zero: bool) -> bool:
    return bool(reduction is not None and reduction >= READOUT_BAR and above_zero)


def family_numbers(ev: dict) -> dict:
    keep = ("task_failures", "root_rmse_m", "planar_velocity_rmse_mps", "full_references",
            "full_references_with_contact", "robot_seconds", "soil_contact_s")
    return {f: {k: fam.get(k) for k in keep} for f, fam in ev["families"].items()}


def evaluation(cfg: DistillConfig, name: str, policy: str, seed: int, progress: bool) -> dict:
    """One protocol evaluation (dev clips, the protocol's families), kept when already finished; with its
    time to first failure per family and clip (from episodes.jsonl) for the readout."""
    d = cfg.out / "protocol" / f"{name}_s{seed}"
    if not (finished_run(d) and (d / "evaluation.json").is_file()):
        ecfg = EvaluateConfig(policy=policy, teacher=cfg.teacher, families=cfg.eval_families, clips=("dev",),
                              seed=seed, duration=cfg.eval_duration, out=d, soil=replace(cfg.soil), force=True,
                              host_threads=cfg.host_threads)
        run_evaluation(ecfg, progress)
    return load_evaluation(d, cfg.eval_duration)


def run_protocol(cfg: DistillConfig, candidate: Path, progress: bool = True) -> dict:
    g = report_gates()
    ev = {}
    for seed in (cfg.gate_seed, *cfg.readout_seeds):
        ev[("teacher", seed)] = evaluation(cfg, "teacher", "teacher", seed, progress)
        ev[("student", seed)] = evaluation(cfg, f"student-{Path(candidate).stem}", str(candidate), seed, progress)
    t23, s23 = ev[("teacher", cfg.gate_seed)]["families"], ev[("student", cfg.gate_seed)]["families"]
    gates = usefulness_gates(t23, s23, g)
    seeds = list(cfg.readout_seeds)
    readout = {"seeds": seeds, "bar": "paired pooled soil failures at least 20 % below the teacher's, 95 % interval "
                                      "above zero"}
    if seeds:  # `softtrack compare`'s readout, the one implementation
        c = compare_policy({s: ev[("teacher", s)] for s in seeds}, {s: ev[("student", s)] for s in seeds}, g)
        pf = c["pooled_soil_failures"]
        readout.update({"teacher_pooled_soil_failures": pf["baseline"], "student_pooled_soil_failures": pf["candidate"],
                        "reduction": pf["reduction"], "ci95": pf["ci95"], "draws": pf["draws"],
                        "above_zero": pf["above_zero"], "comparison": c})
        readout["passes_bar"] = readout_passes(pf["reduction"], pf["above_zero"])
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
