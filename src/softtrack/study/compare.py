"""`softtrack compare`: policies against a baseline over a list of seeds, paired per seed.

Each (policy, seed) is one `softtrack evaluate` (the protocol's evaluation: dev clips, the four families, 10 s,
observation corruption on, by default on the surrogate soil) written to OUT/evaluations/NAME_sSEED. The readout
(``compare_policy``, the one implementation; `softtrack distill`'s readout calls it):

- per seed, the five usefulness gates of the report's section 10.3 (study.gates, the `report` plan's
  thresholds) of the policy against the baseline at that seed;
- pooled over the seeds, the paired reduction in soil failures, 1 - sum(policy) / sum(baseline), with a 95 %
  percentile bootstrap interval: the seeds are resampled with replacement, each seed's pair kept together;
- per family: failures per seed, root RMSE and planar-velocity RMSE (the mean over seeds, and the paired
  difference policy - baseline, each with a 95 % seed-bootstrap interval) and the restricted mean time to first
  failure (per family, clip and seed, the robot-seconds until the first failed episode, the duration when none).

An evaluation already finished in OUT with the same configuration is kept, so an interrupted `compare` run
again with the same command continues; evaluations run side by side on --workers processes or as Ray tasks.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import threading
import time
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from softtrack.errors import InputError, RunError
from softtrack.eval.evaluate import EvaluateConfig
from softtrack.hashing import sha256_bytes
from softtrack.planner.config import MPCConfig, PlannerConfig
from softtrack.progress import LogProgress, on_terminal, stop_requests
from softtrack.provenance import RunDir, claim_run_dir, finished_run, jsonable, save_figure, write_json
from softtrack.soil.config import SoilConfig
from softtrack.study.gates import pooled_soil_failures, soil_families, usefulness_gates
from softtrack.teacher import DEFAULT_TEACHER
from softtrack.terrain.families import Family

BOOTSTRAP_DRAWS = 10_000
GATE_NUMBERS = {"soil_failure_reduction": 1, "zero_ground_failures": 2, "no_rmse_regression": 3,
                "material_exposure": 4, "full_reference_with_contact": 5}
# settings that say where and how fast an evaluation runs, not what it computes (results are identical for any)
NOT_RESULT_SETTINGS = ("out", "force", "host_threads", "resume", "checkpoint_every_s")


class CompareInputError(InputError):
    pass


class CompareInterrupted(RunError):
    """SIGTERM or SIGINT stopped a comparison: what finished is on disk."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


def _surrogate() -> SoilConfig:
    return SoilConfig(backend="surrogate")


@dataclass(frozen=True)
class CompareConfig:
    """Compare policies with a baseline over seeds, paired per seed: the five gates at every seed, the pooled
    paired reduction in soil failures with a 95 % bootstrap interval, per-family failures, RMSEs and time to
    first failure (docs/compare.md). Finished evaluations in --out are kept: run it again to continue."""
    policies: tyro.conf.Positional[tuple[str, ...]]
    """The policies to judge, each as `softtrack evaluate --policy` takes it: `teacher`, `planner`
    (PRIVILEGED), `mpc`, a shipped policy (soil-residual-v1, soil-residual-v2), a checkpoint (.pt) or an ONNX
    teacher given as `teacher=PATH` (the --teacher run as a policy of its own)."""
    baseline: str = "teacher"
    """The policy every other is paired with (same forms as POLICIES); default the frozen --teacher."""
    seeds: str = "24-31"
    """Evaluation seeds: a list and ranges, e.g. 24-31, 23,24 or 24-26,30."""
    teacher: str = DEFAULT_TEACHER
    """The frozen tracking teacher under every policy (a registered name, an ONNX path or sonic:DIR, as for evaluate)."""
    families: tuple[Family, ...] = ("ground", "sand", "mud", "mixed_rocks")
    """Terrain families (the protocol's four by default)."""
    clips: tuple[str, ...] = ("dev",)
    """Clips, as for evaluate (the development clips by default)."""
    duration: float = 10.0
    """Robot-seconds per clip and family."""
    obs_noise: bool = True
    """Section 6's observation corruption (on in the report's evaluation)."""
    soil: SoilConfig = field(default_factory=_surrogate)
    """The ground (--soil, --surrogate.*, --mpm.*, as for evaluate); default the surrogate, its default preset."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """Options of `planner` and `mpc` among the policies (--planner.*)."""
    mpc: MPCConfig = field(default_factory=MPCConfig)
    """Options of `mpc` among the policies (--mpc.*)."""
    out: Path = Path("runs/compare")
    """Output folder: evaluations/, comparison.json, comparison.html, figures/."""
    workers: int = 1
    """Evaluations run side by side (processes here, or Ray tasks with --executor ray)."""
    executor: Literal["local", "ray"] = "local"
    """Where the evaluations run: `local` processes or `ray` tasks (a shared filesystem; softtrack[cluster])."""
    address: str | None = None
    """With --executor ray: the cluster to join (default: a local Ray instance)."""
    host_threads: int = 1
    """Threads stepping each evaluation's MuJoCo environments (how fast, not what)."""
    draws: int = BOOTSTRAP_DRAWS
    """Bootstrap resamples of the seeds."""


def parse_seeds(text: str) -> tuple[int, ...]:
    """'24-31' -> (24, ..., 31); '23,24' and '24-26,30' alike; refused in one line otherwise."""
    out: list[int] = []
    for part in str(text).replace(" ", "").split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m or (m.group(2) and int(m.group(2)) < int(m.group(1))):
            raise CompareInputError(f"--seeds {text!r}: give seeds and ranges such as 24-31, 23,24 or 24-26,30")
        out += list(range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1))
    if len(set(out)) != len(out):
        raise CompareInputError(f"--seeds {text!r} names a seed twice")
    return tuple(out)


_NAME = r"[A-Za-z0-9_-]+"


def policy_name(spec: str) -> str:
    """A folder name for a policy: its own name (teacher=NAME: teacher-NAME), or a file's stem and a short hash
    of its path."""
    if re.fullmatch(_NAME, spec):
        return spec
    if spec.startswith("teacher=") and re.fullmatch(_NAME, spec.partition("=")[2]):
        return "teacher-" + spec.partition("=")[2]
    return f"{Path(spec.partition('=')[2] or spec).stem}-{sha256_bytes(spec.encode())[:8]}"


def evaluate_config(cfg: CompareConfig, spec: str, seed: int) -> EvaluateConfig:
    """The `softtrack evaluate` configuration of one (policy, seed)."""
    policy, teacher = spec, cfg.teacher
    if spec.startswith("teacher="):  # another teacher file, run as a policy of its own
        policy, teacher = "teacher", spec.partition("=")[2]
    return EvaluateConfig(policy=policy, teacher=teacher, families=cfg.families, clips=cfg.clips, seed=seed,
                          duration=cfg.duration, obs_noise=cfg.obs_noise, soil=replace(cfg.soil),
                          planner=cfg.planner, mpc=cfg.mpc, host_threads=cfg.host_threads, force=True,
                          out=cfg.out / "evaluations" / f"{policy_name(spec)}_s{seed}")


def result_settings(ecfg: EvaluateConfig) -> dict:
    d = jsonable(ecfg)
    return {k: v for k, v in d.items() if k not in NOT_RESULT_SETTINGS}


def finished_with(ecfg: EvaluateConfig) -> bool:
    """Does ecfg.out hold a finished evaluation made with these very settings?"""
    d = Path(ecfg.out)
    if not (finished_run(d) and (d / "evaluation.json").is_file()):
        return False
    try:
        old = json.loads((d / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return {k: v for k, v in old.items() if k not in NOT_RESULT_SETTINGS} == result_settings(ecfg)


# ---------------------------------------------------------------------------------------------- statistics

def bootstrap_reduction(baseline, candidate, draws: int = BOOTSTRAP_DRAWS, seed: int = 0) -> dict:
    """Pooled reduction 1 - sum(candidate) / sum(baseline) over paired seeds and its 95 % percentile interval
    from resampling the seeds with replacement (pairs kept together; a fixed generator)."""
    baseline, candidate = np.asarray(baseline, float), np.asarray(candidate, float)
    point = None if baseline.sum() == 0 else float(1 - candidate.sum() / baseline.sum())
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(baseline), size=(draws, len(baseline)))
    t, s = baseline[idx].sum(1), candidate[idx].sum(1)
    ok = t > 0
    red = 1 - s[ok] / t[ok]
    lo, hi = (np.percentile(red, [2.5, 97.5]).tolist() if len(red) else [None, None])
    return {"reduction": point, "ci95": [lo, hi], "draws": draws, "draws_with_baseline_failures": int(ok.sum()),
            "above_zero": bool(lo is not None and lo > 0)}


def bootstrap_mean(values, draws: int = BOOTSTRAP_DRAWS, seed: int = 0) -> dict:
    """The mean over seeds of per-seed values and its 95 % percentile interval (seeds resampled)."""
    v = np.asarray(values, float)
    if len(v) == 0 or not np.all(np.isfinite(v)):
        return {"mean": None, "ci95": [None, None]}
    idx = np.random.default_rng(seed).integers(0, len(v), size=(draws, len(v)))
    lo, hi = np.percentile(v[idx].mean(1), [2.5, 97.5]).tolist()
    return {"mean": float(v.mean()), "ci95": [lo, hi]}


def first_failure_times(episodes: list[dict], duration: float) -> dict[str, dict[str, float]]:
    """Per family and clip: robot-seconds from the start until the first episode that ended in a failure
    (episodes run back to back, each clip restarting at time zero), ``duration`` when none failed."""
    out: dict[str, dict[str, float]] = {}
    clock: dict[tuple, float] = {}
    for rec in sorted(episodes, key=lambda r: (r["family"], r["clip"], r["episode"])):
        key = (rec["family"], rec["clip"])
        fam = out.setdefault(rec["family"], {})
        if rec["clip"] in fam and fam[rec["clip"]] < duration:
            continue  # its first failure already found
        t = clock.get(key, 0.0) + float(rec["age_s"])
        clock[key] = t
        fam[rec["clip"]] = min(t, duration) if rec["end"] == "failure" else duration
    return out


def _rmse(ev: dict, fam: str, key: str) -> float:
    v = ev["families"][fam].get(key)
    return float("nan") if v is None else float(v)


def absolute(evs: dict[int, dict], draws: int = BOOTSTRAP_DRAWS) -> dict:
    """One policy's own numbers over the seeds (no pairing): pooled soil failures per seed and in all, and per
    family the failures and the mean RMSEs with their seed-bootstrap intervals."""
    seeds = sorted(evs)
    fail = [pooled_soil_failures(evs[s]["families"]) for s in seeds]
    fams = {f: {"failures": int(sum(evs[s]["families"][f]["task_failures"] for s in seeds)),
                **{k: bootstrap_mean([_rmse(evs[s], f, k) for s in seeds], draws)
                   for k in ("root_rmse_m", "planar_velocity_rmse_mps")}} for f in evs[seeds[0]]["families"]}
    return {"pooled_soil_failures": fail, "pooled_soil_failures_total": int(sum(fail)), "families": fams,
            "clips": sorted(evs[seeds[0]]["clips"])}


def compare_policy(baseline: dict[int, dict], candidate: dict[int, dict], gates: dict,
                   draws: int = BOOTSTRAP_DRAWS) -> dict:
    """The readout of one policy against the baseline. ``baseline`` / ``candidate``: seed -> evaluation.json
    (with ``first_failure_s`` from ``first_failure_times`` where time to first failure is wanted)."""
    seeds = sorted(baseline)
    if sorted(candidate) != seeds:
        raise CompareInputError(f"seeds differ: baseline {seeds}, candidate {sorted(candidate)}")
    per_seed = {}
    for s in seeds:
        g = usefulness_gates(baseline[s]["families"], candidate[s]["families"], gates)
        for v in g:
            v["number"] = GATE_NUMBERS[v["gate"]]
        per_seed[s] = {"gates": g, "gates_passed": sum(v["pass"] for v in g),
                       "failed_gates": [v["number"] for v in g if not v["pass"]],
                       "pooled_soil_failures": {"baseline": pooled_soil_failures(baseline[s]["families"]),
                                                "candidate": pooled_soil_failures(candidate[s]["families"])}}
    b_fail = [per_seed[s]["pooled_soil_failures"]["baseline"] for s in seeds]
    c_fail = [per_seed[s]["pooled_soil_failures"]["candidate"] for s in seeds]
    pooled = {"baseline": b_fail, "candidate": c_fail, "baseline_total": int(sum(b_fail)),
              "candidate_total": int(sum(c_fail)), **bootstrap_reduction(b_fail, c_fail, draws)}
    families = {}
    for f in baseline[seeds[0]]["families"]:
        fam = {"failures": {"baseline": [baseline[s]["families"][f]["task_failures"] for s in seeds],
                            "candidate": [candidate[s]["families"][f]["task_failures"] for s in seeds]}}
        for key in ("root_rmse_m", "planar_velocity_rmse_mps"):
            b = np.array([_rmse(baseline[s], f, key) for s in seeds])
            c = np.array([_rmse(candidate[s], f, key) for s in seeds])
            fam[key] = {"baseline": bootstrap_mean(b, draws), "candidate": bootstrap_mean(c, draws),
                        "difference": bootstrap_mean(c - b, draws)}
        if all("first_failure_s" in e for e in (*baseline.values(), *candidate.values())):
            def mean_first(ev):
                return float(np.mean(list(ev["first_failure_s"].get(f, {}).values()) or [np.nan]))
            fam["time_to_first_failure_s"] = {
                "baseline": bootstrap_mean([mean_first(baseline[s]) for s in seeds], draws),
                "candidate": bootstrap_mean([mean_first(candidate[s]) for s in seeds], draws),
                "note": "restricted mean over clips: seconds until the first failure, the duration when none"}
        families[f] = fam
    same_clips = all(sorted(baseline[s]["clips"]) == sorted(candidate[s]["clips"]) for s in seeds)
    return {"seeds": seeds, "paired": same_clips,
            **({} if same_clips else {"note": "the clips differ (another teacher's motion): seeds are paired, "
                                              "episodes are not; the gates compare unlike motions"}),
            "per_seed": per_seed, "pooled_soil_failures": pooled, "families": families,
            "soil_families": soil_families(baseline[seeds[0]]["families"]),
            "seeds_passing_all_gates": [s for s in seeds if per_seed[s]["gates_passed"] == 5]}


def report_gates() -> dict:
    """The `report` plan's gate thresholds (section 10.3), never loosened here."""
    return tomllib.loads(resources.files("softtrack").joinpath("data", "plans", "report.toml").read_text())["gates"]


def load_evaluation(d: Path, duration: float) -> dict:
    ev = json.loads((Path(d) / "evaluation.json").read_text())
    eps = [json.loads(line) for line in (Path(d) / "episodes.jsonl").read_text().splitlines() if line.strip()]
    ev["first_failure_s"] = first_failure_times(eps, duration)
    return ev


# ---------------------------------------------------------------------------------------------- running

def _run_one(ecfg: EvaluateConfig) -> str:
    """One evaluation in a worker process, its progress lines in OUT/evaluations/NAME_sSEED.log."""
    from softtrack.eval.evaluate import run_evaluation
    from softtrack.eval.resume import ResumeInputError

    log = Path(str(ecfg.out) + ".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        if (Path(ecfg.out) / "resume.json").is_file():  # interrupted before: continue from its resume point
            try:
                run_evaluation(replace(ecfg, resume=ecfg.out, force=False), progress=True)
                return str(ecfg.out)
            except ResumeInputError as e:
                print(f"compare: not resumed ({e}); running it again")
        run_evaluation(ecfg, progress=True)
    return str(ecfg.out)


def _one_thread() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"  # side by side, each evaluation on its own core


_DONE = re.compile(r"evaluate: ([0-9.]+)/([0-9.]+) robot-s")


def _logged_progress(ecfg: EvaluateConfig) -> float:
    """Robot-seconds a running evaluation's log says it has done (its last progress line)."""
    try:
        text = Path(str(ecfg.out) + ".log").read_text()
    except OSError:
        return 0.0
    m = _DONE.findall(text)
    return float(m[-1][0]) if m else 0.0


class _Runner:
    """Runs the evaluations not yet finished on a process pool or Ray, and reports progress in robot-seconds."""

    def __init__(self, cfg: CompareConfig, per_s: float):
        self.cfg, self.per_s = cfg, per_s

    def run(self, todo: list[EvaluateConfig], total_s: float, done_s: float, say) -> list[str]:
        if not todo:
            return []
        errors: list[str] = []
        finished: set[int] = set()
        per = {i: self.per_s for i in range(len(todo))}
        lock = threading.Lock()

        def note(i, err):
            with lock:
                finished.add(i)
                e = todo[i]
                if err and getattr(self, "signum", None) is not None:
                    say(f"compare: {e.policy} seed {e.seed} stopped ({len(finished)}/{len(todo)})")
                    return
                if err:
                    errors.append(f"{e.out}: {err}")
                say(f"compare: {e.policy} seed {e.seed} {'FAILED: ' + err if err else 'finished'} "
                    f"({len(finished)}/{len(todo)} evaluations of this run)")

        self.signum = None
        requests = stop_requests(lambda signum: setattr(self, "signum", signum))  # stop cleanly, keep what finished
        requests.__enter__()
        (self._ray if self.cfg.executor == "ray" else self._local)(todo, note)
        progress = LogProgress("compare", total_s, "robot-s") if not on_terminal() else None
        bar = None
        if progress is None:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            bar = Progress(TextColumn("[bold]compare"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.1f} "
                           "robot-s"), TimeRemainingColumn())
            bar.start()
            tid = bar.add_task("compare", total=total_s, completed=done_s)
        else:
            progress(done_s)
        try:
            last = done_s
            while len(finished) < len(todo):
                time.sleep(1.0)
                if self.signum is not None:
                    name = signal.Signals(self.signum).name
                    say(f"compare: {name}: stopping the running evaluations (each keeps a resume point where it can)")
                    self.close(stop=True)
                    raise CompareInterrupted(
                        f"interrupted by {name}: the finished evaluations are kept in {self.cfg.out / 'evaluations'} "
                        "and the running ones left resume points; run the same command again to continue",
                        self.signum)
                with lock:
                    now = done_s + sum(per[i] if i in finished else min(per[i], _logged_progress(todo[i]))
                                       for i in range(len(todo)))
                if now > last:
                    if bar is not None:
                        bar.update(tid, completed=now)
                    else:
                        progress(now - last)
                    last = now
        except BaseException:  # interrupted: stop the running evaluations (finished ones stay on disk)
            self.close(stop=True)
            raise
        finally:
            if bar is not None:
                bar.stop()
            requests.__exit__(None, None, None)
        self.close()
        return errors

    def _local(self, todo, note):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(max_workers=min(self.cfg.workers, len(todo)),
                                        mp_context=mp.get_context("spawn"),
                                        initializer=_one_thread if self.cfg.workers > 1 else None)
        futures = []
        for i, e in enumerate(todo):
            fut = self.pool.submit(_run_one, e)
            fut.add_done_callback(lambda f, i=i: note(i, None if f.exception() is None else
                                                      f"{type(f.exception()).__name__}: {f.exception()}"))
            futures.append(fut)
        return futures

    def _ray(self, todo, note):
        from softtrack.study.executors import RayExecutor

        ex = RayExecutor(self.cfg.address)
        self.ray_executor = ex
        task = ex.ray.remote(max_retries=0, num_cpus=1)(_run_one)
        sem = threading.Semaphore(self.cfg.workers)

        def go(i, e):
            with sem:
                try:
                    ex.ray.get(task.remote(e))
                    note(i, None)
                except Exception as err:  # a Ray task's error, named with its evaluation
                    note(i, f"{type(err).__name__}: {str(err).splitlines()[0]}")

        threads = [threading.Thread(target=go, args=(i, e), daemon=True) for i, e in enumerate(todo)]
        for t in threads:
            t.start()
        return threads

    def close(self, stop: bool = False):
        pool = getattr(self, "pool", None)
        if pool is not None:
            if stop:  # the running workers too: SIGTERM, which an evaluation turns into a resume point and a partial file
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)


def check(cfg: CompareConfig) -> tuple[tuple[int, ...], list[str], int]:
    """Every option checked, and every policy built once, before anything is written."""
    from softtrack.eval.evaluate import prepare

    seeds = parse_seeds(cfg.seeds)
    if not cfg.policies:
        raise CompareInputError("give at least one policy to compare with the baseline")
    for name in ("workers", "host_threads", "draws"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 1:
            raise CompareInputError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
    if not (cfg.duration > 0 and math.isfinite(cfg.duration)):
        raise CompareInputError(f"--duration must be a positive number of seconds, got {cfg.duration}")
    if cfg.out.exists() and not cfg.out.is_dir():
        raise CompareInputError(f"--out {cfg.out} is a file, not a folder; choose another --out")
    if (cfg.out / "receipt.json").is_file():
        try:
            command = json.loads((cfg.out / "receipt.json").read_text()).get("command")
        except (OSError, ValueError, AttributeError):
            command = None
        if command != "compare":  # a compare folder is continued; any other run is never touched
            raise CompareInputError(f"--out {cfg.out} holds another command's run (receipt.json); choose another --out")
    names = [cfg.baseline] + [p for p in cfg.policies if p != cfg.baseline]
    if len(set(map(policy_name, names))) != len(names):
        raise CompareInputError(f"the policies {names} name one policy twice")
    if len(names) < 2:
        raise CompareInputError(f"every policy given is the baseline ({cfg.baseline}): nothing to compare")
    if cfg.soil.backend == "rigid" and set(cfg.families) - {"ground"}:
        raise CompareInputError("--soil rigid with soil families: the gates need soil; give --soil surrogate or mpm")
    n_clips = 0
    for p in names:
        n_clips = len(prepare(evaluate_config(cfg, p, seeds[0]))[1])
    return seeds, names, n_clips


def run_compare(cfg: CompareConfig, say=print) -> dict:
    seeds, names, n_clips = check(cfg)
    claim_run_dir(cfg.out, force=True)  # a compare run again in its --out continues it: its old summary goes
    run = RunDir(cfg.out, "compare", cfg)
    try:
        evals = {(p, s): evaluate_config(cfg, p, s) for p in names for s in seeds}
        todo = [e for e in evals.values() if not finished_with(e)]
        per = len(cfg.families) * n_clips * cfg.duration
        say(f"compare: {len(names)} policies x {len(seeds)} seeds = {len(evals)} evaluations of {per:g} robot-s; "
            f"{len(evals) - len(todo)} already finished in {cfg.out / 'evaluations'}, {len(todo)} to run on "
            f"{cfg.workers} worker{'s' if cfg.workers > 1 else ''} ({cfg.executor})")
        errors = _Runner(cfg, per).run(todo, per * len(evals), per * (len(evals) - len(todo)), say)
        if errors:
            raise CompareInputError("evaluations failed (finished ones are kept; run the command again to retry): "
                                    + "; ".join(errors))
        ev = {k: load_evaluation(e.out, cfg.duration) for k, e in evals.items()}
        gates = report_gates()
        doc = {"what": "policies against a baseline over seeds, paired per seed (docs/compare.md)",
               "baseline": cfg.baseline, "seeds": list(seeds), "gate_thresholds": gates,
               "gate_numbers": GATE_NUMBERS,
               "privileged": {p: p == "planner" for p in names},
               "evaluations": {f"{p}_s{s}": {"dir": str(e.out), "config_sha256": sha256_bytes(
                   json.dumps(result_settings(e), sort_keys=True).encode())} for (p, s), e in evals.items()},
               "policies": {}}
        base = {s: ev[(cfg.baseline, s)] for s in seeds}
        for p in names[1:]:
            doc["policies"][p] = compare_policy(base, {s: ev[(p, s)] for s in seeds}, gates, cfg.draws)
            doc["policies"][p]["policy_info"] = ev[(p, seeds[0])]["policy"]
        doc["baseline_info"] = base[seeds[0]]["policy"]
        doc["absolute"] = {p: absolute({s: ev[(p, s)] for s in seeds}, cfg.draws) for p in names}
        write_json(cfg.out / "comparison.json", doc)
        write_page(cfg, doc)
    except CompareInterrupted as e:
        run.finish("interrupted", signal=signal.Signals(e.signum).name)
        raise
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok", seeds=list(seeds), policies=names)
    return doc


# ---------------------------------------------------------------------------------------------- page

def pct(x) -> str:
    return "n/a" if x is None else f"{x:.1%}"


def change(red) -> str:
    """A reduction in failures as a reader says it: 'x % fewer' or 'x % more', never a negative reduction."""
    if red is None:
        return "n/a"
    return f"{red:.1%} fewer" if red >= 0 else f"{-red:.1%} more"


def change_with_interval(pf: dict) -> str:
    lo, hi = pf["ci95"]
    return f"{change(pf['reduction'])} (95 % interval: {change(lo)} to {change(hi)})"


def write_page(cfg: CompareConfig, doc: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softtrack.pages import Raw, image_tag, intro, page, table

    figs = cfg.out / "figures"
    seeds = doc["seeds"]
    pols = list(doc["policies"])
    fig, ax = plt.subplots(figsize=(max(5, 1 + 0.6 * len(seeds) * (1 + len(pols))), 3.2))
    w = 0.8 / (1 + len(pols))
    x = np.arange(len(seeds))
    first = doc["policies"][pols[0]]["pooled_soil_failures"]["baseline"]
    ax.bar(x, first, w, label=f"{doc['baseline']} (baseline)", color="0.6")
    for k, p in enumerate(pols):
        ax.bar(x + (k + 1) * w, doc["policies"][p]["pooled_soil_failures"]["candidate"], w, label=p)
    ax.set_xticks(x + w * len(pols) / 2, [str(s) for s in seeds])
    ax.set_xlabel("seed")
    ax.set_ylabel("pooled soil failures")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, figs / "paired_failures.png", dpi=110)
    plt.close(fig)
    fams = list(doc["policies"][pols[0]]["families"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for ax, key, label in zip(axes, ("root_rmse_m", "planar_velocity_rmse_mps"), ("root RMSE (m)",
                                                                                  "planar velocity RMSE (m/s)")):
        xs = np.arange(len(fams))
        for k, p in enumerate([doc["baseline"]] + pols):
            vals = [doc["policies"][pols[0] if k == 0 else p]["families"][f][key]["baseline" if k == 0 else "candidate"]
                    for f in fams]
            m = np.array([v["mean"] if v["mean"] is not None else np.nan for v in vals])
            lo = np.array([v["ci95"][0] if v["ci95"][0] is not None else np.nan for v in vals])
            hi = np.array([v["ci95"][1] if v["ci95"][1] is not None else np.nan for v in vals])
            ax.errorbar(xs + 0.12 * k, m, yerr=[m - lo, hi - m], fmt="o", capsize=3,
                        label=f"{p} (baseline)" if k == 0 else p, color="0.4" if k == 0 else None)
        ax.set_xticks(xs + 0.06 * len(pols), fams)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    fig.suptitle("mean over seeds, 95 % seed-bootstrap interval", fontsize=9)
    fig.tight_layout()
    save_figure(fig, figs / "rmse_intervals.png", dpi=110)
    plt.close(fig)
    rows = []
    for p in pols:
        c = doc["policies"][p]
        pf = c["pooled_soil_failures"]
        lo, hi = pf["ci95"]
        rows.append([p + (" (PRIVILEGED)" if doc["privileged"].get(p) else ""), pf["baseline_total"],
                     pf["candidate_total"], change(pf["reduction"]), f"{change(lo)} to {change(hi)}",
                     f"{len(c['seeds_passing_all_gates'])} of {len(seeds)}"])
    seed_rows = []
    for p in pols:
        for s in seeds:
            ps = doc["policies"][p]["per_seed"][s]
            seed_rows.append([p, s, ps["pooled_soil_failures"]["baseline"], ps["pooled_soil_failures"]["candidate"],
                              ps["gates_passed"], ", ".join(map(str, ps["failed_gates"])) or "none"])
    fam_rows = []
    for p in pols:
        for f, v in doc["policies"][p]["families"].items():
            d = v["root_rmse_m"]["difference"]
            t = v.get("time_to_first_failure_s", {})
            fam_rows.append([p, f, sum(v["failures"]["baseline"]), sum(v["failures"]["candidate"]),
                             d["mean"], f"[{d['ci95'][0] if d['ci95'][0] is None else round(d['ci95'][0], 3)}, "
                                        f"{d['ci95'][1] if d['ci95'][1] is None else round(d['ci95'][1], 3)}]",
                             (t.get("baseline") or {}).get("mean"), (t.get("candidate") or {}).get("mean")])
    best = max(pols, key=lambda p: doc["policies"][p]["pooled_soil_failures"]["reduction"] or -1e9)
    bp = doc["policies"][best]["pooled_soil_failures"]
    verdict = (f"{best}: {bp['baseline_total']} → {bp['candidate_total']} pooled soil failures over seeds "
               f"{cfg.seeds}, {change_with_interval(bp)}; all five gates at "
               f"{len(doc['policies'][best]['seeds_passing_all_gates'])} of {len(seeds)} seeds.")
    html = page("softtrack compare", [
        ("Pooled over seeds", table(["policy", "baseline failures", "policy failures", "change", "95 % interval",
                                     "seeds passing all 5 gates"], rows)),
        ("Paired failures per seed", image_tag(figs / "paired_failures.png", "pooled soil failures per seed")),
        ("RMSE per family", image_tag(figs / "rmse_intervals.png", "RMSE intervals per family")),
        ("Per seed: the five gates", table(["policy", "seed", "baseline", "policy", "gates passed", "failed gates"],
                                          seed_rows)),
        ("Per family", table(["policy", "family", "baseline failures", "policy failures",
                              "root RMSE difference (m)", "95 % interval", "baseline time to 1st failure (s)",
                              "policy time to 1st failure (s)"], fam_rows)),
    ], lead=intro(f"{', '.join(pols)} against {doc['baseline']} over seeds {cfg.seeds} ({len(cfg.families)} families, "
                  f"{cfg.duration:g} s per clip, soil {cfg.soil.backend}).",
                  "Gates are numbered as in the report's section 10.3: 1 at least 20 % fewer pooled soil failures, "
                  "2 no ground failure, 3 no soil family's root or planar-velocity RMSE worse, 4 material exposure, "
                  "5 a full reference with contact. Intervals resample the seeds, pairs kept together.",
                  Raw(verdict)))
    path = cfg.out / "comparison.html"
    from softtrack.provenance import atomic_write_text

    atomic_write_text(path, html)
    return path

