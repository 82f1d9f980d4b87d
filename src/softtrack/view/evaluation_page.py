"""An evaluation's own page, RUN_DIR/report.html: what was run, how to read it, a verdict, the metrics
with families as columns, the pelvis figures per family and the videos (when rendered).

Written by `softtrack evaluate` after the run and again by `softtrack render` when videos are added;
everything comes from the run directory (evaluation.json, config.json, figures/, videos/videos.json),
so the page can always be rebuilt from what the run left on disk.
"""

from __future__ import annotations

import json
from pathlib import Path

from softtrack.pages import Raw, definitions, fmt, image_tag, intro, page, table, video_grid
from softtrack.view.render import VIDEOS_DIR, VIDEOS_INDEX

FIGURES_DIR = "figures"
METRICS = (("task_failures", "failures", "episodes that ended by a failure criterion (section 8)"),
           ("full_references", "full refs", "episodes that tracked their clip to its end without failing"),
           ("root_rmse_m", "root RMSE (m)", "pelvis position error, RMS over every control step (section 11)"),
           ("planar_velocity_rmse_mps", "planar velocity RMSE (m/s)", "pelvis horizontal velocity error, RMS"),
           ("mean_local_body_error_m", "local body error (m)", "mean error of the tracked bodies in the pelvis frame"),
           ("robot_seconds", "robot-s", "simulated robot time (clips x duration); a reset restarts the clip"),
           ("soil_contact_s", "soil contact (s)", "time with a foot pressing the material (> 5 N)"))
CLIPS_NOTE = ("The development clips (<code>dev</code>) are windows of one 131 s dance, the motion the shipped "
              "holosoma teacher was trained on; <code>softtrack clips</code> lists them.")


def evaluation_figures(run_dir: Path, runner) -> dict[str, Path]:
    """The per-family pelvis figures into RUN_DIR/figures (from the loop's traces and the placements)."""
    from softtrack.report.figures import pelvis_tracking_figures

    run_dir = Path(run_dir)
    episodes = [json.loads(x) for x in (run_dir / "episodes.jsonl").read_text().splitlines() if x.strip()] \
        if (run_dir / "episodes.jsonl").exists() else []
    receipts = runner.placer.receipts if runner.placer is not None else []
    return pelvis_tracking_figures(runner.tasks, runner.traces, receipts, runner.placer.terrain, episodes,
                                   run_dir / FIGURES_DIR, "pelvis")


def videos_of(run_dir: Path, prefix: str = "") -> list[dict]:
    p = Path(run_dir) / VIDEOS_DIR / VIDEOS_INDEX
    if not p.is_file():
        return []
    vids = json.loads(p.read_text())["videos"]
    return [dict(v, src=f"{prefix}{VIDEOS_DIR}/{v['file']}") for v in vids]


def video_caption(v: dict) -> str:
    end = f"failed ({', '.join(v['criteria'])}) at {v['age_s']:.2f} s" if v["end"] == "failure" else \
        f"{v['end'].replace('_', ' ')} after {v['age_s']:.2f} s"
    return f"{v.get('policy', '?')} on {v['family']}, clip {v['clip']}, episode {v['episode']}: {end}"


def metrics_table(result: dict) -> str:
    fams = list(result["families"])
    rows = [[label, *[fmt(result["families"][f][key], 1 if key.endswith("_s") or key == "robot_seconds" else 3)
                      for f in fams]] for key, label, _ in METRICS]
    rows.append(["failures by criterion",
                 *[fmt({k: v for k, v in result["families"][f]["failures_by_criterion"].items() if v}) for f in fams]])
    return table(["metric (pooled over clips)", *fams], rows)


def verdict(result: dict) -> str:
    fams = result["families"]
    total = sum(f["task_failures"] for f in fams.values())
    secs = sum(f["robot_seconds"] for f in fams.values())
    if total == 0:
        return f"No task failure in {secs:.0f} robot-seconds over {len(fams)} famil{'y' if len(fams) == 1 else 'ies'}."
    worst = max(fams, key=lambda f: fams[f]["task_failures"])
    return (f"{total} task failure{'s' if total != 1 else ''} in {secs:.0f} robot-seconds; most on {worst} "
            f"({fams[worst]['task_failures']}), where the root RMSE is {fams[worst]['root_rmse_m']:.3f} m.")


def write_evaluation_page(run_dir: Path) -> Path:
    from softtrack.provenance import atomic_write_text

    run_dir = Path(run_dir)
    result = json.loads((run_dir / "evaluation.json").read_text())
    cfg = json.loads((run_dir / "config.json").read_text())
    soil = cfg.get("soil", {})
    backend = result["soil_backend"]
    ground = {"rigid": "rigid ground", "surrogate": f"the surrogate soil (preset "
              f"{(result.get('soil') or {}).get('preset', {}).get('preset', 'default')})",
              "mpm": f"Newton implicit MPM at a {soil.get('mpm', {}).get('voxel', '?')} m voxel"}.get(backend, backend)
    what = (f"Policy <code>{result['policy'].get('policy', '?')}</code> on {', '.join(result['families'])}, "
            f"{ground}, {soil.get('depth', 0.14) * 100:.0f} cm beds, clips {', '.join(result['clips'])}, "
            f"{result['duration_per_clip_s']:g} robot-seconds per clip and family, evaluation seed {result['seed']}. "
            f"{CLIPS_NOTE}")
    how = ("Each column is one terrain family, its clips pooled through squared errors. Fewer failures and "
           "smaller errors are better; a reset restarts the clip at time zero on a free tile. The figures draw the "
           "pelvis path in the tile's own frame over the patch; the videos show the robot (solid) against its "
           "reference (blue ghost), with the soil surface and foot forces.")
    sections = [("Tracking metrics (report section 11)", metrics_table(result) + definitions(
        {label: text for _, label, text in METRICS}))]
    rows = []
    for f, r in result["families"].items():
        for clip, c in r["clips"].items():
            rows.append([f, clip, c["task_failures"], c["full_references"], fmt(c["root_rmse_m"]),
                         fmt(c["planar_velocity_rmse_mps"]), fmt(c["robot_seconds"], 1)])
    sections.append(("Per clip", table(["family", "clip", "failures", "full refs", "root RMSE (m)",
                                        "planar velocity RMSE (m/s)", "robot-s"], rows)))
    figs = sorted((run_dir / FIGURES_DIR).glob("pelvis_*.png"))
    if figs:
        sections.append(("Pelvis path and height", "".join(image_tag(p, p.stem) for p in figs)))
    vids = videos_of(run_dir)
    sections.append(("Videos", video_grid([(v["src"], video_caption(v)) for v in vids]) if vids else
                     "<p>No videos: add them with <code>softtrack render " + str(run_dir) +
                     "</code> (needs a recording: <code>softtrack evaluate --record</code> or <code>--video</code>)."
                     "</p>"))
    files = [Raw(f"<a href='{n}'>{n}</a>") for n in ("evaluation.json", "config.json", "receipt.json", "episodes.jsonl")
             if (run_dir / n).exists()]
    sections.append(("Files", table(["file"], [[f] for f in files])))
    doc = page(f"softtrack evaluate: {result['policy'].get('policy', '?')} on {backend}", sections,
               lead=intro(what, how, verdict(result)))
    target = run_dir / "report.html"
    atomic_write_text(target, doc)
    return target
