"""`softtrack demo`: the main job on built-in defaults.

The frozen teacher on rigid ground on the development clips, the same on surrogate sand, mud
and mixed + rocks, a short coarse-MPM sand segment, and finally the `tiny` depth study
(pre-registration, admission, matched arms, gates, report) on the surrogate soil.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.pages import image_tag, page, table
from softtrack.provenance import atomic_write_text
from softtrack.report.figures import pelvis_tracking_figure
from softtrack.soil.config import SoilConfig
from softtrack.soil.mpm import MPMConfig

COLUMNS = ("task_failures", "full_references", "root_rmse_m", "planar_velocity_rmse_mps",
           "mean_local_body_error_m", "robot_seconds")
LABELS = ("failures", "full refs", "root RMSE m", "planar vel RMSE m/s", "local body err m", "robot-s")
SHORT = ("fail", "full", "root m", "vel m/s", "body m", "robot s")  # terminal and log tables
LEGEND = ("fail: task failures; full: full references; root m: root RMSE; vel m/s: planar velocity RMSE; "
          "body m: mean local body error; robot s: robot-seconds; soil s: soil contact time")


def make_console() -> Console:
    """A terminal's own width; a fixed 120 columns in a log or CI, so no table is cut at 80."""
    c = Console()
    return c if c.is_terminal else Console(width=120)


@dataclass(frozen=True)
class DemoConfig:
    """The demo's built-in defaults."""
    out: Path = Path("runs/demo")
    """Run directory."""
    seed: int = 23
    """Evaluation seed."""
    duration: float = 10.0
    """Robot-seconds per development clip."""
    soil_families: tuple[str, ...] = ("sand", "mud", "mixed_rocks")
    """Families evaluated on the fast surrogate soil (14 cm beds), the full duration per dev clip."""
    soil_segment_s: float = 0.5
    """Robot-seconds of the coarse-MPM sand segment (0 to skip)."""
    segment_soil: SoilConfig = field(default_factory=lambda: SoilConfig(backend="mpm", mpm=MPMConfig(voxel=0.08)))
    """The coarse-MPM sand segment's ground: --soil mpm, --depth 0.14, --voxel 0.08 (coarse: CPU)."""
    policy: str = "soil-residual-v1"
    """A policy shipped in the package, evaluated beside the teacher on the surrogate soil families
    (the same clips, seed and duration); empty to skip."""
    study_plan: str = "tiny"
    """Depth-study plan run at the end on surrogate soil (`tiny`; empty to skip). A finished study in
    OUT/study is reused; delete that folder to run it again."""
    force: bool = False
    """Replace a finished demo in --out (`make demo` passes it); the study folder is still reused."""


def surrogate_soil(cfg: DemoConfig, console) -> str:
    """The teacher on every soil family, full dev clips, on the surrogate (seconds on a CPU)."""
    out = cfg.out / "surrogate"
    ecfg = EvaluateConfig(policy="teacher", families=cfg.soil_families, clips=("dev",), seed=cfg.seed,
                          duration=cfg.duration, out=out, soil=SoilConfig(backend="surrogate", depth=0.14),
                          force=cfg.force)
    res = run_evaluation(ecfg)
    runner = res.pop("_runner")
    res.pop("_coupling", None)
    t = Table(title="Frozen teacher on 14 cm soil (surrogate, uncalibrated default preset unless stated)")
    for h in ("family", "clip") + SHORT + ("soil s",):
        t.add_column(h, justify="right")
    body = []
    for fam, r in res["families"].items():
        for clip, c in list(r["clips"].items()) + [("pooled", r)]:
            row = [fam, clip] + [_fmt(c[k]) for k in COLUMNS] + [_fmt(c["soil_contact_s"])]
            t.add_row(*[str(x) for x in row])
            body.append(row)
    console.print(t)
    fig = pelvis_tracking_figure(runner.tasks, runner.traces, cfg.out / "surrogate_tracking.png")
    preset = res["soil"]["preset"]
    html = (f"<p>Soil backend <code>surrogate</code>, preset <code>{preset.get('preset', preset)}</code>; "
            "run directory <code>surrogate/</code>.</p>"
            + table(["family", "clip", *LABELS, "soil contact s"], body) + image_tag(fig, "surrogate tracking"))
    if cfg.policy:
        html += shipped_policy(cfg, console, res)
    return html


SIDE = ("task_failures", "full_references", "root_rmse_m", "planar_velocity_rmse_mps")


def shipped_policy(cfg: DemoConfig, console, teacher_res: dict) -> str:
    """The shipped residual on the same soil families, clips, seed and duration as the teacher,
    side by side per family, with the gate verdicts its provenance record holds."""
    from softtrack.policy.checkpoint import shipped_policies

    record = shipped_policies().get(cfg.policy)
    if record is None:
        console.print(f"no shipped policy {cfg.policy!r}; skipped")
        return f"<p>No shipped policy <code>{cfg.policy}</code> in this package.</p>"
    ecfg = EvaluateConfig(policy=cfg.policy, families=cfg.soil_families, clips=("dev",), seed=cfg.seed,
                          duration=cfg.duration, out=cfg.out / "surrogate_policy",
                          soil=SoilConfig(backend="surrogate", depth=0.14), force=cfg.force)
    res = run_evaluation(ecfg, progress=False)
    res.pop("_runner")
    res.pop("_coupling", None)
    t = Table(title=f"Teacher vs shipped `{cfg.policy}` (surrogate, same clips and seed)")
    for h in ("family", "policy", "fail", "full", "root m", "vel m/s"):
        t.add_column(h, justify="right")
    body = []
    for fam in cfg.soil_families:
        for name, r in (("teacher", teacher_res), (cfg.policy, res)):
            row = [fam, name] + [_fmt(r["families"][fam][k]) for k in SIDE]
            t.add_row(*[str(x) for x in row])
            body.append(row)
    console.print(t)
    failed = record.get("gates_failed") or []
    verdict = ("passes all five usefulness gates" if record.get("passes_all_gates") else
               f"fails the gates {', '.join(failed)} (seed {record['evaluation']['seed']}, against the teacher)")
    console.print(f"{cfg.policy}: {verdict}; trained by: {record.get('command') or 'see its record'}")
    return (f"<p>The residual shipped as <code>{cfg.policy}</code> ({record['checkpoint_sha256'][:12]}, rollout "
            f"{record['rollout']}) on the same clips, seed and duration: it {verdict}. Run directory "
            "<code>surrogate_policy/</code>; its provenance is <code>src/softtrack/data/policies/"
            f"{cfg.policy}.json</code>.</p>"
            + table(["family", "policy", "failures", "full refs", "root RMSE m", "planar vel RMSE m/s"], body))


def soil_segment(cfg: DemoConfig, console) -> str:
    """The teacher's first steps of a development clip on a 14 cm sand patch, Newton MPM at a coarse voxel."""
    from softtrack.report.figures import soil_segment_figure

    out = cfg.out / "sand_segment"
    console.print(f"coarse-MPM sand segment: {cfg.soil_segment_s} s at voxel {cfg.segment_soil.mpm.voxel} m "
                  "(the first run compiles Warp kernels, about a minute)")
    from softtrack.motion.library import resolve_clips

    first = resolve_clips(("dev",))[0]  # one clip only: MPM is slow on a CPU
    path = cfg.out / "clips" / f"{first.name}.npz"  # beside the runs, not inside one (--force clears a run's files)
    path.parent.mkdir(parents=True, exist_ok=True)
    first.save(path)
    ecfg = EvaluateConfig(policy="teacher", families=("sand",), clips=(str(path),), seed=cfg.seed,
                          duration=cfg.soil_segment_s, out=out, soil=cfg.segment_soil,
                          force=cfg.force)
    res = run_evaluation(ecfg, record_soil=True)
    coupling = res.pop("_coupling")
    res.pop("_runner")
    fam = res["families"]["sand"]
    fig = soil_segment_figure(coupling.trace, cfg.out / "sand_segment.png",
                              f"teacher on 14 cm sand, {first.name}, MPM voxel {cfg.segment_soil.mpm.voxel} m")
    console.print(f"sand segment: soil contact {fam['soil_contact_s']:.2f} s of {fam['robot_seconds']:.2f} s, "
                  f"failures {fam['task_failures']}")
    return (f"<p>{cfg.soil_segment_s} s of <code>{first.name}</code> on a 14 cm sand patch, Newton implicit MPM at "
            f"{cfg.segment_soil.mpm.voxel} m voxels (coarse, for a CPU), two-way coupled: "
            f"soil contact {fam['soil_contact_s']:.2f} s, "
            f"failures {fam['task_failures']}. Run directory <code>sand_segment/</code>.</p>" + image_tag(fig, "sand segment"))


def rows(result: dict) -> list[list]:
    out = []
    for fam, r in result["families"].items():
        for clip, c in r["clips"].items():
            out.append([fam, clip] + [_fmt(c[k]) for k in COLUMNS])
        out.append([fam, "pooled"] + [_fmt(r[k]) for k in COLUMNS])
    return out


def _fmt(v):
    return f"{v:.3f}" if isinstance(v, float) else v


def run_demo(cfg: DemoConfig) -> Path:
    console = make_console()
    ecfg = EvaluateConfig(policy="teacher", families=("ground",), clips=("dev",), seed=cfg.seed,
                          duration=cfg.duration, out=cfg.out, force=cfg.force)
    result = run_evaluation(ecfg)
    runner = result.pop("_runner")
    t = Table(title="Frozen teacher on rigid ground, development clips")
    for h in ("family", "clip") + SHORT:
        t.add_column(h, justify="right")
    for r in rows(result):
        t.add_row(*[str(x) for x in r])
    console.print(t)
    console.print(LEGEND)
    result.pop("_coupling", None)
    fig = pelvis_tracking_figure(runner.tasks, runner.traces, cfg.out / "pelvis_tracking.png")
    surrogate_section = []
    if cfg.soil_families:
        surrogate_section = [("Sand, mud and mixed + rocks on the fast surrogate soil", surrogate_soil(cfg, console))]
    soil_section = []
    if cfg.soil_segment_s > 0:
        soil_section = [("Coarse-MPM sand segment", soil_segment(cfg, console))]
    html = page("softtrack demo: frozen teacher on rigid ground", [
        ("Tracking metrics (report section 11)", table(["family", "clip", *LABELS], rows(result))),
        ("Pelvis path and height", image_tag(fig, "pelvis tracking")),
        *surrogate_section,
        *soil_section,
        ("Run", f"<p>Soil backend: <code>{result['soil_backend']}</code>; seed {result['seed']}; "
                f"{result['duration_per_clip_s']} robot-seconds per clip. Files: <code>evaluation.json</code>, "
                "<code>config.json</code>, <code>receipt.json</code>, <code>episodes.jsonl</code>.</p>"),
    ])
    atomic_write_text(cfg.out / "report.html", html)
    console.print(f"run directory: {cfg.out}  (report: {cfg.out / 'report.html'})")
    if cfg.study_plan:
        from softtrack.study.runner import StudyConfig, run_study

        console.print(f"[bold]depth study `{cfg.study_plan}` on surrogate soil[/bold] (pre-registration, admission, "
                      "matched arms, gates)")
        comp = run_study(StudyConfig(plan=cfg.study_plan, out=cfg.out / "study", soil="surrogate"))
        t = Table(title=f"Study `{cfg.study_plan}`: pooled soil failures and gates")
        for h in ("policy", "pooled soil failures", "passes every gate"):
            t.add_column(h, justify="right")
        for name, pol in comp["policies"].items():
            arm = comp["arms"].get(name)
            t.add_row(name, str(pol["pooled_soil_failures"]), "–" if arm is None else str(arm["passes_all_gates"]))
        console.print(t)
        console.print(f"study report: {cfg.out / 'study' / 'report.html'}")
    return cfg.out
