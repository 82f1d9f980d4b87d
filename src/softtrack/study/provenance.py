"""Section 15 for a study: hashes of every package file, data and assets, checkpoint SHA256 of
every phase, frozen-teacher checks, exit status of every process, the outcome of the test suite
(from a run, not a collection), whether every process ran the source the study began with; and a
verification summary (each check with its verdict) for the top of the report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from softtrack import assets
from softtrack.hashing import sha256_file
from softtrack.provenance import git_revision, source_hashes, versions, write_json


def junit_outcome(path: Path) -> dict:
    """passed / failed / errors / skipped counts of a JUnit XML file (pytest --junitxml)."""
    import xml.etree.ElementTree as ET

    from softtrack.errors import InputError

    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise InputError(f"--tests-result {path}: not a readable JUnit XML file ({e}); "
                         "give the file `make test` writes (.test-results/default.xml)") from None
    suites = [root] if root.tag == "testsuite" else root.findall("testsuite")
    if not suites:
        raise InputError(f"--tests-result {path}: no <testsuite> in it; give a pytest --junitxml file")
    n = {k: sum(int(x.get(k, 0)) for x in suites) for k in ("tests", "failures", "errors", "skipped")}
    passed = n["tests"] - n["failures"] - n["errors"] - n["skipped"]
    return {"source": str(path), "sha256": sha256_file(path), "passed": passed, "failed": n["failures"],
            "errors": n["errors"], "skipped": n["skipped"],
            "outcome": "passed" if n["failures"] == n["errors"] == 0 and passed > 0 else "failed"}


def run_test_suite(xml: Path) -> dict:
    """Run the default suite (pytest -m "not slow") and read its outcome."""
    from softtrack.errors import InputError

    root = Path(__file__).resolve().parents[3]
    if not (root / "tests").is_dir():
        raise InputError("--run-tests: no tests/ next to the package (installed without the repository); "
                         "give --tests-result FILE instead")
    r = subprocess.run([sys.executable, "-m", "pytest", "-m", "not slow", "-q", f"--junitxml={xml}", str(root / "tests")],
                       capture_output=True, text=True, cwd=root)
    out = junit_outcome(xml)
    out["exit_status"] = r.returncode
    return out


def write_provenance(out: Path, state: dict, arms: dict, tests: dict) -> dict:
    checks, checkpoints, teacher = [], [], set()
    for arm, res in arms.items():
        for ph in res["phases"]:
            d = Path(ph["dir"])
            for line in (d / "checkpoints.jsonl").read_text().splitlines():
                rec = json.loads(line)
                ok = sha256_file(d / "checkpoints" / rec["name"]) == rec["sha256"]
                checkpoints.append({"arm": arm, "phase": ph["phase"], **rec, "verified": ok})
            receipt = json.loads((d / "receipt.json").read_text())
            teacher.add((receipt.get("teacher_sha256"), receipt.get("teacher_tensor_digest")))
    evals = sorted((out / "eval").glob("*/receipt.json"))
    receipts = evals + sorted(out.glob("arms/*/phase*/receipt.json")) + sorted(out.glob("smoke/phase*/receipt.json"))
    start_src = state.get("source_sha256")
    drift = sorted({str(r.parent.relative_to(out)) for r in receipts
                    if start_src is not None and json.loads(r.read_text()).get("source_sha256") != start_src})
    eval_teacher = {json.loads(p.read_text()).get("policy", {}).get("teacher_sha256") for p in evals}
    processes = [{"step": name, **a} for name, st in state["steps"].items() for a in st["attempts"]]
    checks.append(("every checkpoint file matches its recorded SHA256", all(c["verified"] for c in checkpoints)))
    checks.append(("one frozen teacher (file and tensor digest) across every training phase", len(teacher) <= 1))
    checks.append(("every evaluation used the pinned teacher file",
                   eval_teacher <= {assets.asset_sha256(assets.TEACHER_PPO)}))
    checks.append(("every retained process exited 0",
                   all(st["attempts"][-1]["exit_status"] == 0 for st in state["steps"].values() if st["attempts"])))
    checks.append(("every process ran the package source the study began with", not drift))
    checks.append(("the package source did not change while the study ran (reruns included)",
                   not state.get("source_changes")))
    if tests.get("outcome") == "not run":
        checks.append(("test suite outcome recorded (--tests-result FILE or --run-tests)", None))
    else:
        checks.append((f"test suite passed ({tests['passed']} passed, {tests['failed']} failed, {tests['errors']} errors, "
                       f"{tests['skipped']} skipped)", tests["outcome"] == "passed"))
    rec = {"verification": [{"check": c, "pass": None if v is None else bool(v)} for c, v in checks],
           "source_drift": {"processes": drift, "reruns": state.get("source_changes", [])},
           "git": git_revision(), "versions": versions(), "source_sha256": source_hashes(),
           "assets": assets.receipt(), "teacher": [list(t) for t in sorted(teacher, key=str)],
           "checkpoints": checkpoints, "processes": processes, "tests": tests,
           "discarded_attempts": {name: st.get("discarded", []) for name, st in state["steps"].items() if st.get("discarded")}}
    write_json(out / "provenance.json", rec)
    return rec
