"""Seeing a run: the recording changes nothing, videos render from it with the soil drawn, bad input is
refused in one line, and the pages and the viewer load in a real browser (headless Chromium)."""

from __future__ import annotations

import json
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.soil.config import SoilConfig

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _evaluate(out: Path, record: bool) -> dict:
    cfg = EvaluateConfig(families=("ground", "sand"), clips=("dev:dev0_5s",), duration=1.2, out=out,
                         soil=SoilConfig(backend="surrogate", depth=0.14), record=record)
    return run_evaluation(cfg, progress=False)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    res = _evaluate(root / "recorded", record=True)
    return root, res


def test_a_recording_changes_nothing_the_evaluation_writes(recorded, tmp_path):
    root, _ = recorded
    _evaluate(tmp_path / "plain", record=False)
    a = json.loads((root / "recorded" / "evaluation.json").read_text())
    b = json.loads((tmp_path / "plain" / "evaluation.json").read_text())
    assert a == b
    assert (root / "recorded" / "recording.npz").is_file() and not (tmp_path / "plain" / "recording.npz").exists()


def test_the_recorded_surface_is_the_soils_heightfield_pooled_by_hand(recorded):
    from softtrack.eval.recording import load_recording

    root, res = recorded
    meta, arrays = load_recording(root / "recorded")
    coupling = res["_coupling"]
    soil = coupling.soil
    e = coupling.soil_envs[0]
    assert meta["envs"][e]["family"] == "sand"
    # the pooling rule (the lowest material cell of each square, NaN where none), checked by hand on the
    # soil's final heightfield at the recorded patch corner
    cell, k = meta["surface_cell_m"], int(round(meta["surface_cell_m"] / soil.cfg.cell))
    lo = arrays["surface_lo_xy"][-1, e]
    win = soil.surface_window(0, lo, 8, cell)
    i0 = int(round((lo[0] - soil.offset[0, 0] - soil.x0) / soil.cfg.cell))  # the patch corner: cell (0, 0)
    j0 = int(round((lo[1] - soil.offset[0, 1] - soil.y0) / soil.cfg.cell))
    assert (i0, j0) == (0, 0)
    for a in range(8):
        for b in range(8):
            block = soil.height[0, i0 + a * k:i0 + (a + 1) * k, j0 + b * k:j0 + (b + 1) * k]
            mat = soil.mat[0, i0 + a * k:i0 + (a + 1) * k, j0 + b * k:j0 + (b + 1) * k]
            expect = block[mat > 0].min() if (mat > 0).any() else np.nan
            assert np.isnan(win[a, b]) if np.isnan(expect) else win[a, b] == pytest.approx(expect)
    # footprints: the sand surface went below its undisturbed level somewhere, never on the ground tile
    surf = arrays["surface_m"].astype(np.float32)
    assert np.nanmin(surf[:, e]) < -0.005
    assert np.isnan(surf[:, 1 - e]).all()
    # the reference pose the ghost draws is the clip's, moved by the placement offset
    refs = res["_runner"].refs
    rows = refs.offset + arrays["frame"][0]
    assert np.allclose(arrays["ref_qpos"][0, :, 3:7], refs.root_quat[rows])
    placed = np.array([r["translation_xy"] for r in res["_runner"].placer.receipts])
    assert np.allclose(arrays["ref_qpos"][0, :, 0:2], refs.root_pos[rows][:, :2] + placed)


def test_reward_terms_from_a_recording_are_kernels_in_0_1(recorded):
    from softtrack.eval.recording import load_recording, reward_terms
    from softtrack.motion.library import resolve_clips

    root, _ = recorded
    meta, arrays = load_recording(root / "recorded")
    clip = resolve_clips(("dev:dev0_5s",))[0]
    steps = np.arange(meta["envs"][0]["episodes"][0]["first_step"], meta["envs"][0]["episodes"][0]["last_step"] + 1)
    terms = reward_terms(meta, arrays, clip, 0, steps)
    for name, v in terms.items():
        assert v.shape == steps.shape and np.isfinite(v).all(), name
        if name.startswith("tracking"):
            assert (v > 0).all() and (v <= 1).all(), name
    # the first step starts at the reference: the anchor terms are near their maximum
    assert terms["tracking_anchor_pos"][0] > 0.95 and terms["tracking_anchor_ori"][0] > 0.95


def _frames(path: Path) -> tuple[list[np.ndarray], tuple[int, int]]:
    import imageio_ffmpeg

    r = imageio_ffmpeg.read_frames(str(path))
    meta = next(r)
    w, h = meta["size"]
    return [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in r], (w, h)


def test_videos_render_from_the_recording_with_the_soil_and_the_robot(recorded):
    from softtrack.view.render import SOIL_RGBA, RenderConfig, render_run

    root, res = recorded
    index = render_run(RenderConfig(run_dir=root / "recorded", width=320, height=192), progress=False)
    files = {v["file"]: v for v in index["videos"]}
    assert set(files) == {"ground_dev0_5s_ep0.mp4", "sand_dev0_5s_ep0.mp4"}
    frames, size = _frames(root / "recorded" / "videos" / "sand_dev0_5s_ep0.mp4")
    steps = res["families"]["sand"]["control_steps"]
    assert size == (320, 192) and len(frames) == files["sand_dev0_5s_ep0.mp4"]["frames"] == (steps + 1) // 2
    # the sand surface is drawn: pixels near the sand colour (lit) cover a good part of the sand video's
    # frame and none of the rigid-ground one
    sand = np.array(SOIL_RGBA["sand"][:3]) * 255

    def sand_share(img):
        d = np.abs(img.astype(float) / np.maximum(img.mean(axis=-1, keepdims=True), 1) -
                   sand / sand.mean()).sum(axis=-1)
        return float(((d < 0.12) & (img.mean(axis=-1) > 60)).mean())

    assert sand_share(frames[len(frames) // 2]) > 0.05
    ground, _ = _frames(root / "recorded" / "videos" / "ground_dev0_5s_ep0.mp4")
    assert sand_share(ground[len(ground) // 2]) < 0.01
    # the robot moves: consecutive frames differ
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 1.0


def test_render_refuses_bad_input_in_one_line(recorded, tmp_path, capsys, monkeypatch):
    from softtrack.cli import main

    root, _ = recorded
    (tmp_path / "empty").mkdir()
    assert main(["render", str(tmp_path / "empty")]) == 2
    assert "has no recording" in capsys.readouterr().err
    assert main(["render", str(root / "recorded"), "--env", "0", "--episode", "7"]) == 2
    err = capsys.readouterr().err
    assert "--episode 7" in err and len(err.strip().splitlines()) == 1
    monkeypatch.setenv("MUJOCO_GL", "no-such-gl")  # the probe runs in a child process, which reads it
    out = tmp_path / "nogl"
    assert main(["evaluate", "--families", "ground", "--clips", "dev:dev0_5s", "--duration", "0.2", "--video",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cannot render" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # refused before anything was written


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_in_chromium(url: str, screenshot: Path | None, wait_ms: int = 1500, viewport=(1200, 900), full_page=True) -> dict:
    """Load a page in headless Chromium: console errors, failed requests, broken media, and a screenshot."""
    from playwright.sync_api import sync_playwright

    errors, failed = [], []
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu",
                                                               "--disable-background-networking",
                                                               "--disable-component-update", "--no-first-run"])
        try:
            page = b.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("requestfailed", lambda r: failed.append(r.url))
            page.set_default_timeout(180_000)  # software WebGL on a loaded 2-core machine is slow, not broken
            page.goto(url, wait_until="load")
            page.wait_for_timeout(wait_ms)
            broken_images = page.eval_on_selector_all("img", "els => els.filter(e => !e.complete || "
                                                              "e.naturalWidth === 0).map(e => e.alt)")
            videos = page.eval_on_selector_all("video", "els => els.map(e => ({src: e.currentSrc, "
                                                        "ready: e.readyState, error: e.error && e.error.code}))")
            links = page.eval_on_selector_all("a[href]", "els => els.map(e => e.href)")
            text = page.inner_text("body")
            if screenshot is not None:
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(screenshot), full_page=full_page)
        finally:
            b.close()
    return {"errors": errors, "failed": failed, "broken_images": broken_images, "videos": videos, "links": links,
            "text": text}


def check_page(html_path: Path, shots: Path) -> dict:
    """Open a page and fail on console errors, missing images or videos, and links to missing files."""
    got = open_in_chromium(html_path.resolve().as_uri(), shots / f"{html_path.parent.name}_{html_path.stem}.png",
                           full_page=False)  # the first screen: a full-page shot of a long page costs seconds
    assert not got["errors"], got["errors"]
    assert not got["failed"], got["failed"]
    assert not got["broken_images"], got["broken_images"]
    for v in got["videos"]:
        assert v["error"] is None and v["ready"] >= 1, v  # metadata loaded: the file exists and decodes
    for link in got["links"]:
        if link.startswith("file://"):
            assert Path(link[len("file://"):].split("#")[0]).exists(), link
    return got


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")
def test_the_evaluation_page_loads_in_chromium_with_its_videos(recorded, tmp_path):
    from softtrack.view.evaluation_page import evaluation_figures, write_evaluation_page

    root, res = recorded
    run = root / "recorded"
    evaluation_figures(run, res["_runner"])
    page = write_evaluation_page(run)
    got = check_page(page, run / "screenshots")
    assert len(got["videos"]) == 2
    assert "Verdict." in got["text"] and "{'" not in got["text"] and "&quot;" not in got["text"]
    assert (run / "screenshots" / "recorded_report.png").stat().st_size > 10_000


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")
@pytest.mark.long
def test_the_viewer_serves_a_replay_that_chromium_draws(recorded):
    from softtrack.view.viewer import ViewConfig, serve

    root, _ = recorded
    port = _free_port()
    cfg = ViewConfig(run_dir=root / "recorded", compare=root / "recorded", env=1, port=port, serve_s=45)
    t = threading.Thread(target=serve, args=(cfg,), daemon=True)
    t.start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.3)
    # no screenshot: with software WebGL the page's main thread is busy drawing, and a screenshot of it
    # waited 15 s here for what no assertion reads; the text and the console say whether it drew
    got = open_in_chromium(f"http://127.0.0.1:{port}", None, wait_ms=4000, viewport=(640, 480), full_page=False)
    assert not got["errors"], got["errors"]
    assert "step" in got["text"] and "sand" in got["text"] and "reward terms" in got["text"]
