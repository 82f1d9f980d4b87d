"""Action accounting, report section 11: where the command variation comes from.

For consecutive control steps of one episode (reset boundaries excluded), with teacher mean
T, residual correction R and the applied command a = clip(T + R, +-20):

    sum |a_t - a_{t-1}|^2 = sum |dT|^2 + sum |dR|^2 + 2 sum dT.dR + clip remainder

The clip remainder is zero unless the +-20 command clip was active.
"""

from __future__ import annotations

import numpy as np

from softtrack.robot import COMMAND_CLIP


def action_accounting(teacher: np.ndarray, residual: np.ndarray, episode: np.ndarray) -> dict:
    """teacher, residual: (steps, N, 29); episode: (steps, N) episode index of each step's action."""
    a = np.clip(teacher + residual, -COMMAND_CLIP, COMMAND_CLIP)
    same = (episode[1:] == episode[:-1])[..., None]
    dT, dR, da = np.diff(teacher, axis=0) * same, np.diff(residual, axis=0) * same, np.diff(a, axis=0) * same
    total = float((da ** 2).sum())
    t, r, c = float((dT ** 2).sum()), float((dR ** 2).sum()), float(2 * (dT * dR).sum())
    pairs = int(same.sum())
    return {"pairs": pairs, "total": total, "teacher_part": t, "residual_part": r, "cross_term": c,
            "clip_remainder": total - (t + r + c),
            "per_pair": {k: v / pairs if pairs else float("nan") for k, v in
                         (("total", total), ("teacher_part", t), ("residual_part", r), ("cross_term", c))}}
