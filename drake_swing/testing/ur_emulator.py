"""Loopback emulator of a UR5 CB3 controller (PolyScope 3.15, 125 Hz) for the ur_rtde 1.6.5 client.

It serves, on a 127.x address only, what the unmodified `rtde_control.RTDEControlInterface` and
`rtde_receive.RTDEReceiveInterface` need:

* RTDE (port 30004, protocol 1 and 2): version handshake, output/input recipe setup answered with
  the real variable types (``NOT_FOUND`` for variables the emulated version lacks, ``IN_USE`` for
  input variables another connection holds), start/pause, output packages at the client's
  frequency but at most one per control cycle, input packages written to the input registers.
* Dashboard server (port 29999): the PolyScope 3.15 line commands with their replies.
* Script port (port 30003, the realtime interface; ur_rtde's ScriptClient sends its program
  there): URScript programs are received but not interpreted. A program that is ur_rtde's
  ``rtde_control`` script is played through its register protocol: the command id is read from
  ``input_int_register_<offset>`` every cycle, arguments from ``input_double_register_*``, the
  handshake is written to ``output_int_register_<offset>`` (1 ready, 2 done) and the async progress
  to ``output_int_register_<offset + 2>``; ``runtime_state`` and robot_status_bits bit 1 tell
  whether it runs. Other ``def`` programs run for one cycle; one-line statements interrupt the
  running program (``stopj``/``stopl`` also stop the arm). The realtime data stream a real 30003
  port sends is not emulated: ur_rtde never reads it.

Motion model, updated every control cycle (default 8 ms): each joint tracks its goal with a
first-order lag (time constant `servo_time_constant`, default 0.02 s, discretised exactly),
limited to `velocity_limit` (3.15 rad/s) and `acceleration_limit` (default 40 rad/s^2, braking in
time so that it does not overshoot). servoJ sets the goal (its speed/acceleration/lookahead/gain
arguments are ignored, as UR's servoj ignores speed and acceleration); moveJ moves with its own
speed and acceleration (capped by the limits); speedJ ramps to a joint velocity; servoStop,
speedStop and stopJ decelerate to rest. ``timestamp`` is the number of cycles since start times
the cycle period; `target_q` is the commanded goal.

Fault injection (thread-safe): `drop_connections` (abortive close, RST by default, of every
client socket; optionally the listeners close too, until `resume_listening`), `protective_stop`
(safety mode PROTECTIVE_STOP, arm halts at once, program stops), `emergency_stop` (safety mode
ROBOT_EMERGENCY_STOP, the same and robot mode POWER_OFF), `freeze_clock` (timestamp stops
advancing while packages keep coming) and `set_controller_version` (what RTDE 'v' and the
dashboard report, and which variables exist; the cycle rate stays `control_period`). Each
fault (or `mark_fault`) snapshots the command counts: `since_fault` tells what the client sent
after it, e.g. how many servoJ got through.

ur_rtde's bindings hold the GIL while waiting for the controller, so a client in the same
interpreter as the emulator deadlocks: run one of them in another process (`UrEmulatorProcess`
in `drake_swing.testing.ur_emulator_process` runs the emulator in a child).

ur_rtde 1.6.5 as seen against this emulator (a driver must design around it): after a dropped
link RTDEReceiveInterface.isConnected() turns False at once and the getters return frozen
values (reconnect() recovers); RTDEControlInterface reconnects on its own from two threads at
once, each time stopping and re-uploading its script, and can crash the process; with the
controller unreachable, servoJ/isProgramRunning may keep returning True or block ~4 s each.
"""

import argparse
import ipaddress
import logging
import math
import re
import signal
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from types import TracebackType

import numpy as np

from drake_swing.hardware import rtde_protocol as rtde
from drake_swing.testing import ur_kinematics

LOG = logging.getLogger(__name__)

DEFAULT_RTDE_PORT = 30004
DEFAULT_DASHBOARD_PORT = 29999
DEFAULT_SCRIPT_PORT = 30003
DEFAULT_VERSION = (3, 15, 7, 106331)
DEFAULT_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)

_IO_TIMEOUT = 0.5  # s; bounds every blocking socket call so shutdown is never stuck
_ACCEPT_TIMEOUT = 0.25  # s
_MAX_QUEUED_PACKAGES = 32  # output packages kept for a slow client before dropping the oldest
SERVOJ_TIMES_KEPT = 1 << 16  # servoJ receipt times kept after a mark_fault (since_fault)


class RobotMode(IntEnum):
    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7


class SafetyMode(IntEnum):
    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9


class RuntimeState(IntEnum):
    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


# robot_status_bits
ROBOT_STATUS_POWER_ON = 1 << 0
ROBOT_STATUS_PROGRAM_RUNNING = 1 << 1
# safety_status_bits (bit i set for the mode of the same name; 10: stopped due to safety)
SAFETY_STATUS_BIT = {
    SafetyMode.NORMAL: 0,
    SafetyMode.REDUCED: 1,
    SafetyMode.PROTECTIVE_STOP: 2,
    SafetyMode.RECOVERY: 3,
    SafetyMode.SAFEGUARD_STOP: 4,
    SafetyMode.SYSTEM_EMERGENCY_STOP: 5,
    SafetyMode.ROBOT_EMERGENCY_STOP: 6,
    SafetyMode.VIOLATION: 8,
    SafetyMode.FAULT: 9,
}
SAFETY_STATUS_STOPPED_DUE_TO_SAFETY = 1 << 10
JOINT_MODE_RUNNING = 253
JOINT_MODE_POWER_OFF = 239


class Command(IntEnum):
    """Command ids of ur_rtde 1.6.5's rtde_control script (input_int_register_<offset>)."""

    NO_CMD = 0
    MOVEJ = 1
    MOVEJ_IK = 2
    MOVEL = 3
    MOVEL_FK = 4
    FORCE_MODE = 6
    FORCE_MODE_STOP = 7
    ZERO_FT_SENSOR = 8
    SPEEDJ = 9
    SPEEDL = 10
    SERVOJ = 11
    SERVOC = 12
    SPEED_STOP = 15
    SERVO_STOP = 16
    SET_PAYLOAD = 17
    TEACH_MODE = 18
    END_TEACH_MODE = 19
    SERVOL = 24
    GET_STEPTIME = 26
    SET_TCP = 29
    PROTECTIVE_STOP = 31
    STOPL = 33
    STOPJ = 34
    SET_WATCHDOG = 35
    STOP_SCRIPT = 255


# Commands the script executes every cycle and answers with "ready" (1) instead of "done" (2).
REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
HANDSHAKE_READY = 1
HANDSHAKE_DONE = 2

# Markers of ur_rtde's control script, and its register offsets (0, or 24 for the upper range).
# ur_rtde 1.6.5 writes the value after the placeholder comment, i.e. at the start of the next
# line: "global reg_offset_int = # int register offset\n0    global ...".
_CONTROL_SCRIPT_MARKERS = ("read_input_integer_register", "write_output_integer_register")
_OFFSET_INT_RE = re.compile(r"global\s+reg_offset_int\s*=\s*(?:#[^\n]*\n)?\s*(\d+)")
_OFFSET_FLOAT_RE = re.compile(r"global\s+reg_offset_float\s*=\s*(?:#[^\n]*\n)?\s*(\d+)")
_DEF_RE = re.compile(r"^\s*(def|sec)\s+(\w+)\s*\(")


def check_loopback(host: str) -> str:
    """Returns `host` as an IPv4 literal if it is a loopback (127.0.0.0/8) address.

    Raises ValueError for anything else: the emulator must never be reachable off this machine.
    """
    if host == "localhost":
        return "127.0.0.1"
    try:
        address = ipaddress.ip_address(host)
    except ValueError as exc:
        raise ValueError(f"UR emulator host must be a 127.x.x.x address, got {host!r}") from exc
    if address.version != 4 or not address.is_loopback:
        raise ValueError(f"UR emulator host must be a 127.x.x.x address, got {host!r}")
    return str(address)


def _recipe_names(payload: bytes) -> list[str]:
    # ur_rtde 1.6.5 ends its variable lists with a comma; the controller ignores empty names.
    return [name.strip() for name in payload.decode("ascii", "replace").split(",") if name.strip()]


class _Connection:
    """One accepted TCP client; `abort` wakes its reader, the reader closes it."""

    def __init__(self, sock: socket.socket, kind: str) -> None:
        sock.settimeout(_IO_TIMEOUT)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self.kind = kind
        self.closing = threading.Event()
        self.closed = threading.Event()
        self._send_lock = threading.Lock()

    def recv_exact(self, n: int) -> bytes | None:
        """Exactly `n` bytes, or None once the peer closed or the connection is aborted."""
        chunks = []
        while n > 0:
            chunk = self.recv_some(n)
            if chunk is None:
                return None
            chunks.append(chunk)
            n -= len(chunk)
        return b"".join(chunks)

    def recv_some(self, limit: int = 65536) -> bytes | None:
        while not self.closing.is_set():
            try:
                chunk = self.sock.recv(limit)
            except TimeoutError:
                continue
            except OSError:
                return None
            return chunk or None
        return None

    def sendall(self, data: bytes) -> bool:
        with self._send_lock:
            if self.closing.is_set():
                return False
            try:
                self.sock.sendall(data)
                return True
            except OSError:
                self.abort()
                return False

    def abort(self, reset: bool = True) -> None:
        """Ends the connection; with `reset` the peer gets an RST (as when a controller dies)."""
        if self.closing.is_set():
            return
        self.closing.set()
        try:
            if reset:
                # Linger 0 turns the final close into an RST instead of an orderly FIN.
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                # SHUT_RD wakes a blocked recv without sending anything yet.
                self.sock.shutdown(socket.SHUT_RD)
            else:
                self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def close(self) -> None:
        self.closing.set()
        with self._send_lock:
            try:
                self.sock.close()
            except OSError:
                pass
        self.closed.set()


@dataclass
class _Recipe:
    names: list[str]
    types: list[str]
    packer: struct.Struct

    @classmethod
    def of(cls, names: list[str], types: list[str]) -> "_Recipe":
        return cls(names, types, rtde.recipe_struct(types))


class _RtdeSession:
    """State of one RTDE client connection; data packages go out through its sender thread."""

    def __init__(self, conn: _Connection) -> None:
        self.conn = conn
        self.protocol = 1
        self.output: _Recipe | None = None
        self.output_failed = False
        self.output_every = 1
        self.inputs: dict[int, _Recipe] = {}
        self.next_input_id = 1
        self.claimed: set[str] = set()
        self.started = False
        self._pending: deque[tuple[bytes, bool]] = deque()
        self._cond = threading.Condition()

    def queue(self, data: bytes, droppable: bool = False) -> None:
        with self._cond:
            if droppable and len(self._pending) >= _MAX_QUEUED_PACKAGES:
                # A client that does not read loses old packages, like on a real controller.
                for i, (_, old_droppable) in enumerate(self._pending):
                    if old_droppable:
                        del self._pending[i]
                        break
            self._pending.append((data, droppable))
            self._cond.notify()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify()

    def run_sender(self) -> None:
        while not self.conn.closing.is_set():
            with self._cond:
                if not self._pending:
                    self._cond.wait(_IO_TIMEOUT)
                batch = b"".join(data for data, _ in self._pending)
                self._pending.clear()
            if batch and not self.conn.sendall(batch):
                return


@dataclass
class _ControlProgram:
    """The running program; `control` says it is ur_rtde's register-driven control script."""

    name: str
    control: bool
    int_offset: int = 0
    float_offset: int = 0
    start_countdown: int = 0
    executing: bool = False
    blocking: Callable[[], bool] | None = None  # a synchronous move/stop: done when it is true
    async_motion: "_Motion | None" = None  # the async move whose end the progress register shows
    watchdog_period: float | None = None
    async_wr_count: int = 0
    async_op_id: int = 0
    cycles_left: int | None = None  # opaque programs end after this many cycles


@dataclass
class _Motion:
    mode: str = "hold"  # hold | servo | move | speed | stop
    goal: np.ndarray = field(default_factory=lambda: np.zeros(6))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(6))  # speedJ target
    speed_limit: float = 0.0
    accel: float = 0.0


class UrEmulator:
    """A loopback UR controller that ur_rtde 1.6.5 connects to; see the module docstring.

    Use as a context manager or call `start()` / `stop()`. Ports may be 0 to pick free ones
    (see `ports`), but ur_rtde 1.6.5 always connects to 30004 and 29999.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        rtde_port: int = DEFAULT_RTDE_PORT,
        dashboard_port: int = DEFAULT_DASHBOARD_PORT,
        script_port: int = DEFAULT_SCRIPT_PORT,
        control_period: float = 0.008,
        q_initial: Sequence[float] = DEFAULT_Q,
        *,
        servo_time_constant: float = 0.02,
        velocity_limit: float = 3.15,
        acceleration_limit: float = 40.0,
        controller_version: tuple[int, int, int, int] = DEFAULT_VERSION,
        script_start_delay: float = 0.05,
        protective_stop_unlock_delay: float = 5.0,
        robot_model: str = "UR5",
        serial_number: str = "2017300000",
    ) -> None:
        self.host = check_loopback(host)
        if control_period <= 0.0:
            raise ValueError("control_period must be positive")
        if len(q_initial) != 6:
            raise ValueError("q_initial must have 6 joint angles")
        self.control_period = float(control_period)
        self.servo_time_constant = float(servo_time_constant)
        self.velocity_limit = float(velocity_limit)
        self.acceleration_limit = float(acceleration_limit)
        self.script_start_delay = float(script_start_delay)
        self.protective_stop_unlock_delay = float(protective_stop_unlock_delay)
        self.robot_model = robot_model
        self.serial_number = serial_number
        self._requested_ports = {
            "rtde": int(rtde_port),
            "dashboard": int(dashboard_port),
            "script": int(script_port),
        }
        self._lock = threading.RLock()
        self._stop_event = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listeners: dict[str, socket.socket] = {}
        self._accept_threads: list[threading.Thread] = []
        self._bound_ports: dict[str, int] = {}
        self._connections: set[_Connection] = set()
        self._sessions: list[_RtdeSession] = []
        self._conn_threads: dict[_Connection, threading.Thread] = {}
        self._running = False

        # Controller state (guarded by _lock).
        self._version = tuple(int(v) for v in controller_version)
        self._q = np.array(q_initial, dtype=float)
        self._qd = np.zeros(6)
        self._qdd = np.zeros(6)
        self._motion = _Motion(goal=self._q.copy())
        self._clock_ticks = 0
        self._cycle = 0
        self._clock_frozen = False
        self._repeat_state = False
        self._frozen_snapshot: dict[str, object] | None = None
        self._robot_mode = RobotMode.RUNNING
        self._safety_mode = SafetyMode.NORMAL
        self._protective_stop_time = 0.0
        self._runtime_state = RuntimeState.STOPPED
        self._program: _ControlProgram | None = None
        self._loaded_program = ""
        self._payload = (0.0, (0.0, 0.0, 0.0))
        self._in_regs: dict[str, object] = {}
        self._out_regs: dict[str, object] = {}
        self._input_owner: dict[str, _RtdeSession] = {}
        self._input_written: dict[str, float] = {}
        self._fk_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self._prev_flange = (ur_kinematics.joint_frames(self._q)[-1], 0)
        self.packages_sent = 0  # RTDE output packages queued to clients, all sessions
        self.programs_received: list[str] = []  # names of the programs sent to the script port
        self.last_program_text = ""  # full text of the last def/sec program received
        # control-script command id -> times executed (realtime ones count once per cycle)
        self.command_counts: dict[int, int] = {}
        self.dashboard_log: list[str] = []  # dashboard commands received
        self.servoj_received = 0  # RTDE input packages that carried a servoJ command
        self._fault_servoj = 0
        # Receipt times of the servoJ since a mark_fault (None before one), the newest
        # SERVOJ_TIMES_KEPT: minutes at 125 Hz, more than any fault case watches.
        self._servoj_times: deque[float] | None = None
        # (timestamp, q) after each cycle's motion once `record_motion` is called (tests).
        self.motion_history: deque[tuple[float, np.ndarray]] | None = None
        self._fault_counts: dict[int, int] = {}  # command_counts when the last fault began
        self._fault_programs = 0
        self._fault_time = time.monotonic()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "UrEmulator":
        """Binds the listeners (raises OSError if a port is taken) and starts serving."""
        if self._running:
            return self
        self._stop_event.clear()
        try:
            self._open_listeners()
        except OSError:
            self._close_listeners()
            raise
        self._running = True
        self._spawn(self._run_clock, "ur-emulator-clock")
        LOG.info("UR emulator on %s ports %s", self.host, self._bound_ports)
        return self

    def stop(self) -> None:
        """Stops serving: closes listeners and connections and joins every thread."""
        if not self._running:
            return
        self._running = False
        self._stop_event.set()
        self._close_listeners()
        self._abort_all(reset=False)
        with self._lock:
            threads, self._threads = self._threads, []
        for thread in threads:
            thread.join(timeout=3.0)

    def __enter__(self) -> "UrEmulator":
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def ports(self) -> dict[str, int]:
        """The bound ports by service ("rtde", "dashboard", "script")."""
        return dict(self._bound_ports)

    # ------------------------------------------------------------------ state access

    @property
    def q(self) -> np.ndarray:
        """Actual joint positions (rad)."""
        with self._lock:
            return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        """Actual joint velocities (rad/s)."""
        with self._lock:
            return self._qd.copy()

    def record_motion(self, cycles: int = 4096) -> None:
        """From now on keep the newest `cycles` (timestamp, q) pairs, one per control cycle,
        in `motion_history`: the arm as the controller moved it, each pair from one cycle (a
        client reading `timestamp` and `actual_q` with two getters can pair two packages')."""
        with self._lock:
            self.motion_history = deque(maxlen=cycles)

    @property
    def timestamp(self) -> float:
        """Controller time (s since start) as reported in the `timestamp` output."""
        with self._lock:
            return self._clock_ticks * self.control_period

    @property
    def safety_mode(self) -> SafetyMode:
        with self._lock:
            return self._safety_mode

    @property
    def robot_mode(self) -> RobotMode:
        with self._lock:
            return self._robot_mode

    @property
    def program_running(self) -> bool:
        with self._lock:
            return self._runtime_state == RuntimeState.PLAYING

    @property
    def controller_version(self) -> tuple[int, ...]:
        with self._lock:
            return self._version

    def register(self, name: str) -> object:
        """Current value of an RTDE register or input variable, e.g. "input_int_register_0"."""
        with self._lock:
            if name in self._out_regs:
                return self._out_regs[name]
            if name in self._in_regs:
                return self._in_regs[name]
        version = self._version[:2]
        rtde_type = rtde.output_type(name, version) or rtde.input_type(name, version)
        if rtde_type is None:
            raise KeyError(name)
        return rtde.zero_value(rtde_type)

    def set_q(self, q: Sequence[float]) -> None:
        """Teleports the arm to `q` at rest (a test set-up helper, not a controller feature)."""
        with self._lock:
            self._q = np.array(q, dtype=float)
            self._qd[:] = 0.0
            self._motion = _Motion(goal=self._q.copy())

    # ------------------------------------------------------------------ fault injection

    def drop_connections(self, keep_listening: bool = True, reset: bool = True) -> None:
        """Closes every client connection abruptly (RST if `reset`, else FIN).

        With `keep_listening` False the listeners close too, so reconnects are refused until
        `resume_listening()`. The running program keeps running, as on a real controller.
        """
        with self._lock:
            self._mark_fault()
        if not keep_listening:
            self._close_listeners()
        self._abort_all(reset=reset)

    def resume_listening(self) -> None:
        """Re-opens the listeners closed by `drop_connections(keep_listening=False)`."""
        if self._running and not self._listeners:
            self._open_listeners()

    def protective_stop(self) -> None:
        """Enters PROTECTIVE_STOP: the arm halts at once and the program stops."""
        with self._lock:
            self._mark_fault()
            self._safety_mode = SafetyMode.PROTECTIVE_STOP
            self._protective_stop_time = time.monotonic()
            self._halt()
            self._stop_program("protective stop")

    def emergency_stop(self) -> None:
        """An emergency stop (ROBOT_EMERGENCY_STOP): the arm halts at once, the program stops
        and the robot powers off (robot mode POWER_OFF), as a pressed e-stop button does."""
        with self._lock:
            self._mark_fault()
            self._safety_mode = SafetyMode.ROBOT_EMERGENCY_STOP
            self._halt()
            self._stop_program("emergency stop")
            self._robot_mode = RobotMode.POWER_OFF

    def clear_emergency_stop(self) -> None:
        """Released e-stop, powered on and brakes released: NORMAL and RUNNING again."""
        with self._lock:
            if self._safety_mode in (SafetyMode.ROBOT_EMERGENCY_STOP,
                                     SafetyMode.SYSTEM_EMERGENCY_STOP):
                self._safety_mode = SafetyMode.NORMAL
                self._robot_mode = RobotMode.RUNNING

    def _mark_fault(self) -> None:
        self._fault_counts = dict(self.command_counts)
        self._fault_servoj = self.servoj_received
        self._fault_programs = len(self.programs_received)
        self._fault_time = time.monotonic()
        self._servoj_times = deque(maxlen=SERVOJ_TIMES_KEPT)

    def mark_fault(self) -> None:
        """Marks now as a fault (e.g. before a signal to the client) for `since_fault`."""
        with self._lock:
            self._mark_fault()

    def since_fault(self, after: float | None = None) -> dict[str, object]:
        """What the client did after the last fault injected (or `mark_fault`): command
        counts since then by Command name (a realtime command such as servoJ counts once per
        cycle it is in force), the servoJ packages the client sent, the programs (scripts)
        uploaded, and the seconds elapsed.

        `after`, a `time.monotonic()` reading later than the mark (the clock is the machine's,
        the same in every process), counts the servoJ packages received from then on instead:
        e.g. from the moment a test sent a signal, which on a loaded machine can come cycles
        after the mark's reply reached it (all since the mark, an overcount, if `after` is older
        than the SERVOJ_TIMES_KEPT newest). The count since the mark is `servoj_since_mark`.
        """
        with self._lock:
            counts = {Command(cmd).name: n - self._fault_counts.get(cmd, 0)
                      for cmd, n in self.command_counts.items()
                      if n != self._fault_counts.get(cmd, 0)}
            since_mark = self.servoj_received - self._fault_servoj
            times = self._servoj_times
            if after is None or times is None or (len(times) < since_mark and after < times[0]):
                sent = since_mark  # no mark, or `after` precedes the times kept: all, never fewer
            else:
                sent = sum(1 for t in times if t >= after)
            return {"commands": counts, "servoj_sent": sent, "servoj_since_mark": since_mark,
                    "programs": self.programs_received[self._fault_programs:],
                    "seconds": time.monotonic() - self._fault_time}

    def clear_protective_stop(self) -> None:
        """Back to NORMAL safety mode without the dashboard's unlock delay."""
        with self._lock:
            if self._safety_mode == SafetyMode.PROTECTIVE_STOP:
                self._safety_mode = SafetyMode.NORMAL

    def freeze_clock(self, frozen: bool = True, repeat_state: bool = False) -> None:
        """Stops (or resumes) the controller timestamp while output packages keep coming.

        With `repeat_state` the packages also repeat the last state verbatim (a hung controller
        that still streams); otherwise the arm keeps moving and only `timestamp` is stuck.
        """
        with self._lock:
            if frozen:
                self._mark_fault()
            self._clock_frozen = bool(frozen)
            self._repeat_state = bool(frozen and repeat_state)
            self._frozen_snapshot = None

    def set_controller_version(
        self, major: int, minor: int, bugfix: int = 0, build: int = 0
    ) -> None:
        """Sets the version reported to RTDE ('v') and the dashboard (PolyscopeVersion)."""
        with self._lock:
            self._version = (int(major), int(minor), int(bugfix), int(build))

    # ------------------------------------------------------------------ sockets

    def _spawn(self, target: Callable[..., None], name: str, *args: object) -> threading.Thread:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        with self._lock:
            self._threads = [t for t in self._threads if t.is_alive()]
            self._threads.append(thread)
        thread.start()
        return thread

    def _open_listeners(self) -> None:
        handlers = {
            "rtde": self._serve_rtde,
            "dashboard": self._serve_dashboard,
            "script": self._serve_script,
        }
        for service, port in self._requested_ports.items():
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                # Tests restart the emulator on the same ports while old ones sit in TIME_WAIT.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self.host, self._bound_ports.get(service, port)))
                sock.listen(8)
            except OSError:
                sock.close()
                raise
            sock.settimeout(_ACCEPT_TIMEOUT)
            self._listeners[service] = sock
            self._bound_ports[service] = sock.getsockname()[1]
        self._accept_threads = [
            self._spawn(
                self._accept_loop, f"ur-emulator-accept-{service}", sock, service, handlers[service]
            )
            for service, sock in self._listeners.items()
        ]

    def _close_listeners(self) -> None:
        listeners, self._listeners = self._listeners, {}
        for sock in listeners.values():
            try:
                # shutdown wakes the accept thread at once; without it the socket would live
                # (and complete handshakes) until the thread's poll times out.
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()
        threads, self._accept_threads = self._accept_threads, []
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)

    def _accept_loop(
        self, listener: socket.socket, kind: str, handler: Callable[[_Connection], None]
    ) -> None:
        while not self._stop_event.is_set():
            try:
                sock, peer = listener.accept()
            except TimeoutError:
                if listener.fileno() < 0:
                    return
                continue
            except OSError:
                return  # listener closed
            LOG.debug("%s connection from %s", kind, peer)
            conn = _Connection(sock, kind)
            with self._lock:
                self._connections.add(conn)
            thread = self._spawn(self._run_connection, f"ur-emulator-{kind}", conn, handler)
            with self._lock:
                self._conn_threads[conn] = thread

    def _run_connection(self, conn: _Connection, handler: Callable[[_Connection], None]) -> None:
        try:
            handler(conn)
        except Exception:  # a broken client must never take the emulator down
            LOG.exception("%s connection handler failed", conn.kind)
        finally:
            conn.close()
            LOG.debug("%s connection closed", conn.kind)
            with self._lock:
                self._connections.discard(conn)
                self._conn_threads.pop(conn, None)

    def _abort_all(self, reset: bool) -> None:
        with self._lock:
            conns = list(self._connections)
            threads = [self._conn_threads.get(c) for c in conns]
        for conn in conns:
            conn.abort(reset=reset)
        for thread in threads:
            if thread is not None and thread is not threading.current_thread():
                thread.join(timeout=2.0)

    # ------------------------------------------------------------------ RTDE server

    def _serve_rtde(self, conn: _Connection) -> None:
        session = _RtdeSession(conn)
        sender = threading.Thread(
            target=session.run_sender, name="ur-emulator-rtde-send", daemon=True
        )
        sender.start()
        with self._lock:
            self._sessions.append(session)
        try:
            while True:
                header = conn.recv_exact(rtde.HEADER.size)
                if header is None:
                    return
                size, packet_type = rtde.HEADER.unpack(header)
                if size < rtde.HEADER.size:
                    LOG.warning("RTDE packet with bad size %d; closing", size)
                    return
                payload = conn.recv_exact(size - rtde.HEADER.size) if size > 3 else b""
                if payload is None:
                    return
                self._handle_rtde(session, packet_type, payload)
        finally:
            with self._lock:
                if session in self._sessions:
                    self._sessions.remove(session)
                for name in session.claimed:
                    if self._input_owner.get(name) is session:
                        del self._input_owner[name]
            conn.closing.set()
            session.wake()
            sender.join(timeout=2.0)

    def _handle_rtde(self, session: _RtdeSession, packet_type: int, payload: bytes) -> None:
        if packet_type != rtde.DATA_PACKAGE:
            LOG.debug("RTDE %r %r", chr(packet_type), payload[:200])
        if packet_type == rtde.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack_from(">H", payload)
            accepted = version in (1, 2)
            if accepted:
                session.protocol = version
            session.queue(rtde.packet(packet_type, bytes([accepted])))
        elif packet_type == rtde.GET_URCONTROL_VERSION:
            session.queue(rtde.packet(packet_type, struct.pack(">IIII", *self.controller_version)))
        elif packet_type == rtde.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(session, payload)
        elif packet_type == rtde.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(session, payload)
        elif packet_type == rtde.CONTROL_PACKAGE_START:
            accepted = not (session.output is None and session.output_failed)
            session.started = accepted
            session.queue(rtde.packet(packet_type, bytes([accepted])))
        elif packet_type == rtde.CONTROL_PACKAGE_PAUSE:
            session.started = False
            session.queue(rtde.packet(packet_type, b"\x01"))
        elif packet_type == rtde.DATA_PACKAGE:
            self._receive_inputs(session, payload)
        elif packet_type == rtde.TEXT_MESSAGE:
            LOG.info("RTDE text message from client: %r", payload)
        else:
            LOG.warning("RTDE packet type %r ignored", chr(packet_type))

    def _setup_outputs(self, session: _RtdeSession, payload: bytes) -> None:
        frequency = 1.0 / self.control_period
        if session.protocol >= 2:
            (frequency,) = struct.unpack_from(">d", payload)
            payload = payload[8:]
        names = _recipe_names(payload)
        version = self.controller_version[:2]
        types = [rtde.output_type(n, version) or rtde.NOT_FOUND for n in names]
        ok = rtde.NOT_FOUND not in types and frequency > 0.0
        if ok:
            session.output = _Recipe.of(names, types)
            session.output_failed = False
            # One package per control cycle at most: faster requests get the cycle rate.
            session.output_every = max(1, round(1.0 / (frequency * self.control_period)))
        else:
            missing = [n for n, t in zip(names, types, strict=True) if t == rtde.NOT_FOUND]
            LOG.warning("RTDE output setup failed (frequency %s, not found %s)", frequency, missing)
            session.output_failed = True
        reply = bytes([1 if ok else 0]) + ",".join(types).encode()
        session.queue(rtde.packet(rtde.CONTROL_PACKAGE_SETUP_OUTPUTS, reply))

    def _setup_inputs(self, session: _RtdeSession, payload: bytes) -> None:
        names = _recipe_names(payload)
        version = self.controller_version[:2]
        with self._lock:
            types = []
            for name in names:
                rtde_type = rtde.input_type(name, version)
                owner = self._input_owner.get(name)
                if rtde_type is None:
                    types.append(rtde.NOT_FOUND)
                elif owner is not None and owner is not session:
                    types.append(rtde.IN_USE)
                else:
                    types.append(rtde_type)
            ok = rtde.NOT_FOUND not in types and rtde.IN_USE not in types
            recipe_id = 0
            if ok and session.next_input_id <= 255:
                recipe_id = session.next_input_id
                session.next_input_id += 1
                session.inputs[recipe_id] = _Recipe.of(names, types)
                for name in names:
                    self._input_owner[name] = session
                    session.claimed.add(name)
            else:
                LOG.warning("RTDE input setup failed: %s", dict(zip(names, types, strict=True)))
        reply = bytes([recipe_id]) + ",".join(types).encode()
        session.queue(rtde.packet(rtde.CONTROL_PACKAGE_SETUP_INPUTS, reply))

    def _receive_inputs(self, session: _RtdeSession, payload: bytes) -> None:
        recipe = session.inputs.get(payload[0]) if payload else None
        if recipe is None or len(payload) - 1 != recipe.packer.size:
            LOG.warning("RTDE input package for unknown recipe %s ignored", payload[:1])
            return
        values = rtde.unflatten(recipe.types, recipe.packer.unpack_from(payload, 1))
        now = time.monotonic()
        with self._lock:
            for name, value in zip(recipe.names, values, strict=True):
                self._in_regs[name] = value
                self._input_written[name] = now
            program = self._program
            command = f"input_int_register_{program.int_offset if program else 0}"
            if command in recipe.names and self._in_regs[command] == Command.SERVOJ:
                self.servoj_received += 1  # a servoJ the client sent (not a repeated cycle)
                if self._servoj_times is not None:
                    self._servoj_times.append(now)

    # ------------------------------------------------------------------ dashboard server

    def _serve_dashboard(self, conn: _Connection) -> None:
        if not conn.sendall(b"Connected: Universal Robots Dashboard Server\n"):
            return
        buffer = b""
        while True:
            chunk = conn.recv_some()
            if chunk is None:
                return
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                command = line.decode("utf-8", "replace").strip()
                if not command:
                    continue
                reply = self._dashboard_reply(command)
                if not conn.sendall(reply.encode() + b"\n"):
                    return
                if command == "quit":
                    conn.abort(reset=False)
                    return

    def _polyscope_version(self) -> str:
        major, minor, bugfix, build = self.controller_version
        date = "Sep 15 2021" if major < 5 else "Dec 06 2021"
        return f"URSoftware {major}.{minor}.{bugfix}.{build} ({date})"

    def _dashboard_reply(self, command: str) -> str:
        """The reply PolyScope gives to dashboard `command` (one line, no newline)."""
        LOG.debug("dashboard: %r", command)
        self.dashboard_log.append(command)
        verb, _, argument = command.partition(" ")
        lower = command.lower()
        with self._lock:
            eseries = self._version[0] >= 5
            program = self._loaded_program
            if lower == "polyscopeversion":
                return self._polyscope_version()
            if lower == "version" and eseries:
                return "Version: " + ".".join(str(v) for v in self._version)
            if lower == "robotmode":
                return f"Robotmode: {self._robot_mode.name}"
            if lower == "safetymode":
                return f"Safetymode: {self._safety_mode.name}"
            if lower == "safetystatus":
                return f"Safetystatus: {self._safety_mode.name}"
            if lower == "programstate":
                return f"{self._runtime_state.name} {program or '<unnamed>'}"
            if lower == "running":
                playing = self._runtime_state == RuntimeState.PLAYING
                return f"Program running: {str(playing).lower()}"
            if lower == "get loaded program":
                return f"Loaded program: {program}" if program else "No program loaded"
            if lower == "isprogramsaved":
                return f"true {program}" if program else "false"
            if lower == "stop":
                # "Stopped" also when nothing runs: ur_rtde's reconnect sends stop right after
                # its stop-script command and treats any other reply as an error.
                self._stop_program("dashboard stop")
                return "Stopped"
            if lower == "pause":
                if self._runtime_state != RuntimeState.PLAYING:
                    return "Failed to execute: pause"
                self._runtime_state = RuntimeState.PAUSED
                self._halt()
                return "Pausing program"
            if lower == "play":
                if not self._can_run() or not (program or self._program):
                    return "Failed to execute: play"
                if self._program is None:
                    self._program = _ControlProgram(name=program, control=False)
                self._runtime_state = RuntimeState.PLAYING
                return "Starting program"
            if verb.lower() == "load":
                self._loaded_program = argument
                return f"Loading program: {argument}"
            if lower == "power on":
                if self._robot_mode == RobotMode.POWER_OFF:
                    self._robot_mode = RobotMode.IDLE
                return "Powering on"
            if lower == "power off":
                self._stop_program("power off")
                self._halt()
                self._robot_mode = RobotMode.POWER_OFF
                return "Powering off"
            if lower == "brake release":
                if self._robot_mode in (RobotMode.IDLE, RobotMode.POWER_ON):
                    self._robot_mode = RobotMode.RUNNING
                return "Brake releasing"
            if lower == "unlock protective stop":
                if self._safety_mode != SafetyMode.PROTECTIVE_STOP:
                    return "Protective stop releasing"
                elapsed = time.monotonic() - self._protective_stop_time
                if elapsed < self.protective_stop_unlock_delay:
                    return (
                        "Cannot unlock protective stop until 5s after occurrence. "
                        "Always inspect cause of protective stop before unlocking"
                    )
                self._safety_mode = SafetyMode.NORMAL
                return "Protective stop releasing"
            if lower == "close safety popup":
                return "closing safety popup"
            if lower == "restart safety":
                self._safety_mode = SafetyMode.NORMAL
                self._stop_program("restart safety")
                self._halt()
                self._robot_mode = RobotMode.POWER_OFF
                return "Restarting safety"
            if verb.lower() == "popup":
                return "showing popup"
            if lower == "close popup":
                return "closing popup"
            if verb.lower() == "addtolog":
                return "Added log message"
            if lower == "get robot model":
                return self.robot_model
            if lower == "get serial number":
                return self.serial_number
            if lower == "shutdown":
                self._stop_program("shutdown")
                self._halt()
                self._robot_mode = RobotMode.POWER_OFF
                return "Shutting down"
            if lower == "quit":
                return "Disconnected"
            if verb.lower() == "setuserrole":
                return f"Setting user role: {argument}"
            if lower == "is in remote control" and eseries:
                return "true"
            if lower == "get operational mode" and eseries:
                return "NONE"
        return f"could not understand: '{command}'"

    # ------------------------------------------------------------------ script port

    def _serve_script(self, conn: _Connection) -> None:
        buffer = ""
        block: list[str] | None = None
        while True:
            chunk = conn.recv_some()
            if chunk is None:
                return
            buffer += chunk.decode("utf-8", "replace")
            *lines, buffer = buffer.split("\n")
            for line in lines:
                if block is None:
                    if _DEF_RE.match(line):
                        block = [line]
                    elif line.strip() and not line.lstrip().startswith("#"):
                        self._run_statement(line.strip())
                    continue
                block.append(line)
                # A top-level program ends with an unindented "end".
                if line.rstrip() == "end":
                    self._run_program("\n".join(block))
                    block = None

    def _run_statement(self, statement: str) -> None:
        """A one-line primary program: it interrupts the running program."""
        LOG.info("script statement: %s", statement)
        with self._lock:
            self.programs_received.append(statement)
            self._stop_program("interrupted by a new program")
            match = re.match(r"stop[jl]\s*\(\s*([-+0-9.eE]+)", statement)
            if match:
                self._start_stop(float(match.group(1)))

    def _run_program(self, text: str) -> None:
        match = _DEF_RE.match(text)
        assert match is not None
        kind, name = match.groups()
        LOG.info("received %s program %r (%d bytes)", kind, name, len(text))
        with self._lock:
            self.programs_received.append(name)
            self.last_program_text = text
            if kind == "sec":
                return  # secondary programs run beside the primary one; nothing to emulate
            if not self._can_run():
                LOG.warning(
                    "program %r not started: robot %s, safety %s",
                    name,
                    self._robot_mode.name,
                    self._safety_mode.name,
                )
                return
            self._stop_program("replaced by a new program")
            control = all(marker in text for marker in _CONTROL_SCRIPT_MARKERS)
            program = _ControlProgram(name=name, control=control)
            if control:
                int_offset = _OFFSET_INT_RE.search(text)
                float_offset = _OFFSET_FLOAT_RE.search(text)
                program.int_offset = int(int_offset.group(1)) if int_offset else 0
                program.float_offset = int(float_offset.group(1)) if float_offset else 0
                program.start_countdown = max(
                    1, round(self.script_start_delay / self.control_period)
                )
            else:
                program.cycles_left = 1
            self._program = program
            self._runtime_state = RuntimeState.PLAYING

    # ------------------------------------------------------------------ control cycle

    def _run_clock(self) -> None:
        period = self.control_period
        next_tick = time.monotonic()
        while not self._stop_event.is_set():
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)  # cheaper than Event.wait; stop is noticed within one cycle
            elif delay < -5 * period:
                next_tick = time.monotonic()  # starved of CPU: skip cycles rather than burst
            try:
                self._tick()
            except Exception:
                LOG.exception("control cycle failed")

    def _tick(self) -> None:
        with self._lock:
            self._cycle += 1
            if not self._clock_frozen:
                self._clock_ticks += 1
            self._step_program()
            self._step_motion(self.control_period)
            if self.motion_history is not None:
                self.motion_history.append((self._clock_ticks * self.control_period,
                                            self._q.copy()))
            due = [
                s
                for s in self._sessions
                if s.started and s.output is not None and self._cycle % s.output_every == 0
            ]
            if not due:
                return  # nobody streams this cycle: skip the kinematics and packing
            if self._repeat_state and self._frozen_snapshot is not None:
                snapshot = self._frozen_snapshot
            else:
                snapshot = self._snapshot()
                if self._repeat_state:
                    self._frozen_snapshot = snapshot
        for session in due:
            recipe = session.output
            if recipe is None:
                continue
            values = [
                snapshot.get(name, rtde.zero_value(rtde_type))
                for name, rtde_type in zip(recipe.names, recipe.types, strict=True)
            ]
            try:
                body = recipe.packer.pack(*rtde.flatten(recipe.types, values))
            except struct.error:
                LOG.exception("cannot pack output recipe %s", recipe.names)
                continue
            session.queue(rtde.packet(rtde.DATA_PACKAGE, b"\x01" + body), droppable=True)
            self.packages_sent += 1

    def _kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(flange transform, elbow position) of `q`, cached: the arm often stands still."""
        key = q.tobytes()
        cached = self._fk_cache.get(key)
        if cached is None:
            frames = ur_kinematics.joint_frames(q)
            cached = (frames[-1], frames[1][:3, 3].copy())
            if len(self._fk_cache) > 8:
                self._fk_cache.clear()
            self._fk_cache[key] = cached
        return cached

    def _snapshot(self) -> dict[str, object]:
        """Every output variable the emulator models, by RTDE name."""
        dt = self.control_period
        flange, elbow = self._kinematics(self._q)
        pose = np.concatenate([flange[:3, 3], ur_kinematics.rotation_vector(flange[:3, :3])])
        # TCP velocity by differencing against the pose of the previous snapshot.
        prev_flange, prev_cycle = self._prev_flange
        elapsed = max(1, self._cycle - prev_cycle) * dt
        linear = (flange[:3, 3] - prev_flange[:3, 3]) / elapsed
        angular = ur_kinematics.rotation_vector(flange[:3, :3] @ prev_flange[:3, :3].T) / elapsed
        tcp_speed = tuple(np.concatenate([linear, angular]))
        self._prev_flange = (flange, self._cycle)
        goal = self._motion.goal if self._motion.mode in ("servo", "move") else self._q
        goal_flange, _ = self._kinematics(goal)
        goal_pose = np.concatenate(
            [goal_flange[:3, 3], ur_kinematics.rotation_vector(goal_flange[:3, :3])]
        )
        powered = self._robot_mode not in (RobotMode.POWER_OFF, RobotMode.NO_CONTROLLER)
        playing = self._runtime_state == RuntimeState.PLAYING
        status_bits = (ROBOT_STATUS_POWER_ON if powered else 0) | (
            ROBOT_STATUS_PROGRAM_RUNNING if playing else 0
        )
        safety_bits = 1 << SAFETY_STATUS_BIT.get(self._safety_mode, 0)
        if self._safety_mode not in (SafetyMode.NORMAL, SafetyMode.REDUCED):
            safety_bits |= SAFETY_STATUS_STOPPED_DUE_TO_SAFETY
        joint_mode = JOINT_MODE_RUNNING if powered else JOINT_MODE_POWER_OFF
        qd = tuple(self._qd)
        snapshot: dict[str, object] = dict(self._in_regs)
        snapshot.update(self._out_regs)
        snapshot.update(
            {
                "timestamp": self._clock_ticks * dt,
                "actual_q": tuple(self._q),
                "actual_qd": qd,
                "actual_qdd": tuple(self._qdd),
                "target_q": tuple(goal),
                "target_qd": qd,
                "target_qdd": tuple(self._qdd),
                "actual_TCP_pose": tuple(pose),
                "target_TCP_pose": tuple(goal_pose),
                "actual_TCP_speed": tcp_speed,
                "target_TCP_speed": tcp_speed,
                "elbow_position": tuple(elbow),
                "joint_temperatures": (30.0,) * 6,
                "actual_execution_time": 0.4,
                "robot_mode": int(self._robot_mode),
                "joint_mode": (joint_mode,) * 6,
                "safety_mode": int(self._safety_mode),
                "safety_status": int(self._safety_mode),
                "actual_tool_accelerometer": (0.0, 0.0, -9.81),
                "speed_scaling": 1.0 if self._safety_mode == SafetyMode.NORMAL else 0.0,
                "target_speed_fraction": 1.0,
                "actual_main_voltage": 48.0,
                "actual_robot_voltage": 48.0 if powered else 0.0,
                "actual_robot_current": 0.8 if powered else 0.0,
                "actual_joint_voltage": (47.5 if powered else 0.0,) * 6,
                "runtime_state": int(self._runtime_state),
                "robot_status_bits": status_bits,
                "safety_status_bits": safety_bits,
                "tool_temperature": 32.0,
                "payload": self._payload[0],
                "payload_cog": self._payload[1],
            }
        )
        return snapshot

    def _can_run(self) -> bool:
        return self._robot_mode == RobotMode.RUNNING and self._safety_mode == SafetyMode.NORMAL

    # -------------------------------------------------------------- control script protocol

    def _in_int(self, program: _ControlProgram, index: int) -> int:
        return int(self._in_regs.get(f"input_int_register_{index + program.int_offset}", 0))

    def _in_double(self, program: _ControlProgram, index: int) -> float:
        name = f"input_double_register_{index + program.float_offset}"
        return float(self._in_regs.get(name, 0.0))  # type: ignore[arg-type]

    def _in_vector(self, program: _ControlProgram, first: int) -> np.ndarray:
        return np.array([self._in_double(program, first + i) for i in range(6)])

    def _out_int(self, program: _ControlProgram, index: int, value: int) -> None:
        self._out_regs[f"output_int_register_{index + program.int_offset}"] = int(value)

    def _out_double(self, program: _ControlProgram, index: int, value: float) -> None:
        self._out_regs[f"output_double_register_{index + program.float_offset}"] = float(value)

    def _async_progress(self, program: _ControlProgram, value: int) -> None:
        """output_int_register_2 as the control script writes it (write count, op id, progress)."""
        program.async_wr_count = (program.async_wr_count + 1) % 128
        if value == 0:
            program.async_op_id = (program.async_op_id + 1) % 128
        reg = program.async_wr_count * 65536 + program.async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self._out_int(program, 2, reg)

    def _stop_program(self, reason: str) -> None:
        if self._program is None and self._runtime_state == RuntimeState.STOPPED:
            return
        LOG.info("program stopped: %s", reason)
        self._program = None
        self._runtime_state = RuntimeState.STOPPED
        if self._motion.mode != "hold":
            # A stopped program leaves no one commanding the arm: it brakes to rest.
            self._start_stop(self.acceleration_limit)

    def _step_program(self) -> None:
        program = self._program
        if program is None or self._runtime_state != RuntimeState.PLAYING:
            return
        if not program.control:
            if program.cycles_left is not None:
                program.cycles_left -= 1
                if program.cycles_left <= 0:
                    self._stop_program(f"program {program.name} finished")
            return
        if program.start_countdown > 0:
            program.start_countdown -= 1
            if program.start_countdown == 0:
                self._async_progress(program, -1)
                self._out_int(program, 0, HANDSHAKE_READY)
            return
        if program.watchdog_period is not None:
            name = f"input_int_register_{program.int_offset}"
            if time.monotonic() - self._input_written.get(name, 0.0) > program.watchdog_period:
                self._halt()
                self._stop_program("RTDE watchdog: input not updated in time")
                return
        if program.async_motion is not None and self._motion is not program.async_motion:
            # The async move arrived (or was replaced): report it finished.
            program.async_motion = None
            self._async_progress(program, -1)
        if program.blocking is not None:
            if not program.blocking():
                return
            program.blocking = None
            self._out_int(program, 0, HANDSHAKE_DONE)
            return
        cmd = self._in_int(program, 0)
        if cmd in REALTIME_COMMANDS:
            self._count(cmd)
            self._realtime_command(program, cmd)
            self._out_int(program, 0, HANDSHAKE_READY)
        elif cmd == Command.NO_CMD:
            program.executing = False
            self._out_int(program, 0, HANDSHAKE_READY)
        elif not program.executing:
            program.executing = True
            self._count(cmd)
            if not self._command(program, cmd):
                self._stop_program("control script received stop command")
                return
            if program.blocking is None:
                self._out_int(program, 0, HANDSHAKE_DONE)

    def _count(self, cmd: int) -> None:
        self.command_counts[cmd] = self.command_counts.get(cmd, 0) + 1

    def _realtime_command(self, program: _ControlProgram, cmd: int) -> None:
        if cmd == Command.SERVOJ:
            goal = self._in_vector(program, 0)
            if np.all(np.isfinite(goal)):
                self._motion = _Motion(mode="servo", goal=goal)
        elif cmd == Command.SPEEDJ:
            velocity = self._in_vector(program, 0)
            accel = self._in_double(program, 6)
            self._motion = _Motion(
                mode="speed",
                goal=self._q.copy(),
                velocity=velocity,
                accel=min(abs(accel) or self.acceleration_limit, self.acceleration_limit),
            )
        elif cmd == Command.GET_STEPTIME:
            self._out_double(program, 0, self.control_period)
        # Cartesian commands (speedL, servoL, forceMode, ...) need the kinematics a controller
        # has; the emulator accepts them without moving.

    def _command(self, program: _ControlProgram, cmd: int) -> bool:
        """Executes a non-realtime command; False ends the program."""
        if cmd == Command.STOP_SCRIPT:
            return False
        if cmd in (Command.MOVEJ, Command.MOVEL_FK):
            goal = self._in_vector(program, 0)
            # A zero speed or acceleration would never arrive; use URScript's movej defaults.
            speed = abs(self._in_double(program, 6)) or 1.05
            accel = abs(self._in_double(program, 7)) or 1.4
            self._motion = _Motion(
                mode="move",
                goal=goal,
                speed_limit=min(speed, self.velocity_limit),
                accel=min(accel, self.acceleration_limit),
            )
            if self._in_int(program, 1) == 1:  # async: done now, progress register tracks it
                self._async_progress(program, 0)
                program.async_motion = self._motion
            else:
                program.blocking = self._motion_done
        elif cmd in (Command.SERVO_STOP, Command.SPEED_STOP):
            self._start_stop(self._in_double(program, 0))
        elif cmd in (Command.STOPJ, Command.STOPL):
            self._start_stop(self._in_double(program, 0))
            if self._in_int(program, 1) != 1:
                program.blocking = self._motion_done
        elif cmd == Command.SET_PAYLOAD:
            cog = tuple(self._in_double(program, i) for i in (1, 2, 3))
            self._payload = (self._in_double(program, 0), cog)  # type: ignore[assignment]
        elif cmd == Command.SET_WATCHDOG:
            frequency = self._in_double(program, 0)
            program.watchdog_period = 1.0 / frequency if frequency > 0.0 else None
            self._input_written[f"input_int_register_{program.int_offset}"] = time.monotonic()
        elif cmd == Command.PROTECTIVE_STOP:
            self._safety_mode = SafetyMode.PROTECTIVE_STOP
            self._protective_stop_time = time.monotonic()
            self._halt()
            return False
        else:
            LOG.debug("control script command %d accepted without effect", cmd)
        return True

    # ------------------------------------------------------------------ motion model

    def _halt(self) -> None:
        self._qd[:] = 0.0
        self._qdd[:] = 0.0
        self._motion = _Motion(goal=self._q.copy())

    def _start_stop(self, decel: float) -> None:
        decel = abs(decel) if decel and math.isfinite(decel) else self.acceleration_limit
        self._motion = _Motion(
            mode="stop", goal=self._q.copy(), accel=min(decel, self.acceleration_limit)
        )

    def _motion_done(self) -> bool:
        return self._motion.mode == "hold"

    def _step_motion(self, dt: float) -> None:
        motion = self._motion
        if self._robot_mode != RobotMode.RUNNING or self._safety_mode not in (
            SafetyMode.NORMAL,
            SafetyMode.REDUCED,
        ):
            self._qd[:] = 0.0
            self._qdd[:] = 0.0
            return
        vmax, amax = self.velocity_limit, self.acceleration_limit
        if motion.mode == "speed":
            v_des = np.clip(motion.velocity, -vmax, vmax)
            accel = motion.accel
        elif motion.mode == "stop":
            v_des = np.zeros(6)
            accel = motion.accel
        else:
            speed = motion.speed_limit if motion.mode == "move" else vmax
            accel = motion.accel if motion.mode == "move" else amax
            v_des = self._tracking_velocity(motion.goal - self._q, dt, speed, accel)
        dv = np.clip(v_des - self._qd, -accel * dt, accel * dt)
        v_new = np.clip(self._qd + dv, -vmax, vmax)
        self._qdd = (v_new - self._qd) / dt
        self._qd = v_new
        self._q = self._q + v_new * dt
        if motion.mode == "stop" and not np.any(v_new):
            self._motion = _Motion(goal=self._q.copy())
        elif motion.mode == "move" and np.max(np.abs(motion.goal - self._q)) < 1e-5:
            self._q = motion.goal.copy()
            self._qd[:] = 0.0
            self._motion = _Motion(goal=self._q.copy())

    def _tracking_velocity(
        self, error: np.ndarray, dt: float, speed: float, accel: float
    ) -> np.ndarray:
        """Velocity that closes `error` as a first-order lag, capped by speed and braking."""
        tau = self.servo_time_constant
        lag = error * (1.0 - math.exp(-dt / tau)) / dt if tau > 0.0 else error / dt
        brake = np.sqrt(2.0 * accel * np.abs(error))
        magnitude = np.minimum(np.minimum(np.abs(lag), speed), brake)
        return np.sign(error) * magnitude


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: runs the emulator until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(
        description="Loopback UR5 CB3 controller emulator (RTDE, dashboard, script port) "
        "for ur_rtde clients."
    )
    parser.add_argument("--host", default="127.0.0.1", help="loopback address (127.x.x.x only)")
    parser.add_argument("--rtde-port", type=int, default=DEFAULT_RTDE_PORT)
    parser.add_argument("--dashboard-port", type=int, default=DEFAULT_DASHBOARD_PORT)
    parser.add_argument("--script-port", type=int, default=DEFAULT_SCRIPT_PORT)
    parser.add_argument(
        "--ports",
        type=int,
        nargs=3,
        metavar=("RTDE", "DASHBOARD", "SCRIPT"),
        help="all three ports at once (0 picks a free port)",
    )
    parser.add_argument("--control-period", type=float, default=0.008, help="s (CB3: 0.008)")
    parser.add_argument(
        "--q-initial",
        type=float,
        nargs=6,
        default=list(DEFAULT_Q),
        metavar="Q",
        help="initial joint angles (rad)",
    )
    parser.add_argument("--verbose", "-v", action="store_true")
    args = parser.parse_args(argv)
    try:
        host = check_loopback(args.host)
    except ValueError as exc:
        parser.error(str(exc))
    if args.ports:
        args.rtde_port, args.dashboard_port, args.script_port = args.ports
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    emulator = UrEmulator(
        host=host,
        rtde_port=args.rtde_port,
        dashboard_port=args.dashboard_port,
        script_port=args.script_port,
        control_period=args.control_period,
        q_initial=args.q_initial,
    )
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with emulator:
        print(f"UR emulator listening on {host} {emulator.ports}", flush=True)
        try:
            while not done.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
