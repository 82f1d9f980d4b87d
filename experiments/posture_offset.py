"""A fixed posture change, no learning: write a checkpoint whose correction is one constant normalized
offset on both legs (the extra branch's output bias; its output weights stay zero), to evaluate beside
the teacher with `softtrack evaluate --policy OUT.pt`.

    python experiments/posture_offset.py runs/train/checkpoints/start.pt --offset hip_pitch=-0.2 knee=0.4 \\
        ankle_pitch=-0.2 --out crouch.pt

FROM must be a start checkpoint of `softtrack train` (zero correction), so the offset is all there is.

Journal entries:
    docs/journal/2026-12-18-twins-restart-together-and-reward-of-a-fall.md
    docs/journal/2026-12-19-lambda-1-gain-does-not-repeat.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from softtrack.policy.residual import EXTRA_BOUND
from softtrack.robot import G1Spec


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("start", type=Path, help="checkpoints/start.pt of a softtrack train run")
    ap.add_argument("--offset", nargs="+", required=True, metavar="JOINT=VALUE",
                    help="leg joint without side and suffix (hip_pitch, hip_roll, hip_yaw, knee, ankle_pitch, "
                         "ankle_roll) = normalized offset, |value| < 0.75, the same on both legs")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    ck = torch.load(a.start, weights_only=False)
    extra = ck["residual"]["extra"]
    last = max(k for k in extra if k.endswith(".bias"))  # the output layer
    if any(float(v.abs().max()) for k, v in extra.items() if k.startswith(last.split(".")[0] + ".")):
        raise SystemExit(f"{a.start}: the extra branch's output layer is not zero; give a start checkpoint")
    spec = G1Spec()
    bias = extra[last]
    for item in a.offset:
        name, _, value = item.partition("=")
        v = float(value)
        if not abs(v) < EXTRA_BOUND:
            raise SystemExit(f"--offset {item}: |value| must be below the extra branch's bound {EXTRA_BOUND}")
        joints = [i for i, n in enumerate(spec.joint_names) if spec.leg_mask[i] and n in
                  (f"left_{name}_joint", f"right_{name}_joint")]
        if len(joints) != 2:
            raise SystemExit(f"--offset {item}: {name!r} is not a leg joint (hip_pitch, hip_roll, hip_yaw, knee, "
                             "ankle_pitch, ankle_roll)")
        for j in joints:
            bias[j] = math.atanh(v / EXTRA_BOUND)
    torch.save(ck, a.out)
    print(f"wrote {a.out}: constant leg offsets {', '.join(a.offset)}")
    return a.out


if __name__ == "__main__":
    main()
