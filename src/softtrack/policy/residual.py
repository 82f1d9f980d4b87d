"""The bounded residual over the frozen teacher, report section 5.2.

    mu = frozen_teacher(observation)
         + 0.25 * tanh(base_MLP(features))
         + leg_mask * 0.75 * tanh(extra_MLP(features))

Both branches: 967 -> 128 -> 128 -> 29, SiLU; input the actor's 967 values (env.observations).
The added branch's output layer starts at zero, so its first forward reproduces the starting
policy exactly; without an ``--init`` checkpoint the base branch's output layer starts at zero
too (the report starts from a separately trained residual that is not public), so the starting
policy is the teacher itself, bit for bit. Legs are found by joint name (robot.leg_mask).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from softtrack.env.observations import ACTOR_SIZE
from softtrack.robot import JOINT_NAMES, G1Spec
from softtrack.teacher import TeacherIntegrityError, tensor_digest

BASE_BOUND = 0.25
EXTRA_BOUND = 0.75
HIDDEN = (128, 128)


def branch(n_in: int = ACTOR_SIZE, n_out: int = len(JOINT_NAMES), hidden=HIDDEN) -> nn.Sequential:
    layers, k = [], n_in
    for h in hidden:
        layers += [nn.Linear(k, h), nn.SiLU()]
        k = h
    layers.append(nn.Linear(k, n_out))
    return nn.Sequential(*layers)


def parameter_count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class ResidualActor(nn.Module):
    """Teacher (frozen, inside, hash-checked) plus the two bounded residual branches."""

    def __init__(self, teacher: nn.Module, zero_base: bool = True, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.base = branch()
        self.extra = branch()
        with torch.no_grad():
            self.extra[-1].weight.zero_()
            self.extra[-1].bias.zero_()
            if zero_base:
                self.base[-1].weight.zero_()
                self.base[-1].bias.zero_()
        self.teacher = teacher
        for p in self.teacher.parameters():
            p.requires_grad_(False)
        self.register_buffer("leg_mask", torch.tensor(G1Spec().leg_mask, dtype=torch.float32))
        self.teacher_digest = tensor_digest(self.teacher)

    def residual_parameters(self):
        return list(self.base.parameters()) + list(self.extra.parameters())

    def residual_state(self) -> dict:
        return {"base": self.base.state_dict(), "extra": self.extra.state_dict()}

    def load_residual(self, state: dict) -> None:
        self.base.load_state_dict(state["base"], strict=True)
        self.extra.load_state_dict(state["extra"], strict=True)

    def correction(self, features: torch.Tensor) -> torch.Tensor:
        return BASE_BOUND * torch.tanh(self.base(features)) + self.leg_mask * EXTRA_BOUND * torch.tanh(self.extra(features))

    def bound(self) -> torch.Tensor:
        """Total correction bound per joint: 1.0 on the twelve leg actions, 0.25 elsewhere."""
        return BASE_BOUND + EXTRA_BOUND * self.leg_mask

    def teacher_mean(self, teacher_obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.teacher(teacher_obs)

    def forward(self, teacher_obs: torch.Tensor, features: torch.Tensor, teacher_mean: torch.Tensor | None = None):
        """Mean action (N, 29); ``teacher_mean`` may be passed when already computed for these observations."""
        t = self.teacher_mean(teacher_obs) if teacher_mean is None else teacher_mean
        return t + self.correction(features)

    def verify_teacher(self, where: str) -> None:
        if tensor_digest(self.teacher) != self.teacher_digest:
            raise TeacherIntegrityError(f"frozen teacher tensors changed ({where})")


def check_start_preserved(actor: ResidualActor, teacher_obs: np.ndarray, features: np.ndarray,
                          reference: np.ndarray) -> None:
    """The first forward must reproduce the starting policy exactly (bit for bit), else stop."""
    dev = actor.leg_mask.device
    with torch.no_grad():
        mu = actor(torch.from_numpy(teacher_obs).to(dev), torch.from_numpy(features).to(dev)).cpu().numpy()
    if not np.array_equal(mu, reference):
        diff = float(np.abs(mu - reference).max())
        raise TeacherIntegrityError(f"the residual's first forward changes the starting policy (max |diff| {diff:.3g})")

