"""The one soil configuration: which ground the environments stand on, and its settings.

Every command that steps robots on terrain (evaluate, train, the study's runs, the demo) holds one
``SoilConfig``; its fields appear on the command line as ``--soil``, ``--depth``, ``--voxel``,
``--mpm.*`` and ``--surrogate.*`` wherever the config sits. ``soil.setup.build_world`` turns it
into a host and, for a soil backend, the material and its coupling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import tyro

from softtrack.soil.mpm import MPMConfig
from softtrack.soil.surrogate import SurrogateConfig

SOIL_BACKENDS = ("rigid", "surrogate", "mpm")


def check_device(device: str) -> None:
    """Refuse a --device that names no device of this machine (cpu, cuda, cuda:N)."""
    import re

    if device == "cpu":
        return
    if not re.fullmatch(r"cuda(:\d+)?", device):
        raise SoilConfigError(f"--device {device!r}: use cpu, cuda or cuda:N")
    import torch

    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    k = int(device.partition(":")[2] or 0)
    if k >= n:
        raise SoilConfigError(f"--device {device}: this machine has {n} CUDA device{'s' if n != 1 else ''}"
                              + ("" if torch.version.cuda else " (this PyTorch build has no CUDA)"))


@dataclass(frozen=True)
class SoilConfig:
    """Ground under the robots (report section 4): rigid everywhere, or open pits of sand and mud
    simulated by the fast surrogate or by Newton implicit MPM."""
    backend: Annotated[Literal["rigid", "surrogate", "mpm"], tyro.conf.arg(name="soil", prefix_name=False)] = "rigid"
    """`rigid` (flat rigid ground everywhere), `surrogate` (the fast heightfield soil in open pits) or
    `mpm` (Newton implicit MPM in the same pits)."""
    depth: Annotated[float, tyro.conf.arg(name="depth", prefix_name=False)] = 0.14
    """Bed depth (m) of the soil patches, in [0.02, 0.14]."""
    mpm: Annotated[MPMConfig, tyro.conf.arg(name="mpm", prefix_name=False)] = field(default_factory=MPMConfig)
    """Newton implicit-MPM settings (`--soil mpm`); the voxel is --voxel."""
    surrogate: Annotated[SurrogateConfig, tyro.conf.arg(name="surrogate", prefix_name=False)] = field(
        default_factory=SurrogateConfig)
    """Fast heightfield soil surrogate settings (`--soil surrogate`)."""
    corridor_m: Annotated[float, tyro.conf.arg(name="corridor", prefix_name=False)] = 0.0
    """MPM only: simulate only the material within this distance (m) of the reference root path an
    environment was placed on (the path from the clip's start frame, known at placement): fewer particles,
    so a finer voxel fits. 0: the whole patch. Walls bound the corridor inside the material world."""
    device: Annotated[str, tyro.conf.arg(name="device", aliases=("--soil-device",), prefix_name=False)] = "cpu"
    """Device of every part that has one (`cpu`, `cuda`, `cuda:N`): the soil backend's Warp kernels (MPM,
    surrogate) and, in `train` and `evaluate`, the PyTorch teacher mirror, residual and critic. The
    MuJoCo C host and ONNX Runtime (CPU provider) always run on the CPU. Only `cpu` was ever run here
    (no GPU was lent): CUDA devices and --mpm.graph capture are built, never run."""

    def check(self) -> None:
        """Refuse a setting no backend can run, naming the option (an InputError)."""
        from softtrack.terrain.geometry import bed_for_depth

        if self.backend not in SOIL_BACKENDS:
            raise SoilConfigError(f"unknown soil backend {self.backend!r}; choose from {', '.join(SOIL_BACKENDS)}")
        bed_for_depth(self.depth)
        check_device(self.device)
        if self.backend == "mpm":
            from softtrack.soil.mpm import graph_capture

            graph_capture(self.mpm, self.device)  # --mpm.graph on where it cannot run is refused here
        if not (self.corridor_m >= 0 and math.isfinite(self.corridor_m)):
            raise SoilConfigError(f"--corridor must be >= 0 m, got {self.corridor_m}")
        if self.backend == "surrogate":
            from softtrack.soil.surrogate import load_materials

            load_materials(self.surrogate.preset)  # an unknown or broken preset is refused here


from softtrack.errors import InputError  # noqa: E402


class SoilConfigError(InputError):
    """A soil setting that cannot run (unknown backend, bad depth or voxel)."""
