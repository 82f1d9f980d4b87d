"""Write the surrogate presets that scale a preset's stiffness and damping (the MPC's x0.5 and x2 worlds).

    .venv/bin/python scripts/scaled_presets.py                      # mpm_voxel0.01_v2 x 0.5 and x 2 into the package
    .venv/bin/python scripts/scaled_presets.py --base handset --scales 0.7 --out-dir runs/presets

Each file holds the base preset's sand and mud with the stiffness moduli (k_c, k_phi, k_unload) and the rate terms
(yield stress, viscosity) times the scale (soil/surrogate.py ``scale_material``), every other parameter as in the
base, and says so (``scaled_from``, ``scale``): `softtrack evaluate` reads those two keys to log the MPC's
identification error against the world's true scale (docs/mpc.md).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from importlib import resources
from pathlib import Path

from softtrack.provenance import write_json
from softtrack.soil.surrogate import DAMPING_PARAMS, STIFFNESS_PARAMS, load_materials, scale_material


def preset_name(base: str, scale: float) -> str:
    name = Path(base).name
    return f"{name[:-5] if name.endswith('.json') else name}_x{scale:g}"


def write_scaled(base: str, scale: float, out_dir: Path) -> Path:
    mats, info = load_materials(base)
    doc = {"materials": {k: asdict(scale_material(m, scale, scale)) for k, m in mats.items()},
           "scaled_from": info.get("preset", base), "scale": {"stiffness": scale, "damping": scale},
           "scaled_params": {"stiffness": list(STIFFNESS_PARAMS), "damping": list(DAMPING_PARAMS)},
           "note": f"{base} with stiffness and damping x {scale:g}: a world the MPC's model was never given "
                   "(written by scripts/scaled_presets.py)"}
    path = out_dir / f"{preset_name(base, scale)}.json"
    write_json(path, doc)
    path.chmod(0o644)  # a package data file, readable by all
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="mpm_voxel0.01_v2", help="the preset to scale (default: %(default)s)")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.5, 2.0], help="scales (default: 0.5 2)")
    ap.add_argument("--out-dir", type=Path, default=None, help="where to write (default: the package's presets)")
    a = ap.parse_args(argv)
    out = a.out_dir or Path(str(resources.files("softtrack").joinpath("data", "surrogate")))
    for s in a.scales:
        if not s > 0:
            ap.error(f"--scales must be positive, got {s}")
        print(f"wrote {write_scaled(a.base, s, out)}")


if __name__ == "__main__":
    main()
