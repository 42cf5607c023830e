"""The ruckig Cartesian filter: limits respected, noise attenuated, moving target tracked."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_swing.math.so3 import so3_exp, so3_log
from drake_swing.systems.cartesian_filter import CartesianFilter, CartesianFilterConfig

T = 0.008
CONFIG = CartesianFilterConfig()  # the product's limits and gain
X0 = RigidTransform(RotationMatrix.MakeXRotation(-np.pi / 2), [0.0, 0.3, 1.1])




class _Target(LeafSystem):
    """Desired pose, spatial velocity and acceleration from functions of time."""

    def __init__(self, fn, fn_v, fn_a):
        super().__init__()
        self.DeclareAbstractOutputPort("X", lambda: AbstractValue.Make(RigidTransform()),
                                       lambda c, o: o.set_value(fn(c.get_time())))
        self.DeclareVectorOutputPort("V", 6, lambda c, o: o.SetFromVector(fn_v(c.get_time())))
        self.DeclareVectorOutputPort("A", 6, lambda c, o: o.SetFromVector(fn_a(c.get_time())))


def _zero(t):
    return np.zeros(6)


def _run(fn, duration, fn_v=None, fn_a=None):
    builder = DiagramBuilder()
    source = builder.AddSystem(_Target(fn, fn_v or _zero, fn_a or _zero))
    dut = builder.AddNamedSystem("dut", CartesianFilter(T, CONFIG, X0))
    for i in range(3):
        builder.Connect(source.get_output_port(i), dut.get_input_port(i))
    simulator = Simulator(builder.Build())
    context = dut.GetMyContextFromRoot(simulator.get_context())
    times, poses, rates = [], [], []
    for t in np.arange(T, duration, T):
        simulator.AdvanceTo(t + 1e-9)
        # The state after the event at t is the filter's pose at t + T.
        times.append(t + T)
        poses.append(RigidTransform(dut.GetOutputPort("X_WE_filtered").Eval(context)))
        rates.append(dut.GetOutputPort("c_dot_filtered").Eval(context).copy())
    return np.array(times), poses, np.array(rates)


def test_step_respects_velocity_and_acceleration_limits():
    target = RigidTransform(X0.rotation() @ RotationMatrix.MakeZRotation(0.3),
                            X0.translation() + [0.2, 0.0, -0.1])
    times, poses, rates = _run(lambda t: target, 3.0)  # converges as exp(-K t)
    (v_max, w_max), (a_max, _) = CONFIG.max_velocity, CONFIG.max_acceleration
    assert np.max(np.abs(rates[:, 3:])) <= v_max + 1e-9
    assert np.max(np.abs(rates[:, :3])) <= w_max + 1e-9
    accel = np.diff(rates, axis=0) / T
    assert np.max(np.abs(accel[:, 3:])) <= a_max * 1.01
    np.testing.assert_allclose(poses[-1].GetAsMatrix4(), target.GetAsMatrix4(), atol=1e-6)


def test_starts_at_rest_at_the_initial_pose():
    _, poses, rates = _run(lambda t: X0, 0.1)
    np.testing.assert_allclose(poses[0].GetAsMatrix4(), X0.GetAsMatrix4(), atol=1e-12)
    assert np.all(rates == 0.0)


def test_tracks_a_swinging_target_and_attenuates_noise():
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.0005, (2000, 3))  # 0.5 mm of white estimation noise at 125 Hz
    w, amplitude = 2 * np.pi * 0.54, 0.03  # the trolley's swing at a loading hook

    def clean(t):
        return X0.translation() + [amplitude * np.sin(w * t), 0.0, 0.0]

    def noisy(t):
        return RigidTransform(X0.rotation(), clean(t) + noise[int(round(t / T)) % 2000])

    def velocity(t):
        return np.r_[0.0, 0.0, 0.0, amplitude * w * np.cos(w * t), 0.0, 0.0]

    def acceleration(t):
        return np.r_[0.0, 0.0, 0.0, -amplitude * w * w * np.sin(w * t), 0.0, 0.0]

    times, poses, _ = _run(noisy, 6.0, velocity, acceleration)
    p = np.array([X.translation() for X in poses])
    truth = np.array([clean(t) for t in times])
    settled = times > 2.0
    error = np.linalg.norm(p - truth, axis=1)[settled]
    raw = np.linalg.norm(noise[: settled.sum()], axis=1)
    assert np.sqrt(np.mean(error**2)) < 0.5 * np.sqrt(np.mean(raw**2))
    assert np.max(error) < 0.001
    # Without noise the feed-forward leaves no lag.
    times, poses, _ = _run(lambda t: RigidTransform(X0.rotation(), clean(t)), 4.0, velocity,
                           acceleration)
    p = np.array([X.translation() for X in poses])
    truth = np.array([clean(t) for t in times])
    assert np.max(np.linalg.norm(p - truth, axis=1)[times > 2.0]) < 1e-4
    # Orientation unchanged by a translation-only target.
    r = so3_log(X0.rotation().inverse() @ poses[-1].rotation())
    assert np.linalg.norm(r) < 1e-9


def test_bad_limits_name_the_field():
    with pytest.raises(ValueError, match="max_jerk"):
        CartesianFilter(T, CartesianFilterConfig(max_jerk=[0.0, 80.0]), X0)
    with pytest.raises(ValueError, match="position_gain"):
        CartesianFilter(T, CartesianFilterConfig(position_gain=0.0), X0)


def test_a_biased_feed_forward_leaves_no_offset():
    # Issue 11: the estimate of a trolley at rest had rates biased by ~0.4 deg/s while its
    # angles did not drift. The predicted reference then runs on at the biased rate between
    # camera frames and jumps back at each (a sawtooth about a fixed mean), while the
    # feed-forward keeps saying it moves; through the position gain alone that left the bore
    # mouth b / K = 0.6 mm off.
    frame_s = 1.0 / 35.0
    v_bias = np.array([0.0, -0.003, 0.0])  # m/s: 0.4 deg/s at 0.45 m below the pivot
    w_bias = np.array([-0.0066, 0.0033, 0.0])  # rad/s

    def sawtooth(t):
        return t % frame_s

    def target(t):
        R = X0.rotation() @ RotationMatrix(so3_exp(X0.rotation().inverse().matrix()
                                                   @ w_bias * sawtooth(t)))
        return RigidTransform(R, X0.translation() + v_bias * sawtooth(t))

    times, poses, _ = _run(target, 12.0, lambda t: np.r_[w_bias, v_bias])
    settled = times > 10.0
    p = np.array([X.translation() for X in poses])[settled]
    mean_reference = np.mean([target(t).translation() for t in times[settled]], axis=0)
    # Before: 0.6 mm (b / K) behind; the reference's own motion, b T_frame / 2, is 0.04 mm.
    assert np.linalg.norm(p.mean(axis=0) - mean_reference) < 2e-5
    r = np.array([so3_log(X0.rotation().inverse() @ X.rotation()) for X in poses])[settled]
    r_reference = X0.rotation().inverse().matrix() @ w_bias * frame_s / 2
    assert np.linalg.norm(r.mean(axis=0) - r_reference) < 2e-5  # before: 1.5e-3 rad
