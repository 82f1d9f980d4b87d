"""Behaviour fingerprints for refactors: run the demo's three evaluations (rigid, surrogate, coarse
MPM) and a fixed-seed surrogate training run through the real CLI, and print the SHA-256 of each
evaluation's numbers (the `families` block of evaluation.json, canonical JSON) and the final
checkpoint's file hash. A refactor that claims "behaviour unchanged" must leave every one equal.

    python scripts/fingerprints.py [--out DIR] [--check scripts/fingerprints.json]

Writes DIR/fingerprints.json; with --check, exits 1 naming every fingerprint that differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CLI = [sys.executable, "-m", "softtrack.cli"]
RUNS = {
    "rigid": ["evaluate", "--families", "ground", "--clips", "dev", "--seed", "23", "--duration", "10"],
    "surrogate": ["evaluate", "--soil", "surrogate", "--families", "sand", "mud", "mixed_rocks", "--clips", "dev",
                  "--seed", "23", "--duration", "10", "--depth", "0.14"],
    "mpm": ["evaluate", "--soil", "mpm", "--voxel", "0.08", "--families", "sand", "--clips", "dev", "--seed", "23",
            "--duration", "0.5", "--depth", "0.14"],
}
TRAIN = ["train", "--soil", "surrogate", "--rollouts", "3", "--envs", "4", "--seed", "23", "--checkpoint-every", "3"]


def numbers_digest(evaluation: dict) -> str:
    return hashlib.sha256(json.dumps(evaluation["families"], sort_keys=True).encode()).hexdigest()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="folder for the runs (default: a temporary one)")
    ap.add_argument("--check", type=Path, default=None, help="a fingerprints.json to compare with")
    a = ap.parse_args()
    root = a.out or Path(tempfile.mkdtemp(prefix="fingerprints-"))
    out = {}
    for name, argv in RUNS.items():
        d = root / name
        subprocess.run(CLI + argv + ["--out", str(d), "--force"], check=True, stdout=subprocess.DEVNULL)
        out[f"evaluate:{name}"] = numbers_digest(json.loads((d / "evaluation.json").read_text()))
    d = root / "train"
    subprocess.run(CLI + TRAIN + ["--out", str(d), "--force"], check=True, stdout=subprocess.DEVNULL)
    out["train:final.pt"] = json.loads((d / "result.json").read_text())["final_sha256"]
    (root / "fingerprints.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    if a.check is not None:
        want = json.loads(a.check.read_text())
        bad = [k for k in want if want[k] != out.get(k)]
        print("unchanged" if not bad else f"CHANGED: {', '.join(bad)}")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
