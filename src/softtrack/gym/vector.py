"""The training environment as a ``gymnasium.vector.VectorEnv`` (and a one-environment ``gymnasium.Env`` view).

It is ``env.TrackingEnv`` itself, built as ``softtrack train`` builds it (rl/train.py: the teacher
behind its adapter, its PyTorch mirror for the teacher's mean, the clips resolved for that teacher,
its PD drive), from one ``EnvConfig``; a step is ``TrackingEnv.step``. So a seed gives the same
transitions through this door as through `softtrack train` (tests/test_gym.py compares them).

Spaces (per environment; the vector env's are these batched over ``num_envs``):

- observation: a Dict of float32 Boxes, the env's observation groups: ``policy`` (967: the
  residual's input, env/observations.py: history, teacher mean, feedback; within +-10), ``critic``
  (the privileged noiseless group, observations.CRITIC_LAYOUT; unbounded), ``teacher`` (the teacher's
  own input: 154, teacher.OBS_SLICES, within +-100; GEAR-SONIC's view, policy/sonic.py, wider and
  unbounded) and ``teacher_mean`` (29: the frozen teacher's action this step; unbounded).
- action (``action_mode``): ``correction`` (default): the residual's correction, added to the
  teacher's mean inside (the teacher is applied by the environment), bounded like the residual's
  (1.0 on the twelve leg joints, 0.25 elsewhere, normalized units); ``full``: the whole normalized
  joint command (target = default + action_scale * clip(a, +-20)), bounded at +-20.

Rewards: the run's reward profile (section 7), the weighted sum. Episode ends (section 8/9):
``terminated`` = task failure or the reference's end (nothing to bootstrap); ``truncated`` = the
10 s time limit only (artificial: bootstrap from ``info["final_obs"]["critic"]``).

Autoreset: ``AutoresetMode.SAME_STEP``. An environment whose episode ended is reset inside that
same step (a new clip, phase and tile), so the observation returned is its next episode's first;
``info["final_obs"]`` holds, where ``info["_final_obs"]`` is true (truncated environments), the
critic observation of the pre-reset state (the environment computes no final policy observation:
a failure or a reference end is terminal).

info (arrays over environments): ``reward_terms`` (weighted terms, each (N,)), ``raw_reward_terms``
(unweighted), ``failed``, ``reference_end``, ``time_limit``, ``termination_criteria`` (each failure
criterion (N,) bool: which fired), ``root_error_sq`` (squared pelvis/reference distance after the
step), ``episode_step`` (control steps into the episode, after any reset), and ``teacher_mean``
(the mean the correction was added to).
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from typing import Literal

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from softtrack.env.observations import ACTOR_SIZE, CRITIC_SIZE, PROPRIO_CLIP
from softtrack.env.tracking_env import EnvConfig, TrackingEnv
from softtrack.robot import COMMAND_CLIP, G1Spec
from softtrack.teacher import DEFAULT_TEACHER, OBS_CLIP, OBS_SIZE

ActionMode = Literal["correction", "full"]
GROUPS = (("policy", "actor", ACTOR_SIZE), ("critic", "critic", CRITIC_SIZE), ("teacher", "teacher", OBS_SIZE),
          ("teacher_mean", "teacher_mean", 29))
"""(gym key, TrackingEnv.obs key, size) of each observation group."""
BOUNDS = {"policy": PROPRIO_CLIP, "teacher": OBS_CLIP}
"""Groups whose values are clipped by construction: the policy group (history and teacher mean at +-10, the
feedback values within +-1) and the teacher's input (+-100); the others are unbounded."""


def id_config(family: str, backend: str, base: EnvConfig | None = None) -> EnvConfig:
    """The EnvConfig of an id: ``base`` (default EnvConfig()) with that family (``train``: base's own
    families) and soil backend."""
    from softtrack.gym import TRAIN_FAMILIES

    base = base or EnvConfig()
    fams = base.families if family == TRAIN_FAMILIES else (family,)
    return replace(base, families=fams, soil=replace(base.soil, backend=backend))


@lru_cache(maxsize=4)
def _teacher(spec: str):
    """The teacher behind its adapter and its PyTorch mirror, once per process (the weights are frozen)."""
    from softtrack.policy.teachers import load_teacher

    teacher = load_teacher(spec)
    return teacher, teacher.torch_module()


def make_tracking_env(cfg: EnvConfig, n: int, seed: int, teacher_spec: str = DEFAULT_TEACHER):
    """(TrackingEnv, teacher, teacher mean function) built as rl/train.py's Trainer builds them."""
    import torch

    from softtrack.motion.library import resolve_clips
    from softtrack.policy.teachers import windows_teacher

    teacher, module = _teacher(teacher_spec)

    def teacher_mean(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.from_numpy(obs)).numpy()

    clips = resolve_clips(cfg.clips, windows_teacher(teacher, teacher_spec))
    env = TrackingEnv(cfg, n, teacher_mean, seed=seed, clips=clips, drive=teacher.drive,
                      teacher_view=teacher.observer(n))
    return env, teacher, teacher_mean


def correction_bound() -> np.ndarray:
    """The residual's bound per joint (policy/residual.py): 1.0 on the legs, 0.25 elsewhere."""
    from softtrack.policy.residual import BASE_BOUND, EXTRA_BOUND

    return (BASE_BOUND + EXTRA_BOUND * G1Spec().leg_mask).astype(np.float32)


def single_spaces(action_mode: ActionMode, teacher_size: int = OBS_SIZE) -> tuple[spaces.Dict, spaces.Box]:
    """``teacher_size``: the width of the teacher's own input (154; GEAR-SONIC's view is wider and unclipped)."""
    canonical = teacher_size == OBS_SIZE
    obs = spaces.Dict({k: spaces.Box(-BOUNDS.get(k, np.inf) if k != "teacher" or canonical else -np.inf,
                                     BOUNDS.get(k, np.inf) if k != "teacher" or canonical else np.inf,
                                     (teacher_size if k == "teacher" else d,), np.float32)
                       for k, _, d in GROUPS})
    if action_mode == "correction":
        b = correction_bound()
        act = spaces.Box(-b, b, dtype=np.float32)
    elif action_mode == "full":
        act = spaces.Box(-COMMAND_CLIP, COMMAND_CLIP, (29,), np.float32)
    else:
        raise ValueError(f"action_mode {action_mode!r}: correction or full")
    return obs, act


class TrackingVectorEnv(VectorEnv):
    """``num_envs`` G1 tracking environments on one host (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 4, family: str = "sand", backend: str = "surrogate",
                 action_mode: ActionMode = "correction", env_config: EnvConfig | None = None,
                 teacher: str = DEFAULT_TEACHER, seed: int = 0, max_episode_steps: int | None = None):
        """``env_config``: the EnvConfig to start from (its families and soil backend are replaced by the
        id's); ``seed``: the seed used when ``reset`` is called without one."""
        self.cfg = id_config(family, backend, env_config)
        self.num_envs, self.action_mode, self.teacher_spec = int(num_envs), action_mode, teacher
        self.single_observation_space, self.single_action_space = single_spaces(
            action_mode, _teacher(teacher)[0].observation_size)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seed = seed
        self.env: TrackingEnv | None = None
        self._start = None

    # ---- building and resets ----------------------------------------------------------
    def _build(self, seed: int) -> None:
        self.env, self.teacher, _ = make_tracking_env(self.cfg, self.num_envs, seed, self.teacher_spec)
        self._seed = seed
        self._start = self.env.snapshot()  # a reset with this seed again restores this state exactly

    def _obs(self) -> dict[str, np.ndarray]:
        o = self.env.obs
        return {k: o[src].astype(np.float32, copy=True) for k, src, _ in GROUPS}

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        """With ``seed`` (an int, or a list whose first entry is used): the environment as built with that
        seed (rebuilt, or restored to its start state); without: every environment starts a new episode,
        continuing the random streams."""
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        if seed is not None:
            self.action_space.seed(int(seed))
        if self.env is None or (seed is not None and int(seed) != self._seed):
            self._build(self._seed if seed is None else int(seed))
        elif seed is not None:
            self.env.restore(self._start)
        else:
            self.env._reset(np.arange(self.num_envs))
            self.env.obs = self.env._observe()
        return self._obs(), {"episode_step": self.env.ep_steps.copy()}

    # ---- the step --------------------------------------------------------------------------
    def full_action(self, action: np.ndarray) -> np.ndarray:
        """The normalized joint command a (correction or full) action gives at this step."""
        a = np.asarray(action, np.float64).reshape(self.num_envs, 29)
        if self.action_mode == "correction":
            return self.env.obs["teacher_mean"].astype(np.float64) + a
        return a

    def step(self, action):
        if self.env is None:
            raise RuntimeError("call reset() before step()")
        mean = self.env.obs["teacher_mean"].copy()
        r = self.env.step(self.full_action(action))
        terminated = r.failed | r.reference_end
        truncated = r.truncated.copy()
        info = {"reward_terms": r.terms, "raw_reward_terms": r.raw_terms, "failed": r.failed.copy(),
                "reference_end": r.reference_end.copy(), "time_limit": r.truncated.copy(),
                "termination_criteria": {k: v & r.failed for k, v in r.criteria.items()},
                "root_error_sq": r.root_error_sq, "episode_step": self.env.ep_steps.copy(), "teacher_mean": mean}
        if r.terminal_critic is not None:
            info["final_obs"] = {"critic": r.terminal_critic}
            info["_final_obs"] = truncated.copy()
        return self._obs(), r.reward.astype(np.float64), terminated, truncated, info

    def close_extras(self, **kwargs):
        self.env = None


class TrackingSingleEnv(gymnasium.Env):
    """One environment of ``TrackingVectorEnv`` as a ``gymnasium.Env`` (batch axis removed). After an
    episode ends the environment has already started its next one (the vector env's same-step reset),
    so the observation returned with terminated/truncated is the next episode's first; ``reset`` starts
    a new one in any case."""

    metadata = {"render_modes": []}

    def __init__(self, family: str = "sand", backend: str = "surrogate", action_mode: ActionMode = "correction",
                 env_config: EnvConfig | None = None, teacher: str = DEFAULT_TEACHER, seed: int = 0):
        self.vec = TrackingVectorEnv(1, family, backend, action_mode, env_config, teacher, seed)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space

    @staticmethod
    def _one(x):
        if isinstance(x, dict):
            return {k: TrackingSingleEnv._one(v) for k, v in x.items()}
        return x[0] if isinstance(x, np.ndarray) and x.ndim >= 1 else x

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed, options=options)
        return self._one(obs), self._one(info)

    def step(self, action):
        obs, rew, term, trunc, info = self.vec.step(np.asarray(action)[None])
        return self._one(obs), float(rew[0]), bool(term[0]), bool(trunc[0]), self._one(info)
