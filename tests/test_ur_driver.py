"""UrDriver against the loopback UR emulator (ur_rtde 1.6.5 in the driver's child process).

The emulator runs in its own process on 127.0.0.1 and the ur_rtde default ports, started once
for this module; tests reset its faults. Tests that run the Simulator do it at realtime rate 1
under a hard timeout, so a hanging driver fails the test instead of blocking the suite.
"""

import math
import os
import re
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import VectorLogSink

from drake_swing.hardware.ur_client_process import ControllerInfo, UrConnectionError
from drake_swing.hardware.ur_driver import (
    STATUS_NAMES,
    RobotStopped,
    UrDriver,
    UrDriverConfig,
    check_command,
    check_estimate,
    check_version,
)
from drake_swing.systems.command_limits import CommandLimits
from drake_swing.testing.support import HOME, HOST, hard_timeout
from drake_swing.testing.ur_emulator import Command
from drake_swing.testing.ur_emulator_process import UrEmulatorProcess

pytestmark = pytest.mark.slow  # drives the emulator in real time

PERIOD = 0.008


class Program(LeafSystem):
    """q_desired(t), t_hat(t) and spread(t) from Python functions of the simulated time."""

    def __init__(self, q: Callable[[float], np.ndarray],
                 t_hat: Callable[[float], float] | None = None,
                 spread: Callable[[float], np.ndarray] | None = None) -> None:
        super().__init__()
        self.DeclareVectorOutputPort("q", 6, self._calc(q))
        self.DeclareVectorOutputPort("t_hat", 1, self._calc(lambda t: [t_hat(t)] if t_hat
                                                            else [math.nan]))
        self.DeclareVectorOutputPort("spread", 6, self._calc(spread or (lambda t: np.zeros(6))))

    @staticmethod
    def _calc(fn: Callable[[float], object]):
        def calc(context: Context, output: BasicVector) -> None:
            output.SetFromVector(np.asarray(fn(context.get_time()), float))
        return calc


@dataclass
class Rig:
    simulator: Simulator
    driver: UrDriver
    q_log: VectorLogSink
    cmd_log: VectorLogSink

    @property
    def context(self) -> Context:
        return self.driver.GetMyContextFromRoot(self.simulator.get_context())

    def advance(self, t: float) -> None:
        self.simulator.AdvanceTo(t)

    def inject(self, fault: Callable[[], object]) -> None:
        """A fault between two `advance`: the real-time pacing restarts after it, so the wall
        time the emulator's call took is not made up by a burst of cycles (simulated time)."""
        fault()
        self.simulator.ResetStatistics()

    def status(self) -> dict[str, float]:
        values = self.driver.GetOutputPort("status").Eval(self.context)
        return dict(zip(STATUS_NAMES, values, strict=True))

    def logs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        root = self.simulator.get_context()
        q = self.q_log.GetLog(self.q_log.GetMyContextFromRoot(root))
        cmd = self.cmd_log.GetLog(self.cmd_log.GetMyContextFromRoot(root))
        return q.sample_times(), q.data().T, cmd.data().T


@pytest.fixture
def make_rig(emu: UrEmulatorProcess) -> Iterator[Callable[..., Rig]]:
    drivers: list[UrDriver] = []

    def make(q: Callable[[float], np.ndarray], config: UrDriverConfig | None = None,
             t_hat: Callable[[float], float] | None = None,
             spread: Callable[[float], np.ndarray] | None = None) -> Rig:
        builder = DiagramBuilder()
        program = builder.AddSystem(Program(q, t_hat, spread))
        driver = builder.AddSystem(UrDriver(HOST, config or UrDriverConfig(), HOME))
        drivers.append(driver)
        builder.Connect(program.GetOutputPort("q"), driver.GetInputPort("q_desired"))
        if t_hat is not None:
            builder.Connect(program.GetOutputPort("t_hat"), driver.GetInputPort("t_hat"))
        if spread is not None:
            builder.Connect(program.GetOutputPort("spread"), driver.GetInputPort("spread"))
        q_log = builder.AddSystem(VectorLogSink(6, PERIOD))
        builder.Connect(driver.GetOutputPort("q_measured"), q_log.get_input_port())
        cmd_log = builder.AddSystem(VectorLogSink(6, PERIOD))
        builder.Connect(program.GetOutputPort("q"), cmd_log.get_input_port())
        simulator = Simulator(builder.Build())
        simulator.set_target_realtime_rate(1.0)
        driver.open()
        simulator.Initialize()
        simulator.ResetStatistics()
        return Rig(simulator, driver, q_log, cmd_log)

    yield make
    for driver in drivers:
        driver.close()


def home(t: float) -> np.ndarray:
    return HOME.copy()


def counts(emu: UrEmulatorProcess) -> dict[int, int]:
    return emu.call("command_counts")


# ---------------------------------------------------------------------------- tracking


def test_driver_tracks_a_joint_motion_at_125_hz(make_rig, emu) -> None:
    def q(t: float) -> np.ndarray:
        out = HOME.copy()
        out[0] += 0.2 * (1 - math.cos(math.pi * t))  # 0.5 Hz, up to 0.63 rad/s
        out[2] += 0.1 * (1 - math.cos(2 * math.pi * t))  # 1 Hz
        return out

    servo_before = counts(emu).get(Command.SERVOJ, 0)
    rig = make_rig(q)
    start = time.monotonic()
    with hard_timeout(15.0):
        rig.advance(2.0)
    wall = time.monotonic() - start
    t, measured, commanded = rig.logs()
    timing = rig.driver.cycle_statistics(rig.context)
    # The emulator's servo (first-order lag, 20 ms) behind a transport delay: q_measured is the
    # command some cycles earlier. Find that delay, then require close tracking at it.
    errors, p99, rms = [], [], []
    for lag in range(12):
        late = t[lag:] > 0.3
        error = np.abs(measured[lag:] - commanded[:len(commanded) - lag])[late]
        errors.append(error.max())
        p99.append(np.percentile(error.max(axis=1), 99))
        rms.append(np.sqrt(np.mean(error**2)))
    lag = int(np.argmin(rms))
    print(f"\n2 s at 125 Hz in {wall:.3f} s wall; update interval {timing['interval_mean_ms']:.3f}"
          f" +- {timing['interval_std_ms']:.3f} ms (min {timing['interval_min_ms']:.2f}, max "
          f"{timing['interval_max_ms']:.2f}), {timing['late_cycles']} late; client round trip "
          f"{timing['request_mean_ms']:.3f} ms mean, {timing['request_max_ms']:.2f} ms max; "
          f"longest controller-timestamp stall {timing['controller_stall_max_ms']:.1f} ms; "
          f"tracking: delay {lag} cycles, error rms {rms[lag]:.2e}, p99 {p99[lag]:.2e}, max "
          f"{errors[lag]:.2e} rad (no shift: rms {rms[0]:.2e})")
    assert rig.status()["commands_sent"] == 250
    assert rig.status()["connected"] == 1 and rig.status()["stopped"] == 0
    assert 2 <= lag <= 8
    # q_measured is the newest 125 Hz package, 0 to 8 ms old depending on the phase between the
    # controller's cycle and the driver's: up to a cycle at the peak speed 0.63 rad/s (5 mrad);
    # on a loaded machine the odd package is a cycle or two later still (p99 8.8 mrad seen at
    # load average 12, 12.0 mrad with an envelope sweep and the test suite sharing both cores),
    # so the p99 bound is three cycles at the peak speed (a driver that drops or mistimes
    # commands is off by the motion's 0.4 rad).
    assert p99[lag] < 1.6e-2
    assert errors[lag] < 0.02
    assert rms[lag] < 2e-3  # 1 % of the 0.2 rad motion
    assert rms[0] > 5 * rms[lag]  # the motion is large against the tolerance
    assert abs(timing["interval_mean_ms"] - 8.0) < 0.5
    assert wall == pytest.approx(2.0, abs=0.3)
    assert counts(emu)[Command.SERVOJ] - servo_before >= 200  # cycles spent servoing
    np.testing.assert_allclose(emu.q, q(2.0 - lag * PERIOD), atol=5e-3)


# ---------------------------------------------------------------------------- the link


def test_connection_loss_is_detected_within_a_few_cycles(make_rig, emu) -> None:
    rig = make_rig(home)
    with hard_timeout(10.0):
        rig.advance(0.5)
        rig.inject(emu.drop_connections)
        dropped = time.monotonic()
        with pytest.raises(RobotStopped) as stop:
            rig.advance(5.0)
        raised = time.monotonic() - dropped
        start = time.monotonic()
        rig.driver.close()
        closed = time.monotonic() - start
    state = rig.driver.driver_state(rig.context)
    cycles = (state.stopped_at - 0.5) / PERIOD
    print(f"\nlink drop: stopped after {cycles:.0f} cycle(s) ({state.cause}); RobotStopped "
          f"{1e3 * raised:.0f} ms after the drop; close {1e3 * closed:.0f} ms")
    assert stop.value.kind == "link"
    assert "connection lost" in str(stop.value)
    assert cycles <= 4
    assert raised < 0.5
    assert closed < 1.0  # killed, not waited for
    assert rig.status()["stopped"] == 1 and rig.status()["connected"] == 0


def test_frozen_controller_clock_is_a_connection_loss(make_rig, emu) -> None:
    config = UrDriverConfig(link_timeout_s=0.04)
    rig = make_rig(home, config)
    with hard_timeout(10.0):
        rig.advance(0.5)
        rig.inject(emu.freeze_clock)
        with pytest.raises(RobotStopped, match="timestamp frozen") as stop:
            rig.advance(5.0)
    state = rig.driver.driver_state(rig.context)
    print(f"\nfrozen clock: stopped {1e3 * (state.stopped_at - 0.5):.0f} ms (sim) after the "
          f"freeze: {state.cause}")
    assert stop.value.kind == "link"
    assert 0.5 < state.stopped_at <= 0.5 + 0.04 + 3 * PERIOD


def test_dead_client_process_is_reported(make_rig, emu) -> None:
    rig = make_rig(home)
    with hard_timeout(10.0):
        rig.advance(0.3)
        os.kill(rig.driver.client_pid, signal.SIGKILL)
        with pytest.raises(RobotStopped, match="died") as stop:
            rig.advance(5.0)
    assert stop.value.kind == "client"
    assert "signal 9" in str(stop.value)


# ---------------------------------------------------------------------------- controller


def test_protective_stop_is_reported(make_rig, emu) -> None:
    rig = make_rig(home)
    with hard_timeout(10.0):
        rig.advance(0.3)
        rig.inject(emu.protective_stop)
        with pytest.raises(RobotStopped, match="protective stop") as stop:
            rig.advance(5.0)
    assert stop.value.kind == "controller"
    status = rig.status()
    assert status["protective_stop"] == 1 and status["stopped"] == 1
    assert rig.driver.driver_state(rig.context).stopped_at < 0.3 + 4 * PERIOD


# ---------------------------------------------------------------------------- limits


def _velocity_step(t: float) -> np.ndarray:
    q = HOME.copy()
    q[2] += 0.05 if t >= 0.2 else 0.0  # 6.25 rad/s in one period
    return q


def _velocity_ramp(t: float) -> np.ndarray:
    q = HOME.copy()
    q[5] += max(t - 0.2, 0.0) * 1.0  # 1 rad/s from rest: 125 rad/s^2
    return q


def _slow_ramp(t: float) -> np.ndarray:
    q = HOME.copy()
    q[0] += max(t - 0.2, 0.0) * 0.1
    return q


def _off_start(t: float) -> np.ndarray:
    q = HOME.copy()
    q[1] += 0.05
    return q


@pytest.mark.parametrize("program, config, message", [
    (_velocity_step, UrDriverConfig(), r"velocity limit: joint 2 \(elbow\)"),
    (_velocity_ramp, UrDriverConfig(), r"acceleration limit: joint 5 \(wrist_3\)"),
    (_slow_ramp, UrDriverConfig(limits=CommandLimits(q_max=(HOME[0] + 0.01,) + (2 * math.pi,) * 5)),
     r"position limit: joint 0 \(shoulder_pan\)"),
    (_off_start, UrDriverConfig(), r"start pose: joint 1 \(shoulder_lift\)"),
], ids=["velocity", "acceleration", "position", "start"])
def test_limit_violation_stops_the_robot_naming_joint_and_limit(make_rig, emu, program, config,
                                                                message) -> None:
    stops_before = counts(emu).get(Command.SERVO_STOP, 0)
    rig = make_rig(program, replace(config, raise_on_stop=False))
    with hard_timeout(10.0):
        rig.advance(0.6)
        held = rig.status()
        commanded = emu.call("register", "input_double_register_0")
        rig.advance(0.9)  # holding: nothing more is sent, nothing raised
    status = rig.status()
    cause = rig.driver.stop_cause(rig.context)
    print(f"\n{cause}")
    assert cause is not None
    assert status["limit_violation"] == 1 and status["stopped"] == 1
    assert status["commands_sent"] == held["commands_sent"]
    assert counts(emu).get(Command.SERVO_STOP, 0) == stops_before + 1
    # The violating command never reached the robot: it stopped near the last good one (within
    # the servo lag of the slow ramp, 4 mrad) and inside the limits.
    t_stop = rig.driver.driver_state(rig.context).stopped_at
    q_robot = emu.q
    np.testing.assert_allclose(q_robot, program(t_stop - PERIOD) if t_stop > 0 else HOME,
                               atol=5e-3)
    assert np.all(q_robot <= np.asarray(config.limits.q_max)) and np.all(
        q_robot >= config.limits.q_min)
    assert commanded == pytest.approx(UrDriverConfig().stop_deceleration)  # servoStop's a
    assert re.search(message, cause)


def test_stop_raises_at_the_next_update(make_rig, emu) -> None:
    rig = make_rig(_velocity_step)
    with hard_timeout(10.0), pytest.raises(RobotStopped, match="velocity limit") as stop:
        rig.advance(1.0)
    assert stop.value.kind == "limit"
    state = rig.driver.driver_state(rig.context)
    assert state.stopped_at == pytest.approx(0.2)
    assert rig.simulator.get_context().get_time() == pytest.approx(0.2 + PERIOD)


# ---------------------------------------------------------------------------- watchdog


def test_watchdog_stops_on_a_stale_estimate(make_rig, emu) -> None:
    stops_before = counts(emu).get(Command.SERVO_STOP, 0)

    def t_hat(t: float) -> float:  # estimates 30 ms behind, until they stop coming at 0.3 s
        return min(t, 0.3) - 0.03

    rig = make_rig(home, UrDriverConfig(stale_after_s=0.2), t_hat=t_hat)
    with hard_timeout(10.0), pytest.raises(RobotStopped, match="stale estimate") as stop:
        rig.advance(3.0)
    assert stop.value.kind == "watchdog"
    state = rig.driver.driver_state(rig.context)
    assert 0.47 < state.stopped_at <= 0.47 + 2 * PERIOD  # age 0.2 s at t = 0.47 s
    assert rig.status()["watchdog_tripped"] == 1
    assert counts(emu).get(Command.SERVO_STOP, 0) == stops_before + 1


def test_watchdog_stops_when_the_filter_diverges(make_rig, emu) -> None:
    def spread(t: float) -> np.ndarray:
        std = np.full(6, 0.01)
        if t >= 0.25:
            std[1] = math.radians(12.0)
        return std

    rig = make_rig(home, UrDriverConfig(), t_hat=lambda t: t, spread=spread)
    with hard_timeout(10.0), pytest.raises(RobotStopped, match="phi_y is 12.00 deg") as stop:
        rig.advance(3.0)
    assert stop.value.kind == "watchdog"
    assert rig.driver.driver_state(rig.context).stopped_at == pytest.approx(0.256)


# ---------------------------------------------------------------------------- connecting


def test_unreachable_robot_is_a_clear_error_quickly(emu) -> None:
    emu.drop_connections(keep_listening=False)  # nothing listens on 127.0.0.1:30004 now
    driver = UrDriver(HOST)
    simulator = Simulator(driver)
    start = time.monotonic()
    with hard_timeout(10.0), pytest.raises(UrConnectionError,
                                           match=r"127.0.0.1:30004 is unreachable") as error:
        simulator.Initialize()  # the initialization event connects
    elapsed = time.monotonic() - start
    print(f"\nunreachable: {1e3 * elapsed:.1f} ms: {error.value}")
    assert elapsed < 2.0
    assert driver.client_pid is None  # no client process was left behind


@pytest.mark.parametrize("version", [(5, 11, 1, 108318), (3, 2, 0, 0)])
def test_wrong_controller_version_is_a_clear_error(emu, version) -> None:
    emu.set_controller_version(*version)
    driver = UrDriver(HOST)
    text = ".".join(str(v) for v in version)
    with hard_timeout(10.0), pytest.raises(UrConnectionError,
                                           match=rf"runs version {text}; this driver supports "
                                                 r"3.10 to 3.99"):
        driver.open()
    assert driver.client_pid is None


def test_robot_in_protective_stop_is_refused_at_connect(emu) -> None:
    emu.protective_stop()
    start = time.monotonic()
    with hard_timeout(10.0), pytest.raises(UrConnectionError,
                                           match="safety mode PROTECTIVE_STOP: clear it"):
        UrDriver(HOST).open()
    assert time.monotonic() - start < 2.0  # ur_rtde alone would wait 5 s for its script


def test_move_to_brings_the_robot_to_the_start_pose(emu) -> None:
    emu.call("set_q", tuple(HOME + np.array([0.1, -0.05, 0.0, 0.0, 0.0, 0.2])))
    with hard_timeout(15.0), UrDriver(HOST) as driver:
        driver.move_to(HOME, speed=1.0, acceleration=2.0)
        np.testing.assert_allclose(emu.q, HOME, atol=1e-4)


def test_close_stops_servoing_and_the_script(make_rig, emu) -> None:
    stops = counts(emu).get(Command.STOP_SCRIPT, 0)
    rig = make_rig(home)
    with hard_timeout(10.0):
        rig.advance(0.2)
        assert emu.call("program_running")
        rig.driver.close()
    assert not emu.call("program_running")
    assert counts(emu).get(Command.STOP_SCRIPT, 0) == stops + 1
    assert rig.driver.client_pid is None


# ---------------------------------------------------------------------------- pure checks


def test_check_command_limits() -> None:
    config = UrDriverConfig().command_limits()
    q = HOME.copy()
    assert check_command(q, None, np.zeros(6), q, config) is None
    assert check_command(q + 0.02, q, np.full(6, 2.5), q, config) is None  # 2.5 rad/s steady
    assert "velocity" in check_command(q + 0.03, q, np.full(6, 3.0), q, config)
    assert "acceleration" in check_command(q + 0.02, q, np.zeros(6), q,
                                           replace(config, acceleration_limit_rad_s2=(300.0,) * 6))
    bad = q.copy()
    bad[3] = math.nan
    assert "non-finite command: joint 3 (wrist_1)" in check_command(bad, q, np.zeros(6), q,
                                                                    config)


def test_check_estimate_grace_and_age() -> None:
    config = UrDriverConfig(stale_after_s=0.2, estimate_grace_s=1.0)
    assert check_estimate(0.5, math.nan, np.full(6, 1.0), config) is None  # not armed yet
    assert "no trolley estimate yet" in check_estimate(1.1, math.nan, None, config)
    assert check_estimate(1.1, 0.95, np.full(6, math.nan), config) is None
    assert "0.250 s old" in check_estimate(1.2, 0.95, None, config)


def test_check_version_and_model() -> None:
    config = UrDriverConfig()
    check_version(ControllerInfo(HOST, (3, 15, 7, 0), "UR5"), config)
    with pytest.raises(UrConnectionError, match="robot model 'UR10'"):
        check_version(ControllerInfo(HOST, (3, 15, 7, 0), "UR10"), config)


def test_realtime_priority_falls_back_when_not_permitted(monkeypatch, caplog) -> None:
    from drake_swing.hardware import ur_client_process

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", refuse)
    with caplog.at_level("INFO"):
        how = ur_client_process.set_realtime_priority(80, all_threads=True)
    assert how == "normal scheduling (SCHED_FIFO not permitted: Operation not permitted)"
    assert "real-time scheduling not permitted (Operation not permitted)" in caplog.text
    assert ur_client_process.set_realtime_priority(0).startswith("normal scheduling")
