"""The servoJ model: delay and first-order lag at the command period."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from drake_swing.systems.command_limits import CommandLimits, check_command
from drake_swing.systems.servo import UrServo

T, DELAY, TAU = 0.008, 0.016, 0.02


def _run(step: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", UrServo(np.zeros(6), T, DELAY, TAU))
    source = builder.AddSystem(ConstantVectorSource(step))
    builder.Connect(source.get_output_port(), dut.get_input_port(0))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    q, v = [], []
    for t in times:
        simulator.AdvanceTo(t)
        x = dut.GetOutputPort("x_reference").Eval(context)
        q.append(x[:6].copy())
        v.append(x[6:].copy())
    return np.array(q), np.array(v)


def test_step_response_has_the_stated_delay_and_time_constant():
    step = np.array([0.1, -0.2, 0.3, 0.0, 0.05, 1.0])
    # Sample just after each period event.
    k = np.arange(0, 40)
    q, _ = _run(step, k * T + 1e-9)
    alpha = 1.0 - np.exp(-T / TAU)
    n = int(round(DELAY / T))
    # The command sampled at t=0 takes effect at tick n; the reference reaches the filter value
    # of tick k one period later (the ramp), so q(kT) = step * (1 - (1 - alpha)^(k - n)).
    # Sampling 1 ns into the ramp adds at most |v| * 1e-9.
    expected = step[None, :] * (1.0 - (1.0 - alpha) ** np.maximum(k - n, 0))[:, None]
    np.testing.assert_allclose(q, expected, atol=1e-6)
    # Nothing moves before the delay has passed; after 38 time constants of T the step is done.
    assert np.all(q[:n] == 0.0)
    np.testing.assert_allclose(q[-1], step, atol=1e-6)


def test_reference_ramps_continuously_between_samples():
    step = np.ones(6)
    times = np.linspace(0.0, 0.2, 401)
    q, v = _run(step, times)
    assert np.max(np.abs(np.diff(q[:, 0]))) < 0.5 * (1 - np.exp(-T / TAU))
    # The velocity output is the slope of the position ramp.
    dq = np.gradient(q[:, 0], times)
    inside = (np.abs((times / T) - np.round(times / T)) > 0.1)
    np.testing.assert_allclose(dq[inside][5:-5], v[inside, 0][5:-5], rtol=0.05, atol=1e-3)


def test_set_initial_positions_starts_at_rest():
    dut = UrServo(np.zeros(6), T, DELAY, TAU)
    context = dut.CreateDefaultContext()
    q0 = np.arange(6) * 0.1
    dut.set_initial_positions(context, q0)
    dut.get_input_port(0).FixValue(context, q0)
    x = dut.GetOutputPort("x_reference").Eval(context)
    np.testing.assert_array_equal(x[:6], q0)
    np.testing.assert_array_equal(x[6:], 0.0)


@pytest.mark.parametrize("delay", [0.0, 0.008])
def test_no_or_short_delay(delay):
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", UrServo(np.zeros(6), T, delay, TAU))
    source = builder.AddSystem(ConstantVectorSource(np.ones(6)))
    builder.Connect(source.get_output_port(), dut.get_input_port(0))
    simulator = Simulator(builder.Build())
    context = dut.GetMyContextFromRoot(simulator.get_context())
    n = int(round(delay / T))
    simulator.AdvanceTo((n + 1) * T + 1e-9)
    q = dut.GetOutputPort("q_reference").Eval(context)
    np.testing.assert_allclose(q, 1.0 - np.exp(-T / TAU), atol=1e-12)


class _Ramp(LeafSystem):
    """q_desired = v * t on joint 0, then a jump of `jump` rad at `t_jump`."""

    def __init__(self, v: float, t_jump: float, jump: float):
        super().__init__()
        self._v, self._t_jump, self._jump = v, t_jump, jump
        self.DeclareVectorOutputPort("q", 6, self._calc)

    def _calc(self, context, output):
        t = context.get_time()
        q = np.zeros(6)
        q[0] = self._v * t + (self._jump if t >= self._t_jump else 0.0)
        output.SetFromVector(q)


def _run_checked(v: float, t_jump: float, jump: float, duration: float = 0.5):
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", UrServo(np.zeros(6), T, DELAY, TAU, CommandLimits(T)))
    source = builder.AddSystem(_Ramp(v, t_jump, jump))
    builder.Connect(source.get_output_port(), dut.get_input_port(0))
    simulator = Simulator(builder.Build())
    context = dut.GetMyContextFromRoot(simulator.get_context())
    simulator.AdvanceTo(duration)
    return dut, context


def test_commands_within_the_limits_are_followed():
    # Starting at 0.2 rad/s is an acceleration of 25 rad/s^2 over one period: within 30.
    dut, context = _run_checked(0.2, np.inf, 0.0)
    assert dut.stop_reason(context) is None
    assert np.isnan(dut.GetOutputPort("stopped").Eval(context)[0])
    q = dut.GetOutputPort("q_reference").Eval(context)
    assert 0.09 < q[0] < 0.1  # following the ramp, behind by delay and lag
    # The same ramp at 1 rad/s starts with 125 rad/s^2: refused, as the driver would.
    dut, context = _run_checked(1.0, np.inf, 0.0)
    assert "acceleration limit" in dut.stop_reason(context)


def test_a_command_the_driver_refuses_stops_the_simulated_robot():
    # A 0.03 rad jump in one period: 3.75 rad/s > the UR5's 3.15 rad/s.
    dut, context = _run_checked(0.0, 0.2, 0.03)
    reason = dut.stop_reason(context)
    assert reason is not None and "velocity limit: joint 0 (shoulder_pan)" in reason
    t_stop = dut.GetOutputPort("stopped").Eval(context)[0]
    assert abs(t_stop - 0.2) < T + 1e-9
    # The reference holds where it was: the jump is never applied.
    np.testing.assert_array_equal(dut.GetOutputPort("q_reference").Eval(context), np.zeros(6))


def test_the_live_driver_and_the_simulated_robot_share_the_checks():
    from drake_swing.hardware.ur_driver import UrDriverConfig
    from drake_swing.hardware.ur_driver import check_command as driver_check

    assert driver_check is check_command
    limits = UrDriverConfig().command_limits()
    assert limits == CommandLimits()
    q = np.zeros(6)
    slow = CommandLimits(acceleration_limit_rad_s2=(3.0,) * 6)
    assert "acceleration limit" in check_command(q + 0.02, q, np.zeros(6), q, slow)
    assert "start pose" in check_command(q + 0.01, None, np.zeros(6), q, limits)
    assert "position limit" in check_command(q + 7.0, q, np.zeros(6), q, limits)


def test_reference_is_the_ramp_between_the_held_samples_bitwise():
    # The plant reads x_reference every step (issue 14); it is the ramp between the two latest
    # filter samples of the state, [fifo, q_ref[k-1], q_ref[k], t_k], exactly as written in
    # the module docstring.
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", UrServo(np.zeros(6), T, DELAY, TAU))
    source = builder.AddSystem(ConstantVectorSource(np.array([0.3, -0.2, 0.1, 0.5, -1.0, 2.0])))
    builder.Connect(source.get_output_port(), dut.get_input_port(0))
    simulator = Simulator(builder.Build())
    context = dut.GetMyContextFromRoot(simulator.get_context())
    m = int(round(DELAY / T)) * 6
    for t in np.arange(0.0, 0.2, 0.0013):
        simulator.AdvanceTo(t)
        xd = context.get_discrete_state(0).value()
        q_prev, q_ref, t_k = xd[m:m + 6], xd[m + 6:m + 12], xd[-1]
        v = (q_ref - q_prev) / T
        q = q_prev + v * np.clip(context.get_time() - t_k, 0.0, T)
        np.testing.assert_array_equal(dut.GetOutputPort("x_reference").Eval(context),
                                      np.concatenate([q, v]))
        np.testing.assert_array_equal(dut.GetOutputPort("q_reference").Eval(context), q)
