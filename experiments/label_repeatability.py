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
(and the evaluation run of the acting policy in OUT_DIR/run).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from softtrack.distill.labels import LabelingPolicy
from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.eval.policies import ResidualPolicy
from softtrack.planner.config import PlannerConfig
from softtrack.planner.sampling import PlannerPolicy
from softtrack.policy.checkpoint import build_actor, load_checkpoint
from softtrack.policy.teachers import load_teacher
from softtrack.provenance import write_json
from softtrack.robot import G1Spec


class TwinLabeling(LabelingPolicy):
    """LabelingPolicy with a second, independently seeded planner labelling the same states."""

    def __init__(self, student, planner, twin, expert_acts: bool = False):
        super().__init__(student, planner, expert_acts)
        self.twin, self.twin_labels = twin, []

    def bind(self, runner) -> None:
        super().bind(runner)
        self.twin.bind(runner)

    def start(self, n: int) -> None:
        super().start(n)
        self.twin.start(n)

    def reset(self, env: int) -> None:
        super().reset(env)
        self.twin.reset(env)

    def __call__(self, inp) -> np.ndarray:
        # the labelling step proper, then the twin from the same state (planning leaves the real state
        # bit for bit as it was: the clone-and-replay test) with the teacher mean that step recorded
        action = super().__call__(inp)
        self.twin(inp, self.parts[-1][0])
        self.twin_labels.append(self.twin.parts[-1][1])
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
    ap.add_argument("student", help="a residual checkpoint that acts, or 'teacher' (the zero correction)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--family", default="mud")
    ap.add_argument("--clips", nargs="+", default=["train@2.0"])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=102)
    ap.add_argument("--horizon", type=int, default=40)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--mode", default="mppi", choices=["mppi", "argmax"])
    ap.add_argument("--temperature", type=float, default=1.0, help="MPPI temperature (score units)")
    ap.add_argument("--warm-start", default="shift", choices=["shift", "none"])
    ap.add_argument("--noise", default="per-step", choices=["per-step", "common"])
    ap.add_argument("--twin-seed-offset", type=int, default=1000,
                    help="planner B's seed minus planner A's (0: the same stream, a check that must give R^2 1)")
    a = ap.parse_args(argv)
    teacher = load_teacher("holosoma-ppo")
    actor = build_actor(teacher.torch_module(), seed=a.seed)
    if a.student != "teacher":
        actor.load_residual(load_checkpoint(Path(a.student))["residual"])
    pcfg = replace(PlannerConfig(), horizon=a.horizon, samples=a.samples, mode=a.mode, temperature=a.temperature,
                   warm_start=a.warm_start, noise=a.noise)
    student = ResidualPolicy.with_actor(actor, teacher, {"student": a.student})
    lab = TwinLabeling(student, PlannerPolicy(teacher, pcfg, a.seed), PlannerPolicy(teacher, pcfg, a.seed + a.twin_seed_offset))
    ecfg = EvaluateConfig(policy="distill-labeling", families=(a.family,), clips=tuple(a.clips), seed=a.seed,
                          duration=a.seconds, out=a.out / "run", planner=pcfg, force=True)
    res = run_evaluation(ecfg, True, given=(lab, lab.info(), teacher))
    first = np.concatenate(lab.labels)
    second = np.concatenate(lab.twin_labels)
    out = {"student": a.student, "family": a.family, "clips": a.clips, "seconds": a.seconds, "seed": a.seed,
           "twin_seed_offset": a.twin_seed_offset, "planner": {"samples": a.samples, "horizon": a.horizon, "mode": a.mode,
                                                          "temperature": a.temperature, "warm_start": a.warm_start,
                                                          "noise": a.noise},
           "acting_failures": res["families"][a.family]["task_failures"], **repeatability(first, second)}
    write_json(a.out / "repeatability.json", out)
    print(json.dumps({k: v for k, v in out.items() if k != "per_joint_correlation"}, indent=1))


if __name__ == "__main__":
    main()
