"""Coupling math of report section 4.3 on constructed inputs (no engine needed)."""

import numpy as np
import pytest

from softtrack.rotations import quat_from_rpy, quat_to_matrix
from softtrack.soil import coupling as C
from softtrack.soil import wrenches as Wr


def test_impulses_to_wrenches():
    J = np.array([[0, 0, 1.0], [0, 0, 2.0], [5.0, 0, 0], [1.0, 1.0, 1.0]])
    p = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [9, 9, 9]])
    body = np.array([0, 0, 1, -1])  # the last one is a static collider: ignored
    com = np.array([[0.0, 0, 0], [0, 0, 0.5]])
    W = Wr.impulses_to_wrenches(J, p, body, com, dt=0.005, n_bodies=2)
    assert np.allclose(W[0, :3], [0, 0, 600.0])
    want_tau0 = np.cross([1.0, 0, 0], [0, 0, 200.0]) + np.cross([0, 1.0, 0], [0, 0, 400.0])
    assert np.allclose(W[0, 3:], want_tau0)
    assert np.allclose(W[1], np.r_[[1000.0, 0, 0], np.cross([0, 0, 0.5], [1000.0, 0, 0])])


def test_transfer_to_ancestor_adds_moment_arm():
    w = np.array([[0, 0, 10.0, 1.0, 0, 0], [0, 0, 5.0, 0, 0, 0]])
    com_child = np.array([[0.2, 0, 0], [0, 0.1, 0]])
    host_com = np.array([[0.0, 0, 0]])
    out = Wr.transfer_to_ancestor(w, com_child, np.array([0, 0]), host_com, 1)
    assert np.allclose(out[0, :3], [0, 0, 15.0])
    assert np.allclose(out[0, 3:], [1.0, 0, 0] + np.cross([0.2, 0, 0], [0, 0, 10.0]) + np.cross([0, 0.1, 0], [0, 0, 5.0]))
    # the same point force gives the same net wrench about the host COM either way
    F, p = np.array([3.0, -1.0, 2.0]), np.array([0.4, 0.3, -0.2])
    child = np.r_[F, np.cross(p - com_child[0], F)][None]
    moved = Wr.transfer_to_ancestor(child, com_child[:1], np.array([0]), host_com, 1)
    assert np.allclose(moved[0, 3:], np.cross(p, F))


def test_free_velocity_removes_previous_increment():
    m = np.array([2.0])
    q = quat_from_rpy(0.3, -0.2, 1.0)[None]
    principal, iq = np.array([[0.1, 0.2, 0.3]]), np.array([[1.0, 0, 0, 0]])
    inv_world = Wr.world_inverse_inertia(q, principal, iq)
    R = quat_to_matrix(q)[0]
    assert np.allclose(inv_world[0], R @ np.diag(1 / principal[0]) @ R.T)
    v, w = np.array([[0.1, 0, -0.2]]), np.array([[0.0, 1.0, 0]])
    W = np.array([[0, 0, 40.0, 0.01, 0, 0]])
    vf, wf = Wr.free_velocity(v, w, W, m, inv_world, 0.005)
    assert np.allclose(vf, v - 0.005 * np.array([0, 0, 20.0]))
    assert np.allclose(wf, w - 0.005 * inv_world[0] @ W[0, 3:])


def test_finite_checks_name_link_and_tick():
    vals = np.zeros((3, 6))
    vals[2, 4] = np.nan
    with pytest.raises(Wr.CouplingError, match="env 1, link right_foot at tick 17"):
        Wr.check_finite("returned wrench", vals, ["pelvis", "left_foot", "right_foot"], 17, env=1)
    Wr.check_finite("ok", np.zeros((3, 6)), ["a", "b", "c"], 0)


def test_undesired_contacts_counts_a_body_once():
    host = np.array([[6.0, 0.0, 7.0, 0.0]])
    mat = np.array([[9.0, 6.0, 0.0, 1.0]])
    sel = np.array([True, True, False, True])
    assert C.undesired_contacts(host, mat, sel)[0] == 2  # body 0 in both sources counts once; body 2 exempt


def test_articulated_effective_mass_exceeds_isolated_link(g1_model):
    import mujoco

    model, spec = g1_model
    d = mujoco.MjData(model)
    d.qpos[2] = 0.8
    d.qpos[3] = 1.0
    mujoco.mj_forward(model, d)
    b = model.body("left_ankle_roll_link").id
    m_eff = C.articulated_vertical_effective_mass(model, d, b)
    assert m_eff > model.body_mass[b] * 2  # the whole leg and trunk resist a vertical push
    assert m_eff < model.body_subtreemass[1]
