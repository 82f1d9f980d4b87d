"""Section 15 for a study: hashes of every package file, data and assets, checkpoint SHA256 of
every phase, frozen-teacher checks, exit status of every process, test count; and a
verification summary (each check with its verdict) for the top of the report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from softtrack import assets
from softtrack.provenance import git_revision, source_hashes, versions, write_json
from softtrack.rl.train import file_sha256


def count_tests() -> dict:
    root = Path(__file__).resolve().parents[3]
    if not (root / "tests").is_dir():
        return {"count": None, "note": "no tests/ next to the package (installed without the repository)"}
    r = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", str(root / "tests")],
                       capture_output=True, text=True, timeout=600, cwd=root)
    last = [ln for ln in r.stdout.splitlines() if "collected" in ln or "tests" in ln]
    n = sum(1 for ln in r.stdout.splitlines() if "::" in ln)
    return {"count": n, "summary": last[-1] if last else "", "exit_status": r.returncode}


def write_provenance(out: Path, state: dict, arms: dict, count: bool = True) -> dict:
    checks, checkpoints, teacher = [], [], set()
    for arm, res in arms.items():
        for ph in res["phases"]:
            d = Path(ph["dir"])
            for line in (d / "checkpoints.jsonl").read_text().splitlines():
                rec = json.loads(line)
                ok = file_sha256(d / "checkpoints" / rec["name"]) == rec["sha256"]
                checkpoints.append({"arm": arm, "phase": ph["phase"], **rec, "verified": ok})
            receipt = json.loads((d / "receipt.json").read_text())
            teacher.add((receipt.get("teacher_sha256"), receipt.get("teacher_tensor_digest")))
    evals = sorted((out / "eval").glob("*/receipt.json"))
    eval_teacher = {json.loads(p.read_text()).get("policy", {}).get("teacher_sha256") for p in evals}
    processes = [{"step": name, **a} for name, st in state["steps"].items() for a in st["attempts"]]
    checks.append(("every checkpoint file matches its recorded SHA256", all(c["verified"] for c in checkpoints)))
    checks.append(("one frozen teacher (file and tensor digest) across every training phase", len(teacher) <= 1))
    checks.append(("every evaluation used the pinned teacher file",
                   eval_teacher <= {assets.asset_sha256(assets.TEACHER_PPO)}))
    checks.append(("every retained process exited 0",
                   all(st["attempts"][-1]["exit_status"] == 0 for st in state["steps"].values() if st["attempts"])))
    tests = count_tests() if count else {"count": None, "note": "not counted (--no-count-tests)"}
    rec = {"verification": [{"check": c, "pass": bool(v)} for c, v in checks],
           "git": git_revision(), "versions": versions(), "source_sha256": source_hashes(),
           "assets": assets.receipt(), "teacher": [list(t) for t in sorted(teacher, key=str)],
           "checkpoints": checkpoints, "processes": processes, "tests": tests,
           "discarded_attempts": {name: st.get("discarded", []) for name, st in state["steps"].items() if st.get("discarded")}}
    write_json(out / "provenance.json", rec)
    return rec
