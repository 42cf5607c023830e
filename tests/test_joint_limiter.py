"""The joint limiter passes the IK's command through, and shapes only what the UR5 would refuse."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from drake_swing.systems.command_limits import CommandLimits, check_command
from drake_swing.systems.joint_limiter import JointLimiter, JointLimiterConfig, limit_step

LIMITS = CommandLimits()
T = LIMITS.period_s
V_MAX = np.asarray(LIMITS.velocity_limit_rad_s) * 0.95
A_MAX = np.asarray(LIMITS.acceleration_limit_rad_s2) * 0.8


def _shape(q_ik: np.ndarray) -> tuple[np.ndarray, int]:
    """The limiter's commands for the IK command sequence q_ik (K, 6), starting at rest."""
    q, v, q_ik_prev = q_ik[0].copy(), np.zeros(6), q_ik[0].copy()
    out, shaped = [q], 0
    for target in q_ik[1:]:
        q, v, s = limit_step(target, q_ik_prev, q, v, T, V_MAX, A_MAX)
        q_ik_prev = target
        out.append(q)
        shaped += s
    return np.array(out), shaped


def _refusals(commands: np.ndarray) -> list[str]:
    """What the UR5's checks say of each command after the first (drake_swing.systems.
    command_limits), as the servo and the live driver apply them."""
    found, v_prev = [], np.zeros(6)
    for k in range(1, len(commands)):
        reason = check_command(commands[k], commands[k - 1], v_prev, commands[k], LIMITS)
        if reason:
            found.append(f"k={k}: {reason}")
        v_prev = (commands[k] - commands[k - 1]) / T
    return found


def test_a_command_within_the_limits_passes_unchanged():
    t = np.arange(0, 4.0, T)[:, None]
    # From rest, as the robot starts: 0.94 rad/s and 3 rad/s^2 at most.
    q_ik = 0.3 * (1.0 - np.cos(2 * np.pi * 0.5 * t)) * np.linspace(0.5, 1.0, 6)
    commands, shaped = _shape(q_ik)
    assert shaped == 0
    np.testing.assert_array_equal(commands, q_ik)


def test_the_measured_wrist_reversal_is_shaped_into_accepted_commands():
    # Envelope trial 1 (seed 0): wrist 1 from -0.166 to +0.162 rad/s in one period (41 rad/s^2).
    v = np.r_[np.full(40, -0.166), np.full(60, 0.162)]
    q_ik = np.zeros((101, 6))
    q_ik[1:, 3] = np.cumsum(v) * T
    assert _refusals(q_ik)  # the IK's own command: the controller would stop
    commands, shaped = _shape(q_ik)
    assert _refusals(commands) == []
    assert 0 < shaped < 10
    # Back on the IK's command within a few periods, without overshoot past it.
    np.testing.assert_allclose(commands[-40:], q_ik[-40:], atol=1e-12)
    assert np.all(commands[:, 3] >= q_ik[:, 3].min() - 1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_no_command_sequence_gets_past_the_checks(seed):
    rng = np.random.default_rng(seed)
    # Smooth motion with jumps and velocity reversals the IK might produce near a singularity.
    q_ik = np.cumsum(rng.normal(0.0, 0.01, (400, 6)), axis=0)
    q_ik[rng.integers(1, 400, 8)] += rng.normal(0.0, 0.2, (8, 6))
    commands, shaped = _shape(q_ik)
    assert shaped > 0
    assert _refusals(commands) == []


def test_a_position_step_is_approached_at_the_limit_without_ringing():
    q_ik = np.zeros((300, 6))
    q_ik[1:, 0] = 0.2
    commands, _ = _shape(q_ik)
    assert _refusals(commands) == []
    e = commands[:, 0] - 0.2
    assert np.all(e <= 1e-12)  # never past the target
    np.testing.assert_allclose(commands[-100:, 0], 0.2, atol=1e-12)
    # Time-optimal-ish: 0.2 rad at a_max / 2 braking takes ~2 sqrt(0.2 / 12) = 0.26 s.
    settle = np.argmax(np.abs(e) < 1e-9) * T
    assert 0.1 < settle < 0.6


def test_a_shaped_command_stays_inside_the_joint_range():
    # The IK's command runs into wrist 3's end (2 pi) with a blip the limiter must shape.
    q_max = LIMITS.q_max[5]
    q_ik = np.zeros((200, 6))
    q_ik[:, 5] = np.minimum(q_max - 0.02 + 0.5 * np.arange(200) * T, q_max)
    q_ik[100, 5] -= 0.01
    q, v, q_ik_prev = q_ik[0].copy(), np.zeros(6), q_ik[0].copy()
    commands = [q]
    for target in q_ik[1:]:
        q, v, _ = limit_step(target, q_ik_prev, q, v, T, V_MAX, A_MAX,
                             (np.asarray(LIMITS.q_min), np.asarray(LIMITS.q_max)))
        q_ik_prev = target
        commands.append(q)
    assert np.max(np.array(commands)[:, 5]) <= q_max


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="acceleration_fraction"):
        JointLimiterConfig(acceleration_fraction=1.5).validate()


def test_dut_feeds_through_without_delay_and_counts_shaped_periods():
    class Ramp(LeafSystem):
        def __init__(self):
            super().__init__()
            # A ramp, then a step the controller would refuse at 1 s (a short transient).
            self.DeclareVectorOutputPort("q", 6, lambda c, o: o.SetFromVector(
                np.full(6, 0.1 * c.get_time() + (0.01 if c.get_time() >= 1.0 else 0.0))))

    builder = DiagramBuilder()
    ramp = builder.AddSystem(Ramp())
    dut = builder.AddNamedSystem("dut", JointLimiter(np.zeros(6), LIMITS, JointLimiterConfig()))
    builder.Connect(ramp.get_output_port(), dut.GetInputPort("q_ik"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_mutable_context())
    simulator.AdvanceTo(0.5)
    # Direct feedthrough: the command now is the input now (0.1 rad/s is within the limits).
    assert isinstance(dut.GetOutputPort("q_desired").Allocate().get_value(), BasicVector)
    np.testing.assert_allclose(dut.GetOutputPort("q_desired").Eval(context), 0.05, atol=1e-12)
    assert dut.GetOutputPort("limited").Eval(context)[0] == 0
    simulator.AdvanceTo(1.5)
    assert dut.GetOutputPort("limited").Eval(context)[0] > 0
    np.testing.assert_allclose(dut.GetOutputPort("q_desired").Eval(context), 0.16, atol=1e-9)
    assert np.isnan(dut.GetOutputPort("stopped").Eval(context)[0])


@pytest.mark.parametrize("config, stop_s", [
    (JointLimiterConfig(), (0.0, 0.3)),  # max_deviation_rad off the IK's within ~0.1 s
    (JointLimiterConfig(max_deviation_rad=100.0), (2.0 - 2 * T, 2.0 + 2 * T)),  # max_shaped_s
])
def test_an_ik_asking_the_impossible_is_stopped_within_the_limits(config, stop_s):
    from pydrake.systems.primitives import VectorLogSink

    class Runaway(LeafSystem):
        def __init__(self):
            super().__init__()
            # 5 rad/s on joint 0: beyond v_max for good.
            self.DeclareVectorOutputPort("q", 6, lambda c, o: o.SetFromVector(
                np.r_[5.0 * c.get_time(), np.zeros(5)]))

    builder = DiagramBuilder()
    source = builder.AddSystem(Runaway())
    dut = builder.AddNamedSystem("dut", JointLimiter(np.zeros(6), LIMITS, config))
    builder.Connect(source.get_output_port(), dut.GetInputPort("q_ik"))
    log = builder.AddSystem(VectorLogSink(6, T))  # samples as the robot does, at the events
    builder.Connect(dut.GetOutputPort("q_desired"), log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(3.0)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    t_stop = dut.GetOutputPort("stopped").Eval(context)[0]
    assert stop_s[0] < t_stop < stop_s[1]
    commands = log.FindLog(simulator.get_context()).data().T
    assert _refusals(commands) == []  # braking is within the limits too
    np.testing.assert_allclose(commands[-20:, 0], commands[-1, 0], atol=1e-12)  # at rest
