"""The ur_rtde client in a child process, and `UrClient`, the parent's handle on it.

Why a child process (ur_rtde 1.6.5, as seen against drake_swing.testing.ur_emulator):

* its bindings hold the GIL while they wait for the controller, so in the diagram's process
  they would stall the Simulator and every other Python thread;
* after a link drop servoJ may keep returning True or block ~4 s, and RTDEControlInterface
  reconnects on its own from two threads, which can segfault.

So the parent only ever waits on a pipe with a timeout: a stuck or crashed child is reported
(`UrClientTimeoutError`, `UrClientDiedError`) and killed, never waited for; after a loss the
driver kills it at once (`UrClient.kill`), before ur_rtde's reconnect threads re-upload.

The child runs in its own session and ignores SIGINT: a terminal's Ctrl-C goes to the
parent's process group only, and the parent sends the stop (servoStop, stopScript) before it
ends the child. It asks for SCHED_FIFO at `rt_priority` for itself and ur_rtde's threads where
the OS permits (`set_realtime_priority`, logged fallback). Its stderr (ur_rtde's diagnostics)
goes to `UrClient.log_path` when given.

The child is ``python -m drake_swing.hardware.ur_client_process FD``
(drake_swing.hardware.child_process.start_module).
(multiprocessing's 'spawn' would re-import the parent's ``__main__``, which fails for scripts
without a main guard; 'fork' would copy the parent's Drake and ur_rtde threads and locks.)
Requests and replies are pickled tuples over a socketpair wrapped in
multiprocessing.connection.Connection: ``(seq, op, args)`` -> ``(seq, ok, value)``. A reply
whose seq is not the awaited one is the late answer to a request that timed out and is
dropped. The child sends its stdout to stderr (ur_rtde prints diagnostics on stdout) and leaves
with ``os._exit``: after a fault ur_rtde's destructors can block or crash. When the parent goes
away (EOF on the pipe) the child stops the arm (servoStop, stopScript) if its link is still up,
so a dead diagram does not leave the robot servoing.

`probe_controller` is the parent's pre-flight check with plain sockets and short timeouts:
the RTDE port answers, the controller version (RTDE 'v') and the robot model (dashboard).
An unreachable controller fails in about a second with a message naming the address, before
ur_rtde is involved (its own error for an old controller lists missing RTDE variables).
"""

import logging
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from drake_swing.hardware import rtde_protocol as rtde
from drake_swing.hardware.child_process import how_it_ended, start_module

LOG = logging.getLogger(__name__)

RTDE_PORT = 30004  # ur_rtde 1.6.5 always connects to these two
DASHBOARD_PORT = 29999
# What the driver reads every cycle; a short recipe keeps the 125 Hz packages small.
RECEIVE_VARIABLES = ("timestamp", "actual_q", "actual_qd", "robot_mode", "safety_mode",
                     "runtime_state", "robot_status_bits")
_PROGRAM_RUNNING_BIT = 1 << 1  # robot_status_bits
_RUNTIME_PLAYING = 2


class UrConnectionError(RuntimeError):
    """The controller cannot be used: unreachable, wrong version or model, ur_rtde refused."""


class UrClientTimeoutError(RuntimeError):
    """The child did not answer a request in time (ur_rtde blocked, or the link is gone)."""


class UrClientDiedError(RuntimeError):
    """The child process exited (or crashed) while the parent waited for it."""


@dataclass(frozen=True)
class ControllerInfo:
    host: str
    version: tuple[int, int, int, int]
    model: str | None  # None when the dashboard does not answer "get robot model"
    robot_mode: str | None = None  # dashboard "robotmode", e.g. RUNNING
    safety_mode: str | None = None  # dashboard "safetymode", e.g. NORMAL


@dataclass(frozen=True)
class RobotState:
    """One read of the receive interface (plus what the cycle sent), in the child."""

    q: tuple[float, ...]
    qd: tuple[float, ...]
    timestamp: float  # controller time, s
    receive_connected: bool
    control_connected: bool
    robot_mode: int
    safety_mode: int
    runtime_state: int
    program_running: bool
    sent: bool = False  # this cycle called servoJ
    servo_ok: bool | None = None  # what servoJ returned, None if not called


@dataclass(frozen=True)
class ServoParameters:
    """servoJ's arguments besides q (ur_rtde names; speed and acceleration are unused by UR)."""

    speed: float
    acceleration: float
    time: float
    lookahead_time: float
    gain: float


# ---------------------------------------------------------------------------- pre-flight


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("connection closed by the controller")
        data += chunk
    return data


def _rtde_request(sock: socket.socket, packet_type: int, payload: bytes = b"") -> bytes:
    sock.sendall(rtde.packet(packet_type, payload))
    while True:
        size, reply_type = rtde.HEADER.unpack(_recv_exact(sock, rtde.HEADER.size))
        body = _recv_exact(sock, size - rtde.HEADER.size)
        if reply_type == packet_type:
            return body


def probe_controller(host: str, timeout_s: float = 1.0) -> ControllerInfo:
    """Version and model of the UR controller at `host` (module docstring).

    Raises UrConnectionError naming the address and port when it does not answer.
    """
    where = f"{host}:{RTDE_PORT}"
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout_s) as sock:
            _rtde_request(sock, rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
            version = struct.unpack(">IIII", _rtde_request(sock, rtde.GET_URCONTROL_VERSION))
    except (OSError, struct.error) as e:
        raise UrConnectionError(
            f"UR controller at {where} is unreachable ({e or type(e).__name__}): check the "
            f"robot IP, that the controller is on and that RTDE is enabled") from e
    answers: dict[str, str | None] = {}
    try:
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as sock:
            lines = sock.makefile("r", encoding="utf-8", errors="replace")
            lines.readline()  # "Connected: Universal Robots Dashboard Server"
            for command in ("get robot model", "robotmode", "safetymode"):
                sock.sendall(command.encode() + b"\n")
                reply = lines.readline().strip()
                # "Robotmode: RUNNING" -> "RUNNING"; unknown commands -> None
                answers[command] = (None if not reply or "could not understand" in reply
                                    else reply.split(": ", 1)[-1])
    except OSError as e:
        raise UrConnectionError(
            f"UR dashboard server at {host}:{DASHBOARD_PORT} does not answer ({e}); ur_rtde "
            f"needs it (is the robot in remote control?)") from e
    return ControllerInfo(host, tuple(int(v) for v in version), answers["get robot model"],
                          answers["robotmode"], answers["safetymode"])


# ---------------------------------------------------------------------------- the child


class _Server:
    """The child's side: one receive and one control interface, used from one thread."""

    def __init__(self) -> None:
        self.receive: Any = None
        self.control: Any = None
        self.interrupted = False  # set by SIGUSR1 (UrClient.interrupt): abandon a moveJ

    def read(self) -> RobotState:
        r, c = self.receive, self.control
        status = int(r.getRobotStatus())
        return RobotState(
            q=tuple(r.getActualQ()), qd=tuple(r.getActualQd()), timestamp=r.getTimestamp(),
            receive_connected=bool(r.isConnected()), control_connected=bool(c.isConnected()),
            robot_mode=int(r.getRobotMode()), safety_mode=int(r.getSafetyMode()),
            runtime_state=int(r.getRuntimeState()),
            program_running=bool(status & _PROGRAM_RUNNING_BIT))

    def connect(self, host: str, frequency: float, watchdog_hz: float, rt_priority: int = 0
                ) -> tuple[RobotState, str]:
        """Connects; returns the first state and how this process is scheduled."""
        import rtde_control
        import rtde_receive

        scheduling = set_realtime_priority(rt_priority)
        # ur_rtde's own threads get SCHED_FIFO at rt_priority only when the OS permits it.
        threads_priority = rt_priority if scheduling.startswith("SCHED_FIFO") else 0
        try:
            self.receive = rtde_receive.RTDEReceiveInterface(
                host, frequency, list(RECEIVE_VARIABLES), False, False, threads_priority)
            self.control = rtde_control.RTDEControlInterface(
                host, frequency, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT, 50002,
                threads_priority)
        except RuntimeError as e:
            raise UrConnectionError(f"ur_rtde could not connect to {host}: {e}") from e
        if watchdog_hz > 0 and not self.control.setWatchdog(watchdog_hz):
            raise UrConnectionError(f"the controller at {host} refused setWatchdog({watchdog_hz})")
        return self.read(), scheduling

    def cycle(self, q: list[float] | None, servo: ServoParameters) -> RobotState:
        state = self.read()
        # Only a healthy link gets a command: after a drop, servoJ may block for seconds or
        # start ur_rtde's own reconnect, and after a protective stop the script is gone.
        healthy = (state.receive_connected and state.control_connected and state.program_running
                   and state.runtime_state == _RUNTIME_PLAYING and state.safety_mode in (1, 2))
        if q is None or not healthy:
            return state
        ok = self.control.servoJ(q, servo.speed, servo.acceleration, servo.time,
                                 servo.lookahead_time, servo.gain)
        return replace(state, sent=True, servo_ok=bool(ok))

    def servo_stop(self, deceleration: float) -> bool:
        return bool(self.control.servoStop(deceleration))

    def move_j(self, q: list[float], speed: float, acceleration: float, timeout_s: float
               ) -> bool:
        """moveJ, asynchronous so that the RTDE watchdog can be kicked while the arm moves."""
        self.interrupted = False
        if not self.control.moveJ(q, speed, acceleration, True):
            return False
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.interrupted:  # the parent is stopping: brake now, do not wait for it
                self.control.stopJ(2.0)
                return False
            self.control.kickWatchdog()
            state = self.read()
            if not (state.receive_connected and state.program_running):
                return False
            error = max(abs(a - b) for a, b in zip(state.q, q, strict=True))
            if error < 1e-4 and max(abs(v) for v in state.qd) < 1e-3:
                return True
            time.sleep(0.02)
        self.control.stopJ(2.0)
        raise TimeoutError(f"moveJ did not arrive within {timeout_s:.1f} s")

    def close(self) -> None:
        if self.control is not None:
            self.control.stopScript()
            self.control.disconnect()
        if self.receive is not None:
            self.receive.disconnect()

    def abandon(self) -> None:
        """The parent is gone: stop the arm, but only over a link that is still up."""
        if self.control is None or self.receive is None or not self.receive.isConnected():
            return
        self.control.servoStop(10.0)
        self.control.stopScript()


def _threads(all_threads: bool) -> list[int]:
    if all_threads and Path("/proc/self/task").is_dir():
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    return [0]  # Linux: the calling thread


def scheduling_snapshot(all_threads: bool = False) -> dict[int, tuple[int, int, int]]:
    """(policy, priority, nice) per thread, for `restore_scheduling` after a run."""
    snapshot = {}
    for tid in _threads(all_threads):
        try:
            snapshot[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority,
                             os.getpriority(os.PRIO_PROCESS, tid))
        except (AttributeError, OSError):
            pass
    return snapshot


def restore_scheduling(snapshot: dict[int, tuple[int, int, int]]) -> None:
    """Puts the threads of a snapshot back (threads started since go to normal scheduling):
    a process that goes on after a live run (a test session) must not keep real-time
    priority."""
    threads = set(_threads(True)) if 0 not in snapshot else {0}
    for tid in threads:
        policy, priority, nice = snapshot.get(tid, (os.SCHED_OTHER, 0, 0))
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except (AttributeError, OSError):
            pass


def set_realtime_priority(priority: int, all_threads: bool = False) -> str:
    """SCHED_FIFO at `priority` for the calling thread (or every thread of the process: the
    numba workers of a filter step must not wait behind a busy core) where the OS permits it
    (Linux, root or CAP_SYS_NICE), else nice -10 if permitted; returns what was set.

    Never raises: a machine without real-time rights still runs, the reason is logged."""
    if priority <= 0:
        return "normal scheduling (real-time priority not requested)"
    threads = _threads(all_threads)
    try:
        for tid in threads:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:
                pass  # a thread that ended meanwhile
        return f"SCHED_FIFO priority {priority}"
    except (AttributeError, OSError) as e:
        reason = getattr(e, "strerror", None) or type(e).__name__
    try:
        for tid in threads:
            os.setpriority(os.PRIO_PROCESS, tid, -10)  # Linux: per thread
        how = "nice -10"
    except (AttributeError, OSError):
        how = "normal scheduling"
    # Info, not a warning on stderr: the run reports it on its connect line and in
    # run_summary.json (scheduling), and stderr is kept for the run's one-line outcome.
    LOG.info("real-time scheduling not permitted (%s): running at %s; see README "
             "'Failing safe'", reason, how)
    return f"{how} (SCHED_FIFO not permitted: {reason})"


def _child_main(fd: int) -> None:
    os.dup2(2, 1)
    # The parent decides when the robot stops: a terminal's Ctrl-C (SIGINT to the foreground
    # process group) must not kill this process before the parent has sent servoStop. The
    # child also runs in its own session (UrClient.start); this covers a signal to the session.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(fd)
    server = _Server()

    def interrupt(signum: int, frame: object) -> None:
        server.interrupted = True

    signal.signal(signal.SIGUSR1, interrupt)
    handlers = {"connect": server.connect, "cycle": server.cycle, "read": server.read,
                "servo_stop": server.servo_stop, "move_j": server.move_j,
                "close": server.close}
    while True:
        try:
            seq, op, args = conn.recv()
        except (EOFError, OSError):
            try:
                server.abandon()
            finally:
                os._exit(0)
        try:
            reply = (seq, True, handlers[op](*args))
        except Exception as e:  # reported to the parent, which decides
            reply = (seq, False, e if isinstance(e, UrConnectionError) else
                     RuntimeError(f"{op}: {type(e).__name__}: {e}"))
        try:
            conn.send(reply)
        except OSError:
            os._exit(0)
        if op == "close":
            sys.stdout.flush()
            os._exit(0)


# ---------------------------------------------------------------------------- the parent


class UrClient:
    """Parent-side handle on the child (module docstring); not thread-safe, one per robot.

    `start` spawns the child, `connect` builds the ur_rtde interfaces there, `request` sends
    one operation and waits at most `timeout_s`. `close` ends the child: gracefully (stopScript,
    disconnect) only when asked and the link is known good, else it is killed at once.
    """

    def __init__(self, host: str, log_path: Path | None = None) -> None:
        self.host = host
        # ur_rtde's diagnostics (reconnect attempts, exceptions): into this file when given,
        # so that the user's terminal shows the run's own one-line outcome, else to stderr.
        self.log_path = log_path
        self._process: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._seq = 0
        self.healthy = False  # the last request was answered in time by a live child
        self.scheduling = ""  # the child's scheduling policy, set by connect

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.poll() is None

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    def start(self) -> None:
        if self._process is not None:
            return
        parent_sock, child_sock = socket.socketpair()
        log = open(self.log_path, "ab") if self.log_path is not None else None
        try:
            self._process = start_module("drake_swing.hardware.ur_client_process",
                                         [str(child_sock.fileno())], (child_sock.fileno(),),
                                         stderr=log)
        finally:
            child_sock.close()
            if log is not None:
                log.close()
        self._conn = Connection(parent_sock.detach())
        self.healthy = True

    def request(self, op: str, *args: Any, timeout_s: float) -> Any:
        if self._conn is None or self._process is None:
            raise UrClientDiedError("the ur_rtde client process is not running")
        self._seq += 1
        seq = self._seq
        deadline = time.monotonic() + timeout_s
        try:
            self._conn.send((seq, op, args))
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._conn.poll(remaining):
                    self.healthy = False
                    if self._process.poll() is not None:
                        raise self._died(op)
                    raise UrClientTimeoutError(
                        f"the ur_rtde client did not answer {op} within {1e3 * timeout_s:.0f} ms")
                reply_seq, ok, value = self._conn.recv()
                if reply_seq == seq:
                    break
        except (EOFError, OSError, pickle.UnpicklingError) as e:
            self.healthy = False
            raise self._died(op) from e
        self.healthy = True
        if not ok:
            raise value
        return value

    def _died(self, op: str) -> UrClientDiedError:
        assert self._process is not None
        return UrClientDiedError(f"the ur_rtde client process died during {op} "
                                 f"({how_it_ended(self._process, 0.2)})")

    def connect(self, frequency: float, watchdog_hz: float, timeout_s: float,
                rt_priority: int = 0) -> RobotState:
        """Connects the child's ur_rtde interfaces; `scheduling` says how the child runs."""
        self.start()
        state, self.scheduling = self.request("connect", self.host, frequency, watchdog_hz,
                                              rt_priority, timeout_s=timeout_s)
        return state

    def interrupt(self) -> None:
        """Asks the child to abandon a long request (moveJ: it brakes with stopJ), so that the
        stop the parent sends next is answered promptly."""
        if self._process is not None and self._process.poll() is None:
            self._process.send_signal(signal.SIGUSR1)

    def kill(self) -> None:
        """SIGKILL the child now (after a loss): no ur_rtde code runs in it any more, so its
        own reconnect threads cannot re-upload the script or send anything."""
        self.healthy = False
        if self._process is not None and self._process.poll() is None:
            self._process.kill()

    def close(self, graceful: bool, timeout_s: float = 2.0) -> None:
        process, conn = self._process, self._conn
        self._process = self._conn = None
        if process is None:
            return
        if graceful and self.healthy and process.poll() is None and conn is not None:
            self._process, self._conn = process, conn
            try:
                self.request("close", timeout_s=timeout_s)
            except (UrClientTimeoutError, UrClientDiedError, RuntimeError):
                pass
            self._process = self._conn = None
        if conn is not None:
            conn.close()
        if graceful:
            try:
                process.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                pass
        if process.poll() is None:
            process.kill()  # SIGKILL: no ur_rtde code runs after a loss
            process.wait(timeout=5.0)
        self.healthy = False


if __name__ == "__main__":
    # Through the package, so that pickled RobotState names its module, not __main__.
    from drake_swing.hardware.ur_client_process import _child_main as child_main

    child_main(int(sys.argv[1]))
