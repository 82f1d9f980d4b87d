"""The study: gate arithmetic (with the report's own numbers), pre-registration refusal, and a
study whose training phase is killed and then resumed (real processes, surrogate soil)."""

import json
import os
import re
import shutil
import signal
import time
from pathlib import Path

import pytest

from conftest import MINI
from conftest import study_process as _study
from softtrack.errors import InputError
from softtrack.study import gates as G
from softtrack.study.plan import PLANS_DIR, PlanError, check_unchanged, load_plan, preregister


def fam(failures=0, root=0.3, vel=0.3, contact=10.0, seconds=30.0, full_contact=1):
    return {"task_failures": failures, "root_rmse_m": root, "planar_velocity_rmse_mps": vel, "soil_contact_s": contact,
            "robot_seconds": seconds, "full_references_with_contact": full_contact}


def families(sand=0, mud=0, mixed=0, ground=0, **kw):
    return {"ground": fam(ground, **kw), "sand": fam(sand, **kw), "mud": fam(mud, **kw), "mixed_rocks": fam(mixed, **kw)}


def test_report_numbers_56_to_53_is_5_36_percent_and_fails_the_20_percent_gate():
    g = G.gate_failure_reduction("soil_failure_reduction", 56, 53, 0.20)
    assert g["value"] == pytest.approx(3 / 56) and round(100 * g["value"], 2) == 5.36 and not g["pass"]
    assert G.gate_failure_reduction("x", 56, 44, 0.20)["pass"]  # 21.4 %
    assert G.gate_failure_reduction("x", 10, 8, 0.20)["pass"]  # exactly 20 %
    z = G.gate_failure_reduction("x", 0, 0, 0.20)
    assert not z["pass"] and z["value"] is None  # nothing to reduce: no claim


def test_usefulness_gates_on_constructed_families():
    start = families(sand=20, mud=20, mixed=16)  # 56 pooled
    good = families(sand=10, mud=10, mixed=10, root=0.29, vel=0.3, contact=7.5)
    v = {x["gate"]: x for x in G.usefulness_gates(start, good, {"soil_failure_reduction": 0.2, "ground_failures_max": 0,
                                                               "rmse_regression_tolerance": 0.0, "exposure_fraction": 0.25,
                                                               "full_references_with_contact_min": 1})}
    assert all(x["pass"] for x in v.values()), v
    assert v["material_exposure"]["value"]["sand"] == pytest.approx(0.25)  # 7.5 of 30 s passes
    bad = families(sand=10, mud=10, mixed=10, ground=1, contact=7.4, full_contact=0)
    bad["mud"]["root_rmse_m"] = 0.31
    v = {x["gate"]: x for x in G.usefulness_gates(start, bad, {"soil_failure_reduction": 0.2, "ground_failures_max": 0,
                                                              "rmse_regression_tolerance": 0.0, "exposure_fraction": 0.25,
                                                              "full_references_with_contact_min": 1})}
    assert v["soil_failure_reduction"]["pass"]
    assert not v["zero_ground_failures"]["pass"] and not v["material_exposure"]["pass"]
    assert not v["full_reference_with_contact"]["pass"]
    assert list(v["no_rmse_regression"]["value"]) == ["mud.root_rmse_m"]


def test_admission_reproduces_the_reports_4cm_rejection_and_2cm_pass():
    a = {"soil_failure_reduction": 0.5, "ground_failures_max": 0, "exposure_fraction": 0.25,
         "full_references_with_contact_min": 1}
    original = families(sand=19, mud=19, mixed=18, full_contact=0)
    original["mixed_rocks"]["root_rmse_m"] = 0.312
    four = families(sand=3, mud=4, mixed=3)
    four["mixed_rocks"]["root_rmse_m"] = 0.329
    checks = {c["gate"]: c for c in G.admission_checks(original, four, a)}
    assert checks["soil_failure_reduction"]["pass"] and not checks["tracking_retained"]["pass"]
    two = families(sand=3, mud=4, mixed=3, root=0.25)
    assert all(c["pass"] for c in G.admission_checks(original, two, a))


def test_builtin_report_plan_is_the_reports_study():
    plan, _, _ = load_plan("report")
    assert plan["arms"]["scheduled"]["depths"] == ["admitted", 0.06, 0.14, 0.14]
    assert plan["arms"]["direct"]["depths"] == [0.14] * 4 and plan["phase_seeds"] == [23, 24, 25, 26]
    assert plan["rollouts_per_phase"] == 64 and plan["envs"] == 4
    assert plan["evaluation"]["seed"] == 23 and plan["evaluation"]["paired_seed"] == 41
    assert plan["admission"]["candidates"] == [0.04, 0.02]


def test_a_changed_plan_is_refused_after_preregistration(tmp_path):
    plan = tmp_path / "p.toml"
    plan.write_text((PLANS_DIR / "tiny.toml").read_text())
    out = tmp_path / "study"
    rec = preregister(out, str(plan))
    assert json.loads((out / "preregistration.json").read_text())["plan_sha256"] == rec["plan_sha256"]
    preregister(out, str(plan))  # unchanged: fine
    plan.write_text(plan.read_text().replace("soil_failure_reduction = 0.20", "soil_failure_reduction = 0.05"))
    with pytest.raises(PlanError, match="changed"):
        check_unchanged(out)
    with pytest.raises(PlanError, match="changed"):
        preregister(out, str(plan))


@pytest.mark.long
def test_a_killed_phase_is_discarded_and_the_study_resumed_under_ray_matches_an_uninterrupted_one(tmp_path,
                                                                                                   mini_study,
                                                                                                   monkeypatch):
    """A copy of the finished mini study without its direct arm and final evaluations (what is left when
    a study is stopped there) is run again: it reruns nothing that is done, and is killed (study and
    phase, no checkpoint) once its direct arm's training has started; then it is resumed with --executor
    ray --address on a local Ray instance started here: the killed attempt is set aside, finished steps
    are not rerun, every step after the kill runs as a Ray task, and the comparison equals the
    uninterrupted local run's (checkpoint bytes included). Starting from the copy spares rerunning the
    admission, smoke test and scheduled arm that the session's mini study has run already."""
    ray = pytest.importorskip("ray")
    plan, study_a, _ = mini_study
    shutil.copytree(study_a, tmp_path / "b")
    for rel in ("arms/direct", "eval/scheduled_final", "eval/direct_final", "figures"):
        shutil.rmtree(tmp_path / "b" / rel)
    for rel in ("comparison.json", "provenance.json", "report.html"):
        (tmp_path / "b" / rel).unlink()
    state = json.loads((tmp_path / "b" / "study_state.json").read_text())
    for name in ("train:direct:0", "eval:scheduled_final", "eval:direct_final"):
        del state["steps"][name]
    (tmp_path / "b" / "study_state.json").write_text(json.dumps(state))
    b = _study(plan, tmp_path / "b", start_new_session=True)
    phase = tmp_path / "b" / "arms" / "direct" / "phase0"
    t0 = time.time()
    while not (phase / "config.json").exists():  # the direct arm's training process has started
        assert b.poll() is None and time.time() - t0 < 900, b.stdout.read()[-3000:]
        time.sleep(0.05)
    os.killpg(b.pid, signal.SIGKILL)  # study and phase die without a checkpoint
    b.wait(timeout=60)
    started = re.findall(r"^\[study\] ((?:smoke|eval|train|render):\S+): ", b.stdout.read(), re.M)
    assert started == ["train:direct:0"], started  # nothing done was rerun
    assert not (tmp_path / "b" / "comparison.json").exists()
    before = json.loads((tmp_path / "b" / "study_state.json").read_text())
    done_before = {n for n, st in before["steps"].items() if st["status"] == "done"}
    # Ray runs its tasks at niceness 15: beside the other worker's tests they got a tenth of a core
    # (the whole test took 409 s instead of 50 s); this instance's tasks run at the usual priority
    monkeypatch.setenv("RAY_worker_niceness", "0")
    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False)
    try:
        address = ray.get_runtime_context().gcs_address
        c = _study(plan, tmp_path / "b", args=("--executor", "ray", "--address", address))
        out_c, _ = c.communicate(timeout=900)
    finally:
        ray.shutdown()
    assert c.returncode == 0, out_c[-3000:]
    state = json.loads((tmp_path / "b" / "study_state.json").read_text())
    assert len(state["steps"]["train:direct:0"]["discarded"]) == 1
    assert done_before and "[study] eval:start_d14cm" not in out_c  # finished steps are not rerun
    resumed = [a for n, st in state["steps"].items() if n not in done_before for a in st["attempts"]]
    assert resumed and all(a["executor"] == "ray" for a in resumed)
    # the cpu profile's phase takes its two PyTorch threads, an evaluation one CPU
    cpus = {(n.split(":")[0], a["resources"]["cpus"]) for n, st in state["steps"].items() if n not in done_before
            for a in st["attempts"]}
    assert cpus == {("train", 2.0), ("eval", 1.0)}, cpus
    # the finished study's executor (copied) and the resumed run's (the killed run finished no step)
    assert [e["executor"] for e in state["executors"]] == ["local", "ray"]
    assert state["executors"][-1]["address"] == address
    ca = json.loads((study_a / "comparison.json").read_text())
    cb = json.loads((tmp_path / "b" / "comparison.json").read_text())
    for arm in ("scheduled", "direct"):
        assert Path(ca["arms"][arm]["final_checkpoint"]).read_bytes() == \
            Path(cb["arms"][arm]["final_checkpoint"]).read_bytes()
        assert ca["arms"][arm]["gates"] == cb["arms"][arm]["gates"]
    assert cb["arms"]["direct"]["computation"]["discarded_attempts"] == 1
    report = (tmp_path / "b" / "report.html").read_text()
    from softtrack.study.report import SECTIONS

    for s in SECTIONS:
        assert f"<h2>{s}</h2>" in report


@pytest.mark.long
def test_a_candidate_passing_every_gate_triggers_the_paired_seed_41_evaluation(tmp_path):
    """Constructed final numbers where both arms pass every gate; the paired evaluations at seed 41
    then really run (`softtrack evaluate` processes; the arms' checkpoints stand in as the teacher)."""
    from softtrack.study.runner import Study, StudyConfig

    plan = tmp_path / "mini.toml"
    plan.write_text(MINI)
    study = Study(StudyConfig(plan=str(plan), out=tmp_path / "s"))

    def ev(fams):
        out = {}
        for f, v in fams.items():
            out[f] = {**v, "failures_by_criterion": {}, "full_references": v["full_references_with_contact"],
                      "failure_ages_s": [], "failure_tilts_rad": []}
        return {"families": out, "policy": {"policy": "constructed"}, "seed": 23}

    start = ev({"ground": fam(0), "sand": fam(10, full_contact=1)})
    better = ev({"ground": fam(0), "sand": fam(5, root=0.29, vel=0.29, full_contact=1)})
    results = {n: {"final_checkpoint": "teacher", "phases": []} for n in ("scheduled", "direct")}
    adm = {"rows": [], "admitted_depth_m": 0.02, "practice_depth_m": 0.02, "if_none_admitted": "skip"}
    c = study.compare(adm, results, {"scheduled": better, "direct": better}, start, {})
    assert all(a["passes_all_gates"] for a in c["arms"].values())
    assert c["curriculum_benefit"]["value"] == 0.0 and not c["curriculum_benefit"]["pass"]
    paired = c["paired_evaluation"]
    assert paired["run"] and paired["seed"] == 41 and set(paired["candidates"]) == {"scheduled", "direct"}
    assert set(paired["results"]) == {"start", "scheduled", "direct"}
    assert all(r["seed"] == 41 for r in paired["results"].values())
    assert (tmp_path / "s" / "eval" / "start_seed41" / "evaluation.json").exists()


@pytest.mark.long
def test_the_smoke_test_runs_first_and_a_failing_one_stops_the_study_before_any_arm(tmp_path, mini_study):
    _, study_a, out_a = mini_study
    assert out_a.index("[study] smoke:0") < out_a.index("[study] train:")
    c = json.loads((study_a / "comparison.json").read_text())
    sm = c["smoke_test"]
    assert sm["passed"] and sm["completed"] == sm["planned"] == {"rollouts": 2, "transitions": 96, "optimizer_steps": 8}
    assert sm["phases"][1]["init"].endswith("smoke/phase0/checkpoints/final.pt")  # the chain loads strictly
    assert "<h2>Integration smoke test</h2>" in (study_a / "report.html").read_text()
    # a smoke phase that cannot run (more environments than the map has ground tiles) stops the study
    bad = tmp_path / "bad.toml"
    bad.write_text(MINI.replace("envs = 2", "envs = 200"))
    b = _study(bad, tmp_path / "b")
    out_b, _ = b.communicate(timeout=900)
    assert b.returncode == 2 and "smoke:0" in out_b
    assert not (tmp_path / "b" / "arms").exists() and not (tmp_path / "b" / "comparison.json").exists()


def test_gates_fail_closed_on_missing_input():
    g = {"soil_failure_reduction": 0.2, "ground_failures_max": 0, "rmse_regression_tolerance": 0.0,
         "exposure_fraction": 0.25, "full_references_with_contact_min": 1}
    start = families(sand=20, mud=20, mixed=16)
    no_ground = families(sand=1, mud=1, mixed=1)
    del no_ground["ground"]
    v = {x["gate"]: x for x in G.usefulness_gates(start, no_ground, g)}
    assert not v["zero_ground_failures"]["pass"] and "no ground family" in v["zero_ground_failures"]["note"]
    empty = families(sand=0, mud=0, mixed=0)
    empty["mud"]["robot_seconds"] = 0.0
    for x in G.usefulness_gates(start, empty, g):
        if x["gate"] != "zero_ground_failures":
            assert not x["pass"] and "mud has no evaluated robot time" in x["note"], x
    nan = families(sand=1, mud=1, mixed=1)
    nan["sand"]["root_rmse_m"] = float("nan")
    v = {x["gate"]: x for x in G.usefulness_gates(start, nan, g)}
    assert not v["no_rmse_regression"]["pass"] and "sand.root_rmse_m is missing or not finite" in v["no_rmse_regression"]["note"]
    only_ground = {"ground": fam(0)}
    assert not any(x["pass"] for x in G.usefulness_gates(start, only_ground, g)[2:])
    fewer = families(sand=1, mud=1, mixed=1)
    del fewer["mud"]
    red = G.usefulness_gates(start, fewer, g)[0]
    assert not red["pass"] and "differ from the reference" in red["note"]
    a = {"soil_failure_reduction": 0.5, "ground_failures_max": 0, "exposure_fraction": 0.25,
         "full_references_with_contact_min": 1}
    checks = {x["gate"]: x for x in G.admission_checks(start, only_ground, a)}
    assert checks.pop("zero_ground_failures")["pass"]  # its own input is there
    assert not any(x["pass"] for x in checks.values()) and all("fails closed" in x["note"] for x in checks.values())


def test_provenance_records_the_test_outcome_and_source_changes(tmp_path):
    from softtrack.study.provenance import junit_outcome, write_provenance
    from softtrack.study.runner import Study, StudyConfig

    xml = tmp_path / "t.xml"
    xml.write_text('<testsuites><testsuite tests="10" failures="1" errors="0" skipped="2"/></testsuites>')
    t = junit_outcome(xml)
    assert (t["passed"], t["failed"], t["skipped"], t["outcome"]) == (7, 1, 2, "failed")
    plan = tmp_path / "mini.toml"
    plan.write_text(MINI)
    study = Study(StudyConfig(plan=str(plan), out=tmp_path / "s"))
    study.track_source()
    assert "source_changes" not in study.state
    study.state["source_sha256"]["cli.py"] = "0" * 64  # as if the study had begun on other code
    study.track_source()
    assert study.state["source_changes"][0]["changed"] == ["cli.py"]
    rec = write_provenance(tmp_path / "s", study.state, {}, t)
    v = {x["check"].split(" (")[0]: x["pass"] for x in rec["verification"]}
    assert v["test suite passed"] is False
    assert v["the package source did not change while the study ran"] is False


def test_a_plans_train_table_becomes_train_flags_and_is_checked(tmp_path):
    from dataclasses import replace

    from softtrack.rl.config import PPOConfig
    from softtrack.study.plan import planned_ppo, train_flags

    base = (PLANS_DIR / "tiny.toml").read_text()
    plan = tmp_path / "p.toml"
    plan.write_text(base + '\n[train]\nprofile = "cpu"\nargs = ["--env.rewards.profile", "compliance"]\n'
                    '[train.ppo]\nactor_lr = 3e-5\ncritic_hidden = [64, 32]\n')
    p, _, _ = load_plan(str(plan))
    flags = train_flags(p)
    assert flags == ["--profile", "cpu", "--ppo.actor-lr", "3e-05", "--ppo.critic-hidden", "64", "32",
                     "--env.rewards.profile", "compliance"]
    ppo = planned_ppo(p)
    assert ppo.actor_lr == 3e-5 and ppo.critic_hidden == (64, 32) and ppo.epochs == 4
    # the flags parse as `softtrack train` options
    from softtrack.cli import parse

    cfg = parse(["train", *flags])
    assert cfg.profile == "cpu" and cfg.ppo.actor_lr == 3e-5 and cfg.ppo.critic_hidden == (64, 32)
    assert cfg.env.rewards.profile == "compliance"
    # no [train] table: the report profile and section 9's PPO
    p0, _, _ = load_plan("tiny")
    assert train_flags(p0) == ["--profile", "report"]
    # the built-in cpu plan: the cpu profile, 96-step rollouts of 64 environments, section 9 otherwise
    pc, _, _ = load_plan("cpu")
    cc = parse(["train", *train_flags(pc)])
    assert (cc.profile, cc.ppo.steps_per_rollout, pc["envs"]) == ("cpu", 96, 64)
    assert planned_ppo(pc) == replace(PPOConfig(), steps_per_rollout=96)
    for bad, msg in (('[train]\nprofile = "gpu"\n', "profile"), ('[train]\nlr = 1\n', "unknown keys"),
                     ('[train.ppo]\nactor_learning_rate = 1\n', "unknown settings")):
        plan.write_text(base + "\n" + bad)
        with pytest.raises(PlanError, match=msg):
            load_plan(str(plan))


def test_a_surrogate_plan_registers_its_soil_preset_and_passes_it_to_every_run(tmp_path):
    from softtrack.cli import parse
    from softtrack.soil.surrogate import HANDSET_PRESET, SurrogateConfig
    from softtrack.study.plan import soil_flags

    p, _, _ = load_plan("tiny")  # no surrogate_preset key: the package default at registration
    assert p["soil"] == "surrogate" and p["surrogate_preset"] == SurrogateConfig().preset
    assert soil_flags(p) == ["--surrogate.preset", SurrogateConfig().preset]
    base = (PLANS_DIR / "tiny.toml").read_text()
    plan = tmp_path / "p.toml"
    plan.write_text(f'surrogate_preset = "{HANDSET_PRESET}"\n' + base)
    ph, _, _ = load_plan(str(plan))
    assert parse(["train", "--soil", "surrogate", *soil_flags(ph)]).env.soil.surrogate.preset == HANDSET_PRESET
    assert parse(["evaluate", "--soil", "surrogate", *soil_flags(ph)]).soil.surrogate.preset == HANDSET_PRESET
    assert soil_flags(load_plan("report", soil="mpm")[0]) == []
    plan.write_text('surrogate_preset = "nosuch"\n' + base)
    with pytest.raises(InputError, match="unknown surrogate preset"):
        load_plan(str(plan))


def test_registered_otherwise_tells_a_study_that_preregister_would_refuse(tmp_path):
    from softtrack.study.plan import registered_otherwise

    assert not registered_otherwise(tmp_path, "tiny")  # nothing registered yet
    preregister(tmp_path, "tiny")
    assert not registered_otherwise(tmp_path, "tiny")
    # the same plan registered before the default soil preset existed in it (an older registration)
    rec = json.loads((tmp_path / "preregistration.json").read_text())
    del rec["plan"]["surrogate_preset"]
    from softtrack.study.plan import canonical_hash

    rec["plan_sha256"] = canonical_hash(rec["plan"])
    (tmp_path / "preregistration.json").write_text(json.dumps(rec))
    assert registered_otherwise(tmp_path, "tiny")
    with pytest.raises(PlanError, match="changed after pre-registration"):
        preregister(tmp_path, "tiny")


def test_the_study_page_says_in_words_when_no_depth_was_admitted_and_no_tests_were_recorded():
    from softtrack.study.report import admission_sentence, tests_text

    none = admission_sentence({"admitted_depth_m": None, "practice_depth_m": 0.02,
                               "if_none_admitted": "use_last_candidate"})
    assert "None" not in none and "no candidate depth was admitted" in none and "0.02 m" in none
    assert "use_last_candidate" in none
    some = admission_sentence({"admitted_depth_m": 0.04, "practice_depth_m": 0.04, "if_none_admitted": "skip"})
    assert some.startswith("admitted depth: 0.04 m")
    text = tests_text({"outcome": "not run", "note": "no test outcome recorded"})
    assert "()" not in text and "no test outcome was recorded" in text
    assert tests_text({"outcome": "passed", "passed": 3, "failed": 0}) == "passed (3 passed, 0 failed)"


def test_gate_defaults_and_closed_thresholds_by_hand():
    """Gate 5 at its default minimum of one full reference with contact per soil family (two pass too, none
    fails); admission's tracking check records its 0.0 threshold when it fails closed."""
    fam = {"robot_seconds": 10.0, "task_failures": 0, "soil_contact_s": 5.0, "root_rmse_m": 0.2,
           "planar_velocity_rmse_mps": 0.2}
    assert G.gate_full_reference_contact({"sand": {**fam, "full_references_with_contact": 1}})["pass"]
    assert G.gate_full_reference_contact({"sand": {**fam, "full_references_with_contact": 2}})["pass"]
    assert not G.gate_full_reference_contact({"sand": {**fam, "full_references_with_contact": 0}})["pass"]
    v = G.gate_tracking_retained({"sand": fam}, {"mud": fam})
    assert not v["pass"] and v["threshold"] == 0.0 and v["note"].startswith("fails closed")


def test_gate_inputs_and_tolerances_by_hand():
    """A failure count given as a bool is not a number (the gate fails closed); gate 3 within a tolerance of
    0.01 passes a 0.005 m rise and fails a 0.02 m one; at their defaults gate 2 allows no ground failure and gate 3
    no rise at all (an equal candidate passes)."""
    fam = {"robot_seconds": 10.0, "task_failures": 3, "soil_contact_s": 5.0, "root_rmse_m": 0.2,
           "planar_velocity_rmse_mps": 0.2, "full_references_with_contact": 1}
    closed = G.gate_families_failure_reduction("soil_failure_reduction", {"sand": fam},
                                               {"sand": {**fam, "task_failures": True}}, 0.2)
    assert not closed["pass"] and closed["note"].startswith("fails closed")
    up = {"sand": {**fam, "root_rmse_m": 0.205}}
    assert G.gate_no_rmse_regression({"sand": fam}, up, 0.01)["pass"]
    assert not G.gate_no_rmse_regression({"sand": fam}, {"sand": {**fam, "root_rmse_m": 0.22}}, 0.01)["pass"]
    assert G.gate_no_rmse_regression({"sand": fam}, {"sand": dict(fam)})["pass"]
    assert not G.gate_no_rmse_regression({"sand": fam}, up)["pass"]
    assert not G.gate_ground_failures({"ground": {**fam, "task_failures": 1}})["pass"]
    assert G.gate_ground_failures({"ground": {**fam, "task_failures": 0}})["pass"]


def test_gate_comparisons_at_their_edges():
    """Edges a constructed family sits on: a missing candidate count fails gate 1 closed on its own; gate 2 with a
    one-failure allowance passes none and one; admission's tracking check passes an equal RMSE (only a larger one
    is worse) and records its 0.0 threshold."""
    assert G.gate_failure_reduction("g", 3, None, 0.2)["note"].startswith("fails closed")
    assert G.gate_failure_reduction("g", None, 3, 0.2)["note"].startswith("fails closed")
    fam = {"robot_seconds": 10.0, "task_failures": 0, "root_rmse_m": 0.2}
    assert G.gate_ground_failures({"ground": fam}, maximum=1)["pass"]
    assert G.gate_ground_failures({"ground": {**fam, "task_failures": 1}}, maximum=1)["pass"]
    assert not G.gate_ground_failures({"ground": {**fam, "task_failures": 2}}, maximum=1)["pass"]
    same = G.gate_tracking_retained({"sand": fam}, {"sand": dict(fam)})
    assert same["pass"] and same["threshold"] == 0.0
    assert not G.gate_tracking_retained({"sand": fam}, {"sand": {**fam, "root_rmse_m": 0.21}})["pass"]
