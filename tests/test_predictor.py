"""The predictor: eq. 32 from the latest estimate, catch-up of the latency, look-ahead."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_swing.estimation import pendulum, rigid_pendulum
from drake_swing.estimation.dynamics import default_trolley
from drake_swing.math.euler import rotation_xyz
from drake_swing.systems.predictor import Predictor, integrate

# The estimator's theta port: theta4 = 1 is the point mass, (0, 1) the rigid body's load fraction.
PORTS = {"point_mass": np.array([0.02, -0.01, 0.8, 1.0]),
         "rigid_body": np.array([0.02, -0.01, 0.6, 0.3])}
X0 = np.array([0.05, -0.03, 0.01, 0.1, 0.05, 0.2])
P_WP = np.array([0.0, 0.55, 1.65])
THETA = PORTS["point_mass"]  # each test runs with both (the `model` fixture)


@pytest.fixture(params=sorted(PORTS), autouse=True)
def model(request, monkeypatch):
    monkeypatch.setitem(globals(), "THETA", PORTS[request.param])
    return request.param


def _exact(x, dt):
    n = max(1, int(np.ceil(dt / 1e-4)))
    if THETA[3] == 1.0:
        return pendulum.step(x, THETA[:3], dt, substeps=n)
    t = default_trolley()
    P = rigid_pendulum.parameter_duals(THETA, t.mass, t.p_BCm, t.I_BP)
    return rigid_pendulum.step(x, P, dt, substeps=n)


def test_the_models_differ_in_yaw():
    # Guards the parametrisation: a rigid body's yaw is driven by the swing, a point mass's not.
    x = pendulum.step(X0, PORTS["point_mass"][:3], 0.5)
    assert x[5] == X0[5]
    t = default_trolley()
    P = rigid_pendulum.parameter_duals(PORTS["rigid_body"], t.mass, t.p_BCm, t.I_BP)
    assert abs(rigid_pendulum.step(X0, P, 0.5)[5] - X0[5]) > 1e-4


def _simulator(lookahead):
    dut = Predictor(P_WP, lookahead_s=lookahead, check_period_s=0.008)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("x_hat").FixValue(context, X0)
    dut.GetInputPort("theta").FixValue(context, THETA)
    dut.GetInputPort("t_hat").FixValue(context, [np.nan])
    simulator = Simulator(dut, context)
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    simulator.Initialize()
    return dut, simulator


@pytest.mark.parametrize("lookahead", [0.0, 0.03])
def test_prediction_follows_the_model_from_the_acquisition_time(lookahead):
    dut, simulator = _simulator(lookahead)
    context = simulator.get_mutable_context()
    simulator.AdvanceTo(0.1)
    assert dut.GetOutputPort("valid").Eval(context)[0] == 0.0
    # An estimate of a frame acquired at 0.07 s arrives (30 ms of latency).
    t_hat = 0.07
    dut.GetInputPort("t_hat").FixValue(context, [t_hat])
    for t in (0.1 + 1e-9, 0.2, 0.45):
        simulator.AdvanceTo(t)
        # The catch-up happens at the next 8 ms check.
        expected = _exact(X0, t - t_hat + lookahead)
        x = dut.GetOutputPort("x_predicted").Eval(context)
        if t > 0.11:
            np.testing.assert_allclose(x, expected, atol=1e-7)
    assert dut.GetOutputPort("valid").Eval(context)[0] == 1.0
    X_WB = dut.GetOutputPort("X_WB").Eval(context)
    np.testing.assert_allclose(X_WB.rotation().matrix(), rotation_xyz(expected[:3]), atol=1e-7)
    np.testing.assert_allclose(X_WB.translation(), P_WP)


def test_newer_estimate_replaces_the_state_and_older_is_ignored():
    dut, simulator = _simulator(0.0)
    context = simulator.get_mutable_context()
    dut.GetInputPort("t_hat").FixValue(context, [0.0])
    simulator.AdvanceTo(0.2)
    x_new = X0 + np.array([0.01, 0.0, 0.0, 0.0, -0.02, 0.0])
    dut.GetInputPort("x_hat").FixValue(context, x_new)
    dut.GetInputPort("t_hat").FixValue(context, [0.18])
    simulator.AdvanceTo(0.3)
    np.testing.assert_allclose(dut.GetOutputPort("x_predicted").Eval(context),
                               _exact(x_new, 0.3 - 0.18), atol=1e-7)
    # A stale estimate (older acquisition time) must not be taken.
    dut.GetInputPort("x_hat").FixValue(context, X0 * 10)
    dut.GetInputPort("t_hat").FixValue(context, [0.1])
    simulator.AdvanceTo(0.35)
    np.testing.assert_allclose(dut.GetOutputPort("x_predicted").Eval(context),
                               _exact(x_new, 0.35 - 0.18), atol=1e-7)


def test_prediction_beats_a_zero_order_hold():
    # Against the truth of a swinging pendulum, the predicted state between two estimates 30 ms
    # apart is far closer than holding the last estimate.
    dut, simulator = _simulator(0.0)
    context = simulator.get_mutable_context()
    dut.GetInputPort("t_hat").FixValue(context, [0.0])
    errors_pred, errors_hold = [], []
    for t in np.arange(0.01, 0.03, 0.002):
        simulator.AdvanceTo(t + 0.008)
        truth = _exact(X0, t + 0.008)
        errors_pred.append(abs(dut.GetOutputPort("x_predicted").Eval(context)[0] - truth[0]))
        errors_hold.append(abs(X0[0] - truth[0]))
    assert max(errors_pred) < 1e-6 < min(errors_hold)


def test_negative_lookahead_rejected():
    with pytest.raises(ValueError, match="lookahead_s"):
        Predictor(P_WP, lookahead_s=-0.01, check_period_s=0.008)


def test_outputs_equal_eq_32_from_the_held_state_and_are_computed_once(monkeypatch):
    # x_now and x_predicted (and X_WB from it) are cache entries of the state and time (issue
    # 14): each equals eq. 32 from the held state, computed afresh, bitwise, whichever output is
    # read first; one integration serves all the outputs that read it, and the update holds the
    # very x_now read just before it (the recorder reads it there, after the step).
    from drake_swing.systems import predictor

    calls = []
    monkeypatch.setattr(predictor, "integrate",
                        lambda *a: calls.append(a[2]) or integrate(*a))
    dut, simulator = _simulator(0.03)
    context = simulator.get_mutable_context()
    simulator.AdvanceTo(0.05)
    dut.GetInputPort("t_hat").FixValue(context, [0.045])
    orders = [("x_now", "x_predicted", "X_WB"), ("X_WB", "x_now", "x_predicted"),
              ("x_predicted", "X_WB", "x_now")]
    for k, t in enumerate(np.arange(0.06, 0.2, 0.0037)):
        simulator.AdvanceTo(t)
        held = context.get_discrete_state(0).value().copy()
        theta = context.get_discrete_state(1).value()[:4].copy()
        dt = context.get_time() - held[6]
        expected = {"x_now": integrate(held[:6], theta, dt),
                    "x_predicted": integrate(held[:6], theta, dt + 0.03)}
        calls.clear()
        values = {name: dut.GetOutputPort(name).Eval(context) for name in orders[k % 3]}
        assert len(calls) == 2  # one integration per cache entry, none per port
        np.testing.assert_array_equal(values["x_now"], expected["x_now"])
        np.testing.assert_array_equal(values["x_predicted"], expected["x_predicted"])
        np.testing.assert_array_equal(values["X_WB"].rotation().matrix(),
                                      rotation_xyz(expected["x_predicted"][:3]))


def test_the_update_holds_the_state_the_outputs_gave_before_it(monkeypatch):
    dut, simulator = _simulator(0.03)
    context = simulator.get_mutable_context()
    simulator.AdvanceTo(0.05)
    dut.GetInputPort("t_hat").FixValue(context, [0.045])
    simulator.AdvanceTo(0.064)  # the estimate is taken at 0.056; no newer one follows
    from drake_swing.systems import predictor

    for k in range(9, 20):
        simulator.AdvanceTo(k * 0.008)  # after the step to the update time, before the update
        x_now = dut.GetOutputPort("x_now").Eval(context).copy()
        calls = []
        monkeypatch.setattr(predictor, "integrate",
                            lambda *a, calls=calls: calls.append(a[2]) or integrate(*a))
        simulator.AdvanceTo(k * 0.008 + 1e-6)
        monkeypatch.undo()
        held = context.get_discrete_state(0).value()
        np.testing.assert_array_equal(held[:6], x_now)
        assert held[6] == k * 0.008
        assert calls == []  # the update took the cached x_now, it did not integrate again
