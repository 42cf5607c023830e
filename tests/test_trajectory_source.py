"""The trajectory source: Figure 6 program through the predicted trolley pose (eq. 33-36)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_swing.control.trajectory import LoadingProgram
from drake_swing.estimation import pendulum
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.trolley import load_geometry
from drake_swing.systems.trajectory_source import ProgramSetup, TrajectorySource, hook_poses

P_WP = np.array([0.0, 0.55, 1.65])
THETA = np.array([0.0, 0.0, 0.9])
LOOKAHEAD = 0.04
X_WE_HOME = RigidTransform(RotationMatrix(np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])),
                           [0.0, 0.3, 1.1])


def _setup():
    hook = load_geometry().hook("hook_ur")
    T1, T2 = hook_poses(hook, 0.06, 0.04)
    return ProgramSetup(LoadingProgram(4.0, 2.0, 1.0), 1.0, T1, T2, 10.0, X_WE_HOME, P_WP)


def _dut(x):
    dut = TrajectorySource(_setup(), 0.008, LOOKAHEAD)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("x_predicted").FixValue(context, x)
    dut.GetInputPort("theta").FixValue(context, THETA)
    return dut, context


def _start(dut, context, t):
    """Runs the periodic update at time t (the start), as the Simulator would."""
    from pydrake.systems.analysis import Simulator

    context.SetTime(t - 0.004)
    Simulator(dut, context).AdvanceTo(t + 1e-6)


def test_hook_poses_put_the_bore_on_the_hook_axis():
    hook = load_geometry().hook("hook_ur")
    T1, T2 = hook_poses(hook, 0.06, 0.04)
    axis = (hook.p_B - hook.q_B) / hook.length
    np.testing.assert_allclose(T1.rotation().matrix()[:, 2], axis, atol=1e-12)
    np.testing.assert_allclose(T1.translation(), hook.q_B - 0.06 * axis, atol=1e-12)
    np.testing.assert_allclose(T2.translation(), hook.q_B + 0.04 * axis, atol=1e-12)
    np.testing.assert_allclose(T1.rotation().matrix(), T2.rotation().matrix())


def test_holds_home_before_tracking_and_is_continuous_at_the_start():
    x = np.array([0.02, 0.05, 0.0, 0.1, -0.05, 0.0])
    dut, context = _dut(x)
    context.SetTime(0.5)
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), X_WE_HOME.GetAsMatrix4())
    np.testing.assert_array_equal(dut.GetOutputPort("V_WE_desired").Eval(context), 0.0)
    assert dut.GetOutputPort("program").Eval(context)[0] == 1
    _start(dut, context, 1.0)
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    # Tracking starts from where the tool is: only the program's first lookahead differs.
    assert np.linalg.norm(X.translation() - X_WE_HOME.translation()) < 1e-3
    assert dut.GetOutputPort("program").Eval(context)[0] == 3


def test_desired_pose_is_the_predicted_trolley_pose_times_the_program():
    x = np.array([0.02, 0.05, 0.01, 0.0, 0.0, 0.0])
    dut, context = _dut(x)
    _start(dut, context, 1.0)
    setup = _setup()
    X_BE_start = dut.X_BE_start(context)
    X_WB = RigidTransform(RotationMatrix(rotation_xyz(x[:3])), P_WP)
    np.testing.assert_allclose((X_WB @ X_BE_start).GetAsMatrix4(), X_WE_HOME.GetAsMatrix4(),
                               atol=1e-12)
    for t in (2.0, 5.5, 6.0, 7.2):
        context.SetTime(t)
        X = dut.GetOutputPort("X_WE_desired").Eval(context)
        expected = X_WB @ setup.program.X_BE(t + LOOKAHEAD - 1.0, X_BE_start, setup.T1,
                                             setup.T2)
        np.testing.assert_allclose(X.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-12)
    context.SetTime(5.0 - LOOKAHEAD + 1.0 + 2.0)  # s = 1 in step 4: hook in the bore
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.translation(), (X_WB @ setup.T2).translation(), atol=1e-12)


def test_feed_forward_matches_the_motion_of_the_reference():
    # A swinging trolley: the feed-forward equals differences of the reference along the
    # model's own motion, evaluated by integrating the pendulum.
    x = np.array([0.03, -0.02, 0.0, 0.15, 0.1, 0.0])
    dut, context = _dut(x)
    _start(dut, context, 1.0)
    t, h = 5.3, 1e-4
    context.SetTime(t)
    V = dut.GetOutputPort("V_WE_desired").Eval(context).copy()
    A = dut.GetOutputPort("A_WE_desired").Eval(context).copy()
    positions = []
    for tau in (-h, 0.0, h):
        xt = pendulum.step(x, THETA, abs(tau), 8) if tau > 0 else (
            pendulum.step(x * [1, 1, 1, -1, -1, -1], THETA, h, 8) * [1, 1, 1, -1, -1, -1]
            if tau < 0 else x)
        dut.GetInputPort("x_predicted").FixValue(context, xt)
        context.SetTime(t + tau)
        positions.append(dut.GetOutputPort("X_WE_desired").Eval(context).translation().copy())
    v_fd = (positions[2] - positions[0]) / (2 * h)
    a_fd = (positions[2] - 2 * positions[1] + positions[0]) / h**2
    np.testing.assert_allclose(V[3:], v_fd, rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(A[3:], a_fd, rtol=0.02, atol=2e-3)
    assert np.linalg.norm(V[3:]) > 0.01


def test_vertical_hook_rejected():
    from drake_swing.math.trolley import Bar

    with pytest.raises(ValueError, match="vertical"):
        hook_poses(Bar("h", np.zeros(3), np.array([0.0, 0.0, -0.1])), 0.05, 0.02)
