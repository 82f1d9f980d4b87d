"""`softtrack demo`: the main job on built-in defaults.

The frozen teacher on rigid ground on the development clips, the same on surrogate sand, mud
and mixed + rocks beside the shipped residual, a short coarse-MPM sand segment, one video per
family and policy, and finally the `tiny` depth study (pre-registration, admission, matched arms,
gates, report) on the surrogate soil. OUT/report.html links every part.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.pages import Raw, definitions, fmt, image_tag, intro, page, table, video_grid
from softtrack.provenance import atomic_write_text
from softtrack.soil.config import SoilConfig
from softtrack.soil.mpm import MPMConfig
from softtrack.teacher import DEFAULT_TEACHER
from softtrack.terrain.families import Family
from softtrack.view.evaluation_page import (
    CLIPS_NOTE,
    METRICS,
    evaluation_figures,
    video_caption,
    videos_of,
    write_evaluation_page,
)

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
    """Run the main job on built-in defaults: the teacher on rigid ground and surrogate soil beside the
    shipped residual, a coarse-MPM sand segment, videos, and the `tiny` depth study; OUT/report.html."""
    out: Path = Path("runs/demo")
    """Run directory."""
    seed: int = 23
    """Evaluation seed."""
    duration: float = 10.0
    """Robot-seconds per development clip."""
    soil_families: tuple[Family, ...] = ("sand", "mud", "mixed_rocks")
    """Families evaluated on the fast surrogate soil (14 cm beds), the full duration per dev clip."""
    soil_segment_s: float = 0.5
    """Robot-seconds of the coarse-MPM sand segment (0 to skip)."""
    segment_soil: SoilConfig = field(default_factory=lambda: SoilConfig(backend="mpm", mpm=MPMConfig(voxel=0.08)))
    """The coarse-MPM sand segment's ground: --soil mpm, --depth 0.14, --voxel 0.08 (coarse: CPU)."""
    teacher: str = DEFAULT_TEACHER
    """The frozen tracking teacher of every run (a registered name or an ONNX export's path; policy/teachers.py).
    The shipped residual was trained over holosoma-ppo: with another teacher it is skipped."""
    policy: str = "soil-residual-v2"
    """A policy shipped in the package, evaluated beside the teacher on the surrogate soil families
    (the same clips, seed and duration); empty to skip."""
    study_plan: str = "tiny"
    """Depth-study plan run at the end on surrogate soil (`tiny`; empty to skip). A finished study in
    OUT/study is reused; delete that folder to run it again (--force replaces it when it was registered
    with another plan or soil preset)."""
    video: bool = True
    """Record and render one video per family and policy (the first episode of each family's first
    clip); needs OpenGL (EGL or OSMesa). --no-video skips them."""
    video_families: tuple[Family, ...] = ()
    """Only these families get videos (e.g. `--video-families mud`: the teacher's and the residual's mud
    videos); default: every family."""
    force: bool = False
    """Replace a finished demo in --out (`make demo` passes it); the study folder is still reused unless it
    was registered with another plan or soil preset."""


def _evaluate(cfg: DemoConfig, ecfg: EvaluateConfig, progress: bool = True) -> dict:
    """One of the demo's evaluations with its own page (and videos), as `softtrack evaluate` writes them."""
    res = run_evaluation(ecfg, progress=progress)
    runner = res.pop("_runner")
    res.pop("_coupling", None)
    evaluation_figures(ecfg.out, runner)
    fams = tuple(f for f in ecfg.families if not cfg.video_families or f in cfg.video_families)
    if cfg.video and fams:
        from softtrack.view.render import RenderConfig, render_run

        render_run(RenderConfig(run_dir=ecfg.out, first_clip_only=True, families=fams), progress=progress)
    write_evaluation_page(ecfg.out)
    return res


def family_table(results: dict[str, dict], families) -> str:
    """Families as columns, one block of rows per policy."""
    rows = []
    for name, res in results.items():
        for key, label, _ in METRICS[:5]:
            rows.append([name, label, *[fmt(res["families"][f][key]) for f in families]])
    return table(["policy", "metric (pooled over clips)", *families], rows)


def surrogate_soil(cfg: DemoConfig, console) -> tuple[str, dict]:
    """The teacher on every soil family, full dev clips, on the surrogate (seconds on a CPU)."""
    out = cfg.out / "surrogate"
    ecfg = EvaluateConfig(policy="teacher", teacher=cfg.teacher, families=cfg.soil_families, clips=("dev",),
                          seed=cfg.seed,
                          duration=cfg.duration, out=out, soil=SoilConfig(backend="surrogate", depth=0.14),
                          force=cfg.force, record=cfg.video)
    res = _evaluate(cfg, ecfg)
    t = Table(title=f"Frozen teacher on 14 cm soil (surrogate, preset {res['soil']['preset'].get('preset', '?')})")
    for h in ("family", "clip") + SHORT + ("soil s",):
        t.add_column(h, justify="right")
    for fam, r in res["families"].items():
        for clip, c in list(r["clips"].items()) + [("pooled", r)]:
            t.add_row(*[str(x) for x in [fam, clip] + [_fmt(c[k]) for k in COLUMNS] + [_fmt(c["soil_contact_s"])]])
    console.print(t)
    preset = res["soil"]["preset"]
    results = {"teacher": res}
    note = ""
    if cfg.policy:
        pol, note = shipped_policy(cfg, console, res)
        if pol is not None:
            results[cfg.policy] = pol
    fitted = preset.get("fitted_to", {}).get("voxel_m")
    label = (f"{preset.get('label', 'fitted')}, fitted to Newton MPM at a {fitted * 100:g} cm voxel" if fitted
             else "hand-set, not calibrated")
    html = (f"<p>Soil backend <code>surrogate</code>, preset <code>{preset.get('preset', preset)}</code> "
            f"({label}; see the soil-fidelity notes in the README), 14 cm beds. Pages: "
            "<a href='surrogate/report.html'>teacher</a>"
            + (f", <a href='surrogate_policy/report.html'>{cfg.policy}</a>" if len(results) > 1 else "") + ".</p>"
            + note + family_table(results, cfg.soil_families))
    return html, results


def shipped_policy(cfg: DemoConfig, console, teacher_res: dict) -> tuple[dict | None, str]:
    """The shipped residual on the same soil families, clips, seed and duration as the teacher,
    side by side per family, with the gate verdicts its provenance record holds."""
    from softtrack.policy.checkpoint import shipped_policies

    record = shipped_policies().get(cfg.policy)
    if record is None:
        console.print(f"no shipped policy {cfg.policy!r}; skipped")
        return None, f"<p>No shipped policy <code>{cfg.policy}</code> in this package.</p>"
    if record.get("teacher", DEFAULT_TEACHER) != cfg.teacher:
        console.print(f"{cfg.policy} was trained over {record.get('teacher', DEFAULT_TEACHER)}, not --teacher "
                      f"{cfg.teacher}; skipped")
        return None, (f"<p>The shipped <code>{cfg.policy}</code> was trained over another teacher than "
                      f"<code>{cfg.teacher}</code>: not shown.</p>")
    ecfg = EvaluateConfig(policy=cfg.policy, teacher=cfg.teacher, families=cfg.soil_families, clips=("dev",),
                          seed=cfg.seed,
                          duration=cfg.duration, out=cfg.out / "surrogate_policy",
                          soil=SoilConfig(backend="surrogate", depth=0.14), force=cfg.force, record=cfg.video)
    res = _evaluate(cfg, ecfg, progress=False)
    t = Table(title=f"Teacher vs shipped `{cfg.policy}` (surrogate, same clips and seed)")
    for h in ("family", "policy", "fail", "full", "root m", "vel m/s"):
        t.add_column(h, justify="right")
    for fam in cfg.soil_families:
        for name, r in (("teacher", teacher_res), (cfg.policy, res)):
            t.add_row(*[str(x) for x in [fam, name] + [_fmt(r["families"][fam][k]) for k in SIDE]])
    console.print(t)
    failed = record.get("gates_failed") or []
    judged_on = record["evaluation"].get("surrogate_preset", "handset")
    verdict = ("passes all five usefulness gates" if record.get("passes_all_gates") else
               f"fails the gates {', '.join(failed)} (seed {record['evaluation']['seed']}, against the teacher)")
    verdict += f" on the surrogate preset {judged_on}, as its record says"
    if judged_on != res["soil"]["preset"].get("preset"):
        verdict += f" (this demo's soil is the preset {res['soil']['preset'].get('preset')}: the numbers above are new)"
    console.print(f"{cfg.policy}: {verdict}; trained by: {record.get('command') or 'see its record'}")
    made = ("distilled from the privileged planner's labels" if record.get("distill") else
            f"rollout {record['rollout']}")
    return res, (f"<p>The residual shipped as <code>{cfg.policy}</code> ({record['checkpoint_sha256'][:12]}, "
                 f"{made}) ran on the same clips, seed and duration: it {verdict}. Its provenance is "
                 f"<code>src/softtrack/data/policies/{cfg.policy}.json</code>.</p>")


SIDE = ("task_failures", "full_references", "root_rmse_m", "planar_velocity_rmse_mps")


def shipped_journal(name: str) -> str:
    """The docs/ page a shipped policy's record names for how it was made (v1's record predates the field)."""
    from softtrack.policy.checkpoint import shipped_policies

    return (shipped_policies().get(name) or {}).get("journal") or "journal/2026-12-15-cpu-plan-and-shipped-residual.md"


def soil_segment(cfg: DemoConfig, console) -> str:
    """The teacher's first steps of a development clip on a 14 cm sand patch, Newton MPM at a coarse voxel."""
    from softtrack.report.figures import soil_segment_figure

    out = cfg.out / "sand_segment"
    console.print(f"coarse-MPM sand segment: {cfg.soil_segment_s} s at voxel {cfg.segment_soil.mpm.voxel} m "
                  "(the first run compiles Warp kernels, about a minute)")
    from softtrack.motion.library import resolve_clips

    first = resolve_clips(("dev",), cfg.teacher)[0]  # one clip only: MPM is slow on a CPU
    path = cfg.out / "clips" / f"{first.name}.npz"  # beside the runs, not inside one (--force clears a run's files)
    path.parent.mkdir(parents=True, exist_ok=True)
    first.save(path)
    ecfg = EvaluateConfig(policy="teacher", teacher=cfg.teacher, families=("sand",), clips=(str(path),),
                          seed=cfg.seed,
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
            f"failures {fam['task_failures']}. Run directory <code>sand_segment/</code>. The figure's sinkage is the "
            "sole's depth below the undisturbed surface (positive down), as everywhere in softtrack.</p>"
            + image_tag(fig, "sand segment"))


def rows(result: dict) -> list[list]:
    out = []
    for fam, r in result["families"].items():
        for clip, c in r["clips"].items():
            out.append([fam, clip] + [_fmt(c[k]) for k in COLUMNS])
        out.append([fam, "pooled"] + [_fmt(r[k]) for k in COLUMNS])
    return out


def _fmt(v):
    return f"{v:.3f}" if isinstance(v, float) else v


def demo_videos(cfg: DemoConfig) -> str:
    """Teacher and candidate side by side per family, from the evaluations' video indexes."""
    vids = videos_of(cfg.out) + videos_of(cfg.out / "surrogate", "surrogate/") + \
        videos_of(cfg.out / "surrogate_policy", "surrogate_policy/")
    if not vids:
        return "<p>No videos (--no-video, or this machine cannot render).</p>"
    out = []
    for fam in dict.fromkeys(v["family"] for v in vids):
        mine = [v for v in vids if v["family"] == fam]
        out.append(f"<h3>{fam}</h3>" + video_grid([(v["src"], video_caption(v)) for v in mine]))
    return ("<p>Rendered offscreen with MuJoCo from each run's recording (nothing simulated again): the robot "
            "solid, its reference as a blue ghost, the soil surface with its footprints, foot forces as arrows "
            "(orange on soil). On soil families the teacher is on the left, the shipped residual on the right.</p>"
            + "".join(out))


def demo_verdict(ground: dict, soil: dict, policy: str) -> str:
    g = sum(r["task_failures"] for r in ground["families"].values())
    parts = [f"On rigid ground the frozen teacher fails {g} time{'s' if g != 1 else ''} in "
             f"{sum(r['robot_seconds'] for r in ground['families'].values()):.0f} robot-seconds"]
    t = soil.get("teacher")
    if t:
        fails = {f: r["task_failures"] for f, r in t["families"].items()}
        parts.append(f"on surrogate soil {sum(fails.values())} times ({fmt(fails)})")
    p = soil.get(policy)
    if p:
        fails = {f: r["task_failures"] for f, r in p["families"].items()}
        parts.append(f"the shipped residual {policy} {sum(fails.values())} times on the same clips and seed "
                     "(it fails usefulness gates: see its row in the README)")
    return "; ".join(parts) + "."


DOCS = Path(__file__).resolve().parents[2] / "docs"  # the source tree's docs/ (absent from a wheel install)


def doc_link(rel: str, label: str) -> Raw | str:
    """A link to a page of the source tree's docs/ (README's links), or its name where docs/ is not here."""
    target = DOCS / rel
    if target.is_file():
        return Raw(f"<a href='{target.as_uri()}'>{label}</a>")
    return f"docs/{rel} (in the source repository)"


def status_section(cfg: DemoConfig, ground: dict, soil: dict, study_ran: bool) -> str:
    """The README's status rows that this demo measured: each with its number here, its page and the page
    that explains it (docs/ and the journal)."""
    g = ground["families"]
    rows = [["frozen teacher, rigid ground",
             f"{sum(r['task_failures'] for r in g.values())} failures; root RMSE "
             + ", ".join(f"{fmt(r['root_rmse_m'])} m" for r in g.values()),
             Raw("<a href='report_ground.html'>rigid-ground evaluation</a>"), doc_link("protocol.md", "protocol")]]
    t, p = soil.get("teacher"), soil.get(cfg.policy)
    if t:
        rows.append(["frozen teacher, surrogate soil",
                     " / ".join(f"{f} {r['task_failures']}" for f, r in t["families"].items()) + " failures",
                     Raw("<a href='surrogate/report.html'>surrogate evaluation</a>"),
                     doc_link("terrain-and-soil.md", "terrain and soil")])
    if p:
        pooled_t = sum(r["task_failures"] for r in t["families"].values())
        pooled_p = sum(r["task_failures"] for r in p["families"].values())
        rows.append([f"shipped residual {cfg.policy}",
                     f"{pooled_p} failures pooled over these families against the teacher's {pooled_t}; "
                     "not an improvement (it fails usefulness gates)",
                     Raw(f"<a href='surrogate_policy/report.html'>{cfg.policy} evaluation</a>"),
                     doc_link(shipped_journal(cfg.policy), "how it was trained")])
    if cfg.soil_segment_s > 0:
        rows.append(["Newton MPM soil (coarse)", f"{cfg.soil_segment_s:g} s of sand at "
                     f"{cfg.segment_soil.mpm.voxel * 100:g} cm voxels", "its section below",
                     doc_link("fidelity.md", "how true the soil is")])
    if study_ran:
        rows.append([f"depth study {cfg.study_plan}", "toy budgets: the pipeline works, not a result",
                     Raw("<a href='study/report.html'>study page</a>"), doc_link("study.md", "the study")])
    rows.append(["the research record", "every dated experiment, its question and answer", "",
                 doc_link("journal/README.md", "journal")])
    return ("<p>What this demo measured, each row with its own page and the page that explains it (the README's "
            "status table has the full list).</p>" + table(["capability", "measured here", "page", "explained in"],
                                                           rows))


def run_demo(cfg: DemoConfig) -> Path:
    console = make_console()
    if cfg.video:
        from softtrack.errors import InputError
        from softtrack.view.render import check_gl

        try:
            check_gl()
        except InputError as e:
            console.print(f"[yellow]no videos:[/yellow] {e}")
            from dataclasses import replace

            cfg = replace(cfg, video=False)
    ecfg = EvaluateConfig(policy="teacher", teacher=cfg.teacher, families=("ground",), clips=("dev",),
                          seed=cfg.seed,
                          duration=cfg.duration, out=cfg.out, force=cfg.force, record=cfg.video)
    result = _evaluate(cfg, ecfg)
    t = Table(title="Frozen teacher on rigid ground, development clips")
    for h in ("family", "clip") + SHORT:
        t.add_column(h, justify="right")
    for r in rows(result):
        t.add_row(*[str(x) for x in r])
    console.print(t)
    console.print(LEGEND)
    surrogate_section, soil_results = [], {}
    if cfg.soil_families:
        html, soil_results = surrogate_soil(cfg, console)
        surrogate_section = [("Sand, mud and mixed + rocks on the fast surrogate soil", html)]
    soil_section = []
    if cfg.soil_segment_s > 0:
        soil_section = [("Coarse-MPM sand segment", soil_segment(cfg, console))]
    study_link = ("<p>The <code>tiny</code> depth study's page: <a href='study/report.html'>study/report.html</a> "
                  "(toy budgets: it shows the pipeline works, not that a policy improved).</p>" if cfg.study_plan else "")
    figs = sorted((cfg.out / "figures").glob("pelvis_*.png"))
    what = ("The frozen holosoma teacher on rigid ground on the development clips; the same teacher and the shipped "
            f"residual <code>{cfg.policy or 'none'}</code> on surrogate sand, mud and mixed + rocks; "
            f"{cfg.soil_segment_s:g} s on coarse Newton MPM sand; "
            + (f"the <code>{cfg.study_plan}</code> depth study. " if cfg.study_plan else "no study. ")
            + f"Evaluation seed {cfg.seed}, {cfg.duration:g} robot-seconds per clip and family. {CLIPS_NOTE}")
    how = ("Tables put families in columns. Fewer failures and smaller errors are better (definitions below). "
           "Each evaluation has its own page with per-clip numbers and figures; the videos show what the numbers "
           "mean.")
    html = page("softtrack demo: the frozen teacher and the shipped residual on rigid ground, surrogate soil "
                "and coarse MPM", [
                    ("Status", status_section(cfg, result, soil_results, bool(cfg.study_plan))),
                    ("Rigid ground (report section 11)", family_table({"teacher": result}, list(result["families"]))
                     + "<p>Page: <a href='report_ground.html'>rigid-ground evaluation</a>.</p>"),
                    *surrogate_section,
                    ("What the columns mean", definitions({label: text for _, label, text in METRICS})),
                    ("Videos", demo_videos(cfg)),
                    ("Pelvis path and height on rigid ground", "".join(image_tag(p, p.stem) for p in figs)),
                    *soil_section,
                    ("Depth study", study_link or "<p>skipped (--study-plan '')</p>"),
                    ("Files", table(["file", "what"], [
                        [Raw("<a href='evaluation.json'>evaluation.json</a>"), "rigid-ground metrics"],
                        [Raw("<a href='config.json'>config.json</a>"), "every setting of that run"],
                        [Raw("<a href='receipt.json'>receipt.json</a>"), "code, data and asset hashes"],
                        [Raw("<a href='episodes.jsonl'>episodes.jsonl</a>"), "how each episode ended"]])),
                ], lead=intro(what, how, demo_verdict(result, soil_results, cfg.policy)))
    # the rigid-ground evaluation's own page keeps its numbers; the demo page takes report.html
    (cfg.out / "report.html").replace(cfg.out / "report_ground.html")
    atomic_write_text(cfg.out / "report.html", html)
    console.print(f"run directory: {cfg.out}  (report: {cfg.out / 'report.html'})")
    if cfg.study_plan:
        from softtrack.study.runner import StudyConfig, run_study

        console.print(f"[bold]depth study `{cfg.study_plan}` on surrogate soil[/bold] (pre-registration, admission, "
                      "matched arms, gates)")
        from softtrack.study.plan import registered_otherwise

        study_dir = cfg.out / "study"
        if cfg.force and registered_otherwise(study_dir, cfg.study_plan, "surrogate", cfg.teacher):
            # a demo study registered under another plan or default soil preset (e.g. before the default
            # changed) would be refused by its own pre-registration; --force replaces it, as it does the rest
            import shutil

            console.print(f"{study_dir} was registered with another plan or soil preset: --force replaces it")
            shutil.rmtree(study_dir)
        comp = run_study(StudyConfig(plan=cfg.study_plan, out=study_dir, soil="surrogate", teacher=cfg.teacher))
        t = Table(title=f"Study `{cfg.study_plan}`: pooled soil failures and gates")
        for h in ("policy", "pooled soil failures", "passes every gate"):
            t.add_column(h, justify="right")
        for name, pol in comp["policies"].items():
            arm = comp["arms"].get(name)
            t.add_row(name, str(pol["pooled_soil_failures"]), "–" if arm is None else str(arm["passes_all_gates"]))
        console.print(t)
        console.print(f"study report: {cfg.out / 'study' / 'report.html'}")
    return cfg.out
