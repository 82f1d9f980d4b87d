"""`softtrack report DIR`: the study as one self-contained HTML page (figures embedded).

Sections: verification summary, headline (failures per family and policy, gate verdicts),
admission, training curves, RMSE and contact per family, failure diagnostics (criteria, tilt
histograms, ages), action accounting, contact and sinkage traces, reward-sign rates per phase,
computation (retained and physical), the plan and what changed since a previous study.
"""

from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtrack.pages import fmt, image_tag, intro, page, table, video_grid
from softtrack.provenance import atomic_write_text, save_figure

SECTIONS = ("Verification summary", "Headline", "Videos", "Practice admission", "Integration smoke test", "Training curves",
            "RMSE and contact per family",
            "Failure diagnostics", "Action accounting", "Contact and sinkage traces", "Reward-sign rates per phase",
            "Computation", "The plan", "What changed since the last study")


@dataclass(frozen=True)
class ReportConfig:
    """Write DIR/report.html for a study directory."""
    dir: Path
    """The study directory (with comparison.json)."""
    previous: Path | None = None
    """An earlier study directory: list what changed in the plan since then."""


def _fmt(v, nd=3):
    if isinstance(v, float):
        return "–" if v != v else f"{v:.{nd}f}"
    return "–" if v is None else v


def git_text(git) -> str:
    """The code revision as a sentence, not a Python repr."""
    if not isinstance(git, dict) or not git.get("revision"):
        return "revision not recorded (not a git checkout)"
    return f"revision {git['revision'][:12]}" + (" with uncommitted changes" if git.get("dirty") else " (clean)")


def tests_text(tests: dict) -> str:
    if not tests or tests.get("outcome") in (None, "not run"):
        return ("no test outcome was recorded for this study (give `--tests-result FILE`, e.g. "
                ".test-results/default.xml from `make test`, or `--run-tests`)")
    counts = ", ".join(f"{tests[k]} {k}" for k in ("passed", "failed", "errors", "skipped") if k in tests)
    return f"{tests['outcome']} ({counts})"


def admission_sentence(adm: dict) -> str:
    """The admission's outcome in words: which depth was admitted, or that none was and what the plan's
    rule then did."""
    rule = html.escape(str(adm["if_none_admitted"]))
    used = adm["practice_depth_m"]
    used_text = "no practice depth" if used is None else f"{used} m"
    if adm["admitted_depth_m"] is not None:
        return f"admitted depth: {adm['admitted_depth_m']} m; practice depth used: {used_text}."
    return (f"no candidate depth was admitted (every one was rejected: see <em>why</em> above); by the plan's rule "
            f"<code>{rule}</code> the practice depth used is {used_text}.")


def plan_section(prereg: dict) -> str:
    """The plan file as its authors wrote it (comments, order and warnings kept), else its settings."""
    text = prereg.get("plan_text")
    if text is None and prereg.get("plan_file") and Path(prereg["plan_file"]).is_file():
        from softtrack.hashing import sha256_file

        path = Path(prereg["plan_file"])
        if sha256_file(path) == prereg.get("plan_file_sha256"):
            text = path.read_text()
    if text is None:
        return ("<p>The plan file is not at hand; its settings as registered:</p>"
                f"<pre>{html.escape(json.dumps(prereg['plan'], indent=1))}</pre>")
    return f"<p>Plan file <code>{html.escape(Path(prereg.get('plan_file', '')).name)}</code>, as registered:</p>" \
           f"<pre>{html.escape(text)}</pre>"


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _subplots(*args, **kwargs):
    """`matplotlib.pyplot.subplots` (Agg), imported on first use: the command line imports this module
    for its options, and pyplot would cost every softtrack process about half a second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def _phases(out: Path, arm: str) -> list[Path]:
    """The retained phase directories of an arm, in order (discarded attempts are named phaseK.discardedN)."""
    dirs = [p for p in (out / "arms" / arm).iterdir() if re.fullmatch(r"phase\d+", p.name)]
    return sorted(dirs, key=lambda p: int(p.name[5:]))


def _curves(out: Path, comp: dict, fig_dir: Path) -> Path:
    fig, axes = _subplots(1, 4, figsize=(18, 3.8))
    for arm, a in comp["arms"].items():
        phases = _phases(out, arm)
        recs, bounds, k = [], [], 0
        for ph in phases:
            lines = [json.loads(x) for x in (ph / "train.jsonl").read_text().splitlines() if x.strip()]
            recs += lines
            k += len(lines)
            bounds.append(k)
        x = np.arange(1, len(recs) + 1)
        tracking = [sum(v for t, v in r["reward_terms_per_step"].items() if t.startswith("tracking")) for r in recs]
        for ax, ys, lab in zip(axes, ([r["mean_reward_per_step"] for r in recs], tracking,
                                      [r["max_kl"] for r in recs], [r["max_normalized_correction"] for r in recs]),
                               ("mean reward per step", "tracking reward per step", "largest KL of an update",
                                "largest normalised correction")):
            ax.plot(x, ys, label=f"{arm} arm")
            ax.set_title(lab, fontsize=10)
            ax.set_ylabel(lab, fontsize=9)
            ax.set_xlabel("rollout (phases concatenated)")
        for b in bounds[:-1]:
            for ax in axes:
                ax.axvline(b + 0.5, color="0.8", lw=0.8, ls=":")
    from softtrack.rl.config import PPOConfig

    kl = PPOConfig().max_kl
    axes[2].axhline(kl, color="r", ls="--", lw=0.8, label=f"KL guard {kl} (update rejected above)")
    axes[2].legend(fontsize=7)
    axes[3].axhline(1.0, color="k", ls=":", lw=0.8, label="tanh bound")
    axes[3].legend(fontsize=7)
    axes[0].legend(fontsize=8)
    return _save(fig, fig_dir / "training_curves.png")


def _tilts(comp: dict, fig_dir: Path) -> Path:
    pols = comp["policies"]
    fams = list(next(iter(pols.values()))["families"])
    fig, axes = _subplots(1, len(fams), figsize=(4.2 * len(fams), 3.4), squeeze=False)
    bins = np.linspace(0, np.pi / 2, 19)
    for ax, f in zip(axes[0], fams):
        for name, p in pols.items():
            t = [x for x in p["families"][f]["failure_tilts_rad"] if x == x]
            if t:
                ax.hist(np.degrees(t), bins=np.degrees(bins), alpha=0.5, label=f"{name} ({len(t)})")
        ax.set_title(f"{f}: pelvis tilt at failure", fontsize=10)
        ax.set_xlabel("tilt from vertical (deg)")
        ax.set_ylabel("failed episodes")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no failures", ha="center", va="center", transform=ax.transAxes, fontsize=12, color="0.4")
    return _save(fig, fig_dir / "failure_tilt.png")


def _rmse_bars(comp: dict, fig_dir: Path) -> Path:
    pols = comp["policies"]
    fams = list(next(iter(pols.values()))["families"])
    fig, axes = _subplots(1, 3, figsize=(15, 3.6))
    w = 0.8 / len(pols)
    for i, (name, p) in enumerate(pols.items()):
        xs = np.arange(len(fams)) + i * w
        fam = p["families"]
        axes[0].bar(xs, [fam[f]["root_rmse_m"] for f in fams], w, label=name)
        axes[1].bar(xs, [fam[f]["planar_velocity_rmse_mps"] for f in fams], w, label=name)
        axes[2].bar(xs, [fam[f]["soil_contact_s"] / fam[f]["robot_seconds"] for f in fams], w, label=name)
    for ax, t in zip(axes, ("root RMSE (m)", "planar velocity RMSE (m/s)", "material exposure (share of time)")):
        ax.set_xticks(np.arange(len(fams)) + 0.4 - w / 2, fams)
        ax.set_title(t, fontsize=10)
    axes[2].axhline(0.25, color="k", ls="--", lw=0.8)
    axes[0].legend(fontsize=8)
    return _save(fig, fig_dir / "rmse_contact.png")


def eval_labels(out: Path, comp: dict) -> list[tuple[str, str]]:
    """(evaluation folder, label) of the teacher's start evaluation and each arm's final one."""
    pairs = [("start_d14cm", "teacher (start)")] if (out / "eval" / "start_d14cm").exists() else []
    return pairs + [(f"{a}_final", f"{a} arm, final") for a in comp["arms"]]


def _traces(out: Path, comp: dict, fig_dir: Path) -> Path | None:
    files = [(label, out / "eval" / n / "soil_trace.npz") for n, label in eval_labels(out, comp)
             if (out / "eval" / n / "soil_trace.npz").exists()]
    if not files:
        return None
    fams = sorted({str(f) for _, p in files for f in np.load(p)["family"]})
    fig, axes = _subplots(2, len(fams), figsize=(4.5 * len(fams), 6), squeeze=False)
    for name, p in files:
        z = np.load(p)
        t = z["t"]
        for j, f in enumerate(fams):
            cols = np.flatnonzero(z["family"] == f)
            if not len(cols) or not len(t):
                continue
            force = z["foot_force_n"][:, cols].max(axis=-1).mean(axis=1)  # the harder-pressed foot, mean over clips
            sink = np.maximum(-z["sole_z_m"][:, cols].min(axis=-1), 0.0).mean(axis=1)  # positive below the surface
            axes[0, j].plot(t, force, lw=0.8, label=name)
            axes[1, j].plot(t, sink * 100, lw=0.8, label=name)
            axes[0, j].set_title(f"{f}: material force on the harder-pressed foot", fontsize=10)
            axes[0, j].set_ylabel("force (N)")
            axes[1, j].set_title(f"{f}: sinkage of the deeper sole", fontsize=10)
            axes[1, j].set_ylabel("sinkage (cm below the surface)")
            axes[1, j].set_xlabel("time (s, all clips' environments run together)")
    axes[0, 0].legend(fontsize=7)
    return _save(fig, fig_dir / "contact_sinkage.png")


def plan_note(prereg: dict) -> str:
    """The plan file's opening comment (e.g. the tiny plan's toy-budget warning)."""
    text = prereg.get("plan_text") or ""
    lines = []
    for ln in text.splitlines():
        if not ln.startswith("#"):
            break
        lines.append(ln.lstrip("# ").strip())
    return " ".join(x for x in lines if x)


def _intro(comp: dict, prereg: dict, fams: list[str]) -> str:
    arms = list(comp["arms"])
    ev = prereg["plan"].get("evaluation", {})
    what = (f"The pre-registered plan <code>{html.escape(comp['plan'])}</code> on the {html.escape(comp['soil'])} "
            f"soil: the teacher's admission at the original and practice depths, then the matched arms "
            f"{', '.join(arms) or '(none ran)'} trained with PPO, each evaluated beside the frozen teacher on "
            f"{', '.join(fams)} (clips {', '.join(ev.get('clips', ['dev']))}, seed {ev.get('seed', '?')}). "
            + (f"Plan note: <i>{html.escape(plan_note(prereg))}</i>" if plan_note(prereg) else ""))
    how = ("Pooled soil failures add the failures on every soil family; a candidate is useful only if it passes "
           "all five gates of the Headline table (fewer pooled soil failures by at least 20 %, no family worse, "
           "root RMSE not worse, no new failure mode, enough material exposure). Verification says whether the run "
           "itself can be trusted.")
    passing = [a for a, x in comp["arms"].items() if x["passes_all_gates"]]
    if passing:
        verdict = f"{', '.join(passing)} pass{'es' if len(passing) == 1 else ''} every gate."
    elif comp["arms"]:
        fails = "; ".join(f"{a} fails {', '.join(g['gate'] for g in x['gates'] if not g['pass'])}"
                          for a, x in comp["arms"].items())
        verdict = f"No arm passes every gate ({fails}): no candidate is better than the teacher by this protocol."
    else:
        verdict = "No arm ran."
    return intro(what, how, html.escape(verdict))


def _videos(out: Path, comp: dict) -> str:
    from softtrack.view.evaluation_page import video_caption, videos_of

    vids = [v for n, _ in eval_labels(out, comp) for v in videos_of(out / "eval" / n, f"eval/{n}/")]
    if not vids:
        return ("<p>No videos in this study (run it with <code>--video</code>, or "
                "<code>softtrack render DIR/eval/NAME</code> on an evaluation recorded with --record).</p>")
    parts = []
    for fam in dict.fromkeys(v["family"] for v in vids):
        parts.append(f"<h3>{html.escape(fam)}</h3>" + video_grid([(v["src"], video_caption(v)) for v in vids
                                                                   if v["family"] == fam]))
    return "<p>Teacher at the start and each arm's final policy, side by side per family.</p>" + "".join(parts)


def write_report(out: Path, previous: Path | None = None) -> Path:
    out = Path(out)
    comp = json.loads((out / "comparison.json").read_text())
    prov = json.loads((out / "provenance.json").read_text()) if (out / "provenance.json").exists() else {}
    prereg = json.loads((out / "preregistration.json").read_text())
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    pols = comp["policies"]
    fams = list(next(iter(pols.values()))["families"])
    sec = {}
    ver = prov.get("verification", [])
    tests = prov.get("tests", {})
    verdict_of = {True: "PASS", False: "FAIL", None: "NOT CHECKED"}
    sec["Verification summary"] = table(["check", "verdict"], [[v["check"], verdict_of[v["pass"]]] for v in ver]) + \
        f"<p>plan SHA256 <code>{prereg['plan_sha256'][:16]}</code>; code: {html.escape(git_text(prov.get('git')))}; " \
        f"test suite: {html.escape(tests_text(tests))}</p>"
    sm = comp.get("smoke_test")
    sec["Integration smoke test"] = "<p>not run</p>" if sm is None else (
        f"<p>{'PASSED' if sm['passed'] else 'FAILED'}: completed {html.escape(json.dumps(sm['completed']))}, planned "
        f"{html.escape(json.dumps(sm['planned']))}; {html.escape(sm['note'])}.</p>" +
        table(["phase", "depth (m)", "seed", "rollouts", "transitions", "final SHA256"],
              [[ph["phase"], ph["depth_m"], ph["seed"], ph["rollouts"], ph["transitions"], ph["final_sha256"][:16]]
               for ph in sm["phases"]]))
    rows = [[name, p["pooled_soil_failures"], *[p["families"][f]["task_failures"] for f in fams]] for name, p in pols.items()]
    head = table(["policy", "pooled soil failures", *[f"{f} failures" for f in fams]], rows)
    grows = []
    for arm, a in comp["arms"].items():
        for g in a["gates"]:
            grows.append([arm, g["gate"], fmt(g["value"]), fmt(g["threshold"]), "PASS" if g["pass"] else "FAIL", g["note"]])
    if "curriculum_benefit" in comp:
        g = comp["curriculum_benefit"]
        grows.append(["scheduled vs direct", g["gate"], fmt(g["value"]), fmt(g["threshold"]),
                      "PASS" if g["pass"] else "FAIL", g["note"]])
    paired = comp["paired_evaluation"]
    sec["Headline"] = head + table(["arm", "gate", "value", "threshold", "verdict", "note"], grows) + (
        f"<p>Paired seed-{paired['seed']} evaluation: "
        f"{'run for ' + ', '.join(paired['candidates']) if paired['run'] else html.escape(paired.get('note', ''))}</p>")
    adm = comp["admission"]
    afams = sorted({f for r in adm["rows"] for f in r["root_rmse_m"]})
    arows = [[r["depth_m"], r["role"], r["soil_failures"], r["ground_failures"], fmt(r["full_references_with_contact"]),
              *[fmt(r["root_rmse_m"].get(f)) for f in afams],
              "baseline" if r["role"] == "original" else ("admitted" if r.get("admitted") else "rejected"), r.get("why", "")]
             for r in adm["rows"]]
    sec["Practice admission"] = table(["depth (m)", "role", "soil failures", "ground failures",
                                       "full refs with ≥ 1 s contact", *[f"{f} root RMSE (m)" for f in afams],
                                       "result", "why"], arows) + \
        f"<p>{admission_sentence(adm)}</p>"
    sec["Training curves"] = image_tag(_curves(out, comp, fig_dir), "training curves") if comp["arms"] else "<p>no arms ran</p>"
    metrics = (("root_rmse_m", "root RMSE (m)", 3), ("planar_velocity_rmse_mps", "planar velocity RMSE (m/s)", 3),
               ("soil_contact_s", "material contact (s)", 2), ("robot_seconds", "robot-s", 1))
    rrows = [[name, label, *[_fmt(p["families"][f][key], nd) for f in fams]]
             for name, p in pols.items() for key, label, nd in metrics]
    sec["RMSE and contact per family"] = image_tag(_rmse_bars(comp, fig_dir), "rmse") + \
        table(["policy", "metric", *fams], rrows)
    frows = [[name, f, fmt({k: v for k, v in p["families"][f]["failures_by_criterion"].items() if v}),
              ", ".join(f"{a:.2f}" for a in p["families"][f]["failure_ages_s"][:12])]
             for name, p in pols.items() for f in fams]
    sec["Failure diagnostics"] = table(["policy", "family", "criteria", "failing episode ages (s)"], frows) + \
        image_tag(_tilts(comp, fig_dir), "tilt")
    acc_rows = []
    for name, p in pols.items():
        for f in fams:
            a = p["families"][f].get("action_accounting")
            if a:
                acc_rows.append([name, f, a["pairs"], _fmt(a["total"], 1), _fmt(a["teacher_part"], 1),
                                 _fmt(a["residual_part"], 1), _fmt(a["cross_term"], 1), _fmt(a["clip_remainder"], 3)])
    sec["Action accounting"] = ("<p>Σ|Δclip(T+R)|² = Σ|ΔT|² + Σ|ΔR|² + 2ΣΔT·ΔR + clip remainder, "
                                "reset boundaries excluded.</p>") + \
        table(["policy", "family", "pairs", "total", "teacher", "residual", "cross", "clip remainder"], acc_rows)
    tr = _traces(out, comp, fig_dir)
    sec["Contact and sinkage traces"] = image_tag(tr, "traces") if tr else "<p>no soil traces (rigid backend)</p>"
    srows = []
    for arm in comp["arms"]:
        for ph in _phases(out, arm):
            lines = [json.loads(x) for x in (ph / "train.jsonl").read_text().splitlines() if x.strip()]
            neg = np.mean([x["negative_reward_fraction"] for x in lines]) if lines else float("nan")
            srows.append([arm, ph.name, len(lines), _fmt(float(neg)), _fmt(float(1 - neg))])
    sec["Reward-sign rates per phase"] = table(["arm", "phase", "rollouts", "negative-reward steps", "positive"], srows)
    crows = [[arm, *[a["computation"][k] for k in ("retained_transitions", "discarded_transitions",
                                                   "physical_transitions", "processes", "discarded_attempts")]]
             for arm, a in comp["arms"].items()]
    sec["Computation"] = table(["arm", "retained transitions", "discarded transitions", "physical transitions",
                                "processes", "discarded attempts"], crows)
    sec["The plan"] = plan_section(prereg)
    if previous is not None and (Path(previous) / "preregistration.json").exists():
        old = _flatten(json.loads((Path(previous) / "preregistration.json").read_text())["plan"])
        new = _flatten(prereg["plan"])
        diff = [[k, json.dumps(old.get(k)), json.dumps(new.get(k))] for k in sorted(set(old) | set(new))
                if old.get(k) != new.get(k)]
        sec["What changed since the last study"] = table(["setting", "before", "now"], diff) if diff else "<p>nothing</p>"
    else:
        sec["What changed since the last study"] = ("<p>no previous study given "
                                                    "(<code>softtrack report --dir DIR --previous OLD</code>)</p>")
    sec["Videos"] = _videos(out, comp)
    doc = page(f"softtrack study: {comp['plan']} ({comp['soil']})", [(s, sec[s]) for s in SECTIONS],
               lead=_intro(comp, prereg, fams))
    target = out / "report.html"
    atomic_write_text(target, doc)
    return target
