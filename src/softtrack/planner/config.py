"""The planner's options (``softtrack evaluate --policy planner --planner.*``), recorded in config.json."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from softtrack.errors import InputError


class PlannerInputError(InputError):
    pass


@dataclass(frozen=True)
class PlannerConfig:
    """Teacher-guided sampling on the simulator (planner/sampling.py, docs/planner.md). PRIVILEGED: the
    planner uses the simulator itself (robot, soil state, reference) as its model, so its numbers are an
    upper bound on what bounded corrections can do, not a deployable policy."""
    samples: int = 16
    """K: candidate corrections per planning step (the zero correction always among them; 1: the
    teacher alone, through the whole planning machinery)."""
    horizon: int = 40
    """H: control steps (50 Hz) each candidate is rolled forward (0.8 s). 40 since 2026-12-21: at 25 the
    planner missed the multi-seed bar (seeds 24-26 pooled soil failures 100 -> 27), at 40 it meets it
    (100 -> 8; docs/journal/2026-12-20-planner.md)."""
    knots: int = 1
    """Knots of the piecewise-linear correction over the horizon (1: a constant leg offset)."""
    interval: int = 2
    """Replan every this many control steps (the plan is shifted for a warm start in between)."""
    mode: Literal["argmax", "mppi"] = "argmax"
    """`argmax`: apply the best candidate (predictive sampling); `mppi`: the exp(score / temperature)
    weighted mean of the candidates."""
    temperature: float = 1.0
    """MPPI temperature, in score units (a score is a sum over the horizon of per-step terms)."""
    noise_scale: float = 0.3
    """Std of the candidates' perturbation of the pre-tanh leg correction (normalized action units)."""
    noise: Literal["per-step", "common"] = "per-step"
    """`per-step`: fresh perturbations at every planning step (drawn from (seed, planning step)); `common`: the
    same K - 2 perturbations at every planning step (common random numbers), so the kept correction depends
    on the state and the warm start, not on which draws a step happened to get (labels for distillation)."""
    warm_start: Literal["shift", "none"] = "shift"
    """`shift`: the candidates perturb the kept plan shifted by `interval` (candidate 1 is that plan); `none`: they
    perturb the zero correction (candidates 1..K-1 are all noise), so a planning step does not depend on the
    plans before it: with `noise common` its correction is a function of the state alone (labels for
    distillation)."""
    xy_weight: float = 2.0
    """Weight of the pelvis XY path kernel exp(-|dxy|^2 / 0.30^2) (section 7's anchor XY factor)."""
    velocity_weight: float = 1.0
    """Weight of the pelvis planar velocity kernel exp(-|dv_xy|^2 / 0.75^2) (section 7's terrain_task term)."""
    height_weight: float = 2.0
    """Weight of the pelvis height kernel exp(-dz^2 / 0.45^2) (section 7's anchor Z factor)."""
    orientation_weight: float = 0.0
    """Weight of the pelvis orientation kernel exp(-theta^2 / 0.40^2) (section 7's anchor orientation)."""
    failure_penalty: float = 10.0
    """Score per step of a trial at or after a section 8 failure (anchor height, orientation, tile
    boundary), in place of its tracking terms: a sooner failure costs more."""
    effort_weight: float = 0.0
    """Score cost per step of the correction's size: this weight times the mean over the twelve leg actions of
    the squared correction (normalized action units). Among candidates that track alike the smaller wins, so
    the plan does not drift by chance along corrections the score cannot tell apart (labels for distillation)."""
    model_preset: str | None = None
    """Surrogate preset of the planner's model soil (None: the real soil's own; with --soil mpm, which
    cannot be cloned, the calibrated default surrogate stepped beside it); another one plans on one soil
    and acts on another (the model-error test)."""

    def check(self) -> None:
        for name in ("samples", "horizon", "knots", "interval"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PlannerInputError(f"--planner.{name.replace('_', '-')} must be a positive integer, got {v!r}")
        if self.knots > self.horizon:
            raise PlannerInputError(f"--planner.knots ({self.knots}) cannot exceed --planner.horizon ({self.horizon})")
        if self.interval > self.horizon:
            raise PlannerInputError(f"--planner.interval ({self.interval}) cannot exceed --planner.horizon "
                                    f"({self.horizon}): the plan must cover the steps until the next one")
        for name in ("temperature", "noise_scale", "xy_weight", "velocity_weight", "height_weight",
                     "orientation_weight", "failure_penalty", "effort_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PlannerInputError(f"--planner.{name.replace('_', '-')} must be a finite number >= 0, got {v}")
        if self.mode == "mppi" and not self.temperature > 0:
            raise PlannerInputError("--planner.mode mppi needs --planner.temperature > 0")
        if self.noise not in ("per-step", "common"):
            raise PlannerInputError(f"--planner.noise must be per-step or common, got {self.noise!r}")
        if self.warm_start not in ("shift", "none"):
            raise PlannerInputError(f"--planner.warm-start must be shift or none, got {self.warm_start!r}")
        if self.mode not in ("argmax", "mppi"):
            raise PlannerInputError(f"--planner.mode must be argmax or mppi, got {self.mode!r}")
        if self.model_preset is not None:  # refused before a run directory exists, not when the trials are built
            from softtrack.soil.surrogate import load_materials

            load_materials(self.model_preset)


ESTIMATE_PARTS = ("joint_pos", "joint_vel", "gyro", "tilt", "heading", "velocity")
"""The parts of the MPC's noisy state estimate (planner/estimate.py), each of which --mpc.exact-parts can make exact."""


@dataclass(frozen=True)
class MPCConfig:
    """Model-predictive control: the planner's sampling and scoring (--planner.*) on a model that knows only what a
    robot could know (planner/mpc.py, docs/mpc.md): its own soil model (a surrogate built from these options, never
    from the world's soil settings), identified on line from noisy foot loads, and trials started from a state
    estimate rather than the world's exact state."""
    prior: str = "mpm_voxel0.01_v2"
    """The model soil's prior: a shipped surrogate preset (or a preset JSON file) whose sand and mud the model starts
    from and the identification scales. The calibrated default; a world equal to it is the model's own."""
    cell: float = 0.01
    """Heightfield cell (m) of the model soil."""
    estimate: Literal["noisy", "filtered", "exact"] = "noisy"
    """`noisy`: the trials start from an estimate (joint angles and velocities and base angular velocity as the
    corrupted observation reads them, base tilt from the corrupted gravity, heading and base position drifting
    from integrated gyro and velocity noise, base velocity with --mpc.velocity-noise); `exact`: from the world's
    state (no drift, no noise; still no contact warm start and no world soil state); `filtered`: as noisy, with the
    base orientation from an attitude filter over the corrupted gyro and gravity readings (--mpc.tilt-gain)."""
    tilt_gain: float = 0.1
    """With --mpc.estimate filtered: the share of the way the attitude filter's tilt moves toward the corrupted
    gravity reading each control step (1: the reading itself, as `noisy`; smaller: more of the integrated gyro)."""
    exact_parts: tuple[Literal["joint_pos", "joint_vel", "gyro", "tilt", "heading", "velocity"], ...] = ()
    """Parts of the noisy estimate read from the world's state instead (a diagnostic of what each part of the
    estimate costs; empty for the MPC itself): `joint_pos`, `joint_vel` (the corrupted joint readings), `gyro` (the
    base angular velocity), `tilt` (from the corrupted gravity), `heading` (the integrated gyro noise), `velocity`
    (the base velocity noise and the position drift it integrates)."""
    velocity_noise: float = 0.1
    """Std (m/s per axis, each control step) of the base linear velocity estimate's error; the base position
    estimate integrates it from the episode's start (a drift)."""
    identify: Literal["rls", "bank", "off"] = "rls"
    """`rls`: per robot and material, the scales of the model's stiffness, damping, friction and lateral resistance
    estimated on line by recursive least squares from the feet's measured soil forces; `bank`: multiple-model
    estimation over a bank of soil forms (the prior with --mpc.bank-terms switched off per material), each with its
    own RLS scales, the trials on the most probable form; `off`: the prior's parameters throughout."""
    bank_terms: tuple[Literal["relax", "floor"], ...] = ("relax", "floor")
    """The prior's optional terms a bank form may switch off, each independently per material (`relax`: the shear
    relaxation relax_K; `floor`: the finite-layer floor term floor_length): with both, 4 forms a material, 16 in
    all (the prior first). Only with --mpc.identify bank."""
    load_noise: float = 20.0
    """Std (N) of the white noise on each component of each foot's measured soil force, per 5 ms tick."""
    load_gain_error: float = 0.05
    """Half-width of each foot's load-measurement gain error (a uniform draw per robot and foot, fixed for the run)."""
    forgetting: float = 0.999
    """RLS forgetting factor per tick with foot contact (0.999: a memory of about 1,000 loaded ticks, 5 s)."""
    prior_std: float = 0.5
    """Prior standard deviation of each scale (the scales start at 1, the prior preset)."""
    id_noise: float = 50.0
    """The measurement std (N) the RLS assumes: load noise plus the model's own error."""
    scale_min: float = 0.05
    """Smallest scale the model uses (the estimate is clipped to [scale_min, scale_max])."""
    scale_max: float = 10.0
    """Largest scale the model uses."""
    robust_models: int = 1
    """M model soils per candidate (robust scoring): the estimate's stiffness and damping times exp(-spread .. +spread)
    spread evenly; 1: off."""
    robust_spread: float = 0.4
    """Half-range, in log scale, of the robust set's stiffness and damping multipliers (0.4: x0.67 to x1.49)."""
    robust_score: Literal["mean", "worst"] = "mean"
    """How a candidate's M scores make one: their mean, or the worst of M."""

    def check(self) -> None:
        from softtrack.soil.surrogate import load_materials

        load_materials(self.prior)  # an unknown preset is refused in one line (InputError)
        for name in ("cell", "forgetting", "scale_min", "scale_max", "id_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise PlannerInputError(f"--mpc.{name.replace('_', '-')} must be a finite number > 0, got {v}")
        for name in ("velocity_noise", "load_noise", "load_gain_error", "prior_std", "robust_spread"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PlannerInputError(f"--mpc.{name.replace('_', '-')} must be a finite number >= 0, got {v}")
        if self.forgetting > 1:
            raise PlannerInputError(f"--mpc.forgetting must be in (0, 1], got {self.forgetting}")
        if not self.scale_min < 1 < self.scale_max:
            raise PlannerInputError("--mpc.scale-min must be below 1 and --mpc.scale-max above it (the prior is 1)")
        if self.load_gain_error >= 1:
            raise PlannerInputError(f"--mpc.load-gain-error must be below 1, got {self.load_gain_error}")
        bad = [p for p in self.exact_parts if p not in ESTIMATE_PARTS]
        if bad:
            raise PlannerInputError(f"--mpc.exact-parts: unknown part {bad[0]!r}; choose from {', '.join(ESTIMATE_PARTS)}")
        if not (math.isfinite(self.tilt_gain) and 0 < self.tilt_gain <= 1):
            raise PlannerInputError(f"--mpc.tilt-gain must be in (0, 1], got {self.tilt_gain}")
        if self.exact_parts and self.estimate != "noisy":
            raise PlannerInputError("--mpc.exact-parts needs --mpc.estimate noisy (the parts it names are the noisy "
                                    "estimate's)")
        if not isinstance(self.robust_models, int) or self.robust_models < 1:
            raise PlannerInputError(f"--mpc.robust-models must be a positive integer, got {self.robust_models!r}")
        bad = [t for t in self.bank_terms if t not in ("relax", "floor")]
        if bad:
            raise PlannerInputError(f"--mpc.bank-terms: unknown term {bad[0]!r}; choose from relax, floor")
        if len(set(self.bank_terms)) != len(self.bank_terms):
            raise PlannerInputError(f"--mpc.bank-terms names a term twice: {' '.join(self.bank_terms)}")
        for name, allowed in (("estimate", ("noisy", "filtered", "exact")), ("identify", ("rls", "bank", "off")),
                              ("robust_score", ("mean", "worst"))):
            if getattr(self, name) not in allowed:
                raise PlannerInputError(f"--mpc.{name.replace('_', '-')} must be one of {', '.join(allowed)}, "
                                        f"got {getattr(self, name)!r}")
