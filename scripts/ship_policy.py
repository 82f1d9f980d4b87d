"""Ship a trained residual in the package as a named policy (src/softtrack/data/policies/NAME.pt
and NAME.json), so that `softtrack evaluate --policy NAME` works on a fresh clone.

The shipped file is the checkpoint's residual without its critic (a few hundred kB instead of
several MB; `--init NAME.pt` then starts a fresh critic). NAME.json records where it came from:
the source checkpoint's SHA256 and training config, the code revision, the teacher's SHA256,
the start and candidate evaluations it was judged on (per family) and the five usefulness gates
recomputed from them, each with its verdict. A candidate that fails a gate ships labelled so.

    python scripts/ship_policy.py runs/x/checkpoints/final.pt --name soil-residual-v1 \\
        --start-eval runs/teacher/evaluation.json --candidate-eval runs/x_eval/evaluation.json \\
        --command "softtrack train ..." --note "..."
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from softtrack.hashing import sha256_file
from softtrack.policy.checkpoint import CHECKPOINT_FORMAT, SHIPPED_DIR, load_checkpoint, save_bytes
from softtrack.provenance import git_revision, write_json
from softtrack.study.gates import usefulness_gates

REPORT_GATES = {"soil_failure_reduction": 0.20, "ground_failures_max": 0, "rmse_regression_tolerance": 0.0,
                "exposure_fraction": 0.25, "full_references_with_contact_min": 1}
KEEP = ("task_failures", "full_references", "full_references_with_contact", "root_rmse_m",
        "planar_velocity_rmse_mps", "soil_contact_s", "robot_seconds", "failures_by_criterion")


def family_table(ev: dict) -> dict:
    return {f: {k: v.get(k) for k in KEEP} for f, v in ev["families"].items()}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, help="final.pt (or any checkpoint) from softtrack train")
    ap.add_argument("--name", required=True, help="policy name, e.g. soil-residual-v1")
    ap.add_argument("--start-eval", type=Path, required=True, help="evaluation.json of the start (the teacher)")
    ap.add_argument("--candidate-eval", type=Path, required=True, help="evaluation.json of this checkpoint")
    ap.add_argument("--paired-start-eval", type=Path, help="the start at the paired seed (41), if run")
    ap.add_argument("--paired-candidate-eval", type=Path, help="the candidate at the paired seed (41), if run")
    ap.add_argument("--reserved-start-eval", type=Path, help="the start on the reserved windows (--clips reserved)")
    ap.add_argument("--reserved-candidate-eval", type=Path, help="the candidate on the reserved windows")
    ap.add_argument("--distill", type=Path, help="the `softtrack distill` run directory it came from: its plan (the "
                    "registered options, the planner's settings, the labelled clips), label chunks and multi-seed "
                    "readout (comparison.json) go into the record")
    ap.add_argument("--command", default="", help="the command(s) that trained it")
    ap.add_argument("--journal", default="", help="the docs/ page that tells how it was made (e.g. journal/...md)")
    ap.add_argument("--note", default="", help="what was tried and what the curves showed")
    a = ap.parse_args(argv)
    ck = load_checkpoint(a.checkpoint)
    run_dir = a.checkpoint.parent.parent
    cfg = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").exists() else None
    source_sha = sha256_file(a.checkpoint)

    def judged(start_path: Path, cand_path: Path) -> tuple[dict, dict]:
        """Both evaluations, checked to be this checkpoint against the teacher at the same seed."""
        ps, pc = json.loads(start_path.read_text()), json.loads(cand_path.read_text())
        if pc["policy"].get("checkpoint_sha256") != source_sha or ps["policy"]["policy"] != "teacher" \
                or ps["seed"] != pc["seed"]:
            raise SystemExit(f"{cand_path} / {start_path}: not this checkpoint against the teacher at the same seed")
        return ps, pc

    def confirmation(start_path, cand_path):
        if not (start_path and cand_path):
            return None
        ps, pc = judged(start_path, cand_path)
        return {"seed": pc["seed"], "clips": sorted(pc["clips"]), "start": family_table(ps), "candidate": family_table(pc),
                "gates": usefulness_gates(ps["families"], pc["families"], REPORT_GATES)}

    start, cand = judged(a.start_eval, a.candidate_eval)
    gates = usefulness_gates(start["families"], cand["families"], REPORT_GATES)
    paired = confirmation(a.paired_start_eval, a.paired_candidate_eval)
    reserved = confirmation(a.reserved_start_eval, a.reserved_candidate_eval)
    SHIPPED_DIR.mkdir(parents=True, exist_ok=True)
    shipped = {**ck, "format": CHECKPOINT_FORMAT, "critic": {}, "critic_hidden": None}
    sha = save_bytes(shipped, SHIPPED_DIR / f"{a.name}.pt")
    rev = git_revision()["revision"]
    record = {
        "name": a.name, "file": f"{a.name}.pt", "checkpoint_sha256": sha,
        "source_checkpoint": str(a.checkpoint), "source_checkpoint_sha256": source_sha,
        "rollout": ck["rollout"], "teacher_sha256": ck["teacher_sha256"], "profile": ck.get("profile"),
        "code_revision": rev, "shipped_unix": time.time(), "shipped_date": time.strftime("%Y-%m-%d"),
        "train_config": cfg, "command": a.command, "note": a.note, "journal": a.journal or None,
        "evaluation": {"seed": cand["seed"], "soil_backend": cand["soil_backend"],
                       "surrogate_preset": ((cand.get("soil") or {}).get("preset") or {}).get("preset"),
                       "clips": sorted(cand["clips"]),
                       "duration_per_clip_s": cand["duration_per_clip_s"],
                       "start": family_table(start), "candidate": family_table(cand)},
        "gates": gates, "passes_all_gates": all(g["pass"] for g in gates),
        "gates_failed": [g["gate"] for g in gates if not g["pass"]], "paired": paired, "reserved": reserved,
    }
    if a.distill:
        plan = json.loads((a.distill / "plan.json").read_text())
        state = json.loads((a.distill / "distill.json").read_text())
        comp = json.loads((a.distill / "comparison.json").read_text())
        if state["final_checkpoint_sha256"] != source_sha:
            raise SystemExit(f"{a.checkpoint} is not the final checkpoint of {a.distill}")
        record["train_config"] = plan["options"]
        record["distill"] = {
            "plan_sha256": plan["options_sha256"], "labelled_clips": plan["clips"],
            "planner": plan["options"]["planner"], "privileged_labels": True,
            "rounds": [{"round": r["round"], "labels_total": r.get("labels_total"),
                        "heldout": (r.get("fit") or {}).get("heldout"),
                        "chunks": [{k: c[k] for k in ("family", "acting", "labels", "labels_sha256", "failures",
                                                      "robot_seconds", "wall_s")} for c in r["chunks"]]}
                       for r in state["rounds"]],
            "readout": comp["readout"]}
    write_json(SHIPPED_DIR / f"{a.name}.json", record)
    print(f"shipped {a.name}: {sha[:12]}, gates failed: {record['gates_failed'] or 'none'}")
    return record


if __name__ == "__main__":
    main()
