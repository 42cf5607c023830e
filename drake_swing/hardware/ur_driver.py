"""`UrDriver`: a real UR5 under servoJ as a Drake LeafSystem with the simulated robot's ports.

Every `period_s` (8 ms, the CB3's 125 Hz) the driver takes ``q_desired``, checks it, sends
``servoJ(q_desired, speed, acceleration, time=period_s, lookahead_time, gain)`` and reads the
actual q, qd and controller timestamp. ur_rtde runs in a child process
(drake_swing.hardware.ur_client_process) and every request to it has a timeout, so a crash or
a blocking call there cannot take the diagram down.

Connecting (`open()`, or lazily the initialization event): a socket probe first
(ur_client_process.probe_controller) so that an unreachable controller, a version outside
`supported_versions` (default CB3 3.10-3.x: ur_rtde 1.6.5 also connects to e-Series and fails
obscurely on old CB3s), another robot model, or a robot in a safety stop or not RUNNING fail
within a second with the reason. Call `open()` before Simulator.Initialize and
Simulator.ResetStatistics() after it: a realtime Simulator otherwise replays the connection
time at full speed. `move_to` is a moveJ for getting to the start pose before a run.

Stops. Any of the following stops the robot and is reported by name (``stop_cause``):

* limits, checked on every command *before* it is sent, never clamped: joint position in
  [q_min, q_max]; velocity |q_cmd - q_prev| / period <= v_max; acceleration
  |v_cmd - v_prev| / period <= a_max (v_cmd the command's finite difference). The first
  command must be within `start_tolerance_rad` of the measured q and then counts as the
  previous command (the controller absorbs that offset, it is no commanded motion).
* watchdog on the estimate (optional inputs), armed from `estimate_grace_s`
  (hardware_world.make_driver_config:
  program.start_s, when the robot starts following the estimate): ``t_hat`` older than
  `stale_after_s` or none at all; ``spread`` (the filter's posterior std, first three entries
  the angles) above `max_angle_std_rad` (default 5 deg; the converged filter on the base
  scenario's 1024 x 768 images is at 0.05-0.15 deg, on 128 x 96 test images at 0.3-5 deg).
* the link, each cycle: isConnected() False on either interface, the controller timestamp not
  advancing for `link_timeout_s` of wall time, no answer within `request_timeout_s`, the
  client process dead; cycles more than `max_cycle_interval_s` apart (the diagram is not
  keeping real time).
* the controller: a safety mode other than NORMAL/REDUCED (protective stop, ...), the control
  script not running, robot mode not RUNNING, servoJ refused.

On a stop the driver sends servoStop, but only while the link is known good (a limit or the
watchdog); after a loss it sends nothing, since any ur_rtde call may block or reconnect, and
it kills the client process in the cycle that detects the loss, so ur_rtde's own reconnect
threads cannot re-upload the script either. The
controller-side RTDE watchdog (`controller_watchdog_hz`, set at connect) stops the control
script when commands stop arriving, which covers a lost link and a dead diagram. Then the
driver holds: it sends nothing more. Raising vs holding: with `raise_on_stop` (default) the
next update raises `RobotStopped` naming the cause, so Simulator.AdvanceTo ends with it; a
live run should end there rather than go on with a frozen robot. With `raise_on_stop=False`
the driver keeps holding and reports through ``status`` and `stop_cause`.

Where state lives. Everything the Drake side needs (measured state, previous commands, the
stop cause, counters, timing statistics) is the abstract state in the Context. The child
process is a resource held on the system (`UrClient`): it is started lazily by the
initialization event (or explicitly by `open()`), and closed by `close()`, the context manager,
or at interpreter exit. Wall-clock times (monotonic) are part of the state because a real robot
runs on the wall clock; run the Simulator with realtime rate 1. One driver drives one robot:
simulate one Context per driver.
"""

import math
import time
import weakref
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from drake_swing.hardware.ur_client_process import (
    ControllerInfo,
    RobotState,
    ServoParameters,
    UrClient,
    UrClientDiedError,
    UrClientTimeoutError,
    UrConnectionError,
    probe_controller,
)
from drake_swing.systems.command_limits import (
    CommandLimits,
    check_command,
)
from drake_swing.systems.context_value import ContextValue

SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
                5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP",
                8: "VIOLATION", 9: "FAULT"}
RUNTIME_STATES = {0: "STOPPING", 1: "STOPPED", 2: "PLAYING", 3: "PAUSING", 4: "PAUSED",
                  5: "RESUMING"}
ROBOT_MODE_RUNNING = 7

# status output layout
STATUS_NAMES = ("connected", "protective_stop", "watchdog_tripped", "commands_sent", "stopped",
                "limit_violation")


class RobotStopped(RuntimeError):  # noqa: N818  (it names what happened, like StopIteration)
    """The driver stopped the robot; `kind`: limit, watchdog, link, controller, client, timing."""

    def __init__(self, kind: str, cause: str) -> None:
        super().__init__(f"UR driver stopped the robot ({kind}): {cause}")
        self.kind = kind
        self.cause = cause


@dataclass(frozen=True)
class UrDriverConfig:
    """Driver parameters (drake_swing.stations.hardware_world.driver_config fills the period
    and limits from a scenario)."""

    period_s: float = 0.008
    # servoJ arguments: speed and acceleration are ignored by UR's servoj; lookahead in
    # [0.03, 0.2] s and gain in [100, 2000] as URScript documents.
    servo_speed: float = 0.5
    servo_acceleration: float = 0.5
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    # Joint position, velocity, acceleration and start-pose limits (a UR5's by default); their
    # period is `period_s`.
    limits: CommandLimits = field(default_factory=CommandLimits)
    stop_deceleration: float = 10.0  # servoStop's a (ur_rtde: tool deceleration, m/s^2)
    # Watchdog on the estimate (only when the t_hat / spread inputs are connected).
    stale_after_s: float = 0.25
    estimate_grace_s: float = 0.0
    max_angle_std_rad: float = math.radians(5.0)
    # Link.
    # isConnected() catches a dropped link within a cycle; this catches a stream that goes on
    # with a frozen timestamp (hung controller). 100 ms, not one cycle: on a loaded machine
    # (numba's parallel kernels take every core) the receive thread can lag ~50 ms.
    link_timeout_s: float = 0.1
    request_timeout_s: float = 0.1
    max_cycle_interval_s: float = 0.2  # below the controller watchdog's period
    connect_timeout_s: float = 15.0
    probe_timeout_s: float = 1.0
    controller_watchdog_hz: float = 4.0  # 0: none
    # SCHED_FIFO priority of the ur_rtde client process and its threads where the OS permits
    # (ur_rtde's rt_priority); 0: normal scheduling. See set_realtime_priority.
    client_rt_priority: int = 80
    rtde_frequency_hz: float = -1.0  # ur_rtde default: the controller's rate
    # CB3 with PolyScope 3.10 or later: the servo model (delay, lag, 125 Hz) is a CB3's.
    supported_versions: tuple[tuple[int, int], tuple[int, int]] = ((3, 10), (3, 99))
    expected_model: str | None = "UR5"
    raise_on_stop: bool = True

    def command_limits(self) -> CommandLimits:
        """The checks of drake_swing.systems.command_limits with this driver's limits."""
        return replace(self.limits, period_s=self.period_s)


@dataclass(frozen=True)
class CycleStatistics:
    """Wall-clock timing of the periodic updates and of the requests to the client."""

    cycles: int = 0
    interval_sum: float = 0.0
    interval_sum_sq: float = 0.0
    interval_min: float = math.inf
    interval_max: float = 0.0
    late_cycles: int = 0  # interval > 1.5 periods
    request_sum: float = 0.0
    request_max: float = 0.0
    stall_max: float = 0.0  # longest wall time without the controller timestamp advancing

    def add(self, interval: float | None, request: float, stall: float, period: float
            ) -> "CycleStatistics":
        s = replace(self, request_sum=self.request_sum + request,
                    request_max=max(self.request_max, request),
                    stall_max=max(self.stall_max, stall))
        if interval is None:
            return s
        return replace(s, cycles=s.cycles + 1, interval_sum=s.interval_sum + interval,
                       interval_sum_sq=s.interval_sum_sq + interval**2,
                       interval_min=min(s.interval_min, interval),
                       interval_max=max(s.interval_max, interval),
                       late_cycles=s.late_cycles + (interval > 1.5 * period))

    def summary(self) -> dict[str, float]:
        n = max(self.cycles, 1)
        mean = self.interval_sum / n
        std = math.sqrt(max(self.interval_sum_sq / n - mean**2, 0.0))
        return {"cycles": self.cycles, "interval_mean_ms": 1e3 * mean,
                "interval_std_ms": 1e3 * std,
                "interval_min_ms": 1e3 * self.interval_min if self.cycles else math.nan,
                "interval_max_ms": 1e3 * self.interval_max, "late_cycles": self.late_cycles,
                "request_mean_ms": 1e3 * self.request_sum / max(self.cycles + 1, 1),
                "request_max_ms": 1e3 * self.request_max,
                "controller_stall_max_ms": 1e3 * self.stall_max}


@dataclass(frozen=True)
class _DriverState(ContextValue):
    connected: bool = False
    q: np.ndarray = field(default_factory=lambda: np.zeros(6))
    v: np.ndarray = field(default_factory=lambda: np.zeros(6))
    controller_time: float = math.nan
    q_prev: np.ndarray | None = None  # last command sent (None: nothing sent yet)
    v_prev: np.ndarray = field(default_factory=lambda: np.zeros(6))
    commands_sent: int = 0
    last_advance_wall: float = math.nan  # when the controller timestamp last moved
    last_cycle_wall: float | None = None
    kind: str | None = None  # set once stopped
    cause: str | None = None
    protective_stop: bool = False
    stopped_at: float = math.nan  # sim time of the stop
    timing: CycleStatistics = field(default_factory=CycleStatistics)



def _close_client(client: UrClient, graceful: bool) -> None:
    client.close(graceful=graceful)


def check_version(info: ControllerInfo, config: UrDriverConfig) -> None:
    """Raises UrConnectionError unless the controller is one this driver is built for and the
    robot is ready (powered, brakes released, no safety stop)."""
    low, high = config.supported_versions
    version = ".".join(str(v) for v in info.version)
    if not low <= tuple(info.version[:2]) <= high:
        raise UrConnectionError(
            f"UR controller at {info.host} runs version {version}; this driver supports "
            f"{low[0]}.{low[1]} to {high[0]}.{high[1]} (a CB3 at 125 Hz: the servo model and "
            f"period of the scenario are a CB3's); change UrDriverConfig.supported_versions "
            f"only with a servo model for that controller")
    if config.expected_model and info.model is not None and info.model != config.expected_model:
        raise UrConnectionError(
            f"UR controller at {info.host} reports robot model {info.model!r}, expected "
            f"{config.expected_model!r}: the kinematics and limits are a {config.expected_model}'s")
    # ur_rtde would wait 5 s for its script and then fail without saying why.
    if info.safety_mode not in (None, "NORMAL", "REDUCED"):
        raise UrConnectionError(
            f"UR robot at {info.host} is in safety mode {info.safety_mode}: clear it on the "
            f"teach pendant (e.g. unlock the protective stop) before running")
    if info.robot_mode not in (None, "RUNNING"):
        raise UrConnectionError(
            f"UR robot at {info.host} is in robot mode {info.robot_mode}: power it on and "
            f"release the brakes (robot mode RUNNING) before running")


def check_estimate(t: float, t_hat: float | None, spread: np.ndarray | None,
                   config: UrDriverConfig) -> str | None:
    """The watchdog on the trolley estimate (module docstring): a message, or None."""
    if t < config.estimate_grace_s:
        return None  # the robot does not follow the estimate yet
    if t_hat is not None:
        if math.isnan(t_hat):
            return (f"stale estimate: no trolley estimate yet at t = {t:.3f} s "
                    f"(armed from {config.estimate_grace_s} s)")
        if t - t_hat > config.stale_after_s:
            return (f"stale estimate: the latest trolley estimate (t_hat = {t_hat:.3f} s) is "
                    f"{t - t_hat:.3f} s old at t = {t:.3f} s (limit {config.stale_after_s} s)")
    if spread is not None:
        angles = np.asarray(spread[:3], float)
        over = np.flatnonzero(np.isfinite(angles) & (angles > config.max_angle_std_rad))
        if over.size:
            i = int(over[0])
            return (f"filter diverged: std of trolley angle phi_{'xyz'[i]} is "
                    f"{math.degrees(angles[i]):.2f} deg > "
                    f"{math.degrees(config.max_angle_std_rad):.2f} deg")
    return None


def check_robot(reply: RobotState) -> tuple[str, str] | None:
    """(kind, message) if the controller's state forbids servoing, else None."""
    if not reply.receive_connected:
        return "link", "connection lost: RTDE receive interface disconnected (isConnected False)"
    if not reply.control_connected:
        return "link", "connection lost: RTDE control interface disconnected (isConnected False)"
    if reply.safety_mode not in (1, 2):
        name = SAFETY_MODES.get(reply.safety_mode, str(reply.safety_mode))
        what = "protective stop" if reply.safety_mode == 3 else "safety stop"
        return "controller", f"{what}: controller safety mode {name}"
    if reply.robot_mode != ROBOT_MODE_RUNNING:
        return "controller", f"robot mode {reply.robot_mode} is not RUNNING (7)"
    if not reply.program_running or reply.runtime_state != 2:
        state = RUNTIME_STATES.get(reply.runtime_state, str(reply.runtime_state))
        return "controller", (f"the ur_rtde control script is not running on the controller "
                              f"(runtime state {state}); was it stopped from the pendant or by "
                              f"the RTDE watchdog?")
    if reply.sent and not reply.servo_ok:
        return "controller", "servoJ refused by ur_rtde"
    return None


class UrDriver(LeafSystem):
    """A UR5 under servoJ through ur_rtde (module docstring).

    .. pydrake_system::

        name: UrDriver
        input_ports:
        - q_desired
        - t_hat (optional)
        - spread (optional)
        output_ports:
        - q_measured
        - v_measured
        - controller_time
        - status

    ``q_desired`` (6) joint set-points, sent every ``period_s``; ``t_hat`` (1) and ``spread``
    (6) the estimator's outputs of the same names, for the watchdog. ``q_measured`` (6) and
    ``v_measured`` (6) are actual_q and actual_qd, ``controller_time`` (1) the controller's
    timestamp (NaN before connecting), ``status`` (6) = [connected (0 before connecting and
    after a link loss), protective_stop, watchdog_tripped, commands_sent, stopped (any cause),
    limit_violation].
    """

    def __init__(self, robot_ip: str, config: UrDriverConfig = UrDriverConfig(),
                 q_initial: np.ndarray | None = None) -> None:
        super().__init__()
        self.robot_ip = robot_ip
        self.config = config
        self._client: UrClient | None = None  # the resource (module docstring)
        self._finalizer: weakref.finalize | None = None
        self.controller: ControllerInfo | None = None
        self.client_log: Path | None = None  # where ur_rtde's diagnostics go (UrClient)
        q0 = np.zeros(6) if q_initial is None else np.asarray(q_initial, float)
        self.DeclareVectorInputPort("q_desired", 6)
        self.DeclareVectorInputPort("t_hat", 1)
        self.DeclareVectorInputPort("spread", 6)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_DriverState(q=q0)))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period_s, 0.0, self._update)
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareVectorOutputPort("q_measured", 6, self._out(lambda s: s.q),
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("v_measured", 6, self._out(lambda s: s.v),
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("controller_time", 1,
                                     self._out(lambda s: [s.controller_time]),
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("status", len(STATUS_NAMES), self._out(self._status),
                                     prerequisites_of_calc=deps)

    # ------------------------------------------------------------------ the resource

    def open(self) -> RobotState:
        """Probes the controller, starts the client process and connects (idempotent).

        Raises UrConnectionError with the reason: unreachable, unsupported version or model,
        ur_rtde refusing to connect, or no answer within `connect_timeout_s`.
        """
        c = self.config
        if self._client is not None and self._client.alive and self._client.healthy:
            return self._client.request("read", timeout_s=c.request_timeout_s)
        self.close()
        info = probe_controller(self.robot_ip, c.probe_timeout_s)
        check_version(info, c)
        self.controller = info
        client = UrClient(self.robot_ip, self.client_log)
        self._client = client
        self._finalizer = weakref.finalize(self, _close_client, client, True)
        try:
            return client.connect(c.rtde_frequency_hz, c.controller_watchdog_hz,
                                  c.connect_timeout_s, c.client_rt_priority)
        except (UrClientTimeoutError, UrClientDiedError) as e:
            self.close(graceful=False)
            raise UrConnectionError(f"connecting to the UR controller at {self.robot_ip}: {e}"
                                    ) from e
        except UrConnectionError:
            self.close(graceful=False)
            raise

    def close(self, graceful: bool = True) -> bool:
        """Ends the client process: servoStop, stopScript and disconnect over a good link;
        after a loss (or with graceful=False) the process is killed without a ur_rtde call.
        Returns whether servoStop was acknowledged."""
        stopped = self.servo_stop() if graceful else False
        client, self._client = self._client, None
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        if client is not None:
            client.close(graceful=graceful)
        return stopped

    @property
    def client_scheduling(self) -> str:
        """How the ur_rtde client process is scheduled (set at connect), for the log."""
        return self._client.scheduling if self._client is not None else ""

    @property
    def client_pid(self) -> int | None:
        """The ur_rtde client process's id (diagnostics), None when not running."""
        return self._client.pid if self._client is not None else None

    def servo_stop(self) -> bool:
        """servoStop now if the link is known good (never after a loss); True if it stopped."""
        client = self._client
        if client is None or not client.healthy or not client.alive:
            return False
        try:
            return bool(client.request("servo_stop", self.config.stop_deceleration,
                                       timeout_s=max(0.5, self.config.request_timeout_s)))
        except (UrClientTimeoutError, UrClientDiedError, RuntimeError):
            return False

    def __enter__(self) -> "UrDriver":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def move_to(self, q: np.ndarray, speed: float = 0.3, acceleration: float = 0.5) -> None:
        """moveJ to `q` before a run (blocking, bounded by the time the move should take)."""
        c = self.config
        q = np.asarray(q, float)
        reason = check_command(q, q, np.zeros(6), q, c.command_limits())  # positions only
        if reason is not None:
            raise ValueError(f"move_to: {reason}")
        state = self.open()
        distance = float(np.max(np.abs(q - np.asarray(state.q))))
        timeout = 2.0 + 2.0 * (distance / speed + speed / acceleration)
        assert self._client is not None
        try:
            arrived = self._client.request("move_j", q.tolist(), speed, acceleration, timeout,
                                           timeout_s=timeout + 1.0)
        except BaseException:  # a stop signal or a timeout: the move must not go on
            self._client.interrupt()
            raise
        if not arrived:
            raise RobotStopped("controller", "moveJ to the start pose was refused or stopped")

    # ------------------------------------------------------------------ Drake side

    def driver_state(self, context: Context) -> _DriverState:
        return context.get_abstract_state(self._state).get_value()

    def stop_cause(self, context: Context) -> str | None:
        return self.driver_state(context).cause

    def cycle_statistics(self, context: Context) -> dict[str, float]:
        return self.driver_state(context).timing.summary()

    def _out(self, fn):
        def calc(context: Context, output: BasicVector) -> None:
            output.SetFromVector(fn(self.driver_state(context)))
        return calc

    def _status(self, s: _DriverState) -> list[float]:
        return [s.connected and s.kind not in ("link", "client"), s.protective_stop,
                s.kind == "watchdog",
                s.commands_sent, s.kind is not None, s.kind == "limit"]

    def _initialize(self, context: Context, state: State) -> None:
        reply = self.open()
        s = replace(self.driver_state(context), connected=True, q=np.array(reply.q),
                    v=np.array(reply.qd), controller_time=reply.timestamp,
                    last_advance_wall=time.monotonic())
        state.get_mutable_abstract_state(self._state).set_value(s)

    def _input(self, context: Context, index: int) -> np.ndarray | None:
        port = self.get_input_port(index)
        return port.Eval(context) if port.HasValue(context) else None

    def _stop(self, s: _DriverState, t: float, kind: str, cause: str, send_servo_stop: bool
              ) -> _DriverState:
        if kind in ("link", "client") and self._client is not None:
            # After a loss the client is killed in this cycle: ur_rtde would otherwise
            # reconnect on its own (within ~50 ms) and re-upload its script.
            self._client.kill()
        elif send_servo_stop and not self.servo_stop():
            cause += "; servoStop was not acknowledged"
        return replace(s, kind=kind, cause=cause, stopped_at=t)

    def _update(self, context: Context, state: State) -> None:
        s = self.driver_state(context)
        c = self.config
        if s.kind is not None:
            if c.raise_on_stop:
                raise RobotStopped(s.kind, s.cause or "")
            return  # hold: nothing is sent after a stop
        if self._client is None:
            raise RobotStopped("client", "the driver is not connected (was it closed?)")
        t = context.get_time()
        now = time.monotonic()
        out = state.get_mutable_abstract_state(self._state)

        interval = None if s.last_cycle_wall is None else now - s.last_cycle_wall
        if interval is not None and interval > c.max_cycle_interval_s:
            out.set_value(self._stop(s, t, "timing", (
                f"cycle overrun: {interval:.3f} s between two updates (limit "
                f"{c.max_cycle_interval_s} s): the diagram is not keeping real time"), True))
            return
        t_hat = self._input(context, 1)
        reason = check_estimate(t, None if t_hat is None else float(t_hat[0]),
                                self._input(context, 2), c)
        if reason is not None:
            out.set_value(self._stop(s, t, "watchdog", reason, True))
            return
        q_cmd = np.array(self.get_input_port(0).Eval(context), float)
        reason = check_command(q_cmd, s.q_prev, s.v_prev, s.q, c.command_limits())
        if reason is not None:
            out.set_value(self._stop(s, t, "limit", reason, True))
            return

        servo = ServoParameters(c.servo_speed, c.servo_acceleration, c.period_s,
                                c.lookahead_time_s, c.gain)
        start = time.monotonic()
        try:
            reply: RobotState = self._client.request("cycle", q_cmd.tolist(), servo,
                                                     timeout_s=c.request_timeout_s)
        except (UrClientTimeoutError, UrClientDiedError) as e:
            kind = "link" if isinstance(e, UrClientTimeoutError) else "client"
            out.set_value(self._stop(s, t, kind, f"connection lost: {e}", False))
            return
        request = time.monotonic() - start

        advanced = reply.timestamp != s.controller_time
        last_advance = now if advanced else s.last_advance_wall
        stall = 0.0 if interval is None else now - s.last_advance_wall
        s = replace(s, q=np.array(reply.q), v=np.array(reply.qd),
                    controller_time=reply.timestamp, last_advance_wall=last_advance,
                    last_cycle_wall=now,
                    timing=s.timing.add(interval, request, stall, c.period_s))
        if reply.sent:
            q_prev = q_cmd if s.q_prev is None else s.q_prev
            s = replace(s, q_prev=q_cmd, v_prev=(q_cmd - q_prev) / c.period_s,
                        commands_sent=s.commands_sent + 1)
        problem = check_robot(reply)
        if problem is None and now - last_advance > c.link_timeout_s:
            problem = ("link", f"connection lost: controller timestamp frozen at "
                               f"{reply.timestamp:.3f} s for {1e3 * (now - last_advance):.0f} ms "
                               f"(limit {1e3 * c.link_timeout_s:.0f} ms)")
        if problem is not None:
            kind, cause = problem
            # servoStop only to a script that runs; otherwise the controller has stopped
            # already (protective stop, script gone) or cannot be told safely (link).
            s = replace(s, protective_stop=reply.safety_mode == 3)
            s = self._stop(s, t, kind, cause, kind == "controller" and reply.program_running)
        out.set_value(s)
