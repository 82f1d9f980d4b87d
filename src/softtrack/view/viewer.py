"""`softtrack view RUN_DIR [--compare RUN_DIR]`: an interactive replay in the browser (viser).

A local web viewer (http://127.0.0.1:8080 by default) plays one recorded episode: the G1 (its
decimated visual meshes, as in the videos) and the reference as a translucent ghost, the tile's
rigid parts, the soil surface as a mesh that changes with the footprints, a timeline slider with
play/pause, and per-step numbers: time, foot force, sinkage, the tracking errors and section 7's
reward terms that the recording determines (eval.recording.reward_terms). With --compare the
second run's same environment and episode plays beside it, 3 m to the side, on the same timeline:
teacher and candidate on the same clip and family. Nothing is simulated; it all comes from the
recordings.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from softtrack.eval.recording import reward_terms
from softtrack.view.render import COLOURS, RenderInputError, _recording, episode_tile, light_spec, sinkage_text

SIDE_OFFSET_M = 3.0
SOIL_RGB = {"sand": (219, 189, 133), "mud": (115, 84, 56)}


@dataclass(frozen=True)
class ViewConfig:
    """Replay a recorded episode in a local web viewer (viser), optionally beside another run's."""
    run_dir: Positional[Path]
    """A run directory of `softtrack evaluate --record` (or --video)."""
    compare: Path | None = None
    """A second recorded run (e.g. the candidate beside the teacher): the same environment and episode
    index play beside the first, on one timeline."""
    env: int = 0
    """Environment index in recording.json's `envs` (one per family and clip)."""
    episode: int = 0
    """Episode index of that environment."""
    host: str = "127.0.0.1"
    """Address to serve on (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port to serve on."""
    serve_s: float = 0.0
    """Stop after this many seconds (0: until Ctrl-C); tests use it."""


class Side:
    """One run's episode in the scene: its meshes, ghost, soil and per-step numbers."""

    def __init__(self, server, run_dir: Path, env: int, episode: int, root: str, offset_xy: np.ndarray):
        import mujoco

        from softtrack.host.scene import SceneConfig, build_model, build_spec
        from softtrack.motion.library import resolve_clips

        meta, arrays, cfg = _recording(run_dir)
        envs = meta["envs"]
        if not 0 <= env < len(envs):
            raise RenderInputError(f"--env {env}: {run_dir} has environments 0..{len(envs) - 1}")
        eps = envs[env]["episodes"]
        if not 0 <= episode < len(eps):
            raise RenderInputError(f"--episode {episode}: environment {env} of {run_dir} has episodes 0..{len(eps) - 1}")
        self.meta, self.arrays, self.info, self.ep = meta, arrays, envs[env], eps[episode]
        self.env, self.root, self.server = env, root, server
        self.policy = cfg.get("policy", "?")
        self.steps = np.arange(self.ep["first_step"], self.ep["last_step"] + 1)
        # per-step numbers: reward terms from the recording and the clip it tracked
        clips = {c.name: c for c in resolve_clips(tuple(cfg.get("clips", ("dev",))))}
        clip = clips.get(self.info["clip"])
        self.terms = reward_terms(meta, arrays, clip, env, self.steps) if clip is not None else {}
        scfg = SceneConfig(visual_meshes=True, ground=False)
        self.model, _ = build_model(scfg, spec=light_spec(build_spec(scfg)))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.geoms = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
        origin = np.array([offset_xy[0], offset_xy[1], 0.0])
        self.origin = origin
        self.robot, self.ghost = [], []
        for g in self.geoms:
            k = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[k]:m.mesh_vertadr[k] + m.mesh_vertnum[k]]
            f = m.mesh_face[m.mesh_faceadr[k]:m.mesh_faceadr[k] + m.mesh_facenum[k]]
            rgb = tuple(int(c * 255) for c in m.geom_rgba[g][:3])
            self.robot.append(server.scene.add_mesh_simple(f"{root}/robot/g{g}", v, f, color=rgb))
            self.ghost.append(server.scene.add_mesh_simple(f"{root}/ghost/g{g}", v, f, color=(90, 150, 255),
                                                           opacity=0.25))
        self._tile_scene(cfg)
        self._soil_frame = -1

    def _tile_scene(self, cfg: dict) -> None:
        s = self.server
        tile = episode_tile(self.meta, cfg, self.ep)
        if tile is None:
            c = self.arrays["qpos"][self.ep["first_step"], self.env, 0:2]
            s.scene.add_box(f"{self.root}/floor", dimensions=(8.0, 8.0, 0.02), color=(150, 155, 150),
                            position=(c[0] + self.origin[0], c[1] + self.origin[1], -0.01))
            self.material = None
            return
        boxes, mats = tile
        for k, b in enumerate(boxes):
            rgb = tuple(int(c * 255) for c in COLOURS.get(b.kind, (0.6, 0.6, 0.6, 1))[:3])
            s.scene.add_box(f"{self.root}/tile/b{k}", dimensions=tuple(2 * np.array(b.half)), color=rgb,
                            position=tuple(np.array(b.centre) + self.origin))
        self.material = next((m for m in ("sand", "mud") if m in mats), None)

    def _soil(self, k: int) -> None:
        a = self.arrays
        if self.material is None or not len(a["surface_step"]):
            return
        j = int(np.searchsorted(a["surface_step"], k, side="right") - 1)
        if j < 0 or j == self._soil_frame:
            return
        self._soil_frame = j
        surf = a["surface_m"][j, self.env].astype(np.float32)
        if not np.isfinite(surf).any():
            return
        cell = self.meta["surface_cell_m"]
        nx, ny = surf.shape
        lo = a["surface_lo_xy"][j, self.env]
        X, Y = np.meshgrid(lo[0] + (np.arange(nx) + 0.5) * cell, lo[1] + (np.arange(ny) + 0.5) * cell, indexing="ij")
        Z = np.where(np.isfinite(surf), surf, -self.meta["depth_m"])
        v = np.stack([X, Y, Z], -1).reshape(-1, 3) + self.origin
        idx = np.arange(nx * ny).reshape(nx, ny)
        q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
        keep = np.isfinite(surf)[:-1, :-1].ravel()
        q = q[keep]
        faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
        self.server.scene.add_mesh_simple(f"{self.root}/soil", v.astype(np.float32), faces.astype(np.int32),
                                          color=SOIL_RGB[self.material], flat_shading=False)

    def show(self, i: int) -> str:
        """Pose everything at the episode's i-th step; returns its numbers as markdown."""
        import mujoco

        i = int(np.clip(i, 0, len(self.steps) - 1))
        k = int(self.steps[i])
        a, m, d = self.arrays, self.model, self.data
        for key, handles in (("qpos", self.robot), ("ref_qpos", self.ghost)):
            d.qpos[:] = a[key][k, self.env]
            mujoco.mj_kinematics(m, d)
            for g, h in zip(self.geoms, handles):
                q = np.zeros(4)
                mujoco.mju_mat2Quat(q, d.geom_xmat[g])
                h.position, h.wxyz = d.geom_xpos[g] + self.origin, q
        self._soil(k)
        dt = self.meta["control_dt_s"]
        f = a["foot_force_n"][k, self.env]
        z = a["sole_z_m"][k, self.env]
        root_err = float(np.linalg.norm(a["qpos"][k, self.env, 0:3] - a["ref_qpos"][k, self.env, 0:3]))
        sink = sinkage_text(z, self.meta["surface_top_z_m"])
        lines = [f"**{self.policy}** · {self.info['family']} · {self.info['clip']} · episode {self.ep['index']} "
                 f"({self.ep['end']}{': ' + ', '.join(self.ep['criteria']) if self.ep['criteria'] else ''})",
                 f"t = {(i + 1) * dt:.2f} s · root error {root_err:.3f} m",
                 f"foot force L / R: {f[0]:.0f} / {f[1]:.0f} N · {sink}"]
        if self.terms:
            lines.append("reward terms (section 7, raw): " + ", ".join(
                f"{name.replace('tracking_', '')} {vals[i]:.3f}" for name, vals in self.terms.items()))
        return "\n\n".join(lines)


def serve(cfg: ViewConfig):
    """Serve the viewer; returns the server after --serve-s seconds (0: until interrupted)."""
    import viser

    for d in (cfg.run_dir, cfg.compare):  # refuse a run without a recording before a port is taken
        if d is not None:
            _recording(d)
    server = viser.ViserServer(host=cfg.host, port=cfg.port, verbose=False)
    try:
        sides = [Side(server, cfg.run_dir, cfg.env, cfg.episode, "/a", np.zeros(2))]
        if cfg.compare is not None:
            sides.append(Side(server, cfg.compare, cfg.env, cfg.episode, "/b", np.array([0.0, SIDE_OFFSET_M])))
    except BaseException:
        server.stop()
        raise
    n = max(len(s.steps) for s in sides)
    server.gui.add_markdown("**softtrack replay** — solid: the robot; blue ghost: the reference it tracks. "
                            + ("Second run 3 m to the side." if len(sides) > 1 else ""))
    slider = server.gui.add_slider("step", min=0, max=n - 1, step=1, initial_value=0)
    play = server.gui.add_checkbox("play", initial_value=False)
    speed = server.gui.add_dropdown("speed", ("0.25x", "0.5x", "1x", "2x"), initial_value="1x")
    panels = [server.gui.add_markdown("") for _ in sides]
    c = sides[0].arrays["qpos"][sides[0].ep["first_step"], sides[0].env, 0:3]

    def update(i: int) -> None:
        for s, p in zip(sides, panels):
            p.content = s.show(i)

    slider.on_update(lambda _: update(int(slider.value)))

    @server.on_client_connect
    def _(client) -> None:
        client.camera.position = (c[0] - 3.0, c[1] - 3.0 + (SIDE_OFFSET_M / 2 if len(sides) > 1 else 0.0), 2.0)
        client.camera.look_at = (c[0], c[1] + (SIDE_OFFSET_M / 2 if len(sides) > 1 else 0.0), 0.6)

    update(0)
    stop = threading.Event()
    dt = sides[0].meta["control_dt_s"]
    print(f"softtrack view: http://{cfg.host}:{cfg.port} ({n} steps; Ctrl-C to stop)", flush=True)
    t_end = time.monotonic() + cfg.serve_s if cfg.serve_s > 0 else None
    try:
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            if play.value:
                slider.value = (int(slider.value) + 1) % n
                time.sleep(dt / float(speed.value.rstrip("x")))
            else:
                time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return server
