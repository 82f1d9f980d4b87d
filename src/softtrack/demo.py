"""`softtrack demo`: the main job on built-in defaults.

For now: the frozen teacher on rigid ground on the development clips; a table, a figure
and an HTML page in the run directory. Later issues add soil.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.table import Table

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.report.figures import pelvis_tracking_figure
from softtrack.report.html import image_tag, page, table

COLUMNS = ("task_failures", "full_references", "root_rmse_m", "planar_velocity_rmse_mps",
           "mean_local_body_error_m", "robot_seconds")
LABELS = ("failures", "full refs", "root RMSE m", "planar vel RMSE m/s", "local body err m", "robot-s")


@dataclass(frozen=True)
class DemoConfig:
    """The demo's built-in defaults."""
    out: Path = Path("runs/demo")
    """Run directory."""
    seed: int = 23
    """Evaluation seed."""
    duration: float = 10.0
    """Robot-seconds per development clip."""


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
    console = Console()
    ecfg = EvaluateConfig(policy="teacher", families=("ground",), clips=("dev",), seed=cfg.seed,
                          duration=cfg.duration, out=cfg.out)
    result = run_evaluation(ecfg)
    runner = result.pop("_runner")
    t = Table(title="Frozen teacher on rigid ground, development clips")
    for h in ("family", "clip") + LABELS:
        t.add_column(h, justify="right")
    for r in rows(result):
        t.add_row(*[str(x) for x in r])
    console.print(t)
    fig = pelvis_tracking_figure(runner.tasks, runner.traces, cfg.out / "pelvis_tracking.png")
    html = page("softtrack demo: frozen teacher on rigid ground", [
        ("Tracking metrics (report section 11)", table(["family", "clip", *LABELS], rows(result))),
        ("Pelvis path and height", image_tag(fig, "pelvis tracking")),
        ("Run", f"<p>Soil backend: <code>{result['soil_backend']}</code>; seed {result['seed']}; "
                f"{result['duration_per_clip_s']} robot-seconds per clip. Files: <code>evaluation.json</code>, "
                "<code>config.json</code>, <code>receipt.json</code>, <code>episodes.jsonl</code>.</p>"),
    ])
    (cfg.out / "report.html").write_text(html)
    console.print(f"run directory: {cfg.out}  (report: {cfg.out / 'report.html'})")
    return cfg.out
