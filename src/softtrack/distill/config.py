"""`softtrack distill`'s options, recorded in the run's config.json and pre-registered in plan.json."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from softtrack.errors import InputError
from softtrack.planner.config import PlannerConfig
from softtrack.soil.config import SoilConfig
from softtrack.teacher import DEFAULT_TEACHER
from softtrack.terrain.families import Family

CHAIN_SEED_STRIDE = 1000  # label chain i plans with the round's seed + 1000 i


class DistillInputError(InputError):
    pass


def _default_soil() -> SoilConfig:
    return SoilConfig(backend="surrogate")


@dataclass(frozen=True)
class DistillConfig:
    """Distil the privileged planner's corrections into the bounded residual (DAgger): run the current
    student on the TRAINING windows only, label the states it visits with the planner's correction
    (the planner uses the simulator as its model), regress the residual on every label so far, repeat.
    Then the protocol: the five gates at --gate-seed on the dev clips against the teacher, and a
    multi-seed readout over --readout-seeds (docs/distill.md)."""
    out: Path = Path("runs/distill")
    """Run directory (config.json, plan.json, labels/, checkpoints/, protocol/, distill.json, distill.html)."""
    resume: bool = False
    """Continue an interrupted run in --out: finished label chunks, fits and evaluations are kept (their
    hashes checked), the rest is done. The options must equal the registered ones (plan.json)."""
    teacher: str = DEFAULT_TEACHER
    """The frozen tracking teacher (a registered name, an ONNX file or sonic:DIR, as `softtrack evaluate --teacher`)."""
    clips: tuple[str, ...] = ("train@1.5",)
    """Clips to label: the training window set or its windows (train, train:NAME), optionally @RATE (played
    faster: the dev clips move at 0.63-0.81 m/s, the training windows at 0.04-0.46). Dev and reserved
    clips, and npz files, are refused: the student must never see the clips it is judged on."""
    families: tuple[Family, ...] = ("mud", "mixed_rocks", "ground")
    """Terrain families to label on, one label chunk per family and round."""
    rounds: int = 2
    """DAgger rounds: round 0 lets the planner act (its own states), later rounds the student just fitted."""
    seconds: float = 4.0
    """Robot-seconds per clip, family and round (each clip restarts at time zero after a failure)."""
    seed: int = 101
    """Seed of the labelling runs (observation noise, the planner's candidates: round r uses seed + r) and of
    the fit. Not an evaluation seed (23-31, 41)."""
    soil: SoilConfig = field(default_factory=_default_soil)
    """The ground: --soil surrogate (the default preset) or rigid; the planner cannot clone MPM."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """The labelling planner (planner/config.py, docs/planner.md). PRIVILEGED: it uses the simulator."""
    chains: int = 1
    """Planners per label: the label is the mean of this many independently seeded planners' corrections at
    the same state (chain i's seed: the round's + 1000 i), which averages out the part of a label that is a
    planner's own random history (a label costs this many plans; round 0's planner acts with the mean)."""
    label_center: Literal["planner", "student"] = "planner"
    """Where a planning step's candidates start: `planner`, its own warm-started plan (a chain whose random
    history two planners do not share: most of a label); `student`, the acting policy's correction at that
    state, so a label is a local improvement of the student's action (in round 0 the student is the teacher).
    Corrections score alike in many directions; centred on the student, a label keeps the student's choice."""
    epochs: int = 40
    """Passes over the aggregated labels per fit."""
    batch: int = 512
    """Labels per gradient step."""
    lr: float = 1e-3
    """Adam learning rate of the fit."""
    weight_decay: float = 1e-4
    """Adam(W) weight decay of the fit."""
    select: Literal["best-heldout", "last"] = "best-heldout"
    """Which epoch's weights a fit keeps: the lowest held-out loss (early stopping on the held-out training
    windows; the network has about 290,000 weights for a few thousand labels) or the last."""
    labels_from: Path | None = None
    """Start from the label chunks of another `softtrack distill` run (its rounds, SHA256-checked and recorded
    as imported): this run's fits use them as its first rounds and it labels only the rounds after them."""
    holdout: tuple[str, ...] = ("train08",)
    """Training windows whose labels are held out of every fit and give the held-out loss (by window name,
    whatever the rate)."""
    gate_seed: int = 23
    """The protocol's gate seed (the report's: 23): dev clips, the four families, 10 s, against the teacher."""
    readout_seeds: tuple[int, ...] = (24, 25, 26, 27, 28, 29, 30, 31)
    """Seeds of the multi-seed readout beside the gates (never instead of them); empty: skip it."""
    eval_families: tuple[Family, ...] = ("ground", "sand", "mud", "mixed_rocks")
    """The protocol's evaluation families."""
    eval_duration: float = 10.0
    """Robot-seconds per dev clip and family in the protocol's evaluations."""
    protocol: bool = True
    """Run the protocol after the last round (--no-protocol: labels and fits only)."""
    host_threads: int = 1
    """Threads stepping the MuJoCo environments, the planner's trials among them (results are identical for
    any count; how fast, not what: not registered, so a resumed run may change it)."""

    def check(self) -> None:
        self.planner.check()
        self.soil.check()
        if self.soil.backend not in ("surrogate", "rigid"):
            raise DistillInputError(f"--soil {self.soil.backend}: the labelling planner cannot clone MPM (no exact "
                                    "snapshot of its state); use --soil surrogate or rigid")
        if self.planner.samples < 2:
            raise DistillInputError("--planner.samples must be at least 2 to label anything but the teacher")
        for name in ("rounds", "epochs", "batch", "chains", "host_threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise DistillInputError(f"--{name} must be a positive integer, got {v!r}")
        for name in ("seconds", "lr", "eval_duration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise DistillInputError(f"--{name.replace('_', '-')} must be a positive number, got {v}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise DistillInputError(f"--weight-decay must be >= 0, got {self.weight_decay}")
        check_training_clips(self.clips)
        if self.seed in (self.gate_seed, *self.readout_seeds, 41):
            raise DistillInputError(f"--seed {self.seed} is an evaluation seed; labels need a seed of their own")


def check_training_clips(spec: tuple[str, ...]) -> None:
    """Refuse, in one line, any clip that is not a training window (dev, reserved, npz files)."""
    if not spec:
        raise DistillInputError("--clips: no clips given; use train, train:NAME or train@RATE")
    for item in spec:
        base = item.rpartition("@")[0] if "@" in item else item
        if base != "train" and not base.startswith("train:"):
            raise DistillInputError(f"--clips {item!r}: distillation labels training windows only (train, "
                                    "train:NAME, @RATE); the dev and reserved clips judge the student and "
                                    "are never labelled")
