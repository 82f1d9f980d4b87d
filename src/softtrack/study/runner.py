"""`softtrack study`: pre-registration -> practice admission -> matched arms -> final evaluation ->
gates -> audits -> provenance -> report (report sections 10, 11, 12, 15).

Every training phase and every evaluation is its own process (`softtrack train`, `softtrack
evaluate`); phases load the previous phase's checkpoint strictly. The study keeps its progress
in DIR/study_state.json, so running the same command again continues where it stopped: a phase
interrupted by a signal (resume.pt, receipt "interrupted") is resumed exactly; a phase that
crashed or was killed without a checkpoint is set aside as a discarded attempt and rerun from
its start with the same seed. Retained and physical computation are both reported.
"""

from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from softtrack.errors import RunError
from softtrack.pages import fmt
from softtrack.provenance import atomic_write_text, write_json
from softtrack.study import gates as G
from softtrack.study.plan import check_unchanged, planned_ppo, preregister, soil_flags, teacher_flags, train_flags

CLI = [sys.executable, "-m", "softtrack.cli"]


@dataclass(frozen=True)
class StudyConfig:
    """Run a pre-registered depth study (report sections 10-12, 15)."""
    plan: str = "tiny"
    """Built-in plan (`report`, `tiny`, `cpu`) or a TOML file."""
    out: Path = Path("runs/study")
    """Study directory (re-running continues it; a changed plan is refused)."""
    soil: Literal["rigid", "surrogate", "mpm"] | None = None
    """Override the plan's soil backend (e.g. `surrogate` to run the report plan on a CPU); recorded."""
    teacher: str | None = None
    """Override the plan's teacher (a registered name, an ONNX export's path or sonic:DIR; default: the plan's, else
    holosoma-ppo); registered with the file's SHA256 and passed to every phase and evaluation."""
    parallel: bool = False
    """Run the arms' processes at the same time (independent processes; on 2 cores, slower)."""
    device: str = "cpu"
    """Device of every phase and evaluation (`--device` of `train` / `evaluate`: soil kernels, residual,
    critic, teacher mirror); a `cuda` device also asks the Ray executor for one GPU per process.
    Only `cpu` was ever run here."""
    executor: Literal["local", "ray"] = "local"
    """Where each phase and evaluation process runs: `local` (a subprocess here) or `ray` (one Ray task
    per process with its CPU/GPU resources; the study state stays in study_state.json with this driver,
    so a killed driver continues where it stopped). Ray workers must see the study directory (this
    machine, or a cluster with a shared filesystem; only a local Ray instance has been run)."""
    address: str | None = None
    """With --executor ray: the cluster to join (e.g. `auto` or `ray://HOST:10001`); None starts a local
    Ray instance on this machine."""
    tests_result: Path | None = None
    """JUnit XML of the test run this study relies on (`make test` writes .test-results/default.xml):
    its passed / failed / skipped counts go into the provenance."""
    run_tests: bool = False
    """Run the default test suite first (pytest -m "not slow", minutes) and record its outcome."""
    video: bool = False
    """Record the teacher's start evaluation and each arm's final one, and render one video per family
    of each (the first episode of the family's first clip) for the report; needs OpenGL."""


class StudyStepError(RunError):
    pass


class Study:
    """A pre-registered depth study in one folder (report sections 10-12, 15): admission of the
    practice depth, the smoke test, the matched arms' training phases and evaluations (each a
    `softtrack` subprocess, resumable from study_state.json), gates, audits and the report.
    """

    def __init__(self, cfg: StudyConfig):
        self.cfg, self.out = cfg, Path(cfg.out)
        self.prereg = preregister(self.out, cfg.plan, cfg.soil, cfg.teacher)
        self.plan = self.prereg["plan"]
        self.state_path = self.out / "study_state.json"
        self.state = json.loads(self.state_path.read_text()) if self.state_path.exists() else {"steps": {}}
        self.lock = threading.Lock()
        self._executor = None  # started at the first step that runs (a finished study starts no Ray)

    @property
    def executor(self):
        if self._executor is None:
            from softtrack.study.executors import make_executor

            self._executor = make_executor(self.cfg.executor, self.cfg.address)
            with self.lock:
                self.state.setdefault("executors", []).append(self._executor.describe())
        return self._executor

    def resources(self, train: bool):
        """A step's resources: a training phase the plan profile's PyTorch threads, an evaluation one CPU;
        one GPU each when --device is a CUDA device."""
        from softtrack.rl.config import PROFILES
        from softtrack.study.executors import Resources

        threads = PROFILES[self.plan.get("train", {}).get("profile", "report")]["torch_threads"]
        return Resources(cpus=float(threads) if train else 1.0, gpus=1.0 if self.cfg.device.startswith("cuda") else 0.0)

    # ---- bookkeeping ---------------------------------------------------------------------
    def _save(self) -> None:
        with self.lock:
            atomic_write_text(self.state_path, json.dumps(self.state, indent=1, sort_keys=True))

    def step(self, name: str, argv: list[str], outdir: Path, done_file: str, train: bool = False) -> dict:
        """Run one process unless its result exists; handle an earlier interrupted or crashed attempt."""
        check_unchanged(self.out)
        with self.lock:
            st = self.state["steps"].setdefault(name, {"status": "pending", "attempts": [], "discarded": []})
        if st["status"] == "done" and (outdir / done_file).exists():
            return st
        run_argv = argv
        if outdir.exists():
            receipt = outdir / "receipt.json"
            status = json.loads(receipt.read_text()).get("exit_status") if receipt.exists() else None
            if train and status == "interrupted" and (outdir / "resume.pt").exists():
                run_argv = CLI + ["train", "--resume", str(outdir)]
            else:  # a crash or a kill without a checkpoint: set it aside, rerun the phase from its start
                dest = outdir.with_name(f"{outdir.name}.discarded{len(st['discarded'])}")
                shutil.move(str(outdir), dest)
                st["discarded"].append({"dir": str(dest), "receipt_status": status, "transitions": _transitions(dest)})
        t0 = time.time()
        print(f"[study] {name}: {' '.join(run_argv[2:])}", flush=True)
        res = self.resources(train)
        returncode, host = self.executor.run(run_argv, res)
        att = {"argv": run_argv[2:], "exit_status": returncode, "wall_s": round(time.time() - t0, 2),
               "resumed": run_argv is not argv, "executor": self.executor.name, "host": host,
               "resources": {"cpus": res.cpus, "gpus": res.gpus}}
        with self.lock:
            st["attempts"].append(att)
            st["status"] = "done" if returncode == 0 else "failed"
        self._save()
        if returncode != 0:
            raise StudyStepError(f"step {name} exited with status {returncode}; rerun the same study command "
                                 f"to continue ({self.out})")
        return st

    # ---- pieces --------------------------------------------------------------------------
    def evaluate(self, name: str, policy: str, depth: float, seed: int) -> dict:
        p, e = self.plan, self.plan["evaluation"]
        outdir = self.out / "eval" / name
        argv = CLI + ["evaluate", "--policy", policy, "--families", *e["families"], "--clips", *e["clips"],
                      "--seed", str(seed), "--duration", str(e["duration_s"]), "--soil", p["soil"],
                      "--depth", str(depth), "--voxel", str(p["voxel"]), "--record-soil", "--out", str(outdir),
                      *soil_flags(p), *teacher_flags(p), "--device", self.cfg.device]
        videos = self.cfg.video and (name.startswith("start_d") or name.endswith("_final"))
        if videos:
            argv.append("--record")  # reading only: the same evaluation.json as without it
        self.step(f"eval:{name}", argv, outdir, "evaluation.json")
        if videos:
            self.step(f"render:{name}", CLI + ["render", str(outdir), "--first-clip-only"], outdir / "videos", "videos.json")
        return json.loads((outdir / "evaluation.json").read_text())

    def admission(self, start_policy: str) -> dict:
        p, a = self.plan, self.plan["admission"]
        original = self.evaluate(f"start_d{_cm(p['original_depth'])}", start_policy, p["original_depth"],
                                 p["evaluation"]["seed"])
        rows = [{"depth_m": p["original_depth"], "role": "original", **_admission_row(original)}]
        admitted = None
        for d in a["candidates"]:
            ev = self.evaluate(f"start_d{_cm(d)}", start_policy, d, p["evaluation"]["seed"])
            checks = G.admission_checks(original["families"], ev["families"], a)
            ok = all(c["pass"] for c in checks)
            rows.append({"depth_m": d, "role": "candidate", **_admission_row(ev), "checks": checks, "admitted": ok,
                         "why": "passed all practice checks" if ok else
                         "; ".join(f"{c['gate']} failed: {fmt(c['value'])} ({c['note']})" for c in checks
                                   if not c["pass"])})
            if ok:
                admitted = d
                break
        rule = a.get("if_none_admitted", "skip")
        used = admitted
        if admitted is None and rule == "use_last_candidate":
            used = a["candidates"][-1]
        return {"rows": rows, "admitted_depth_m": admitted, "practice_depth_m": used, "if_none_admitted": rule,
                "original": original}

    def competent(self, name: str, checkpoint: str, depth: float) -> dict:
        """Section 13 priority 2: contact-rich tracking competence of a phase's result at its depth:
        soil failures per minute of soil robot time at most the plan's limit, and the material
        exposure gate met in every soil family."""
        o = self.plan["options"]
        ev = self.evaluate(name, checkpoint, depth, self.plan["evaluation"]["seed"])
        fams = ev["families"]
        minutes = sum(fams[f]["robot_seconds"] for f in G.soil_families(fams)) / 60.0
        rate = G.pooled_soil_failures(fams) / minutes if minutes else float("inf")
        exposure = G.gate_exposure(fams, self.plan["gates"]["exposure_fraction"])
        ok = rate <= o["competence_max_soil_failures_per_minute"] and exposure["pass"]
        return {"depth_m": depth, "soil_failures_per_minute": rate, "exposure": exposure["value"], "competent": ok}

    def train_argv(self, depth: float, rollouts: int, seed: int, outdir: Path, init: str | None,
                   extra: list[str] = ()) -> list[str]:
        """The `softtrack train` command of one phase: the plan's common settings, its [train] table
        (profile, PPO settings, other flags) and the arm's own flags."""
        p = self.plan
        argv = CLI + ["train", "--soil", p["soil"], "--depth", str(depth), "--rollouts", str(rollouts),
                      "--envs", str(p["envs"]), "--seed", str(seed), "--out", str(outdir),
                      "--checkpoint-every", str(rollouts), "--voxel", str(p["voxel"]),
                      "--env.families", *p["train_families"], *soil_flags(p), *teacher_flags(p),
                      "--device", self.cfg.device, *train_flags(p), *extra]
        if init is not None:
            argv += ["--init", init]
        return argv

    def arm(self, arm: str, depths: list, start_ckpt: str | None, practice: float | None, extra: list[str],
            ladder: list[float] | None = None) -> dict:
        """Train an arm's phases; with ``ladder`` (competence progression) the depth advances along it
        only after a phase whose result is competent at the current depth, instead of on a fixed budget."""
        p = self.plan
        prev, phases, rung, progression = start_ckpt, [], 0, []
        for k, (depth, seed) in enumerate(zip(depths, p["phase_seeds"])):
            depth = ladder[rung] if ladder is not None else (practice if depth == "admitted" else float(depth))
            outdir = self.out / "arms" / arm / f"phase{k}"
            argv = self.train_argv(depth, p["rollouts_per_phase"], seed, outdir, prev, extra)
            st = self.step(f"train:{arm}:{k}", argv, outdir, "result.json", train=True)
            res = json.loads((outdir / "result.json").read_text())
            phases.append({"phase": k, "depth_m": depth, "seed": seed, "dir": str(outdir), "init": prev,
                           "final_sha256": res["final_sha256"], "transitions": res["transitions"],
                           "attempts": st["attempts"], "discarded": st.get("discarded", [])})
            prev = res["final_checkpoint"]
            if ladder is not None and k < len(depths) - 1:
                c = self.competent(f"{arm}_phase{k}_competence", prev, depth)
                progression.append(c)
                if c["competent"] and rung < len(ladder) - 1:
                    rung += 1
        return {"arm": arm, "phases": phases, "final_checkpoint": prev, "progression": progression}

    # ---- the whole study -------------------------------------------------------------------
    def track_source(self) -> None:
        """The package's source hashes when the study began; a rerun on changed code is recorded."""
        from softtrack.provenance import source_hashes

        now = source_hashes()
        with self.lock:
            first = self.state.setdefault("source_sha256", now)
            changed = sorted(k for k in set(first) | set(now) if first.get(k) != now.get(k))
            if changed:
                self.state.setdefault("source_changes", []).append({"time_unix": time.time(), "changed": changed})
                print(f"[study] warning: the package source changed since this study began ({len(changed)} files: "
                      f"{', '.join(changed[:5])}{' ...' if len(changed) > 5 else ''}); recorded in the provenance",
                      file=sys.stderr, flush=True)
        self._save()

    def smoke(self, start_policy: str, practice: float | None) -> dict:
        """Section 10.2's integration smoke test before any arm: a short run through the whole phase
        chain (the plan's [smoke] phases x rollouts, the scheduled arm's depths and seeds, each phase
        loading the previous one strictly). Its weights initialise nothing. A failing phase, or a chain
        whose transition or optimizer-step count is not the planned one, stops the study here."""
        p, sm = self.plan, self.plan["smoke"]
        depths = (p["arms"].get("scheduled") or next(iter(p["arms"].values())))["depths"]
        prev = None if start_policy == "teacher" else start_policy
        phases = []
        for k in range(sm["phases"]):
            d = depths[min(k, len(depths) - 1)]
            depth = float(p["original_depth"] if d == "admitted" and practice is None else practice if d == "admitted" else d)
            seed = p["phase_seeds"][min(k, len(p["phase_seeds"]) - 1)]
            outdir = self.out / "smoke" / f"phase{k}"
            argv = self.train_argv(depth, sm["rollouts_per_phase"], seed, outdir, prev)
            self.step(f"smoke:{k}", argv, outdir, "result.json", train=True)
            res = json.loads((outdir / "result.json").read_text())
            phases.append({"phase": k, "depth_m": depth, "seed": seed, "transitions": res["transitions"],
                           "rollouts": res["rollouts"], "final_sha256": res["final_sha256"], "init": prev})
            prev = res["final_checkpoint"]
        ppo = planned_ppo(p)
        rollouts = sm["phases"] * sm["rollouts_per_phase"]
        want = {"rollouts": rollouts, "transitions": rollouts * ppo.steps_per_rollout * p["envs"],
                "optimizer_steps": rollouts * ppo.epochs * ppo.minibatches}
        # what the phases did, from their own logs and configs: one train.jsonl line per updated rollout
        got = {"rollouts": 0, "transitions": 0, "optimizer_steps": 0}
        for k, ph in enumerate(phases):
            d = self.out / "smoke" / f"phase{k}"
            logged = [ln for ln in (d / "train.jsonl").read_text().splitlines() if ln.strip()]
            used = json.loads((d / "config.json").read_text())["ppo"]
            got["rollouts"] += len(logged)
            got["transitions"] += ph["transitions"]
            got["optimizer_steps"] += len(logged) * used["epochs"] * used["minibatches"]
        out = {"phases": phases, "planned": want, "completed": got, "passed": got == want,
               "note": "weights not used to initialise the comparison (report section 10.2)"}
        if not out["passed"]:
            raise StudyStepError(f"integration smoke test failed: completed {got}, planned {want}; no arm was started")
        return out

    def run(self) -> dict:
        p = self.plan
        start_policy = p.get("init", "teacher")
        self.track_source()
        tests = self.test_outcome()
        adm = self.admission(start_policy)
        smoke = self.smoke(start_policy, adm["practice_depth_m"])
        arms_spec = {name: a["depths"] for name, a in p["arms"].items()}
        extras = {name: [] for name in arms_spec}
        mix = float(p["options"].get("full_reference_mixture", 0.0))
        if mix > 0:  # section 13 priority 1, each arm's matched control is the arm itself without it
            for name in list(arms_spec):
                arms_spec[f"{name}+mixture"] = arms_spec[name]
                extras[f"{name}+mixture"] = ["--env.zero-start-fraction", str(mix)]
        ladders = {n: None for n in arms_spec}
        if p["options"].get("competence_progression") and "scheduled" in arms_spec:
            # section 13 priority 2; its matched control is the fixed-budget scheduled arm
            steps = [adm["practice_depth_m"] if d == "admitted" else float(d) for d in arms_spec["scheduled"]]
            arms_spec["competence"] = arms_spec["scheduled"]
            extras["competence"] = []
            ladders["competence"] = list(dict.fromkeys(steps))
        skipped = {}
        if adm["practice_depth_m"] is None:
            for name in [n for n, d in arms_spec.items() if "admitted" in d]:
                skipped[name] = "no practice depth was admitted"
                arms_spec.pop(name)
        start_ckpt = None if start_policy == "teacher" else start_policy
        results: dict[str, dict] = {}

        def go(name):
            results[name] = self.arm(name, arms_spec[name], start_ckpt, adm["practice_depth_m"], extras[name],
                                     ladders.get(name))

        self._parallel({n: (lambda n=n: go(n)) for n in arms_spec})
        seed = p["evaluation"]["seed"]
        start_eval = adm["original"]
        finals = self._parallel({n: (lambda n=n, r=r: self.evaluate(f"{n}_final", r["final_checkpoint"],
                                                                     p["original_depth"], seed))
                                 for n, r in results.items()})
        comparison = self.compare(adm, results, finals, start_eval, skipped)
        comparison["smoke_test"] = smoke
        from softtrack.study.provenance import write_provenance

        write_provenance(self.out, self.state, results, tests)
        write_json(self.out / "comparison.json", comparison)
        from softtrack.study.report import write_report

        write_report(self.out)
        return comparison

    def test_outcome(self) -> dict:
        """The outcome of the test suite this study relies on: a JUnit file given, or a run made now."""
        from softtrack.study.provenance import junit_outcome, run_test_suite

        if self.cfg.tests_result is not None:
            return junit_outcome(Path(self.cfg.tests_result))
        if self.cfg.run_tests:
            with self.lock:
                done = self.state.get("tests")
            if done is None:
                print("[study] running the default test suite (pytest -m 'not slow') ...", flush=True)
                done = run_test_suite(self.out / "tests.xml")
                with self.lock:
                    self.state["tests"] = done
                self._save()
            return done
        return {"outcome": "not run", "note": "no test outcome recorded: give --tests-result FILE or --run-tests"}

    def _parallel(self, jobs: dict) -> dict:
        """Run independent jobs (arms, evaluations: each a chain of separate processes), at the same
        time with --parallel, else one after another; results by name."""
        out, errors = {}, {}

        def run(name, job):
            try:
                out[name] = job()
            except Exception as e:  # noqa: BLE001  (reported below, after every job has stopped)
                errors[name] = e

        if self.cfg.parallel:
            threads = [threading.Thread(target=run, args=item) for item in jobs.items()]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        else:
            for item in jobs.items():
                run(*item)
                if errors:
                    break
        if errors:
            name, err = next(iter(errors.items()))
            raise StudyStepError(f"{name}: {err}") from err
        return out

    def compare(self, adm, results, finals, start_eval, skipped) -> dict:
        p, g = self.plan, self.plan["gates"]
        out = {"plan": p["name"], "plan_sha256": self.prereg["plan_sha256"], "soil": p["soil"],
               "surrogate_preset": p.get("surrogate_preset"),
               "teacher": p.get("teacher"), "teacher_sha256": p.get("teacher_sha256"),
               "admission": {k: v for k, v in adm.items() if k != "original"}, "skipped_arms": skipped,
               "policies": {"start": _eval_numbers(start_eval)}, "arms": {}}
        passing = []
        for n, ev in finals.items():
            gates = G.usefulness_gates(start_eval["families"], ev["families"], g)
            ok = all(x["pass"] for x in gates)
            out["policies"][n] = _eval_numbers(ev)
            out["arms"][n] = {"gates": gates, "passes_all_gates": ok, "computation": _computation(results[n]),
                              "final_checkpoint": results[n]["final_checkpoint"],
                              "depths_m": [ph["depth_m"] for ph in results[n]["phases"]],
                              "matched_control": _control(n), "progression": results[n].get("progression", [])}
            if ok:
                passing.append(n)
        for n in finals:
            ctl = _control(n)
            if ctl in finals:
                out["arms"][n]["versus_matched_control"] = G.gate_families_failure_reduction(
                    "option_benefit", finals[ctl]["families"], finals[n]["families"], g["curriculum_failure_reduction"])
        if "scheduled" in finals and "direct" in finals:
            out["curriculum_benefit"] = G.curriculum_benefit(finals["scheduled"]["families"], finals["direct"]["families"],
                                                             g["curriculum_failure_reduction"])
        out["paired_evaluation"] = {"seed": p["evaluation"]["paired_seed"], "run": bool(passing), "candidates": passing}
        if passing:
            ps = p["evaluation"]["paired_seed"]
            paired = {"start": _eval_numbers(self.evaluate(f"start_seed{ps}", p.get("init", "teacher"), p["original_depth"], ps))}
            for n in passing:
                paired[n] = _eval_numbers(self.evaluate(f"{n}_seed{ps}", results[n]["final_checkpoint"], p["original_depth"], ps))
            out["paired_evaluation"]["results"] = paired
        else:
            out["paired_evaluation"]["note"] = "no candidate passed every gate, so the paired evaluation was not run"
        return out


def _control(arm: str) -> str | None:
    """The matched control of a section-13 option arm (same seeds, data and budget)."""
    if arm.endswith("+mixture"):
        return arm[: -len("+mixture")]
    return "scheduled" if arm == "competence" else None


def _cm(d: float) -> str:
    return f"{round(d * 100):d}cm"


def _transitions(run_dir: Path) -> int:
    log = run_dir / "train.jsonl"
    if not log.exists():
        return 0
    lines = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
    return int(lines[-1]["transitions"]) if lines else 0


def _admission_row(ev: dict) -> dict:
    fam = ev["families"]
    soil = G.soil_families(fam)
    return {"soil_failures": G.pooled_soil_failures(fam),
            "ground_failures": fam.get("ground", {}).get("task_failures"),
            "full_references_with_contact": {f: fam[f]["full_references_with_contact"] for f in soil},
            "root_rmse_m": {f: fam[f]["root_rmse_m"] for f in soil},
            "soil_contact_s": {f: fam[f]["soil_contact_s"] for f in soil}}


def _eval_numbers(ev: dict) -> dict:
    keep = ("task_failures", "failures_by_criterion", "root_rmse_m", "planar_velocity_rmse_mps", "soil_contact_s",
            "robot_seconds", "full_references", "full_references_with_contact", "failure_ages_s", "failure_tilts_rad")
    fams = {}
    for f, v in ev["families"].items():
        fams[f] = {k: v.get(k) for k in keep}
        fams[f]["clips"] = {c: {k: cv.get(k) for k in keep} for c, cv in v.get("clips", {}).items()}
        if "action_accounting" in v:
            fams[f]["action_accounting"] = v["action_accounting"]
    return {"policy": ev["policy"], "seed": ev["seed"], "pooled_soil_failures": G.pooled_soil_failures(ev["families"]),
            "families": fams}


def _computation(arm: dict) -> dict:
    retained = sum(ph["transitions"] for ph in arm["phases"])
    discarded = sum(d["transitions"] for ph in arm["phases"] for d in ph["discarded"])
    return {"retained_transitions": retained, "discarded_transitions": discarded,
            "physical_transitions": retained + discarded,
            "processes": sum(len(ph["attempts"]) for ph in arm["phases"]),
            "discarded_attempts": sum(len(ph["discarded"]) for ph in arm["phases"])}


def run_study(cfg: StudyConfig) -> dict:
    if cfg.tests_result is not None:  # a bad file is refused before the study directory is made
        from softtrack.study.provenance import junit_outcome

        junit_outcome(Path(cfg.tests_result))
    from softtrack.study.plan import load_plan

    load_plan(cfg.plan, cfg.soil, cfg.teacher)  # likewise a bad plan (or teacher)
    if cfg.executor == "local" and cfg.address is not None:
        from softtrack.study.executors import ExecutorInputError

        raise ExecutorInputError("--address is for --executor ray")
    study = Study(cfg)
    try:
        return study.run()
    finally:
        if study._executor is not None:
            study._executor.close()
