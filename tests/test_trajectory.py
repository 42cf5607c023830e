"""Logistic SE(3) interpolation and the Figure 6 program (eq. 33-36)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_swing.control.trajectory import (
    LoadingProgram,
    around_axis,
    around_axis_length,
    beta,
    interpolate,
)
from drake_swing.math.so3 import so3_exp, so3_log

T1 = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.1, -0.2, -0.45])
T2 = RigidTransform(RollPitchYaw(0.1, 0.2, -0.4).ToRotationMatrix(), [0.15, -0.05, -0.45])


def test_beta_is_an_s_curve_from_0_to_1():
    s = np.linspace(0.0, 1.0, 1001)
    b = beta(s, 10.0)
    assert b[0] == pytest.approx(0.0, abs=1e-15) and b[-1] == pytest.approx(1.0, abs=1e-15)
    assert np.all(np.diff(b) > 0)
    slope = np.gradient(b, s)
    assert slope[0] < 0.1 and slope[-1] < 0.1 and slope[500] > 2.0
    np.testing.assert_allclose(b + b[::-1], 1.0, atol=1e-12)  # symmetric about s = 1/2
    with pytest.raises(ValueError, match="k = 0"):
        beta(s, 0.0)


def test_interpolation_hits_the_end_poses():
    for s, T in ((0.0, T1), (1.0, T2)):
        np.testing.assert_allclose(interpolate(T1, T2, s).GetAsMatrix4(), T.GetAsMatrix4(),
                                   atol=1e-12)
    with pytest.raises(ValueError, match="must be in"):
        interpolate(T1, T2, 1.5)


def test_interpolation_is_the_geodesic_scaled_by_beta():
    w = so3_log(T1.rotation().inverse() @ T2.rotation())
    for s in (0.1, 0.37, 0.5, 0.9):
        b = float(beta(s))
        X = interpolate(T1, T2, s)
        w_s = so3_log(T1.rotation().inverse() @ X.rotation())
        np.testing.assert_allclose(w_s, b * w, atol=1e-12)
        np.testing.assert_allclose(X.translation(),
                                   T1.translation() + b * (T2.translation() - T1.translation()),
                                   atol=1e-12)


def test_exp_log_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.uniform(-1.5, 1.5, 3)
        np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-12)
    np.testing.assert_array_equal(so3_exp(np.zeros(3)).matrix(), np.eye(3))


def test_program_timing_is_eq_36():
    program = LoadingProgram(15.0, 5.0, 5.0)
    assert program.t_end == 30.0
    for t, s in ((0.0, 0.0), (14.9, 0.0), (15.0, 0.0), (17.5, 0.5), (20.0, 1.0), (24.9, 1.0),
                 (25.0, 1.0), (27.5, 0.5), (29.999, 0.0002), (30.0, 0.0)):
        assert program.s(t) == pytest.approx(s, abs=1e-9), t
    assert not program.in_step4(14.99) and program.in_step4(15.0) and not program.in_step4(30.0)
    with pytest.raises(ValueError, match="t_move"):
        LoadingProgram(15.0, 0.0, 5.0)


def test_program_reference_is_continuous():
    program = LoadingProgram(15.0, 5.0, 5.0)
    start = RigidTransform(RotationMatrix.MakeXRotation(-0.2), [0.0, -0.3, -0.4])
    times = np.arange(-1.0, 31.0, 0.004)
    p = np.array([program.X_BE(t, start, T1, T2).translation() for t in times])
    # Peak speed is ~0.08 m/s (0.3 mm per 4 ms step); a jump between phases would be cm.
    assert np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) < 5e-4
    np.testing.assert_allclose(program.X_BE(15.0, start, T1, T2).translation(),
                               T1.translation(), atol=1e-12)
    np.testing.assert_allclose(program.X_BE(20.0, start, T1, T2).translation(),
                               T2.translation(), atol=1e-12)


def test_the_way_round_an_axis_keeps_its_distance_and_ends_at_the_poses():
    p_WO = np.array([0.0, 0.55, 1.65])
    X_WA = RigidTransform(RollPitchYaw(0.3, -0.2, 1.0), p_WO + [0.6, -0.3, -0.5])
    X_WC = RigidTransform(RollPitchYaw(-0.1, 0.4, -0.7), p_WO + [-0.2, -0.65, -0.4])
    np.testing.assert_allclose(around_axis(X_WA, X_WC, p_WO, 0.0).GetAsMatrix4(),
                               X_WA.GetAsMatrix4(), atol=1e-12)
    np.testing.assert_allclose(around_axis(X_WA, X_WC, p_WO, 1.0).GetAsMatrix4(),
                               X_WC.GetAsMatrix4(), atol=1e-12)
    path = [around_axis(X_WA, X_WC, p_WO, s).translation() for s in np.linspace(0, 1, 201)]
    radius = np.hypot(*(np.array(path) - p_WO)[:, :2].T)
    r_a, r_c = radius[0], radius[-1]
    assert np.all(radius >= min(r_a, r_c) - 1e-12) and np.all(radius <= max(r_a, r_c) + 1e-12)
    # A straight line between the two cuts in towards the axis.
    chord = [(1 - s) * X_WA.translation() + s * X_WC.translation() for s in np.linspace(0, 1, 201)]
    assert np.min(np.hypot(*(np.array(chord) - p_WO)[:, :2].T)) < min(r_a, r_c) - 0.1
    # The shorter way round (the ends are 79 deg apart) and the length bound.
    angle = np.unwrap(np.arctan2(*(np.array(path) - p_WO)[:, 1::-1].T))
    assert abs(angle[-1] - angle[0]) < np.pi
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    bound = around_axis_length(X_WA, X_WC, p_WO)
    assert steps.sum() <= bound + 1e-9
    assert np.max(steps) * 200 <= bound + 1e-9  # and of the speed anywhere on it
