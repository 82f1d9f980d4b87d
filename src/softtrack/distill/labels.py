"""Labels for distillation: the planner's correction at the states a policy visits (DAgger).

``LabelingPolicy`` is an evaluation policy (eval.rollout.TrackingRunner steps it like any other):
at every control step it builds the student's 967 inputs exactly as `--policy CHECKPOINT` does
(eval.policies.ResidualPolicy.inputs: history, teacher mean, kinematic feedback), asks the planner
for its correction from the same state (PRIVILEGED: the planner clones the loop's simulator), records
(inputs, planner correction, student correction) and applies either the planner's action (round 0:
the expert's own states) or the student's (later rounds: the student's states, the planner's labels).

A chunk is one `softtrack evaluate`-style run (one family, all clips as environments) whose
evaluation.json counts the acting policy's failures on the training windows; its labels are one
compressed npz beside it, written atomically after the run finished, so an interrupted chunk is
simply run again.
"""

from __future__ import annotations

import numpy as np

from softtrack.eval.policies import ResidualPolicy
from softtrack.planner.sampling import PlannerPolicy
from softtrack.robot import FOOT_LINKS

LABEL_FILE = "labels.npz"
# recorded beside each label, read by no policy: the teacher's 154-value observation as it saw it (the
# reference joint command and orientation among them), the reference's next half second
# (PolicyInput.reference_ahead), the simulator's generalized state qpos, qvel (PRIVILEGED), and the soil under
# each foot (soil_under_feet: the load a foot force sensor would read, and the soil's own state, PRIVILEGED)
EXTRA_INPUTS = ("teacher_obs", "reference_ahead", "state", "soil_under_feet")
SOIL_WINDOW, SOIL_SQUARE_M = 5, 0.04  # squares per side of the surface window centred under each foot, their size
# where a planning step's candidates start: the planner's own warm-started plan, or the acting student's correction
LABEL_CENTERS = ("planner", "student")


def soil_under_feet(runner, n: int) -> np.ndarray:
    """(n, 2 + 2 * SOIL_WINDOW**2) per environment: each foot's soil force magnitude in the last tick (N), then per
    foot the material surface minus the sole's lowest point on SOIL_WINDOW x SOIL_WINDOW squares of SOIL_SQUARE_M
    centred under the foot (m; negative: the sole is below the surface, i.e. sunk; 0 where there is no material).
    What the qpos and qvel of ``state`` do not hold: the heightfield the feet have pressed. Zeros off soil."""
    out = np.zeros((n, 2 + 2 * SOIL_WINDOW ** 2), np.float32)
    c = getattr(runner, "coupling", None)
    if c is None:
        return out
    host = c.host
    ids = [host.body_id(f) for f in FOOT_LINKS]
    out[:, :2] = c.material_force[:, ids]
    half = SOIL_WINDOW * SOIL_SQUARE_M / 2
    for i, e in enumerate(c.soil_envs):
        for k, (f, side) in enumerate(zip(ids, ("left", "right"))):
            xy = host.datas[e].xpos[f][:2]
            win = c.soil.surface_window(i, xy - half, SOIL_WINDOW, SOIL_SQUARE_M) - c.sole_height(e, side)
            out[e, 2 + k * SOIL_WINDOW ** 2: 2 + (k + 1) * SOIL_WINDOW ** 2] = np.nan_to_num(win.ravel(), nan=0.0)
    return out


class LabelingPolicy:
    """The student acts (or the planner, with ``expert_acts``); the planner labels every step. With more
    than one planner (``chains``: independently seeded, each with its own warm-started plan) the label is
    the mean of their corrections: if each is the state's correction plus noise of its own random history,
    the mean of M has 1/M of the noise (experiments/label_repeatability.py --planners measures it).
    ``center="student"``: every planning step perturbs the student's own correction at that state instead of
    the planner's shifted plan, so a label is a local improvement of the student's action: where several
    corrections score alike, the label stays in the student's mode instead of a planner chain's."""

    privileged = True  # the labels use the simulator as the planner's model

    def __init__(self, student: ResidualPolicy, planner: PlannerPolicy | list[PlannerPolicy], expert_acts: bool,
                 center: str = "planner"):
        if center not in LABEL_CENTERS:
            raise ValueError(f"center must be one of {LABEL_CENTERS}, got {center!r}")
        self.planners = list(planner) if isinstance(planner, (list, tuple)) else [planner]
        self.student, self.planner, self.expert_acts = student, self.planners[0], bool(expert_acts)
        self.center = center
        self.inputs: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.student_corr: list[np.ndarray] = []
        self.extras: dict[str, list[np.ndarray]] = {k: [] for k in EXTRA_INPUTS}
        self.parts: list[tuple[np.ndarray, np.ndarray]] = []  # (teacher mean, applied correction)

    def info(self) -> dict:
        return {"policy": "distill-labeling", "privileged": True, "acting": "planner" if self.expert_acts else "student",
                "planner": self.planner.info()["planner"], "chains": len(self.planners),
                "planner_seeds": [p.seed for p in self.planners], "label_center": self.center,
                "student": self.student.info}

    def bind(self, runner) -> None:
        self.runner = runner
        self.planner.bind(runner)
        for p in self.planners[1:]:
            p.world, p.keys = self.planner.world, self.planner.keys  # one set of trial environments, one after another

    def start(self, n: int) -> None:
        self.student.start(n)
        for p in self.planners:
            p.start(n)

    def reset(self, env: int) -> None:
        self.student.reset(env)
        for p in self.planners:
            p.reset(env)

    def summary(self) -> dict:
        out = self.planner.summary()
        if len(self.planners) > 1:
            out["chains"] = len(self.planners)
            out["planning_wall_s"] = sum(p.plan_s for p in self.planners)
            out["trial_env_steps"] = sum(p.trial_env_steps for p in self.planners)
        return out

    def __call__(self, inp) -> np.ndarray:
        feats, mean = self.student.inputs(inp)
        corr = self.student.correction(feats)
        for p in self.planners:
            if self.center == "student":
                p.center_on(corr)  # a planning step improves the student's action, not the planner's own plan
            p(inp, mean)  # plans (or follows its plan) from this state; records (mean, correction)
        label = self.planner.parts[-1][1] if len(self.planners) == 1 else \
            np.mean([p.parts[-1][1] for p in self.planners], axis=0, dtype=np.float32)
        self.inputs.append(feats)
        self.labels.append(label)
        self.student_corr.append(corr)
        self.extras["teacher_obs"].append(np.array(inp.teacher, np.float32))  # a copy: the loop reuses its buffer
        self.extras["reference_ahead"].append(inp.reference_ahead().astype(np.float32))
        self.extras["state"].append(np.concatenate([inp.qpos, inp.qvel], axis=1).astype(np.float32))
        self.extras["soil_under_feet"].append(soil_under_feet(self.runner, len(feats)))
        applied = label if self.expert_acts else corr
        self.parts.append((mean.copy(), applied))
        return mean + applied

    def arrays(self, clip_names: list[str]) -> dict[str, np.ndarray]:
        """Labels as (steps * envs) rows: inputs (967), label (29), the student's correction (29), the
        environment's clip name, the control step, and the candidate inputs the student does not read
        (EXTRA_INPUTS), for refits that ask whether its inputs are the limit."""
        steps, n = len(self.labels), len(clip_names)
        return {"inputs": np.concatenate(self.inputs).astype(np.float32),
                "label": np.concatenate(self.labels).astype(np.float32),
                "student": np.concatenate(self.student_corr).astype(np.float32),
                "clip": np.tile(np.array(clip_names), steps),
                "step": np.repeat(np.arange(steps), n),
                **{k: np.concatenate(v) for k, v in self.extras.items()}}
