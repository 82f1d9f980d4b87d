"""Summarise the distillation measurements of issue 34 (docs/journal/2026-12-21-distillation.md) into one JSON file.

    .venv/bin/python experiments/distill_summary.py docs/data/distill_2026-12-21.json \\
        --labels runs/distill-v2 --fits runs/distill-v2b --crn runs/distill-crn \\
        --teacher-train runs/distill-context/teacher_train1.5_s101 runs/distill-context/teacher_train1.5_s102

--labels: the run that labelled (rounds 0 and 1, its own fits without early stopping); --fits: the run that
refitted those labels with early stopping and ran the protocol (comparison.json); --crn: the common-random-
numbers labelling run on mud; --teacher-train: `softtrack evaluate --policy teacher` on the same training
clips and seeds (101, 102) as the labelling rounds, for the acting policies' failure counts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def rounds(run: Path) -> list[dict]:
    state = json.loads((run / "distill.json").read_text())
    out = []
    for r in state["rounds"]:
        fit = r.get("fit") or {}
        out.append({"round": r["round"], "labels_total": r.get("labels_total"),
                    "chunks": [{k: c.get(k) for k in ("family", "acting", "labels", "wall_s", "labels_per_s", "failures",
                                                      "robot_seconds", "root_rmse_m", "imported_from")}
                               for c in r["chunks"]],
                    "fit": {k: fit.get(k) for k in ("fit_s", "select", "kept_epoch", "held_in_labels", "held_out_labels",
                                                    "train", "heldout")},
                    "curve": fit.get("curve"), "checkpoint_sha256": r.get("checkpoint_sha256")})
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--labels", type=Path, required=True)
    ap.add_argument("--fits", type=Path, required=True)
    ap.add_argument("--crn", type=Path)
    ap.add_argument("--teacher-train", type=Path, nargs="*", default=[])
    a = ap.parse_args(argv)
    plan = json.loads((a.labels / "plan.json").read_text())
    comp = json.loads((a.fits / "comparison.json").read_text())
    doc = {"what": "issue 34: the residual distilled from the privileged planner (DAgger) and the protocol on it",
           "privileged_labels": True, "labelling_options": plan["options"], "labelled_clips": sorted(plan["clips"]),
           "labelling_rounds": rounds(a.labels), "early_stopped_rounds": rounds(a.fits),
           "protocol": {k: comp[k] for k in ("gate_seed", "gates", "gates_passed", "all_gates_pass",
                                             "pooled_soil_failures", "gate_seed_families", "readout", "next")},
           "teacher_on_training_clips": {}}
    for d in a.teacher_train:
        ev = json.loads((d / "evaluation.json").read_text())
        doc["teacher_on_training_clips"][f"seed {ev['seed']}"] = {
            f: {k: v[k] for k in ("task_failures", "robot_seconds", "root_rmse_m")} for f, v in ev["families"].items()}
    if a.crn:
        doc["common_random_numbers_mud"] = {"options": json.loads((a.crn / "plan.json").read_text())["options"]["planner"],
                                            "rounds": rounds(a.crn)}
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
