"""The trajectory source: Figure 6 program through the predicted trolley pose (eq. 33-36)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_swing.control.trajectory import LoadingProgram
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.trolley import TrolleyReach, load_geometry
from drake_swing.systems.predictor import integrate
from drake_swing.systems.trajectory_source import ProgramSetup, TrajectorySource, hook_poses

P_WP = np.array([0.0, 0.55, 1.65])
THETA = np.array([0.0, 0.0, 0.9, 1.0])  # the estimator's theta port: the point mass
THETA_RIGID = np.array([0.0, 0.05, 0.65, 0.2])  # a rigid body with a 20 % load
LOOKAHEAD = 0.04
X_WE_HOME = RigidTransform(RotationMatrix(np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])),
                           [0.0, 0.3, 1.1])


def _setup():
    hook = load_geometry().hook("hook_ur")
    T1, T2 = hook_poses(hook, 0.06, 0.04)
    return ProgramSetup(LoadingProgram(4.0, 2.0, 1.0), 1.0, T1, T2, 10.0, X_WE_HOME, P_WP)


def _dut(x, theta=THETA):
    dut = TrajectorySource(_setup(), 0.008, LOOKAHEAD)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("x_predicted").FixValue(context, x)
    dut.GetInputPort("theta").FixValue(context, theta)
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


@pytest.mark.parametrize("theta", [THETA, THETA_RIGID], ids=["point_mass", "rigid_body"])
def test_feed_forward_matches_the_motion_of_the_reference(theta):
    # A swinging, turning trolley: the feed-forward equals differences of the reference along
    # the model's own motion (the one the theta port selects), evaluated by integrating it.
    x = np.array([0.03, -0.02, 0.1, 0.15, 0.1, 0.2])
    dut, context = _dut(x, theta)
    _start(dut, context, 1.0)
    t, h = 5.3, 1e-4
    context.SetTime(t)
    V = dut.GetOutputPort("V_WE_desired").Eval(context).copy()
    A = dut.GetOutputPort("A_WE_desired").Eval(context).copy()
    positions = []
    for tau in (-h, 0.0, h):
        xt = integrate(x, theta, abs(tau)) if tau > 0 else (
            integrate(x * [1, 1, 1, -1, -1, -1], theta, h) * [1, 1, 1, -1, -1, -1]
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


# Safety: go / no-go, abort and retreat (drake_swing.systems.estimate_monitor gives `health`).


def _safe_dut(healthy, go_timeout_s=2.0, blend_s=0.5, max_retries=0,
              approach_front_m=-np.inf, home_wait_s=0.0, **setup_values):
    """A trajectory source with safety on; `healthy(t)` drives its health input;
    `setup_values`: further ProgramSetup fields."""
    from dataclasses import replace

    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    class Health(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("health", 9, lambda c, o: o.SetFromVector(
                [float(healthy(c.get_time())), 0.0 if healthy(c.get_time()) else 4.0,
                 0.0, 0.1, 0.3, 1.0, np.inf, 1.0, 2.0]))

    setup = replace(_setup(), safety=True, go_timeout_s=go_timeout_s, blend_s=blend_s,
                    max_retries=max_retries, retry_healthy_s=1.0,
                    approach_front_m=approach_front_m, home_wait_s=home_wait_s,
                    **setup_values)
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", TrajectorySource(setup, 0.008, LOOKAHEAD))
    source = builder.AddSystem(Health())
    builder.Connect(source.get_output_port(), dut.GetInputPort("health"))
    diagram = builder.Build()
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_mutable_context())
    dut.GetInputPort("x_predicted").FixValue(context, np.array([0.02, 0.05, 0.0, 0.0, 0.0, 0.0]))
    dut.GetInputPort("theta").FixValue(context, THETA)
    return dut, context, simulator, setup


def test_no_go_holds_home_until_healthy():
    dut, context, simulator, _ = _safe_dut(lambda t: t >= 1.5)
    simulator.AdvanceTo(1.4)
    s = dut.program_state(context)
    assert s.mode == 1.0 and s.X_BE_start is None  # waiting
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), X_WE_HOME.GetAsMatrix4())
    simulator.AdvanceTo(1.6)
    s = dut.program_state(context)
    assert s.mode == 2.0 and 1.5 <= s.t0 <= 1.508 + 1e-9  # the program starts late, from 0


def test_no_healthy_estimate_before_the_timeout_aborts_at_home():
    dut, context, simulator, _ = _safe_dut(lambda t: False, go_timeout_s=1.0)
    simulator.AdvanceTo(2.5)
    s = dut.program_state(context)
    assert s.mode == 4.0 and 2.0 <= s.t_abort <= 2.016 and np.isnan(s.t0)
    assert dut.GetOutputPort("status").Eval(context)[0] == 4.0
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), X_WE_HOME.GetAsMatrix4())


def test_no_go_while_the_turned_trolley_puts_home_behind_its_plane():
    """Home is 0.25 m in front of the trolley's plane at yaw 0; turned 90 deg on its hook the
    trolley has it beside its plane, and the approach, a line in B, would cross the frame."""
    dut, context, simulator, _ = _safe_dut(lambda t: True, go_timeout_s=2.0,
                                           approach_front_m=0.12)
    port = dut.GetInputPort("x_predicted")
    port.FixValue(context, np.radians([0.0, 0.0, 90.0, 0.0, 0.0, 0.0]))
    simulator.AdvanceTo(1.5)
    assert dut.program_state(context).mode == 1.0  # healthy, but waiting
    port.FixValue(context, np.radians([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]))  # facing the robot
    simulator.AdvanceTo(1.6)
    s = dut.program_state(context)
    assert s.mode == 2.0 and 1.5 <= s.t0 <= 1.508 + 1e-9
    # Turned away until the timeout: a no-go at home that names the reason.
    dut, context, simulator, _ = _safe_dut(lambda t: True, go_timeout_s=1.0,
                                           approach_front_m=0.12)
    dut.GetInputPort("x_predicted").FixValue(context, np.radians([0, 0, -80.0, 0, 0, 0]))
    simulator.AdvanceTo(2.5)
    s = dut.program_state(context)
    assert s.mode == 4.0 and np.isnan(s.t0) and "would cross the trolley" in s.blocked


def test_an_abort_in_step_4_retraces_the_way_in_then_goes_home():
    # Healthy until 5.5 s: tracking from 1 s, approach 4 s, insertion 5-7 s (s = 0.25 at 5.5).
    dut, context, simulator, setup = _safe_dut(lambda t: t < 5.5, retreat_speed_factor=2.0,
                                               exit_speed_factor=4.0)
    simulator.AdvanceTo(5.49)
    assert dut.in_step4(context, 5.49)
    simulator.AdvanceTo(5.52)
    s = dut.program_state(context)
    assert s.mode == 3.0 and 5.5 <= s.t_abort <= 5.508
    assert not dut.in_step4(context, 5.52) and dut.in_step4(context, 5.49)
    s_abort = setup.program.s(s.tau_abort)
    # Out of the hook at the exit's speed, back along the approach at the retreat's.
    t_out = s_abort * setup.program.t_move / 4.0
    t_back = setup.program.t_approach / 2.0
    # Back along the insertion to T1, along the approach to X_BE_start, then home in W.
    X_BE, home = dut.reference_X_BE(context, s.t_abort + 0.5 * t_out)
    from drake_swing.control.trajectory import interpolate

    expected = interpolate(setup.T1, setup.T2, 0.5 * s_abort, setup.steepness)
    np.testing.assert_allclose(X_BE.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-12)
    assert home == 0.0
    X_BE, _ = dut.reference_X_BE(context, s.t_abort + t_out + 1e-9)
    np.testing.assert_allclose(X_BE.translation(), setup.T1.translation(), atol=1e-6)
    X_BE, home = dut.reference_X_BE(context, s.t_abort + t_out + t_back + 1e-9)
    np.testing.assert_allclose(X_BE.GetAsMatrix4(), s.X_BE_start.GetAsMatrix4(), atol=1e-6)
    assert home < 0.01
    # Deeper than the tip of the hook the retreat moves only along the hook's axis.
    axis = setup.T1.rotation().matrix()[:, 2]
    for r in np.linspace(0.0, t_out, 7):
        p = dut.reference_X_BE(context, s.t_abort + r)[0].translation() - setup.T1.translation()
        assert np.linalg.norm(p - (p @ axis) * axis) < 1e-9
    simulator.AdvanceTo(s.t_abort + t_out + t_back + setup.blend_s + 0.1)
    assert dut.program_state(context).mode == 4.0
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), X_WE_HOME.GetAsMatrix4(), atol=1e-12)


def _home_at(dut, setup, s):
    """When the retreat of `s` reaches home with the way home open (to within one update:
    the blend home starts at the first update that finds the retreat back at X_BE_start)."""
    return s.t_abort + dut._retreat_hold_after(s.tau_abort) + setup.blend_s


def test_the_retreat_waits_in_front_of_a_turned_trolley_until_the_way_home_is_open():
    """Turned 90 deg on its hook while the robot was in it, the trolley has home beside its
    plane: the blend home, a line in W, would cross the frame, so the retreat holds X_BE_start
    in B until the trolley faces the robot again (or home_wait_s has passed)."""
    for home_wait_s, face_again_s in ((10.0, 1.5), (1.0, None)):
        dut, context, simulator, setup = _safe_dut(lambda t: t < 5.5, approach_front_m=0.12,
                                                   home_wait_s=home_wait_s)
        simulator.AdvanceTo(5.52)
        s = dut.program_state(context)
        assert s.mode == 3.0
        back = s.t_abort + dut._retreat_hold_after(s.tau_abort)  # at X_BE_start again
        port = dut.GetInputPort("x_predicted")
        turned = np.radians([0.0, 0.0, 90.0, 0.0, 0.0, 0.0])
        port.FixValue(context, turned)
        simulator.AdvanceTo(back + setup.blend_s + 0.2)  # home by now were the way open
        assert dut.program_state(context).mode == 3.0
        assert np.isnan(dut.home_wait_s(dut.program_state(context)))
        X_BE, home = dut.reference_X_BE(context, context.get_time() + LOOKAHEAD)
        np.testing.assert_array_equal(X_BE.GetAsMatrix4(), s.X_BE_start.GetAsMatrix4())
        assert home == 0.0
        X_WB = RigidTransform(RotationMatrix(rotation_xyz(turned[:3])), P_WP)
        np.testing.assert_allclose(dut.GetOutputPort("X_WE_desired").Eval(context).GetAsMatrix4(),
                                   (X_WB @ s.X_BE_start).GetAsMatrix4(), atol=1e-9)
        if face_again_s is not None:
            simulator.AdvanceTo(back + face_again_s)
            port.FixValue(context, np.radians([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]))
        simulator.AdvanceTo(back + home_wait_s + setup.blend_s + 0.1)
        end = dut.program_state(context)
        # Seen open at an update, the blend starts at the reference's time, LOOKAHEAD ahead.
        wait = home_wait_s if face_again_s is None else face_again_s + LOOKAHEAD
        assert end.mode == 4.0 and dut.home_wait_s(end) == pytest.approx(wait, abs=0.009)
        assert dut.finished(context) == pytest.approx(back + wait + setup.blend_s, abs=0.009)
        X = dut.GetOutputPort("X_WE_desired").Eval(context)
        np.testing.assert_allclose(X.GetAsMatrix4(), X_WE_HOME.GetAsMatrix4(), atol=1e-12)


# The station's home (scenario defaults): 0.67 m from the pivot's vertical, the bore level
# and turned 39.8 deg from W's x axis towards its y axis.
_C, _S = np.cos(np.radians(39.8)), np.sin(np.radians(39.8))
X_WE_STATION_HOME = RigidTransform(
    RotationMatrix(np.column_stack([[_S, -_C, 0.0], [0.0, 0.0, -1.0], [_C, _S, 0.0]])),
    [0.500, 0.100, 1.200])


def _reach(X_WE, setup):
    """The mouth's and the tube's far end's least distance from the bars' reach."""
    return min(setup.reach.distance(X_WE.translation() - d * X_WE.rotation().col(2) - P_WP)[0]
               for d in (0.0, 0.15))


def test_the_retreat_goes_home_round_the_trolley_once_clear_of_its_reach():
    """Back along the approach in B until the tube, and the way round the pivot's vertical
    from there to home, keep the margin from wherever a bar can reach; then home in W."""
    home = X_WE_STATION_HOME
    geometry = load_geometry()
    dut, context, simulator, setup = _safe_dut(
        lambda t: t < 5.5, X_WE_home=home,
        reach=TrolleyReach.of(geometry.bar_points_B(), np.radians(25.0)), reach_margin_m=0.04,
        home_speed_m_s=0.2)
    assert _reach(home, setup) > 0.04  # home itself is clear
    simulator.AdvanceTo(5.52)
    s = dut.program_state(context)
    assert s.mode == 3.0 and s.X_WE_round is None
    hold_at = s.t_abort + dut._retreat_hold_after(s.tau_abort)
    simulator.AdvanceTo(hold_at)
    s = dut.program_state(context)
    # Left the trolley's frame in the way back along the approach, before X_BE_start.
    assert s.X_WE_round is not None and s.t_abort < s.t_home < hold_at and s.round_homes == 1
    assert _reach(s.X_WE_round, setup) >= 0.04
    # An update earlier the reference was still inside the reach (or its way round was).
    X_WB = RigidTransform(RotationMatrix(rotation_xyz([0.02, 0.05, 0.0])), P_WP)
    before = X_WB @ dut._retreat_X_BE(s, s.t_home - 0.008)[0]
    from drake_swing.control.trajectory import around_axis, beta

    assert min(_reach(around_axis(before, home, P_WP, u), setup)
               for u in np.linspace(0, 1, 17)) < 0.04
    # On the way: round the pivot's vertical, never nearer to it than its two ends.
    radius = [np.hypot(*(dut.round_home_X_WE(context, s.t_home + u * s.round_s).translation()
                         - P_WP)[:2]) for u in np.linspace(0.0, 1.0, 21)]
    ends = np.hypot(*(s.X_WE_round.translation() - P_WP)[:2]), np.hypot(*(home.translation()
                                                                          - P_WP)[:2])
    assert min(radius) >= min(ends) - 1e-9
    t = s.t_home + 0.4 * s.round_s
    expected = around_axis(s.X_WE_round, home, P_WP, float(beta(0.4, setup.steepness)))
    np.testing.assert_allclose(dut.round_home_X_WE(context, t).GetAsMatrix4(),
                               expected.GetAsMatrix4(), atol=1e-12)
    simulator.AdvanceTo(max(context.get_time(), s.t_home + s.round_s) + 0.02)
    end = dut.program_state(context)
    assert end.mode == 4.0 and dut.finished(context) == pytest.approx(s.t_home + s.round_s)
    assert dut.home_wait_s(end) == 0.0
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), home.GetAsMatrix4(), atol=1e-9)


def test_the_retreat_keeps_to_the_trolley_frame_while_its_reach_is_too_near():
    # A margin no way home can keep: back to X_BE_start in B and the blend home, as before.
    geometry = load_geometry()
    dut, context, simulator, setup = _safe_dut(
        lambda t: t < 5.5, reach=TrolleyReach.of(geometry.bar_points_B(), np.radians(25.0)),
        reach_margin_m=1.0)
    simulator.AdvanceTo(5.52)
    s = dut.program_state(context)
    simulator.AdvanceTo(_home_at(dut, setup, s) + 0.02)
    end = dut.program_state(context)
    assert end.mode == 4.0 and end.X_WE_round is None and end.round_homes == 0
    assert dut.finished(context) == pytest.approx(_home_at(dut, setup, s), abs=0.009)


def test_after_a_retreat_the_program_starts_again_once_healthy_then_ends():
    # Unhealthy 5.5-7 s: abort in step 4, retreat home, healthy 1 s at home, step 2 again.
    dut, context, simulator, setup = _safe_dut(lambda t: not 5.5 <= t < 7.0, max_retries=1)
    simulator.AdvanceTo(5.52)
    first = dut.program_state(context)
    home = _home_at(dut, setup, first)
    assert first.mode == 3.0 and np.isnan(dut.finished(context))
    simulator.AdvanceTo(home + 0.5)  # home, healthy since 7 s or since home: waiting
    s = dut.program_state(context)
    assert s.mode == 4.0 and not np.isnan(s.healthy_since) and np.isnan(dut.finished(context))
    retry_at = max(home, 7.0) + setup.retry_healthy_s
    # Home within an update of `home`, healthy from the next update on, the retry one later.
    simulator.AdvanceTo(retry_at + 0.03)
    s = dut.program_state(context)
    assert s.mode == 2.0 and s.retries == 1 and retry_at - 0.01 <= s.t0 <= retry_at + 0.025
    assert not s.aborted and s.earlier_aborts[0][0] == first.t_abort
    # The new attempt starts at home, at rest (the blend), not where the first one was.
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_allclose(X.translation(), X_WE_HOME.translation(), atol=1e-3)
    simulator.AdvanceTo(s.t0 + setup.program.t_end + 0.01)
    assert dut.finished(context) == pytest.approx(s.t0 + setup.program.t_end)


def test_retries_are_bounded_and_a_no_go_is_not_retried():
    # Unhealthy from 3 s on: one abort, no retry (never healthy again), finished at home.
    dut, context, simulator, setup = _safe_dut(lambda t: t < 3.0, max_retries=1,
                                               go_timeout_s=1.0)
    simulator.AdvanceTo(3.02)
    home = _home_at(dut, setup, dut.program_state(context))
    simulator.AdvanceTo(home + 1.1)  # past go_timeout_s at home
    assert dut.program_state(context).mode == 4.0
    assert dut.finished(context) == pytest.approx(home, abs=0.008)
    # Flapping health: abort, retry, abort again; then no retry is left.
    dut, context, simulator, setup = _safe_dut(lambda t: (t % 8.0) < 5.5, max_retries=1,
                                               go_timeout_s=5.0)
    simulator.AdvanceTo(30.0)
    s = dut.program_state(context)
    assert s.mode == 4.0 and s.retries == 1 and len(s.earlier_aborts) == 1
    assert not np.isnan(dut.finished(context))
    # A no-go has waited its timeout already.
    dut, context, simulator, _ = _safe_dut(lambda t: t > 2.5, max_retries=3, go_timeout_s=1.0)
    simulator.AdvanceTo(4.0)
    s = dut.program_state(context)
    assert s.mode == 4.0 and np.isnan(s.t0) and s.retries == 0
    assert dut.finished(context) == pytest.approx(s.t_abort)


def test_tracking_starts_at_rest_with_the_blend():
    """With the blend the reference leaves home at zero velocity; without, it jumps to the
    trolley's (the transient the UR5 controller refused)."""
    from dataclasses import replace

    x = np.array([0.02, 0.05, 0.0, 0.1, -0.05, 0.0])  # swinging
    speeds = {}
    for blend in (0.0, 1.0):
        dut = TrajectorySource(replace(_setup(), blend_s=blend), 0.008, LOOKAHEAD)
        context = dut.CreateDefaultContext()
        dut.GetInputPort("x_predicted").FixValue(context, x)
        dut.GetInputPort("theta").FixValue(context, THETA)
        _start(dut, context, 1.0)
        speeds[blend] = np.linalg.norm(dut.GetOutputPort("V_WE_desired").Eval(context)[3:])
    assert speeds[0.0] > 0.05  # m/s: the trolley's motion at once
    assert speeds[1.0] < 0.02 * speeds[0.0]


def test_the_reference_now_is_the_desired_pose_one_look_ahead_earlier():
    """X_WE_desired is the reference LOOKAHEAD ahead; X_WE_reference the one at the context's
    time: with the trolley at rest they are the same pose one look-ahead apart."""
    dut, context = _dut(np.zeros(6))  # at rest at its equilibrium (THETA: the pivot's axis)
    _start(dut, context, 1.0)
    for t in (0.5, 1.3, 3.0, 5.5):  # home, the blend, the approach, the insertion
        context.SetTime(t)
        now = dut.GetOutputPort("X_WE_reference").Eval(context)
        context.SetTime(t - LOOKAHEAD)
        earlier = dut.GetOutputPort("X_WE_desired").Eval(context)
        np.testing.assert_allclose(now.GetAsMatrix4(), earlier.GetAsMatrix4(), atol=1e-12)
    context.SetTime(3.0)
    ahead = dut.GetOutputPort("X_WE_desired").Eval(context).translation()
    assert np.linalg.norm(ahead - dut.GetOutputPort("X_WE_reference").Eval(
        context).translation()) > 1e-4  # the approach moves in the look-ahead


def test_at_home_the_outputs_do_not_read_the_prediction():
    # Before tracking every pose is W's home pose, so the outputs do not evaluate the
    # predictor's look-ahead, the loop's costliest integration (issue 14): with x_predicted
    # and theta unconnected they are there all the same.
    dut = TrajectorySource(_setup(), 0.008, LOOKAHEAD)
    context = dut.CreateDefaultContext()
    context.SetTime(0.5)
    X = dut.GetOutputPort("X_WE_desired").Eval(context)
    np.testing.assert_array_equal(X.GetAsMatrix4(), X_WE_HOME.GetAsMatrix4())
    np.testing.assert_array_equal(dut.GetOutputPort("V_WE_desired").Eval(context), 0.0)
    np.testing.assert_array_equal(dut.GetOutputPort("A_WE_desired").Eval(context), 0.0)
