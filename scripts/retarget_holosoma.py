"""A G1 motion retargeted from human motion with holosoma-retargeting, as a clip softtrack loads (`make retarget`).

holosoma-retargeting (PyPI, Apache-2.0 code) ships an interaction-mesh retargeter and human demo motions; it runs
in its own venv (``--venv``, default .venv-retarget, which `make retarget` builds: torch 2.13.0 CPU, the package,
and mujoco 3.11.0, because with mujoco >= 3.12 its retargeter leaves every joint at zero without an error: its
joint-type test no longer matches). This script

1. runs the package's ``examples/robot_retarget.py`` headless on one of its OMOMO demo motions (``--motion``,
   default ``sub3_largebox_003``, 6.5 s of box lifting at 30 fps; nothing outside the wheel is needed) in a work
   folder beside ``--out`` (OUT-work), giving ``qpos`` (T, 36): pelvis position and wxyz orientation, 29 joints;
2. checks the joints moved (the mujoco pin's symptom), then builds the clip with softtrack's own code
   (motion/retarget.py: resampled to 50 Hz, every body by our G1's forward kinematics; the package's converter is
   not used: it stores world-frame angular velocity where MuJoCo reads body-frame, so its body velocities are
   wrong), validates it as ``--clips`` does and writes ``OUT/<motion>.npz`` and ``OUT/<motion>.json`` (its
   provenance: package, versions, the retargeter's command, SHA256s, the data-licence note).

The demo data carry no licence of their own (OMOMO via InterMimic, from SMPL-H; see docs/teachers.md), so the clip
is written under runs/, never shipped. Then:

    .venv/bin/softtrack clips --paths runs/retarget
    .venv/bin/softtrack evaluate --clips runs/retarget/sub3_largebox_003.npz --families ground --duration 6
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "holosoma-retargeting==0.1.0"
MOTIONS = ("sub3_largebox_003", "sub10_largebox_049")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--motion", default=MOTIONS[0], choices=MOTIONS, help="the package's OMOMO demo motion")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "retarget", help="folder for the clip and its work")
    ap.add_argument("--venv", type=Path, default=ROOT / ".venv-retarget", help="the retargeter's own venv")
    args = ap.parse_args(argv)
    py = args.venv / "bin" / "python"
    if not py.is_file():
        ap.error(f"{py} missing: `make retarget` builds the retargeter's venv")
    pkg = Path(subprocess.run([str(py), "-c", "import holosoma_retargeting, os; "
                               "print(os.path.dirname(holosoma_retargeting.__file__))"],
                              capture_output=True, text=True, check=True).stdout.strip())
    work = args.out.parent / f"{args.out.name}-work"  # beside OUT, so that `clips --paths OUT` lists clips only
    work.mkdir(parents=True, exist_ok=True)
    for name in ("models", "demo_data"):  # the retargeter reads both relative to its working folder
        link = work / name
        if not link.exists():
            link.symlink_to(pkg / name)
    cmd = [str(py), str(pkg / "examples" / "robot_retarget.py"), "--data_path", "demo_data/OMOMO_new",
           "--task-type", "robot_only", "--task-name", args.motion, "--data_format", "smplh",
           "--save_dir", "out"]
    raw = work / "out" / f"{args.motion}.npz"
    t0, reused = time.perf_counter(), raw.is_file()
    if not reused:
        print(f"retargeting {args.motion} (about 5 minutes on one core here) ...", flush=True)
        subprocess.run(cmd, cwd=work, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    retarget_s = None if reused else round(time.perf_counter() - t0, 1)  # None: an earlier run's output reused

    sys.path.insert(0, str(ROOT / "src"))
    import numpy as np

    from softtrack.hashing import sha256_file
    from softtrack.motion.clip import load_clip
    from softtrack.motion.retarget import clip_from_qpos
    from softtrack.provenance import write_json

    with np.load(raw) as z:
        qpos, fps = np.asarray(z["qpos"], float), float(z["fps"])
    moved = float(np.ptp(qpos[:, 7:], axis=0).max())
    if moved < 0.1:
        print(f"the retargeted joints barely move (largest range {moved:.3g} rad): the retargeter's mujoco must be "
              "3.11.0 (see --help)", file=sys.stderr)
        return 1
    versions = subprocess.run([str(py), "-c", "import mujoco, importlib.metadata as m; "
                               "print(mujoco.__version__, m.version('holosoma-retargeting'))"],
                              capture_output=True, text=True, check=True).stdout.split()
    clip = clip_from_qpos(args.motion, qpos, fps, {"retargeted_by": PACKAGE, "demo_motion": args.motion})
    out = args.out / f"{args.motion}.npz"
    clip.save(out)
    back = load_clip(out)  # the validation every --clips file gets
    write_json(args.out / f"{args.motion}.json", {
        "what": f"{args.motion} (holosoma-retargeting's OMOMO demo) retargeted to the G1, as a softtrack clip",
        "retargeter": {"package": PACKAGE, "mujoco": versions[0], "command": cmd, "wall_s": retarget_s,
                       "output": str(raw), "output_sha256": sha256_file(raw), "fps": fps, "frames": len(qpos)},
        "clip": {"path": str(out), "sha256": sha256_file(out), "fps": back.fps, "frames": back.num_frames,
                 "duration_s": back.duration, "method": "motion/retarget.py: 50 Hz resampling, our G1's forward "
                                                       "kinematics"},
        "data_licence": "none stated for the demo data (OMOMO processed by InterMimic, from SMPL-H): research use; "
                        "not shipped"})
    print(f"wrote {out} ({back.num_frames} frames at {back.fps:g} Hz, {back.duration:.2f} s) and its provenance "
          f"{args.out / (args.motion + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
