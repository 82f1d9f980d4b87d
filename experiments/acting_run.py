"""What the planner-label experiments share (label_repeatability.py, action_value_probe.py): a residual
checkpoint, or the teacher, acting on training clips of one terrain family on the soil, while planners label or
score the states it visits; one evaluation run under OUT_DIR/run."""

from __future__ import annotations

import argparse
from pathlib import Path

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.eval.policies import ResidualPolicy
from softtrack.planner.config import PlannerConfig
from softtrack.policy.checkpoint import build_actor, load_checkpoint
from softtrack.policy.teachers import load_teacher
from softtrack.soil.config import SoilConfig


def add_acting_arguments(ap: argparse.ArgumentParser, seconds: float, seed: int, samples: int) -> None:
    ap.add_argument("student", help="a residual checkpoint that acts, or 'teacher' (the zero correction)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--family", default="mud")
    ap.add_argument("--soil", default="surrogate", choices=["surrogate", "rigid"],
                    help="the ground (the default calibrated surrogate; before 2026-12-21 14:15 UTC these scripts ran "
                         "rigid ground whatever --family said: its family was only a name)")
    ap.add_argument("--clips", nargs="+", default=["train@2.0"])
    ap.add_argument("--seconds", type=float, default=seconds)
    ap.add_argument("--seed", type=int, default=seed)
    ap.add_argument("--samples", type=int, default=samples, help="candidates per planning step")
    ap.add_argument("--horizon", type=int, default=40)
    ap.add_argument("--host-threads", type=int, default=1, help="threads that step the environments and trials")


def acting_student(a: argparse.Namespace):
    """(teacher, the acting ResidualPolicy): the checkpoint's residual, or zero for 'teacher'."""
    teacher = load_teacher("holosoma-ppo")
    actor = build_actor(teacher.torch_module(), seed=a.seed)
    if a.student != "teacher":
        actor.load_residual(load_checkpoint(Path(a.student))["residual"])
    return teacher, ResidualPolicy.with_actor(actor, teacher, {"student": a.student})


def run_acting(a: argparse.Namespace, labeling, teacher, pcfg: PlannerConfig) -> dict:
    """The labelling policy's evaluation run on --family's soil (its failures, the runner in "_runner")."""
    ecfg = EvaluateConfig(policy="distill-labeling", families=(a.family,), clips=tuple(a.clips), seed=a.seed,
                          duration=a.seconds, out=a.out / "run", planner=pcfg, force=True,
                          soil=SoilConfig(backend=a.soil), host_threads=a.host_threads)
    return run_evaluation(ecfg, True, given=(labeling, labeling.info(), teacher))
