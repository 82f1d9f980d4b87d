"""Gymnasium doors onto the training environment: ``softtrack/G1Track-FAMILY-BACKEND-v0`` per soil family and
backend (``import softtrack.gym`` registers them), a single-environment view, and the rsl_rl adapter
(``softtrack.gym.rsl_rl``). docs/ecosystem.md describes the spaces and info keys."""

from __future__ import annotations

FAMILIES = ("ground", "sand", "mud", "sand_mud", "mixed_rocks")
BACKENDS = ("rigid", "surrogate", "mpm")
TRAIN_FAMILIES = "train"
"""The id family ``train``: EnvConfig's own four training families (ground, sand, mud, sand_mud)."""


def env_id(family: str, backend: str) -> str:
    return f"softtrack/G1Track-{family}-{backend}-v0"


def register_all() -> list[str]:
    """Register every (family, backend) id with gymnasium (idempotent); returns the ids."""
    import gymnasium

    ids = []
    for family in (*FAMILIES, TRAIN_FAMILIES):
        for backend in BACKENDS:
            i = env_id(family, backend)
            if i not in gymnasium.registry:
                gymnasium.register(i, entry_point="softtrack.gym.vector:TrackingSingleEnv",
                                   vector_entry_point="softtrack.gym.vector:TrackingVectorEnv",
                                   kwargs={"family": family, "backend": backend})
            ids.append(i)
    return ids


register_all()
