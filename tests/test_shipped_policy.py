"""The residual shipped in the package (data/policies): found by name, SHA256-checked, and its
recorded evaluation and gate verdicts reproduced by a fresh evaluation (real MuJoCo host,
surrogate soil, ONNX teacher, PyTorch residual)."""

import json
import shutil

import pytest

from softtrack.cli import main
from softtrack.policy import checkpoint as C
from softtrack.study.gates import usefulness_gates

NAMES = ("soil-residual-v1", "soil-residual-v2")
GATES = {"soil_failure_reduction": 0.20, "ground_failures_max": 0, "rmse_regression_tolerance": 0.0,
         "exposure_fraction": 0.25, "full_references_with_contact_min": 1}
COUNTS = ("task_failures", "full_references", "full_references_with_contact", "robot_seconds")
FLOATS = ("root_rmse_m", "planar_velocity_rmse_mps", "soil_contact_s")
# Closed-loop numbers are bit-reproducible on one machine, not across processors: MuJoCo, ONNX Runtime and
# NumPy take other SIMD paths on another CPU, and the dynamics on soil amplify the last-bit differences.
# Measured 2026-12-17 on an AMD EPYC against the record made on the earlier machine (ba3bcf8's code and this
# one alike): every count and every gate verdict the same, rigid-ground RMSEs within 2e-9 relative, soil
# RMSEs up to 19 % apart (the residual's sand root RMSE 0.614 vs 0.516 m), soil contact within 1 %.
RIGID_REL, SOIL_REL, CONTACT_REL = 1e-6, 0.25, 0.02


@pytest.fixture(scope="module", params=NAMES)
def shipped(request):
    """(name, provenance record) of each shipped policy."""
    rec = C.shipped_policies().get(request.param)
    if rec is None:
        pytest.fail(f"{request.param} is not shipped in this package")
    return request.param, rec


def test_shipped_policy_is_small_named_and_traceable(shipped):
    NAME, record = shipped
    path = C.shipped_policy_path(NAME)
    assert path.stat().st_size < 3_000_000
    ck = C.load_checkpoint(path)
    assert ck["teacher_sha256"] == record["teacher_sha256"] and ck["critic"] == {}
    for k in ("source_checkpoint_sha256", "code_revision", "train_config", "command", "gates", "evaluation"):
        assert record[k], k
    assert record["passes_all_gates"] == all(g["pass"] for g in record["gates"])
    assert record["gates_failed"] == [g["gate"] for g in record["gates"] if not g["pass"]]


def test_a_changed_shipped_file_is_refused(shipped, tmp_path, monkeypatch):
    NAME, record = shipped
    d = tmp_path / "policies"
    shutil.copytree(C.SHIPPED_DIR, d)
    p = d / record["file"]
    data = bytearray(p.read_bytes())
    data[-10] ^= 0xFF
    p.write_bytes(bytes(data))
    monkeypatch.setattr(C, "SHIPPED_DIR", d)
    with pytest.raises(C.CheckpointError, match="does not match the SHA256"):
        C.shipped_policy_path(NAME)


@pytest.mark.long
def test_a_fresh_evaluation_reproduces_the_recorded_result_and_verdicts(shipped, tmp_path):
    NAME, record = shipped
    ev = record["evaluation"]
    fams = list(ev["candidate"])
    out = {}
    for who, policy in (("start", "teacher"), ("candidate", NAME)):
        d = tmp_path / who
        assert main(["evaluate", "--policy", policy, "--soil", "surrogate", "--families", *fams, "--clips", "dev",
                     "--surrogate.preset", ev["surrogate_preset"],
                     "--seed", str(ev["seed"]), "--duration", str(ev["duration_per_clip_s"]), "--out", str(d)]) == 0
        out[who] = json.loads((d / "evaluation.json").read_text())
    assert out["candidate"]["policy"]["shipped_policy"] == NAME
    assert sorted(out["candidate"]["clips"]) == ev["clips"]  # the dev windows it was judged on
    for who in ("start", "candidate"):
        for f in fams:
            got, want = out[who]["families"][f], ev[who][f]
            for k in COUNTS:
                assert got[k] == want[k], (who, f, k)
            for k in FLOATS:
                rel = CONTACT_REL if k == "soil_contact_s" else RIGID_REL if f == "ground" else SOIL_REL
                assert got[k] == pytest.approx(want[k], rel=rel, abs=1e-9), (who, f, k)
    gates = usefulness_gates(out["start"]["families"], out["candidate"]["families"], GATES)
    assert [g["pass"] for g in gates] == [g["pass"] for g in record["gates"]]


def test_the_distilled_policy_names_its_training_clips_and_its_readout():
    """soil-residual-v2 was distilled from labels on training windows only; its record says which, with the
    planner's settings (privileged labels) and the multi-seed readout beside its gates."""
    from softtrack.motion.library import window_set

    rec = C.shipped_policies()["soil-residual-v2"]
    d = rec["distill"]
    judged = {c.name for c in window_set("dev") + window_set("reserved")}
    train = {c.name for c in window_set("train")}
    labelled = {n.split("@")[0] for n in d["labelled_clips"]}
    assert labelled and labelled <= train and not labelled & judged
    assert d["privileged_labels"] and d["planner"]["samples"] >= 2
    ro = d["readout"]
    assert ro["seeds"] == list(range(24, 32)) and len(ro["ci95"]) == 2
    assert ro["reduction"] == pytest.approx(1 - sum(ro["student_pooled_soil_failures"]) /
                                            sum(ro["teacher_pooled_soil_failures"]))
    assert rec["journal"].startswith("journal/") and rec["passes_all_gates"] is False
