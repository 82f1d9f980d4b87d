"""distill.html: a distillation run on one page (rounds, the fit's loss curves, the gates, the readout)."""

from __future__ import annotations

import json
from pathlib import Path

from softtrack.pages import definitions, fmt, image_tag, intro, page, table
from softtrack.provenance import atomic_write_text, save_figure


def loss_figure(state: dict, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fits = [(r["round"], r["fit"]["curve"], r["fit"].get("kept_epoch")) for r in state["rounds"] if r.get("fit")]
    if not fits:
        return None
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for r, curve, kept in fits:
        ep = [c["epoch"] for c in curve]
        ax.plot(ep, [c["train_loss"] for c in curve], color=f"C{r}", label=f"round {r}: held-in")
        if curve[0]["heldout_loss"] is not None:
            ax.plot(ep, [c["heldout_loss"] for c in curve], color=f"C{r}", ls="--", label=f"round {r}: held-out")
            if kept:
                ax.plot(kept, curve[kept - 1]["heldout_loss"], "o", color=f"C{r}", ms=7, mfc="none",
                        label=f"round {r}: the kept epoch ({kept})")
        zero = next(x for x in state["rounds"] if x["round"] == r)["fit"]["heldout"]["zero_loss"]
        if zero is not None:
            ax.axhline(zero, color=f"C{r}", lw=0.7, ls=":")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean squared error (bounded action units)")
    ax.set_title("the student's fit to the planner's labels (dotted: the teacher alone on the held-out labels)",
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)
    return path


def write_page(out: Path) -> Path:
    out = Path(out)
    state = json.loads((out / "distill.json").read_text())
    plan = json.loads((out / "plan.json").read_text())
    rows = []
    for r in state["rounds"]:
        h = (r.get("fit") or {}).get("heldout") or {}
        for c in r["chunks"]:
            rows.append([r["round"], c["family"], c["acting"], c["labels"], f"{c['labels_per_s']:.1f}", c["failures"],
                         f"{c['robot_seconds']:.0f}", c["root_rmse_m"], fmt(h.get("loss"), 5), fmt(h.get("zero_loss"), 5),
                         fmt(h.get("r2_legs"))])
    sections = [("Rounds", table(["round", "family", "acting", "labels", "labels/s", "acting policy's failures",
                                  "robot-s", "root RMSE (m)", "round's fit: held-out loss", "teacher's held-out loss",
                                  "held-out R² (legs)"], rows)
                 + definitions({"acting": "round 0: the planner acts (its own states); later rounds: the student "
                                          "fitted in the round before (DAgger)",
                                "held-out loss": "the fit of that round on the labels of the held-out training "
                                                 f"windows ({', '.join(plan['options']['holdout'])})",
                                "teacher's held-out loss": "the same with zero correction"}))]
    fig = loss_figure(state, out / "figures" / "distill_loss.png")
    if fig:
        sections.append(("Fit", image_tag(fig, "loss curves")))
    comp_file = out / "comparison.json"
    verdict = "labels and fits only (no protocol run yet)"
    if comp_file.is_file():
        c = json.loads(comp_file.read_text())
        g_rows = [[g["gate"], fmt(g["value"]), fmt(g["threshold"]), "pass" if g["pass"] else "FAIL", g["note"]]
                  for g in c["gates"]]
        sections.append((f"The five gates at seed {c['gate_seed']} (dev clips, against the teacher)",
                         table(["gate", "value", "threshold", "verdict", "note"], g_rows)))
        ro = c["readout"]
        if ro["seeds"]:
            r_rows = [[s, t, st] for s, t, st in zip(ro["seeds"], ro["teacher_pooled_soil_failures"],
                                                     ro["student_pooled_soil_failures"])]
            r_rows.append(["pooled", sum(ro["teacher_pooled_soil_failures"]), sum(ro["student_pooled_soil_failures"])])
            lo, hi = ro["ci95"]
            sections.append(("Multi-seed readout (beside the gates, never instead of them)",
                             table(["seed", "teacher: pooled soil failures", "student: pooled soil failures"], r_rows)
                             + f"<p>Reduction {fmt(ro['reduction'])}, 95 % bootstrap interval [{fmt(lo)}, {fmt(hi)}] "
                               f"over the seeds ({ro['draws']} draws); bar: {ro['bar']}: "
                               f"<b>{'met' if ro.get('passes_bar') else 'missed'}</b>.</p>"))
        verdict = (f"{c['gates_passed']} of 5 gates pass at seed {c['gate_seed']}; pooled soil failures teacher "
                   f"{c['pooled_soil_failures']['teacher']} → student {c['pooled_soil_failures']['student']}. "
                   f"Next: {c['next']}.")
    lead = intro("DAgger from the privileged planner (it plans on the simulator's own state) into the bounded "
                 f"residual, on the training windows {', '.join(plan['clips'])} only; then the report's protocol on "
                 "the student, which sees only its observations.",
                 "Each round labels the states of its acting policy with the planner's correction and fits a fresh "
                 "residual on every label so far; the gates use the study's own functions.", verdict)
    path = out / "distill.html"
    atomic_write_text(path, page("softtrack distill", sections, lead))
    return path
