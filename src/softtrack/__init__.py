"""softtrack: G1 whole-body motion tracking on deformable terrain."""

import os as _os

__version__ = "0.1.0"


def _choose_gl() -> None:
    """MuJoCo picks its OpenGL back end once, at import, from MUJOCO_GL. Videos render offscreen with
    Mesa: EGL where libEGL is installed, else OSMesa; a value the user set is kept. Physics never
    needs OpenGL, and `import mujoco` works whichever is chosen (a missing library only stops a render,
    which then says so in one line: softtrack.view.render.check_gl)."""
    if "MUJOCO_GL" in _os.environ or _os.environ.get("DISPLAY"):
        return
    import ctypes.util

    if ctypes.util.find_library("EGL"):
        _os.environ["MUJOCO_GL"] = "egl"
    elif ctypes.util.find_library("OSMesa"):
        _os.environ["MUJOCO_GL"] = "osmesa"


_choose_gl()
