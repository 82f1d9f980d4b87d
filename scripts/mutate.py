"""Mutation testing of the modules that decide results (`make mutate`; docs/testing.md).

Each listed module is mutated by cosmic-ray's operators (cosmic-ray from PyPI, used as a library: its
`init` finds the mutation sites, its `mutate_and_test` applies one mutant, runs the module's own tests
and restores the file). A mutant is *killed* when a test fails (or errors, or passes the time limit),
*survives* when every test passes.

What is sampled, and why (so the rate is read as what it is):

- Arithmetic operators replaced by bitwise or shift operators (``a * b`` -> ``a << b``) are left out:
  on the floating-point arrays these modules compute with they raise TypeError at the first call, so any
  test that runs the line kills them, and counting them would inflate the rate. Mutations *of* bitwise
  operators (``failed | reference_end`` -> ``&``) are kept: there they change booleans.
- Mutants inside type annotations are left out: every listed module postpones its annotations (``from
  __future__ import annotations``), so ``dict | None`` -> ``dict / None`` is never evaluated (an equivalent
  mutant by construction).
- The export module is mutated only within its graph's builder (``DeployGraph``): the rest is file
  writing and metadata, checked by other tests.
- From what is left, ``--per-module`` mutants (default 40) are drawn per module with a generator seeded by
  (``--seed``, the module), so a module's draw does not depend on which others run; ``--per-module 0`` runs
  every one (hours here).

Mutants run in ``--workers`` scratch copies of the tracked tree (``git ls-files``), side by side, never in
this checkout; Python writes no bytecode there, so no stale cache hides a mutant. Written: ``--out``
(default docs/data/mutation.json, atomically): per module the mutants found, left out, drawn, killed and
surviving, each survivor's diff and the commit it ran at; a module run again replaces its own entry.
The whole run is about 20-30 minutes here with the defaults.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MODULES = {
    "study/gates.py": ["tests/test_study.py::test_usefulness_gates_on_constructed_families",
                       "tests/test_study.py::test_gates_fail_closed_on_missing_input",
                       "tests/test_study.py::test_report_numbers_56_to_53_is_5_36_percent_and_fails_the_20_percent_gate",
                       "tests/test_study.py::test_admission_reproduces_the_reports_4cm_rejection_and_2cm_pass",
                       "tests/test_study.py::test_gate_defaults_and_closed_thresholds_by_hand",
                       "tests/test_study.py::test_gate_inputs_and_tolerances_by_hand",
                       "tests/test_study.py::test_gate_comparisons_at_their_edges"],
    "distill/protocol.py": ["tests/test_compare.py::test_the_readouts_bar_by_hand",
                            "tests/test_compare.py::test_distills_readout_is_compares_own_numbers"],
    "planner/sampling.py": ["tests/test_planner_objective.py", "tests/test_planner.py::test_knots_and_options",
                            "tests/test_planner.py::test_k1_planner_reproduces_the_teacher_evaluation",
                            "tests/test_planner.py::test_planner_changes_actions_and_stays_in_the_bound",
                            "tests/test_planner.py::test_a_large_effort_weight_keeps_the_zero_correction",
                            "tests/test_planner.py::test_common_random_numbers_repeat_the_perturbations_at_every_"
                            "planning_step",
                            "tests/test_planner.py::test_cli_planner_mppi_records_its_options_and_says_privileged",
                            "tests/test_distill.py::test_student_centred_labels_perturb_the_students_correction",
                            "tests/test_distill.py::test_a_chained_label_is_the_mean_of_independent_planners_sharing_"
                            "one_trial_world",
                            "tests/test_mpc.py::test_robust_scoring_runs_k_times_m_trials_and_pools_them"],
    "planner/trials.py": ["tests/test_planner_objective.py",
                          "tests/test_planner.py::test_clone_and_replay_is_bit_exact",
                          "tests/test_planner.py::test_clone_detects_a_changed_state",
                          "tests/test_planner.py::test_k1_planner_reproduces_the_teacher_evaluation",
                          "tests/test_planner.py::test_planner_changes_actions_and_stays_in_the_bound",
                          "tests/test_planner.py::test_a_large_effort_weight_keeps_the_zero_correction",
                          "tests/test_planner.py::test_the_planner_acts_in_mpm_with_a_surrogate_model_soil_that_"
                          "follows_it",
                          "tests/test_mpc.py::test_the_trials_start_from_the_estimate_with_the_observation_draws",
                          "tests/test_mpc.py::test_a_trial_replays_the_world_only_when_the_model_is_the_world"],
    "gym/vector.py": ["tests/test_gym.py"],
    "gym/rsl_rl_adapter.py": ["tests/test_rsl_rl.py"],
    "eval/metrics.py": ["tests/test_metrics.py", "tests/test_compare.py::test_time_to_first_failure_adds_the_episodes_"
                        "before_it"],
    "export/onnx_policy.py": ["tests/test_export.py::test_export_matches_evaluate",
                              "tests/test_export.py::test_a_loop_built_from_the_metadata_alone_tracks_every_dev_clip_"
                              "to_its_end"],
}
ONLY_WITHIN = {"export/onnx_policy.py": "DeployGraph"}
"""Modules mutated only within one top-level definition (the export graph's builder)."""
ARITHMETIC = ("Add", "Sub", "Mul", "Div", "FloorDiv", "Mod", "Pow")
BITWISE = ("BitAnd", "BitOr", "BitXor", "LShift", "RShift")


def left_out(operator: str) -> bool:
    """An arithmetic operator replaced by a bitwise or shift one (see the module docstring)."""
    name = operator.split("/")[-1]
    if not name.startswith("ReplaceBinaryOperator_"):
        return False
    _, src, dst = name.split("_")
    return src in ARITHMETIC and dst in BITWISE


def annotation_spans(path: Path) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(start, end) (line, column) of every annotation in a module that postpones them (``from __future__ import
    annotations``, PEP 563): there an annotation is never evaluated, so a mutant inside one is equivalent."""
    tree = ast.parse(path.read_text())
    if not any(isinstance(n, ast.ImportFrom) and n.module == "__future__" and any(a.name == "annotations"
               for a in n.names) for n in tree.body):
        return []
    spans = []
    for node in ast.walk(tree):
        notes = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            notes = [x.annotation for x in (*a.posonlyargs, *a.args, *a.kwonlyargs, a.vararg, a.kwarg)
                     if x is not None and x.annotation is not None] + ([node.returns] if node.returns else [])
        elif isinstance(node, ast.AnnAssign):
            notes = [node.annotation]
        spans += [((n.lineno, n.col_offset), (n.end_lineno, n.end_col_offset)) for n in notes]
    return spans


def in_annotation(m, spans) -> bool:
    pos = tuple(m.start_pos)
    return any(a <= pos < b for a, b in spans)


def definition_lines(path: Path, name: str) -> tuple[int, int]:
    for node in ast.parse(path.read_text()).body:
        if getattr(node, "name", None) == name:
            return node.lineno, node.end_lineno
    raise SystemExit(f"{path}: no top-level definition {name!r}")


def find_mutants(rel: str) -> list:
    """Every cosmic-ray mutation site of src/softtrack/REL, as MutationSpecs with that relative path."""
    from cosmic_ray.commands.init import init
    from cosmic_ray.work_db import WorkDB, use_db

    with tempfile.TemporaryDirectory() as d:
        cwd = os.getcwd()
        os.chdir(ROOT)
        try:
            with use_db(str(Path(d) / "session.sqlite"), WorkDB.Mode.create) as db:
                init([Path("src/softtrack") / rel], db, {})
                return [m for item in db.work_items for m in item.mutations]
        finally:
            os.chdir(cwd)


def scratch_copy(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for f in files.decode().split("\0"):
        if f and (ROOT / f).is_file():
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, dest / f)


def pytest_line(copy: Path, tests: list[str]) -> str:
    """The module's tests in one scratch copy, its own src first on the path, one thread each."""
    return (f"cd {copy} && PYTHONPATH={copy}/src PYTHONDONTWRITEBYTECODE=1 OMP_NUM_THREADS=1 {sys.executable} "
            f"-m pytest -x -q -p no:cacheprovider -m \"not slow\" {' '.join(tests)}")


def test_command(copy: Path, tests: list[str]) -> str:
    return f"bash -c '{pytest_line(copy, tests)}'"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--modules", nargs="+", choices=sorted(MODULES), default=sorted(MODULES),
                    help="modules under src/softtrack to mutate (default: all listed)")
    ap.add_argument("--per-module", type=int, default=40, help="mutants drawn per module; 0: every one")
    ap.add_argument("--seed", type=int, default=0, help="seed of the draw")
    ap.add_argument("--workers", type=int, default=2, help="scratch copies testing mutants side by side")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per mutant's tests (over: killed)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs/data/mutation.json", help="the JSON written")
    args = ap.parse_args(argv)
    if args.per_module < 0 or args.workers < 1:
        ap.error("--per-module must be >= 0 and --workers >= 1")
    try:
        from cosmic_ray.mutating import mutate_and_test
        from cosmic_ray.work_item import MutationSpec
    except ImportError:
        ap.error("cosmic-ray is not installed: `make mutate` installs it (pip install -e '.[mutate]')")
    from rich.progress import Progress

    plan, summary = [], {}
    for rel in args.modules:
        rng = random.Random(f"{args.seed}:{rel}")  # each module's draw its own: the same whatever else runs
        found = find_mutants(rel)
        notes = annotation_spans(ROOT / "src/softtrack" / rel)
        keep = [m for m in found if not left_out(m.operator_name) and not in_annotation(m, notes)]
        if rel in ONLY_WITHIN:
            a, b = definition_lines(ROOT / "src/softtrack" / rel, ONLY_WITHIN[rel])
            keep = [m for m in keep if a <= m.start_pos[0] <= b]
        drawn = keep if args.per_module == 0 or len(keep) <= args.per_module else rng.sample(keep, args.per_module)
        summary[rel] = {"tests": MODULES[rel], "found": len(found), "eligible": len(keep), "drawn": len(drawn),
                        "only_within": ONLY_WITHIN.get(rel), "killed": 0, "survived": 0, "survivors": []}
        plan += [(rel, m) for m in drawn]

    with tempfile.TemporaryDirectory(prefix="softtrack-mutate-") as tmp:
        copies = []
        for i in range(args.workers):
            c = Path(tmp) / f"copy{i}"
            scratch_copy(c)
            copies.append(c)
        # the unmutated tests must pass first, or no mutant says anything
        for rel in args.modules:
            r = subprocess.run(pytest_line(copies[0], MODULES[rel]), shell=True, capture_output=True, text=True)
            if r.returncode != 0:
                print(f"the unmutated tests of {rel} fail; fix them first:\n{r.stdout[-3000:]}", file=sys.stderr)
                return 1
        free = list(copies)
        lock = threading.Lock()
        t0 = time.perf_counter()

        def one(item):
            rel, m = item
            with lock:
                copy = free.pop()
            try:
                spec = MutationSpec(module_path=copy / m.module_path, operator_name=m.operator_name,
                                    operator_args=m.operator_args, occurrence=m.occurrence, start_pos=m.start_pos,
                                    end_pos=m.end_pos, definition_name=m.definition_name)
                res = mutate_and_test([spec], test_command(copy, MODULES[rel]), args.timeout)
            finally:
                with lock:
                    free.append(copy)
            return rel, m, res

        with Progress() as bar, ThreadPoolExecutor(args.workers) as pool:
            task = bar.add_task("mutants", total=len(plan))
            for rel, m, res in pool.map(one, plan):
                s = summary[rel]
                outcome = str(res.test_outcome.value) if res.test_outcome else str(res.worker_outcome.value)
                if outcome == "survived":
                    s["survived"] += 1
                    s["survivors"].append({"line": m.start_pos[0], "operator": m.operator_name.split("/")[-1],
                                           "definition": m.definition_name,
                                           "diff": (res.diff or "").replace(str(copies[0]), "").replace(
                                               str(copies[-1]), "")})
                elif outcome == "killed":  # a test failed or errored, or the tests ran past --timeout
                    s["killed"] += 1
                else:  # incompetent (the test command could not start) or no mutation made
                    s.setdefault("not_run", []).append({"line": m.start_pos[0], "outcome": outcome})
                bar.advance(task)
    for s in summary.values():
        run = s["killed"] + s["survived"]
        s["killed_fraction"] = s["killed"] / run if run else None
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    wall = round(time.perf_counter() - t0, 1)
    for s in summary.values():
        s.update({"commit": commit, "seed": args.seed, "per_module": args.per_module, "run_wall_s": wall})
    old = json.loads(args.out.read_text()).get("modules", {}) if args.out.is_file() else {}
    doc = {"what": "mutation testing of the modules that decide results (scripts/mutate.py, cosmic-ray); a module "
                   "run again replaces its entry, the others are kept with their own commit",
           "modules": {**old, **summary}}
    sys.path.insert(0, str(ROOT / "src"))
    from softtrack.provenance import write_json

    write_json(args.out, doc)
    print(f"{'module':<26}{'found':>7}{'eligible':>10}{'drawn':>7}{'killed':>8}{'survived':>10}{'rate':>7}")
    for rel, s in summary.items():
        rate = f"{100 * s['killed_fraction']:.0f} %" if s["killed_fraction"] is not None else "-"
        print(f"{rel:<26}{s['found']:>7}{s['eligible']:>10}{s['drawn']:>7}{s['killed']:>8}{s['survived']:>10}"
              f"{rate:>7}")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
