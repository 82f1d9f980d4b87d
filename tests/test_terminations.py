"""Episode-end rules of report section 8 on constructed states."""

import numpy as np
import pytest

from softtrack.env import terminations as T
from softtrack.rotations import quat_from_rpy

CFG = T.TerminationConfig()
DT = 0.02


def _run_height(errors, start_age=0.0):
    term = T.AnchorPosTermination(1, CFG)
    out = []
    for k, e in enumerate(errors):
        age = np.array([start_age + (k + 1) * DT])
        out.append(bool(term(np.array([[0, 0, 0.8 + e]]), np.array([[0, 0, 0.8]]), age, DT)[0]))
    return out


def test_height_sustained_after_grace():
    # 0.35 m error from the start: grace 0.2 s, then 0.30 s sustained -> fails at age 0.50 s (step 25)
    fails = _run_height([0.35] * 40)
    assert fails.index(True) + 1 == 25
    # 0.29 m never fails
    assert not any(_run_height([0.29] * 100))


def test_height_dip_resets_counter():
    seq = [0.35] * 10 + [0.1] + [0.35] * 14  # after grace: 10 steps over, dip, 14 over (< 15 needed)
    assert not any(_run_height(seq, start_age=1.0))
    assert any(_run_height(seq + [0.35], start_age=1.0))


def test_height_immediate_and_nonfinite():
    assert _run_height([0.61])[0]
    assert not _run_height([0.59])[0]
    term = T.AnchorPosTermination(2, CFG)
    pos = np.array([[np.nan, 0, 0.8], [0, 0, 0.8]])
    assert list(term(pos, np.array([[0, 0, 0.8]] * 2), np.array([0.02, 0.02]), DT)) == [True, False]


def test_orientation_threshold():
    ref = quat_from_rpy(0.0, 0.0, 0.3)[None]
    for angle, fail in ((0.79, False), (0.81, True)):
        q = quat_from_rpy(angle, 0.0, 0.3)[None]
        assert bool(T.anchor_ori_full(q, ref, CFG)[0]) is fail
        assert T.anchor_ori_error_sq(q, ref)[0] == pytest.approx(angle ** 2, rel=1e-6)
    # sign-invariant: -q is the same orientation
    assert not T.anchor_ori_full(-ref, ref, CFG)[0]
    assert T.anchor_ori_full(np.full((1, 4), np.nan), ref, CFG)[0]


def test_tile_boundary_reaching_counts():
    lo, hi = np.array([[-2.0, -2.0]]), np.array([[8.0, 8.0]])
    assert T.tile_boundary(np.array([[8.0, 0.0]]), lo, hi)[0]
    assert T.tile_boundary(np.array([[0.0, -2.0]]), lo, hi)[0]
    assert not T.tile_boundary(np.array([[7.999, 7.999]]), lo, hi)[0]


def test_time_limit_and_reference_end():
    assert list(T.episode_time_limit(np.array([499, 500]), DT, CFG)) == [False, True]
    assert list(T.time_out(np.array([249, 250]), np.array([250, 250]))) == [False, True]


def test_failure_wins_and_kinds_stay_apart():
    crit = {"anchor_pos": np.array([True, False, False, False]),
            "anchor_ori_full": np.array([False, False, False, False])}
    ref_end = np.array([True, True, False, False])
    limit = np.array([True, True, True, False])
    end = T.resolve(crit, ref_end, limit)
    assert list(end.failed) == [True, False, False, False]
    assert list(end.reference_end) == [False, True, False, False]
    assert list(end.time_limit) == [False, False, True, False]
    assert list(end.done) == [True, True, True, False]
