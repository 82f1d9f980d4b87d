"""Rendering cost: frames per second of `softtrack render` on this machine (MuJoCo's offscreen renderer
through Mesa, H.264 encoding) and the share of an `evaluate --video` run it takes, measured side by
side in one run: the same surrogate evaluation with a recording, then the render of its videos.

No bar of its own (issue: "make bench reports frames per second of rendering and its share"); the
demo's 15-minute bound is checked by timing `make demo` (README). Skipped, not failed, where the
machine cannot render (no OpenGL).
Run: `make bench` or `.venv/bin/python benchmarks/bench_render.py`.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path


def main() -> dict:
    from softtrack.errors import InputError
    from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
    from softtrack.soil.config import SoilConfig
    from softtrack.view.render import RenderConfig, check_gl, render_run

    try:
        check_gl()
    except InputError as e:
        return {"skipped": str(e), "pass": True}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cfg = EvaluateConfig(families=("sand", "mud"), clips=("dev:dev0_5s",), duration=4.0, out=out,
                             soil=SoilConfig(backend="surrogate", depth=0.14), record=True)
        t = time.perf_counter()
        run_evaluation(cfg, progress=False)
        t_eval = time.perf_counter() - t
        t = time.perf_counter()
        index = render_run(RenderConfig(run_dir=out), progress=False)
        t_render = time.perf_counter() - t
    frames = index["last_render"]["frames"]
    res = {
        "evaluation_s": round(t_eval, 2),
        "render_s": round(t_render, 2),
        "frames": frames,
        "frames_per_s": round(frames / t_render, 2),
        "render_share_of_evaluate_video": round(t_render / (t_eval + t_render), 3),
        "frame_size": [index["last_render"]["width"], index["last_render"]["height"]],
        "what": "2 surrogate environments x 4 robot-s recorded, then 2 videos of 100 frames at 25 fps "
                "(scene set-up with the decimated G1 meshes included)",
        "pass": True,
    }
    print(res)
    return res


if __name__ == "__main__":
    main()
