"""How repeatable are the planner's labels? Two planners with independent random streams label the
same states (docs/journal/2026-12-21-distillation.md).

    .venv/bin/python experiments/label_repeatability.py runs/distill-v3/checkpoints/round0.pt OUT_DIR \\
        --family mud --clips train@2.0 --seconds 3

A student checkpoint (or `teacher`) acts on training clips, as a DAgger round does; at every control step
planner A (seed --seed) and planner B (seed --seed + --twin-seed-offset, 1000), both with the run's planner options, plan
from the same real state and give their corrections; the acting policy's action goes to the simulator.
If two labels of one state differ as much as labels of different states, no regressor on any input can
fit them: 1 - E|a - b|^2 / (2 Var a) is the R^2 the best function of the state could reach if the two
labels are independent draws around it (the *repeatability ceiling*). Written: OUT_DIR/repeatability.json
(and the evaluation run of the acting policy in OUT_DIR/run), OUT_DIR/labels.npz (every planner's labels as
`labels`, and what a distillation chunk's labels.npz holds: planner A's as `label`, the student's inputs and
correction, clip and control step per state, the candidate inputs and the soil under the feet). ``--acting
planner`` lets planner A act (round 0's states). With ``--center student`` also the
repeatability of the step from the student's correction (label minus the student's own correction).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from acting_run import acting_student, add_acting_arguments, run_acting
from softtrack.distill.labels import LabelingPolicy
from softtrack.planner.config import PlannerConfig
from softtrack.planner.sampling import PlannerPolicy
from softtrack.provenance import write_json
from softtrack.robot import G1Spec


class TwinLabeling(LabelingPolicy):
    """LabelingPolicy with more independently seeded planners labelling the same states."""

    def __init__(self, student, planner, twins, expert_acts: bool = False, center: str = "planner"):
        super().__init__(student, planner, expert_acts, center)
        self.twins = list(twins)
        self.twin_labels: list[list[np.ndarray]] = [[] for _ in self.twins]

    def bind(self, runner) -> None:
        super().bind(runner)
        for t in self.twins:
            t.bind(runner)

    def start(self, n: int) -> None:
        super().start(n)
        for t in self.twins:
            t.start(n)

    def reset(self, env: int) -> None:
        super().reset(env)
        for t in self.twins:
            t.reset(env)

    def __call__(self, inp) -> np.ndarray:
        # the labelling step proper, then the twins from the same state (planning leaves the real state
        # bit for bit as it was: the clone-and-replay test) with the teacher mean that step recorded
        action = super().__call__(inp)
        for t, out in zip(self.twins, self.twin_labels):
            if self.center == "student":
                t.center_on(self.student_corr[-1])
            t(inp, self.parts[-1][0])
            out.append(t.parts[-1][1])
        return action


def repeatability(a: np.ndarray, b: np.ndarray) -> dict:
    legs = np.array(G1Spec().leg_mask) > 0
    a, b = a[:, legs].astype(np.float64), b[:, legs].astype(np.float64)
    var = ((a - a.mean(0)) ** 2).sum()
    diff = ((a - b) ** 2).sum()
    corr = [float(np.corrcoef(a[:, j], b[:, j])[0, 1]) for j in range(a.shape[1])]
    return {"labels": int(len(a)), "r2_of_b_predicting_a": float(1 - diff / var),
            "ceiling_r2": float(1 - diff / (2 * var)), "per_joint_correlation": corr,
            "mean_abs_label": float(np.abs(a).mean()), "mean_abs_difference": float(np.abs(a - b).mean())}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_acting_arguments(ap, seconds=3.0, seed=102, samples=16)
    ap.add_argument("--mode", default="mppi", choices=["mppi", "argmax"])
    ap.add_argument("--temperature", type=float, default=1.0, help="MPPI temperature (score units)")
    ap.add_argument("--warm-start", default="shift", choices=["shift", "none"])
    ap.add_argument("--noise", default="per-step", choices=["per-step", "common"])
    ap.add_argument("--center", default="planner", choices=["planner", "student"],
                    help="where a planning step's candidates start: the planner's own plan or the student's correction")
    ap.add_argument("--effort-weight", type=float, default=0.0, help="score cost per step of the squared correction")
    ap.add_argument("--acting", default="student", choices=["student", "planner"],
                    help="who acts: the student (a DAgger round's states) or planner A (round 0's states)")
    ap.add_argument("--twin-seed-offset", type=int, default=1000,
                    help="planner B's seed minus planner A's (0: the same stream, a check that must give R^2 1)")
    ap.add_argument("--planners", type=int, default=2,
                    help="planners on the same states (planner i's seed: --seed + i * offset); with 4 or more, also "
                         "the repeatability of the mean of half of them against the mean of the other half "
                         "(an ensemble label)")
    a = ap.parse_args(argv)
    teacher, student = acting_student(a)
    pcfg = replace(PlannerConfig(), horizon=a.horizon, samples=a.samples, mode=a.mode, temperature=a.temperature,
                   warm_start=a.warm_start, noise=a.noise, effort_weight=a.effort_weight)
    if a.planners < 2:
        ap.error("--planners must be at least 2")
    twins = [PlannerPolicy(teacher, pcfg, a.seed + i * a.twin_seed_offset) for i in range(1, a.planners)]
    lab = TwinLabeling(student, PlannerPolicy(teacher, pcfg, a.seed), twins, expert_acts=a.acting == "planner",
                       center=a.center)
    res = run_acting(a, lab, teacher, pcfg)
    every = [np.concatenate(lab.labels)] + [np.concatenate(t) for t in lab.twin_labels]
    first, second = every[0], every[1]
    ensemble = {}
    if len(every) >= 4:
        half = len(every) // 2
        pairs = [repeatability(every[i], every[j]) for i in range(len(every)) for j in range(i + 1, len(every))]
        ensemble = {"planners": len(every), "pairwise_ceiling_r2_mean": float(np.mean([x["ceiling_r2"] for x in pairs])),
                    f"mean_of_{half}_against_mean_of_{len(every) - half}": repeatability(
                        np.mean(every[:half], axis=0), np.mean(every[half: 2 * half], axis=0))}
    out = {"student": a.student, "acting": a.acting, "soil": a.soil, "family": a.family, "clips": a.clips,
           "seconds": a.seconds, "seed": a.seed,
           "twin_seed_offset": a.twin_seed_offset, "planner": {"samples": a.samples, "horizon": a.horizon, "mode": a.mode,
                                                          "temperature": a.temperature, "warm_start": a.warm_start,
                                                          "noise": a.noise, "effort_weight": a.effort_weight,
                                                          "center": a.center},
           "acting_failures": res["families"][a.family]["task_failures"], **repeatability(first, second),
           **({"ensemble": ensemble} if ensemble else {})}
    student_corr = np.concatenate(lab.student_corr)
    if a.center == "student":
        # a centred label is the student's own correction plus the planner's step from it; the student's part
        # is a function of the state by construction, so the ceiling that matters is the step's
        out["step_from_student"] = repeatability(first - student_corr, second - student_corr)
    write_json(a.out / "repeatability.json", out)
    from softtrack.provenance import save_npz

    names = [t.clip.name for t in res["_runner"].tasks]
    # planner A's label and what a distillation chunk keeps (inputs, the student's correction, clip, step, the
    # candidate inputs and the soil under the feet) as `label`, ...; every planner's labels as `labels`
    save_npz(a.out / "labels.npz", labels=np.stack(every), **lab.arrays(names))
    print(json.dumps({k: v for k, v in out.items() if k != "per_joint_correlation"}, indent=1, default=str))


if __name__ == "__main__":
    main()
