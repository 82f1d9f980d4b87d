"""`softtrack render RUN_DIR` (and `evaluate --video`): MP4 videos of recorded episodes.

Everything is drawn from the run's recording (eval/recording.py), never by simulating again, so a
video cannot change a result. Drawn with MuJoCo's own offscreen renderer (OpenGL through Mesa: EGL
or OSMesa on a machine without a GPU) and encoded with imageio-ffmpeg (H.264, yuv420p):

- the G1 with its visual meshes, and the reference as a translucent blue ghost (a second model whose
  geoms are added to the same scene with ``mjv_addGeoms``);
- the tile's rigid parts: aprons, the pit's floor, rigid strips and rocks, coloured by kind;
- the soil surface as a MuJoCo height field over the patch, re-uploaded each frame from the
  recorded surface (the surrogate's heightfield with its footprints; for MPM the top of the
  particles); sand tan, mud brown;
- the feet's contact force as upward arrows beside each foot (1 cm per 10 N), orange on a soil tile,
  grey on rigid ground;
- the time, family, clip, episode, sinkage and, when the episode failed, the failure criterion;
- a camera that follows the pelvis.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tyro.conf import Positional

from softtrack.errors import InputError
from softtrack.eval.recording import RECORDING_JSON, RECORDING_NPZ, load_recording

VIDEOS_DIR = "videos"
VIDEOS_INDEX = "videos.json"
FORCE_M_PER_N = 0.01 / 10.0  # arrow length: 1 cm per 10 N
COLOURS = {"apron": (0.62, 0.66, 0.60, 1.0), "bed": (0.25, 0.22, 0.20, 1.0), "ground_strip": (0.55, 0.58, 0.52, 1.0),
           "rock": (0.45, 0.45, 0.47, 1.0)}
SOIL_RGBA = {"sand": (0.86, 0.74, 0.52, 1.0), "mud": (0.45, 0.33, 0.22, 1.0), "sand_mud": (0.66, 0.54, 0.38, 1.0)}
GHOST_RGBA = (0.35, 0.6, 1.0, 0.16)


class RenderInputError(InputError):
    pass


@dataclass(frozen=True)
class RenderConfig:
    """Render MP4 videos of a run's recorded episodes (from `evaluate --record` or `--video`)."""
    run_dir: Positional[Path]
    """A run directory of `softtrack evaluate` with a recording (recording.npz / recording.json)."""
    episodes: Literal["first", "failures", "all"] = "first"
    """Which episodes: the first of each family and clip, every failed episode, or all of them."""
    env: int | None = None
    """Only this environment (its index in recording.json's `envs`); default: every environment."""
    episode: int | None = None
    """Only this episode index (with or without --env); overrides --episodes."""
    first_clip_only: bool = False
    """Only each family's first clip (the demo's one video per family and policy)."""
    families: tuple[str, ...] = ()
    """Only environments of these terrain families (e.g. `--families mud`); default: every family."""
    width: int = 640
    """Frame width in pixels."""
    height: int = 360
    """Frame height in pixels."""
    fps: int = 25
    """Frames per second; 25 shows every second control step at the recorded timing (real time)."""
    out: Path | None = None
    """Folder for the videos; default RUN_DIR/videos."""


_GL_PROBE = """
import softtrack, mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1 1 .1' type='plane'/></worldbody></mujoco>")
r = mujoco.Renderer(m, 8, 8)
r.update_scene(mujoco.MjData(m))
r.render()
r.close()
"""


def check_gl() -> None:
    """One line and exit 2 (RenderInputError) where this machine cannot render offscreen. The probe
    runs in a child process: a failed GL start-up there can neither crash this one nor leave MuJoCo's
    half-made context to print tracebacks at exit."""
    import os
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", _GL_PROBE], capture_output=True, text=True, timeout=120)
    if p.returncode != 0:
        import re

        # the first exception line is the cause; later ones come from MuJoCo's context clean-up at exit
        err = [ln for ln in p.stderr.splitlines() if re.match(r"^[\w.]+(Error|Exception)\b", ln)]
        why = err[0] if err else f"exit status {p.returncode}"
        gl = os.environ.get("MUJOCO_GL", "(unset)")
        raise RenderInputError(f"this machine cannot render offscreen (MUJOCO_GL={gl}: {why[:200]}); install "
                               "Mesa's EGL (Debian: libegl1 libgl1-mesa-dri) or OSMesa (libosmesa6)")


def _recording(run_dir: Path) -> tuple[dict, dict, dict]:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RenderInputError(f"{run_dir}: no such run directory")
    if not (run_dir / RECORDING_JSON).is_file() or not (run_dir / RECORDING_NPZ).is_file():
        raise RenderInputError(f"{run_dir} has no recording: run `softtrack evaluate --record` (or --video) into it")
    meta, arrays = load_recording(run_dir)
    cfg = json.loads((run_dir / "config.json").read_text())
    return meta, arrays, cfg


def select_episodes(meta: dict, which: str = "first", env: int | None = None, episode: int | None = None,
                    first_clip_only: bool = False, families: tuple[str, ...] = ()) -> list:
    """(env, episode record) pairs to render; refuses an environment or episode that does not exist, and
    a family the recording does not hold."""
    envs = meta["envs"]
    if families:
        held = sorted({info["family"] for info in envs})
        unknown = [f for f in families if f not in held]
        if unknown:
            raise RenderInputError(f"--families {' '.join(unknown)}: the recording holds {' '.join(held)}")
        return [(e, ep) for e, ep in select_episodes(meta, which, env, episode, first_clip_only)
                if envs[e]["family"] in families]
    if first_clip_only and env is None:
        firsts = {}
        for i, info in enumerate(envs):
            firsts.setdefault(info["family"], i)
        return [pair for e in firsts.values() for pair in select_episodes(meta, which, e, episode)]
    if env is not None and not 0 <= env < len(envs):
        raise RenderInputError(f"--env {env}: the recording has environments 0..{len(envs) - 1}")
    chosen = []
    for e in ([env] if env is not None else range(len(envs))):
        eps = envs[e]["episodes"]
        if episode is not None:
            if not 0 <= episode < len(eps):
                if env is not None:
                    raise RenderInputError(f"--episode {episode}: environment {e} ({envs[e]['family']}, "
                                           f"{envs[e]['clip']}) has episodes 0..{len(eps) - 1}")
                continue
            chosen.append((e, eps[episode]))
        elif which == "first":
            chosen += [(e, eps[0])] if eps else []
        elif which == "failures":
            chosen += [(e, ep) for ep in eps if ep["end"] == "failure"]
        else:
            chosen += [(e, ep) for ep in eps]
    if episode is not None and not chosen:
        raise RenderInputError(f"--episode {episode}: no environment has that many episodes")
    return chosen


VISUAL_FACE_FRACTION = 0.08
"""Share of the G1's 393,270 visual triangles kept (fast-simplification's quadric decimation): in
Mesa's software renderer a frame costs ~0.17 s with every triangle and ~0.05 s with 8 %; the
decimated meshes sit within 1 cm of the originals. Video only: the physics has no visual mesh."""


@functools.lru_cache(maxsize=1)
def _decimated_meshes(mesh_dir: str, files: tuple[str, ...]) -> dict:
    import fast_simplification
    import trimesh

    out = {}
    for f in files:
        tm = trimesh.load(Path(mesh_dir) / f, force="mesh")
        v, t = fast_simplification.simplify(np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.int32),
                                            target_reduction=1.0 - VISUAL_FACE_FRACTION)
        out[f] = (v.ravel().tolist(), t.ravel().tolist())
    return out


def light_spec(spec):
    """The scene spec with decimated visual meshes and brighter light, for rendering only."""
    base = Path(spec.modelfiledir) / spec.meshdir
    meshes = _decimated_meshes(str(base), tuple(sorted(m.file for m in spec.meshes if m.file)))
    for m in spec.meshes:
        if m.file in meshes:
            m.uservert, m.userface = meshes[m.file]
            m.file = ""
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    sun = spec.worldbody.add_light()
    sun.pos, sun.dir = [0.0, 0.0, 30.0], [0.3, 0.2, -1.0]
    sun.diffuse = [0.5, 0.5, 0.5]
    sun.castshadow = False
    return spec


class EpisodeRenderer:
    """One tile's scene (robot, ghost, rigid parts, soil height field) and its offscreen renderer."""

    def __init__(self, boxes, soil_family: str | None, surface_shape, surface_cell: float, depth: float,
                 width: int, height: int, surface_lo_xy=(0.0, 0.0)):
        import mujoco

        from softtrack.host.scene import SceneConfig, build_model, build_spec

        cfg = SceneConfig(visual_meshes=True, terrain_slots=len(boxes))
        spec = light_spec(build_spec(cfg))
        spec.visual.global_.offwidth, spec.visual.global_.offheight = max(width, 640), max(height, 480)
        spec.visual.quality.offsamples = 0  # no multisampling: Mesa renders in software, 4x MSAA costs most
        self.z_lo, self.z_hi = -depth - 0.02, 0.10
        self.hfield = None
        if soil_family is not None:
            nx, ny = surface_shape
            hf = spec.add_hfield()
            hf.name = "soil_surface"
            hf.nrow, hf.ncol = ny, nx  # MuJoCo: rows along y, columns along x
            hf.size = [nx * surface_cell / 2, ny * surface_cell / 2, self.z_hi - self.z_lo, 0.001]
            hf.userdata = [0.0] * (nx * ny)
            g = spec.worldbody.add_geom()
            g.name = "soil_surface"
            g.type = mujoco.mjtGeom.mjGEOM_HFIELD
            g.hfieldname = "soil_surface"
            # placed at compile time: MuJoCo does not move the world body's geoms after compiling
            g.pos = [surface_lo_xy[0] + nx * surface_cell / 2, surface_lo_xy[1] + ny * surface_cell / 2, self.z_lo]
            g.contype = g.conaffinity = 0
            g.rgba = SOIL_RGBA.get(soil_family, SOIL_RGBA["sand"])
            self.hfield = True
        self.model, _ = build_model(cfg, boxes=boxes, spec=spec)
        m = self.model
        for k, b in enumerate(boxes):
            m.geom_rgba[m.geom(f"terrain_slot_{k}").id] = COLOURS.get(b.kind, (0.6, 0.6, 0.6, 1.0))
        m.geom_rgba[m.geom("floor").id] = (0.5, 0.52, 0.5, 1.0)
        if self.hfield:
            self.hid, self.hgeom = m.hfield("soil_surface").id, m.geom("soil_surface").id
        self.data = mujoco.MjData(m)
        gcfg = SceneConfig(visual_meshes=True, ground=False)
        self.ghost, _ = build_model(gcfg, spec=light_spec(build_spec(gcfg)))
        self.ghost.geom_rgba[:] = GHOST_RGBA
        self.gdata = mujoco.MjData(self.ghost)
        self.renderer = mujoco.Renderer(m, height, width, max_geom=4000)
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[:] = 1
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 3.2, 120.0, -18.0
        self.feet = [m.body(b).id for b in ("left_ankle_roll_link", "right_ankle_roll_link")]

    def set_surface(self, surface: np.ndarray) -> None:
        """Upload one recorded surface (nx, ny; NaN: no material, drawn below the rigid parts)."""
        import mujoco

        nx, ny = surface.shape
        h = np.where(np.isfinite(surface), surface, self.z_lo)
        z = np.clip((h - self.z_lo) / (self.z_hi - self.z_lo), 0.0, 1.0)
        m = self.model
        a = m.hfield_adr[self.hid]
        m.hfield_data[a:a + nx * ny] = z.T.ravel()  # row-major over (y, x)
        # the classic Renderer keeps its GL and MjrContext private; mjr_uploadHField (with the
        # renderer's context current) is MuJoCo's way to send a changed height field to the GPU
        # (or Mesa) without recompiling
        r = self.renderer
        if r._gl_context:
            r._gl_context.make_current()
        mujoco.mjr_uploadHField(m, r._mjr_context, self.hid)

    def frame(self, qpos, ref_qpos, forces, on_soil: bool, look) -> np.ndarray:
        import mujoco

        d, g = self.data, self.gdata
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        g.qpos[:] = ref_qpos
        mujoco.mj_kinematics(self.ghost, g)
        self.cam.lookat[:] = look
        r = self.renderer
        r.update_scene(d, self.cam, self.opt)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # a shadow pass per light: too dear in software
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        mujoco.mjv_addGeoms(self.ghost, g, self.opt, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_DYNAMIC, r.scene)
        colour = np.array([1.0, 0.5, 0.1, 1.0] if on_soil else [0.7, 0.7, 0.7, 1.0], np.float32)
        for b, f, side in zip(self.feet, forces, (1.0, -1.0)):
            if not np.isfinite(f) or f < 1.0 or r.scene.ngeom >= r.scene.maxgeom:
                continue
            # beside the foot (12 cm outward along its y axis), from sole height up: not inside the leg
            p = d.xpos[b] + side * 0.12 * d.xmat[b].reshape(3, 3)[:, 1] - [0.0, 0.0, 0.04]
            geom = r.scene.geoms[r.scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9), colour)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, 0.015, p, p + [0.0, 0.0, f * FORCE_M_PER_N])
            r.scene.ngeom += 1
        return r.render()

    def close(self) -> None:
        self.renderer.close()


def sinkage_text(sole_z, top_z: float) -> str:
    """Sinkage per foot, one sign convention everywhere: depth of the sole's lowest point below the
    undisturbed surface, positive down (cm); 'in air' above it; 'rigid' off a soil environment."""
    if not np.isfinite(sole_z).any():
        return "sinkage: rigid ground"
    parts = [("in air" if z > top_z else f"{(top_z - z) * 100:.1f} cm") for z in sole_z]
    return f"sinkage L / R: {parts[0]} / {parts[1]}"


def _caption(img: np.ndarray, lines: list[str], alert: str | None) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    dr = ImageDraw.Draw(im)
    y = 6
    for text in lines:
        dr.text((9, y + 1), text, fill=(0, 0, 0))
        dr.text((8, y), text, fill=(255, 255, 255))
        y += 14
    if alert:
        dr.rectangle([0, im.height - 24, im.width, im.height], fill=(170, 20, 20))
        dr.text((8, im.height - 19), alert, fill=(255, 255, 255))
    return np.asarray(im)


def episode_tile(meta: dict, cfg: dict, ep: dict) -> tuple[list, set[str]] | None:
    """The rigid boxes and soil materials of the tile a recorded episode ran on; None on rigid ground
    (a rigid-backend run has no tile geometry). Videos and the viewer draw the same tile from this."""
    from softtrack.terrain.geometry import bed_for_depth
    from softtrack.terrain.map import build_map
    from softtrack.terrain.rigid import rigid_boxes

    if meta["soil_backend"] == "rigid" or ep["tile"] is None:
        return None
    tile = build_map(cfg.get("terrain_seed", 0)).tiles[ep["tile"]]
    boxes = rigid_boxes(tile.origin, tile.strips, tile.rocks, bed_for_depth(meta["depth_m"]))
    return boxes, {s.material for s in tile.strips} & {"sand", "mud"}


def episode_frames(meta, arrays, cfg: dict, env: int, ep: dict, width: int, height: int, fps: int):
    """Yield the frames (height, width, 3 uint8) of one recorded episode."""
    info = meta["envs"][env]
    depth = meta["depth_m"]
    boxes, soil_family = [], None
    tile = episode_tile(meta, cfg, ep)
    if tile is not None:
        boxes, mats = tile
        soil_family = "sand_mud" if mats == {"sand", "mud"} else (mats.pop() if mats else None)
    surf = arrays["surface_m"][:, env]
    has_surface = soil_family is not None and len(surf) and np.isfinite(surf.astype(np.float32)).any()
    s_steps = arrays["surface_step"]
    j0 = int(np.searchsorted(s_steps, ep["first_step"], side="right") - 1) if len(s_steps) else -1
    lo = arrays["surface_lo_xy"][max(j0, 0), env] if len(s_steps) else np.zeros(2)
    rend = EpisodeRenderer(boxes, soil_family if has_surface else None, surf.shape[1:], meta["surface_cell_m"], depth,
                           width, height, lo)
    try:
        dt = meta["control_dt_s"]
        stride = max(1, int(round(1.0 / (fps * dt))))
        steps = range(ep["first_step"], ep["last_step"] + 1, stride)
        look = arrays["qpos"][ep["first_step"], env, 0:3].copy()
        crit = ", ".join(ep["criteria"]) if ep["end"] == "failure" else None
        for k in steps:
            if has_surface:
                j = int(np.searchsorted(s_steps, k, side="right") - 1)
                if j >= 0:
                    rend.set_surface(surf[j].astype(np.float32))
            q = arrays["qpos"][k, env]
            look = 0.85 * look + 0.15 * q[0:3]  # a camera that follows the pelvis, smoothed
            force = arrays["foot_force_n"][k, env]
            sole = arrays["sole_z_m"][k, env]
            t = (k - ep["first_step"] + 1) * dt
            sink = sinkage_text(sole, meta["surface_top_z_m"])
            lines = [f"{info['family']} | {info['clip']} | episode {ep['index']} | t = {t:5.2f} s",
                     f"foot force L/R {force[0]:.0f} / {force[1]:.0f} N | {sink}",
                     "robot: solid, reference: blue ghost"]
            alert = f"failure: {crit} at {ep['age_s']:.2f} s" if crit and k >= ep["last_step"] - 2 * stride else None
            img = rend.frame(q, arrays["ref_qpos"][k, env], force, soil_family is not None, look)
            yield _caption(img, lines, alert)
    finally:
        rend.close()


def write_mp4(path: Path, frames, width: int, height: int, fps: int) -> int:
    """Encode frames to H.264 MP4 (imageio-ffmpeg) into a temporary name, renamed when complete."""
    import imageio_ffmpeg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.part.mp4")
    w = imageio_ffmpeg.write_frames(str(tmp), (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                    macro_block_size=8, quality=6, ffmpeg_log_level="error")
    w.send(None)
    n = 0
    try:
        for f in frames:
            w.send(np.ascontiguousarray(f))
            n += 1
    except BaseException:
        w.close()
        tmp.unlink(missing_ok=True)  # nothing half-written: an interrupted video leaves no file
        raise
    w.close()
    if n == 0:
        tmp.unlink(missing_ok=True)
        raise RenderInputError(f"{path.name}: the episode has no frames")
    tmp.replace(path)
    return n


def video_name(info: dict, ep: dict) -> str:
    return f"{info['family']}_{info['clip']}_ep{ep['index']}.mp4"


def render_run(cfg: RenderConfig, progress: bool = True) -> dict:
    """Render the chosen episodes; returns (and writes as OUT/videos.json) the index of videos."""
    import time

    from softtrack.provenance import write_json

    if cfg.width < 16 or cfg.height < 16 or cfg.width % 2 or cfg.height % 2 or cfg.fps < 1:
        raise RenderInputError("--width and --height must be even and >= 16, --fps >= 1")
    meta, arrays, run_cfg = _recording(cfg.run_dir)
    chosen = select_episodes(meta, cfg.episodes, cfg.env, cfg.episode, cfg.first_clip_only, cfg.families)
    check_gl()
    out = Path(cfg.out) if cfg.out else Path(cfg.run_dir) / VIDEOS_DIR
    index_path = out / VIDEOS_INDEX
    index = json.loads(index_path.read_text()) if index_path.is_file() else {"videos": []}
    videos = {v["file"]: v for v in index["videos"]}
    t0 = time.perf_counter()
    frames_total = 0
    bar = None
    if progress and chosen:
        from rich.progress import Progress

        bar = Progress()
        bar.start()
        task = bar.add_task("render", total=len(chosen))
    try:
        for e, ep in chosen:
            info = meta["envs"][e]
            name = video_name(info, ep)
            n = write_mp4(out / name, episode_frames(meta, arrays, run_cfg, e, ep, cfg.width, cfg.height, cfg.fps),
                          cfg.width, cfg.height, cfg.fps)
            frames_total += n
            videos[name] = {"file": name, "env": e, "family": info["family"], "clip": info["clip"],
                            "episode": ep["index"], "end": ep["end"], "criteria": ep["criteria"],
                            "age_s": ep["age_s"], "frames": n, "fps": cfg.fps, "policy": run_cfg.get("policy")}
            if bar:
                bar.advance(task)
    finally:
        if bar:
            bar.stop()
    seconds = time.perf_counter() - t0
    index = {"run_dir": str(cfg.run_dir), "videos": sorted(videos.values(), key=lambda v: v["file"]),
             "last_render": {"frames": frames_total, "seconds": seconds,
                             "frames_per_s": frames_total / seconds if seconds > 0 else None,
                             "width": cfg.width, "height": cfg.height}}
    write_json(index_path, index)
    return index
