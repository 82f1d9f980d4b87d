"""Metrics of report section 11: pooling through squared errors, local body error."""

import numpy as np
import pytest

from softtrack.env import tracking_error as TE
from softtrack.eval import metrics as M
from softtrack.rotations import quat_apply, quat_from_rpy


def _stats(errors):
    s = M.TrackingStats(control_dt=0.02)
    for e in errors:
        s.add_step(e ** 2, (2 * e) ** 2, e)
    return s


def test_pooling_uses_squared_errors_not_mean_of_rmse():
    a = _stats([0.1] * 100)  # RMSE 0.1 over 100 steps
    b = _stats([1.0] * 10)  # RMSE 1.0 over 10 steps
    pooled = M.pool([a, b]).summary()
    want = np.sqrt((100 * 0.01 + 10 * 1.0) / 110)
    assert pooled["root_rmse_m"] == pytest.approx(want)
    assert pooled["planar_velocity_rmse_mps"] == pytest.approx(2 * want)
    mean_of_rmse = (a.summary()["root_rmse_m"] + b.summary()["root_rmse_m"]) / 2
    assert abs(pooled["root_rmse_m"] - mean_of_rmse) > 0.2
    assert pooled["robot_seconds"] == pytest.approx(110 * 0.02)


def test_failure_counts_merge():
    from softtrack.env.terminations import resolve

    s = M.TrackingStats(control_dt=0.02)
    end = resolve({"anchor_pos": np.array([False, True]), "anchor_ori_full": np.array([True, True])},
                  np.array([True, False]), np.array([False, False]))
    s.add_end(end, 0, True, 1.0)
    s.add_end(end, 1, True, 2.0)
    sm = s.summary()
    assert sm["task_failures"] == 2 and sm["failures_by_criterion"]["anchor_ori_full"] == 2
    assert sm["failures_by_criterion"]["anchor_pos"] == 1 and sm["full_references"] == 0
    ok = resolve({"anchor_pos": np.array([False])}, np.array([True]), np.array([False]))
    s.add_end(ok, 0, True, 5.0)
    s.add_end(ok, 0, False, 5.0)  # a reference end that did not start at zero is not a full reference
    assert s.summary()["full_references"] == 1 and s.summary()["reference_ends"] == 2


def test_local_body_error_is_frame_invariant():
    rng = np.random.default_rng(0)
    body = rng.normal(size=(1, 14, 3))
    anchor, q = np.array([[0.0, 0, 0.8]]), quat_from_rpy(0.1, 0.2, 0.3)[None]
    yaw = quat_from_rpy(0, 0, 1.3)[None]
    from softtrack.rotations import quat_mul
    moved = quat_apply(yaw[:, None], body) + np.array([3.0, -1.0, 0])
    err = TE.local_body_error(body, anchor, q, moved, quat_apply(yaw, anchor) + [3.0, -1.0, 0], quat_mul(yaw, q))
    assert err[0] == pytest.approx(0.0, abs=1e-12)
    shifted = body.copy()
    shifted[0, 3] += [0.14, 0, 0]
    assert TE.local_body_error(shifted, anchor, q, body, anchor, q)[0] == pytest.approx(0.01)


def test_action_accounting_decomposes_command_variation_and_skips_resets():
    from softtrack.eval.accounting import action_accounting

    rng = np.random.default_rng(0)
    T, R = rng.normal(size=(6, 2, 29)), 0.1 * rng.normal(size=(6, 2, 29))
    ep = np.zeros((6, 2), int)
    ep[3:, 1] = 1  # env 1 reset between steps 2 and 3
    acc = action_accounting(T, R, ep)
    assert acc["pairs"] == 5 + 4
    a = T + R
    want = sum(((a[k, e] - a[k - 1, e]) ** 2).sum() for e in range(2) for k in range(1, 6) if ep[k, e] == ep[k - 1, e])
    assert acc["total"] == pytest.approx(want)
    assert acc["clip_remainder"] == pytest.approx(0.0, abs=1e-9)
    assert acc["teacher_part"] + acc["residual_part"] + acc["cross_term"] == pytest.approx(want)
    big = T.copy()
    big[2, 0, 0] = 50.0  # the +-20 clip is active: the remainder shows it
    assert abs(action_accounting(big, R, ep)["clip_remainder"]) > 1.0


def test_every_summary_field_of_a_pool_by_hand():
    """Two clips' sums with every kind of episode end, pooled: each field of the summary against the value
    written out here (failures and their criteria, reference ends with and without a full reference and 1 s of
    contact, time limits, ages, tilts, contact time, the mean local body error, robot seconds)."""
    from softtrack.env.terminations import resolve

    def end(crit, ref_end, time_limit):
        return resolve({"anchor_pos": np.array(crit[0]), "anchor_ori_full": np.array(crit[1])},
                       np.array(ref_end), np.array(time_limit))

    a, b = M.TrackingStats(control_dt=0.02), M.TrackingStats(control_dt=0.02)
    for e in (0.1, 0.3):
        a.add_step(e ** 2, 4 * e ** 2, e)
    for e in (0.2, 0.2, 0.5):
        b.add_step(e ** 2, 0.0, 2 * e)
    a.add_end(end(([True], [False]), [False], [False]), 0, True, 1.25, tilt_rad=0.5)  # a failure, anchor_pos
    a.add_end(end(([False], [False]), [True], [False]), 0, True, 5.0, contact_s=1.0)  # full reference, contact
    b.add_end(end(([False], [False]), [True], [False]), 0, True, 4.0, contact_s=0.5)  # full reference, little contact
    b.add_end(end(([False], [False]), [True], [False]), 0, False, 3.0, contact_s=2.0)  # a reference end, not full
    b.add_end(end(([False], [False]), [True], [False]), 0, True, 6.0, contact_s=3.0)  # full reference, contact
    b.add_end(end(([False], [False]), [True], [False]), 0, True, 6.0, contact_s=1.0 - 5e-10)  # 1 s as summed
    b.add_end(end(([False], [False]), [False], [True]), 0, True, 10.0)  # a time limit
    b.add_end(end(([True], [True]), [False], [False]), 0, False, 0.5, tilt_rad=1.0)  # a failure, both criteria
    b.add_end(end(([False], [False]), [False], [False]), 0, True, 1.0)  # not an end: nothing counted
    b.soil_contact_s, a.soil_contact_s = 0.7, 0.3
    s = M.pool([a, b]).summary()
    n = 5
    assert s["control_steps"] == n and s["robot_seconds"] == pytest.approx(n * 0.02)
    assert s["root_rmse_m"] == pytest.approx(np.sqrt((0.01 + 0.09 + 0.04 + 0.04 + 0.25) / n))
    assert s["planar_velocity_rmse_mps"] == pytest.approx(np.sqrt(4 * (0.01 + 0.09) / n))
    assert s["mean_local_body_error_m"] == pytest.approx((0.1 + 0.3 + 0.4 + 0.4 + 1.0) / n)
    assert s["task_failures"] == 2 and s["failures_by_criterion"]["anchor_pos"] == 2
    assert s["failures_by_criterion"]["anchor_ori_full"] == 1
    assert s["reference_ends"] == 5 and s["full_references"] == 4 and s["full_references_with_contact"] == 3
    assert s["time_limits"] == 1 and s["episodes_ended"] == 8
    assert s["failure_ages_s"] == [1.25, 0.5] and s["failure_tilts_rad"] == [0.5, 1.0]
    assert s["soil_contact_s"] == pytest.approx(1.0)
    assert s["failure_ages_s"] == [round(x, 4) for x in (1.25, 0.5)]
    c = M.TrackingStats(control_dt=0.02)
    c.add_end(end(([False], [False]), [False], [False]), 0, True, 0.12345678)
    c.failure_ages_s.append(0.12345678)
    c.failure_tilts_rad.append(0.12345678)
    assert c.summary()["failure_ages_s"] == [0.1235] and c.summary()["failure_tilts_rad"] == [0.1235]
    empty = M.TrackingStats(control_dt=0.02).summary()
    assert np.isnan(empty["root_rmse_m"]) and np.isnan(empty["mean_local_body_error_m"])
