"""The wrench arithmetic of report section 4.3, shared by both soil backends and the coupling:
impulses -> per-link wrenches, ancestor transfer, the free-velocity correction, finite checks."""

from __future__ import annotations

import numpy as np

from softtrack.errors import RunError


class CouplingError(RunError):
    """Non-finite input or output in the coupling; the message names the link and tick."""


def check_finite(what: str, values: np.ndarray, link_names, tick: int, env: int | None = None) -> None:
    v = np.asarray(values)
    if np.isfinite(v).all():
        return
    bad = np.argwhere(~np.isfinite(v.reshape(v.shape[0], -1)).all(axis=-1) if v.ndim > 1 else ~np.isfinite(v))
    link = link_names[int(bad[0][0])] if len(bad) and len(link_names) else "?"
    where = f"env {env}, " if env is not None else ""
    raise CouplingError(f"non-finite {what} for {where}link {link} at tick {tick}")


def impulses_to_wrenches(impulses: np.ndarray, points: np.ndarray, body: np.ndarray, com_world: np.ndarray,
                         dt: float, n_bodies: int) -> np.ndarray:
    """Sum F = J/dt and tau = (p - COM) x F per body (index -1: static, ignored). Returns (n_bodies, 6)."""
    keep = body >= 0
    b, J, p = body[keep], impulses[keep], points[keep]
    F = J / dt
    tau = np.cross(p - com_world[b], F)
    out = np.zeros((n_bodies, 6))
    np.add.at(out, b, np.concatenate([F, tau], axis=1))
    return out


def transfer_to_ancestor(wrench: np.ndarray, com_world: np.ndarray, host_of: np.ndarray,
                         host_com_world: np.ndarray, n_host: int) -> np.ndarray:
    """Move each child wrench (about its own COM) to its host ancestor's COM: F kept, tau + (c - C) x F."""
    out = np.zeros((n_host, 6))
    F = wrench[:, :3]
    arm = com_world - host_com_world[host_of]
    moved = np.concatenate([F, wrench[:, 3:] + np.cross(arm, F)], axis=1)
    np.add.at(out, host_of, moved)
    return out


def free_velocity(lin_vel: np.ndarray, ang_vel: np.ndarray, prev_wrench: np.ndarray, mass: np.ndarray,
                  inv_inertia_world: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Remove the previous tick's soil-force velocity increment (isolated link mass and inertia).

    v_free = v - dt F / m,  w_free = w - dt I^-1 tau  (I^-1 in world axes).
    """
    dv = dt * prev_wrench[:, :3] / mass[:, None]
    dw = dt * np.einsum("nij,nj->ni", inv_inertia_world, prev_wrench[:, 3:])
    return lin_vel - dv, ang_vel - dw


def world_inverse_inertia(body_quat_wxyz: np.ndarray, inertia_principal: np.ndarray,
                          inertia_quat_wxyz: np.ndarray) -> np.ndarray:
    """R I^-1 R^T with R the world orientation of each body's principal inertia frame."""
    from softtrack.rotations import quat_mul, quat_to_matrix

    R = quat_to_matrix(quat_mul(body_quat_wxyz, inertia_quat_wxyz))
    return np.einsum("nij,nj,nkj->nik", R, 1.0 / inertia_principal, R)
