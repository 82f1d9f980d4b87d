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
