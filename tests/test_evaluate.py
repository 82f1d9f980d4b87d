"""`softtrack evaluate` and `softtrack demo` end to end with the real teacher, MuJoCo and assets."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softtrack.cli import main


def _run(args):
    return subprocess.run([sys.executable, "-m", "softtrack.cli", *args], capture_output=True, text=True)


def test_teacher_on_rigid_ground_dev_clips(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["evaluate", "--policy", "teacher", "--families", "ground", "--clips", "dev", "--seed", "23",
                 "--duration", "10", "--out", str(out)]) == 0
    # not on a terminal (a log): progress as lines, the last one at the end
    assert "evaluate: 30.0/30.0 robot-s (100 %)" in capsys.readouterr().out
    res = json.loads((out / "evaluation.json").read_text())
    fam = res["families"]["ground"]
    assert res["soil_backend"] == "rigid"
    for key in ("task_failures", "failures_by_criterion", "root_rmse_m", "planar_velocity_rmse_mps",
                "full_references", "robot_seconds"):
        assert key in fam
    assert fam["task_failures"] == 0 and fam["robot_seconds"] == pytest.approx(30.0)
    assert set(fam["clips"]) == {"dev0_5s", "dev1_8s", "dev2_6s"}
    for name, c in fam["clips"].items():
        assert c["task_failures"] == 0 and c["robot_seconds"] == pytest.approx(10.0)
        assert c["full_references"] >= 1, name  # every dev clip completed in full from time zero
    # pooled RMSE is the squared-error pool of the clips (equal durations: mean of squares)
    sq = [c["root_rmse_m"] ** 2 for c in fam["clips"].values()]
    assert fam["root_rmse_m"] == pytest.approx(np.sqrt(np.mean(sq)))
    receipt = json.loads((out / "receipt.json").read_text())
    assert receipt["exit_status"] == "ok" and receipt["seed"] == 23
    assert receipt["policy"]["teacher_sha256"] and receipt["source_sha256"]
    assert "holosoma==0.0.3" in receipt["assets"] and receipt["versions"]["mujoco"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["terminations"]["anchor_ori_threshold_rad"] == 0.8 and cfg["clips"] == ["dev"]
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == sum(c["episodes_ended"] for c in fam["clips"].values())


def test_same_seed_same_numbers(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        assert main(["evaluate", "--clips", "dev", "--duration", "2", "--reset-noise", "--out", str(out)]) == 0
        outs.append(json.loads((out / "evaluation.json").read_text())["families"])
    assert outs[0] == outs[1]


def test_observation_corruption_is_on_by_default_seeded_and_recorded(tmp_path):
    """Section 6: evaluation keeps the training corruption; the same seed gives the same bytes, another
    seed or --no-obs-noise other numbers; config.json and evaluation.json say which."""
    def run(name, *extra):
        out = tmp_path / name
        assert main(["evaluate", "--clips", "dev", "--duration", "2", "--out", str(out), *extra]) == 0
        ev = json.loads((out / "evaluation.json").read_text())
        return ev, json.loads((out / "config.json").read_text())

    a, cfg_a = run("a")
    b, _ = run("b")
    c, _ = run("c", "--seed", "24")
    off, cfg_off = run("off", "--no-obs-noise")
    assert a["observation_noise"] is True and cfg_a["obs_noise"] is True
    assert off["observation_noise"] is False and cfg_off["obs_noise"] is False
    assert a["families"] == b["families"]
    key = lambda e: e["families"]["ground"]["root_rmse_m"]  # noqa: E731
    assert key(a) != key(off) and key(a) != key(c)


def test_soil_families_run_on_rigid_and_say_so(tmp_path, capsys):
    out = tmp_path / "fam"
    assert main(["evaluate", "--families", "ground", "sand", "mud", "mixed_rocks", "--clips", "dev",
                 "--duration", "1", "--out", str(out)]) == 0
    res = json.loads((out / "evaluation.json").read_text())
    assert res["soil_backend"] == "rigid" and list(res["families"]) == ["ground", "sand", "mud", "mixed_rocks"]
    assert "sand, mud, mixed_rocks run on flat rigid ground" in capsys.readouterr().err


@pytest.fixture()
def bad_clips(tmp_path, holosoma_clip_path):
    d = np.load(holosoma_clip_path)
    raw = {k: d[k] for k in d.files}
    j28 = dict(raw, joint_pos=raw["joint_pos"][:, :-1], joint_vel=raw["joint_vel"][:, :-1],
               joint_names=raw["joint_names"][:-1])
    np.savez(tmp_path / "j28.npz", **j28)
    jp = raw["joint_pos"].copy()
    jp[5, 10] = np.nan
    np.savez(tmp_path / "nan.npz", **dict(raw, joint_pos=jp))
    return tmp_path


@pytest.mark.parametrize("args,needle", [
    (["--clips", "{d}/j28.npz"], "28 joints"),
    (["--clips", "{d}/nan.npz"], "NaN"),
    (["--families", "lava"], "invalid choice 'lava'"),
    (["--clips", "nothing"], "neither a window set"),
    (["--policy", "ckpt.pt"], "unknown policy"),
])
def test_bad_input_one_line_error_no_result(bad_clips, args, needle, capsys):
    """In this process (the CLI's own main): the one line on stderr and the exit status 2."""
    out = bad_clips / "out"
    args = [a.format(d=bad_clips) for a in args]
    try:
        code = main(["evaluate", *args, "--duration", "1", "--out", str(out)])
    except SystemExit as e:  # tyro's parse errors leave through SystemExit(2), as on the command line
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (out / "evaluation.json").exists()


def test_missing_asset_one_line_error(tmp_path):
    import os

    env = dict(os.environ, SOFTTRACK_CACHE=str(tmp_path / "empty"))
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "softtrack.cli", "evaluate", "--out", str(out)],
                         capture_output=True, text=True, env=env)
    assert res.returncode != 0
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "asset missing" in err[0] and "softtrack assets --fetch" in err[0]
    assert not (out / "evaluation.json").exists()


@pytest.mark.long
def test_demo_writes_table_figure_and_page(mini_study, tmp_path):
    """The whole demo at its smallest: 2 s per clip, one soil family (mud) with its two videos (teacher and
    residual), 0.1 s of coarse MPM; its depth study is the session's finished mini study, which the demo
    finds in OUT/study and reuses (the tiny plan itself is what `make demo` runs). Then every demo page the
    README names opens in Chromium with no console error, no missing figure or video and no dead link."""
    plan, study, _ = mini_study
    out = study.parent
    state = (study / "study_state.json").read_bytes()
    assert main(["demo", "--out", str(out), "--duration", "2", "--study-plan", str(plan), "--soil-families", "mud",
                 "--video-families", "mud", "--soil-segment-s", "0.1"]) == 0
    assert (study / "study_state.json").read_bytes() == state  # reused, not rerun
    for f in ("evaluation.json", "config.json", "receipt.json", "figures/pelvis_ground.png", "report.html",
              "report_ground.html", "surrogate/report.html", "surrogate/figures/pelvis_mud.png"):
        assert (out / f).is_file(), f
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "study/report.html" in html
    assert "dev1_8s" in (out / "report_ground.html").read_text()
    # --video-families mud: the first episode of mud's first clip, teacher and residual; none on ground
    assert not (out / "videos" / "videos.json").exists()
    for run in ("surrogate/", "surrogate_policy/"):
        vids = json.loads((out / run / "videos" / "videos.json").read_text())["videos"]
        assert [v["family"] for v in vids] == ["mud"]
        assert (out / run / "videos" / vids[0]["file"]).stat().st_size > 5_000
        assert f"{run}videos/{vids[0]['file']}" in html
    # the shipped residual beside the teacher, with its gate verdict
    shipped = json.loads((out / "surrogate_policy" / "evaluation.json").read_text())
    assert shipped["policy"]["shipped_policy"] == "soil-residual-v2"
    assert "soil-residual-v2" in html and "gates" in html and "distilled from the privileged planner" in html
    # the status rows link their pages and the docs that explain them (the journal among them)
    assert "<h2>Status</h2>" in html and "journal/README.md" in html and "surrogate_policy/report.html" in html
    from test_view import CHROMIUM, check_page

    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (make test installs it)")
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("## What `make demo` shows"):]
    section = section[:section.index("\n## ", 3)]
    named = dict.fromkeys(m.removeprefix("runs/demo/") for m in re.findall(r"[\w/]+\.html", section))
    assert {"report.html", "report_ground.html", "surrogate/report.html", "study/report.html"} <= set(named)
    shots = tmp_path / "shots"
    for name in named:
        got = check_page(out / name, shots)
        assert "Verdict." in got["text"] or name == "study/report.html", name
    front = check_page(out / "report.html", shots)
    assert any(link.endswith("docs/journal/README.md") for link in front["links"])


def test_help_for_every_command():
    """As a process for one command (the installed entry point), in this process for the rest."""
    res = _run(["demo", "--help"])
    assert res.returncode == 0 and "usage" in res.stdout.lower()
    import contextlib
    import io

    for cmd in ("evaluate", "assets", "clips", "distill"):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0 and "usage" in buf.getvalue().lower(), cmd


def test_whole_reference_without_failure(teacher, embedded_clip):
    """The PPO teacher tracks the entire 131.5 s embedded reference on rigid ground."""
    from softtrack.env.reference import EnvTask
    from softtrack.env.terminations import TerminationConfig
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner

    r = TrackingRunner([EnvTask("ground", embedded_clip)], TeacherPolicy(teacher),
                       TerminationConfig(episode_time_limit_s=float("inf")))
    r.run(embedded_clip.duration)
    s = r.stats[0].summary()
    assert s["task_failures"] == 0 and s["full_references"] == 1
    assert s["mean_local_body_error_m"] < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_whole_reference_with_joint_noise(teacher, embedded_clip, seed):
    from softtrack.env.reference import EnvTask
    from softtrack.env.terminations import TerminationConfig
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.host.mujoco_host import ResetNoise

    noise = ResetNoise(root_xy=0, root_roll_pitch=0, root_yaw=0, root_lin_vel_xy=0, joint_pos=0.05)
    r = TrackingRunner([EnvTask("ground", embedded_clip)], TeacherPolicy(teacher),
                       TerminationConfig(episode_time_limit_s=float("inf")), reset_noise=noise, seed=seed)
    r.run(embedded_clip.duration)
    assert r.stats[0].summary()["task_failures"] == 0


def test_host_threads_do_not_change_results(tmp_path):
    res = []
    for t in (1, 2):
        out = tmp_path / f"t{t}"
        assert main(["evaluate", "--clips", "dev", "--duration", "2", "--host-threads", str(t), "--out", str(out)]) == 0
        res.append(json.loads((out / "evaluation.json").read_text())["families"])
    assert res[0] == res[1]
