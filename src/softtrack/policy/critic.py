"""The critic (report section 6): MLP 2048/2048/1024/1024/512/512, SiLU, scalar value, with running
normalisation of its noiseless privileged input (layout in env.observations.CRITIC_LAYOUT). Other
widths come from a training profile (rl.config.PROFILES)."""

from __future__ import annotations

import torch
from torch import nn


def critic_mlp(n_in: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers, k = [], n_in
    for h in hidden:
        layers += [nn.Linear(k, h), nn.SiLU()]
        k = h
    layers.append(nn.Linear(k, 1))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean/variance normalisation of the critic input (parallel-variance update)."""

    def __init__(self, n: int, eps: float = 1e-2):
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", torch.zeros(n, dtype=torch.float64))
        self.register_buffer("var", torch.ones(n, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.to(torch.float64)
        n = x.shape[0]
        m, v = x.mean(0), x.var(0, unbiased=False)
        tot = self.count + n
        delta = m - self.mean
        self.var.copy_((self.var * self.count + v * n + delta ** 2 * self.count * n / tot) / tot)
        self.mean.add_(delta * n / tot)
        self.count.copy_(tot)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + self.eps)).to(x.dtype)


class Critic(nn.Module):
    """``hidden_inputs``: input entries zeroed after normalisation, so the value cannot depend on them
    (--ppo.no-critic-previous-actions hides the history's previous actions)."""

    def __init__(self, n_in: int, hidden: tuple[int, ...], hidden_inputs: slice | None = None):
        super().__init__()
        self.hidden = tuple(hidden)
        self.norm = RunningNorm(n_in)
        self.net = critic_mlp(n_in, self.hidden)
        mask = None
        if hidden_inputs is not None:
            mask = torch.ones(n_in)
            mask[hidden_inputs] = 0.0
        self.register_buffer("input_mask", mask, persistent=False)  # a setting of the run, not a weight

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.norm(obs)
        if self.input_mask is not None:
            x = x * self.input_mask
        return self.net(x).squeeze(-1)
