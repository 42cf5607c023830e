"""The loopback UR controller emulator against the unmodified ur_rtde 1.6.5 client.

The ur_rtde client runs in a subprocess: its bindings hold the GIL while they wait for the
controller (an in-process client would deadlock the emulator's threads), and after a fault
ur_rtde can block for minutes or crash at exit, which must not take pytest down. The child
reports JSON lines and waits on stdin where the test injects a fault.
"""

import json
import queue
import socket
import struct
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from drake_swing.hardware import rtde_protocol as rtde
from drake_swing.testing.ur_emulator import (
    Command,
    RuntimeState,
    SafetyMode,
    UrEmulator,
    check_loopback,
    main,
)
from drake_swing.testing.ur_emulator_process import UrEmulatorProcess

HOST = "127.0.0.1"
Q_INITIAL = (0.1, -1.4, 1.3, -1.2, -1.5, 0.2)
PERIOD = 0.008
VELOCITY_LIMIT = 3.15

_CHILD_PRELUDE = """
import json, os, sys, time
import rtde_control, rtde_receive

HOST = "127.0.0.1"

def emit(event, **data):
    # One write per line: ur_rtde's threads print to the same stdout.
    sys.stdout.write(json.dumps({"event": event, **data}) + "\\n")
    sys.stdout.flush()

def wait_go():
    sys.stdin.readline()

def finish():
    emit("exit")
    # Skip ur_rtde's destructors: after a fault they can block or crash the process.
    os._exit(0)
"""


class ClientProcess:
    """A Python child running ur_rtde code that talks to the test through JSON lines."""

    def __init__(self, body: str) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, "-u", "-c", _CHILD_PRELUDE + textwrap.dedent(body)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._events: queue.Queue[dict | None] = queue.Queue()
        self._stderr: list[str] = []
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()

    def _read_stdout(self) -> None:
        assert self._proc.stdout is not None
        decoder = json.JSONDecoder()
        for line in self._proc.stdout:
            # ur_rtde prints its own messages to stdout as well, from its own threads, so an
            # event can share its line with some of theirs (a CI run lost an "exit" once): the
            # event is read from where it starts to where its object ends.
            start = line.find('{"event"')
            if start >= 0:
                try:
                    self._events.put(decoder.raw_decode(line, start)[0])
                except json.JSONDecodeError:
                    self._stderr.append(f"(unreadable event line {line!r})\n")
        self._events.put(None)

    def _read_stderr(self) -> None:
        assert self._proc.stderr is not None
        self._stderr.extend(self._proc.stderr)

    def expect(self, event: str, timeout: float = 15.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                message = self._events.get(timeout=max(remaining, 0.0))
            except queue.Empty:
                message = None
            if message is None:
                self.close()
                raise AssertionError(
                    f"client gave no {event!r} (exit {self._proc.returncode}):\n"
                    + "".join(self._stderr)[-3000:]
                )
            if message["event"] == event:
                return message

    def go(self) -> None:
        assert self._proc.stdin is not None
        self._proc.stdin.write("\n")
        self._proc.stdin.flush()

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait(timeout=10)


@pytest.fixture
def emulator() -> Iterator[UrEmulator]:
    emu = UrEmulator(HOST, control_period=PERIOD, q_initial=Q_INITIAL)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def run_client(emulator: UrEmulator) -> Iterator[Callable[[str], ClientProcess]]:
    clients: list[ClientProcess] = []

    def start(body: str) -> ClientProcess:
        clients.append(ClientProcess(body))
        return clients[-1]

    yield start
    for client in clients:
        client.close()


def _wait_for(predicate: Callable[[], bool], timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_receive_interface_reads_initial_q_and_timestamp_advances_at_control_period(
    emulator: UrEmulator, run_client: Callable[[str], ClientProcess]
) -> None:
    client = run_client(
        """
        r = rtde_receive.RTDEReceiveInterface(HOST)
        q = r.getActualQ()
        samples = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            samples.append((time.monotonic(), r.getTimestamp()))
            time.sleep(0.002)
        emit("result", q=q, samples=samples, connected=r.isConnected(),
             robot_mode=r.getRobotMode(), safety_mode=r.getSafetyMode())
        r.disconnect()
        finish()
        """
    )
    result = client.expect("result")
    assert result["connected"]
    assert result["q"] == pytest.approx(Q_INITIAL, abs=1e-12)
    assert result["robot_mode"] == 7  # RUNNING
    assert result["safety_mode"] == 1  # NORMAL
    wall, stamps = np.array(result["samples"]).T
    steps = np.diff(np.unique(stamps))
    # The timestamp moves in whole control cycles, one cycle per package...
    assert np.allclose(steps / PERIOD, np.round(steps / PERIOD), atol=1e-6)
    assert np.median(steps) == pytest.approx(PERIOD)
    # ...and keeps pace with the wall clock (loose: the CI machine is shared).
    assert stamps[-1] - stamps[0] == pytest.approx(wall[-1] - wall[0], rel=0.2)


def test_control_interface_servoj_follows_servo_model_then_stops(
    emulator: UrEmulator, run_client: Callable[[str], ClientProcess]
) -> None:
    client = run_client(
        """
        c = rtde_control.RTDEControlInterface(HOST)
        r = rtde_receive.RTDEReceiveInterface(HOST)
        emit("connected", running=c.isProgramRunning())
        target = r.getActualQ()
        target[0] += 0.8
        target[2] -= 0.2
        ok, log, cut = True, [], None
        for k in range(125):  # 1 s at 125 Hz
            t = c.initPeriod()
            if k == 100:
                cut = time.monotonic()  # 25 servoJ are sent after it
            ok = c.servoJ(target, 0.5, 0.5, 0.008, 0.1, 300) and ok
            log.append((r.getTimestamp(), r.getActualQ(), r.getActualQd()))
            c.waitPeriod(t)
        emit("servo", target=target, ok=ok, log=log, cut=cut)
        t0 = time.monotonic()
        stopped = c.servoStop()
        servo_stop_s = time.monotonic() - t0
        t0 = time.monotonic()
        c.stopScript()
        stop_script_s = time.monotonic() - t0
        time.sleep(0.1)
        emit("stopped", stopped=stopped, servo_stop_s=servo_stop_s, stop_script_s=stop_script_s,
             running=c.isProgramRunning())
        c.disconnect()
        r.disconnect()
        finish()
        """
    )
    assert client.expect("connected")["running"]
    assert emulator.programs_received == ["rtde_control"]
    emulator.mark_fault()  # at the start of its 1 s of servoJ: since_fault counts from here
    marked = time.monotonic()
    emulator.record_motion()

    servo = client.expect("servo")
    assert servo["ok"]
    assert emulator.command_counts[Command.SERVOJ] >= 100
    target = np.array(servo["target"])
    stamps = np.array([entry[0] for entry in servo["log"]])
    q = np.array([entry[1] for entry in servo["log"]])
    qd = np.array([entry[2] for entry in servo["log"]])
    np.testing.assert_allclose(q[-1], target, atol=1e-3)
    np.testing.assert_allclose(emulator.q, target, atol=1e-3)
    # Velocity limit: the reported velocities respect it (the motion between cycles below), and
    # the 0.8 rad step is big enough to saturate it.
    assert np.max(np.abs(qd)) <= VELOCITY_LIMIT + 1e-9
    assert np.max(np.abs(qd[:, 0])) > 0.95 * VELOCITY_LIMIT
    assert np.all(np.diff(stamps) >= 0.0)
    # The motion cycle by cycle, as the controller made it: the client's two getters can pair
    # one package's timestamp with another's q on a busy machine (it failed 2 of 20 runs with a
    # core kept busy on the pairs, session 15).
    history = list(emulator.motion_history)
    t_e = np.array([stamp for stamp, _ in history])
    q_e = np.array([q_cycle for _, q_cycle in history])
    assert len(history) >= 50 and np.allclose(np.diff(t_e), PERIOD)
    np.testing.assert_allclose(q_e[-1], target, atol=1e-3)
    dq = np.abs(np.diff(q_e, axis=0)).max(axis=1)
    assert np.all(dq <= VELOCITY_LIMIT * PERIOD + 1e-9)
    # Close to the target the first-order lag rules: the error shrinks by exp(-T/tau) a cycle.
    error = np.abs(target[0] - q_e[:, 0])
    ratios = [error[k + 1] / error[k] for k in range(len(error) - 1)
              if 1e-4 < error[k] < 0.015]
    assert ratios, "no consecutive cycles in the lag regime"
    assert np.median(ratios) == pytest.approx(np.exp(-PERIOD / 0.02), abs=0.02)

    stopped = client.expect("stopped")  # every servoJ has arrived (servoStop came after)
    since = emulator.since_fault()
    assert 0 < since["servoj_sent"] == since["servoj_since_mark"] <= 125
    # Counted from a time instead: all from before the mark; from the client's clock read
    # before its 25th-last servoJ (0.8 s after the mark), those 25 and any of the ones before
    # still in flight then (stamped on receipt by this process's emulator thread, at normal
    # priority: two of them in 16 ms; the bound allows the thread 25 cycles, 0.2 s, late).
    assert emulator.since_fault(after=0.0)["servoj_sent"] == since["servoj_sent"]
    assert servo["cut"] > marked, "the test took 0.8 s to mark: the cut precedes the mark"
    assert 25 <= emulator.since_fault(after=servo["cut"])["servoj_sent"] <= 50
    assert emulator.since_fault(after=time.monotonic())["servoj_sent"] == 0
    assert stopped["stopped"]
    assert stopped["servo_stop_s"] < 1.0
    assert stopped["stop_script_s"] < 1.0
    assert not stopped["running"]
    assert not emulator.program_running
    assert emulator.command_counts[Command.SERVO_STOP] == 1
    assert emulator.command_counts[Command.STOP_SCRIPT] == 1


def test_drop_connections_receive_interface_sees_disconnect(
    emulator: UrEmulator, run_client: Callable[[str], ClientProcess]
) -> None:
    # ur_rtde 1.6.5: RTDEReceiveInterface.isConnected() turns False as soon as the socket
    # fails, getters keep returning the last values, and it does not reconnect by itself;
    # reconnect() does, once the controller listens again.
    client = run_client(
        """
        r = rtde_receive.RTDEReceiveInterface(HOST)
        emit("ready", connected=r.isConnected())
        wait_go()
        t0 = time.monotonic()
        while r.isConnected() and time.monotonic() - t0 < 3.0:
            time.sleep(0.002)
        after = time.monotonic() - t0
        ts = r.getTimestamp()
        time.sleep(0.1)
        emit("dropped", after=after, connected=r.isConnected(), frozen=r.getTimestamp() == ts)
        r.reconnect()
        ts = r.getTimestamp()
        time.sleep(0.2)
        emit("reconnected", connected=r.isConnected(), advance=r.getTimestamp() - ts)
        r.disconnect()
        finish()
        """
    )
    assert client.expect("ready")["connected"]
    emulator.drop_connections()
    client.go()
    dropped = client.expect("dropped")
    assert not dropped["connected"]
    assert dropped["after"] < 0.5
    assert dropped["frozen"]
    reconnected = client.expect("reconnected")
    assert reconnected["connected"]
    assert reconnected["advance"] > 0.1


def test_drop_connections_without_listening_refuses_until_resumed(
    emulator: UrEmulator, run_client: Callable[[str], ClientProcess]
) -> None:
    client = run_client(
        """
        c = rtde_control.RTDEControlInterface(HOST)
        emit("ready", running=c.isProgramRunning())
        wait_go()
        finish()
        """
    )
    assert client.expect("ready")["running"]
    emulator.drop_connections(keep_listening=False)
    # Like a real controller, the control script keeps running without its client (no RTDE
    # watchdog was set), holding the last servo target.
    assert emulator.program_running
    for port in (30004, 29999, 30003):
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection((HOST, port), timeout=1.0).close()
    emulator.resume_listening()
    with socket.create_connection((HOST, 29999), timeout=1.0) as sock:
        assert sock.recv(100).startswith(b"Connected: Universal Robots Dashboard Server")
    client.go()
    client.expect("exit")


def test_protective_stop_halts_arm_stops_program_and_servoj_does_not_move(
    emulator: UrEmulator, run_client: Callable[[str], ClientProcess]
) -> None:
    client = run_client(
        """
        c = rtde_control.RTDEControlInterface(HOST)
        r = rtde_receive.RTDEReceiveInterface(HOST)
        target = r.getActualQ()
        target[0] += 1.0
        for _ in range(20):  # start moving
            t = c.initPeriod()
            c.servoJ(target, 0.5, 0.5, 0.008, 0.1, 300)
            c.waitPeriod(t)
        emit("moving")
        wait_go()
        t0 = time.monotonic()
        # The two interfaces have their own RTDE streams: wait until both saw the stop.
        while (r.getSafetyMode() != 3 or c.isProgramRunning()) and time.monotonic() - t0 < 2.0:
            time.sleep(0.002)
        state = dict(safety_mode=r.getSafetyMode(), stopped=r.isProtectiveStopped(),
                     safety_bits=r.getSafetyStatusBits(), runtime_state=r.getRuntimeState(),
                     robot_status=r.getRobotStatus(), running=c.isProgramRunning())
        results = []
        for _ in range(40):
            t = c.initPeriod()
            results.append(c.servoJ(target, 0.5, 0.5, 0.008, 0.1, 300))
            c.waitPeriod(t)
        emit("after", servoj=results, **state)
        finish()
        """
    )
    client.expect("moving")
    assert np.max(np.abs(emulator.qd)) > 0.0
    emulator.protective_stop()
    q_stopped = emulator.q
    client.go()
    after = client.expect("after")
    assert after["safety_mode"] == SafetyMode.PROTECTIVE_STOP
    assert after["stopped"]
    assert after["safety_bits"] & (1 << 2)  # IS_PROTECTIVE_STOPPED
    assert after["runtime_state"] == RuntimeState.STOPPED
    assert not after["robot_status"] & (1 << 1)  # program-running bit clear
    assert not after["running"]
    assert not any(after["servoj"])  # ur_rtde refuses: its script no longer runs
    np.testing.assert_array_equal(emulator.q, q_stopped)
    assert not np.any(emulator.qd)
    # The dashboard will not unlock within 5 s, as PolyScope; the Python API can.
    with socket.create_connection((HOST, 29999), timeout=2.0) as sock:
        sock.recv(100)
        sock.sendall(b"unlock protective stop\n")
        assert sock.recv(200).startswith(b"Cannot unlock protective stop until 5s")
    emulator.clear_protective_stop()
    assert emulator.safety_mode == SafetyMode.NORMAL


def test_freeze_clock_stops_timestamp_while_packages_keep_coming(
    emulator: UrEmulator, run_client: Callable[[str], ClientProcess]
) -> None:
    client = run_client(
        """
        r = rtde_receive.RTDEReceiveInterface(HOST)
        emit("ready")
        for phase in ("frozen", "thawed"):
            wait_go()
            time.sleep(0.05)
            stamps = []
            for _ in range(30):
                stamps.append(r.getTimestamp())
                time.sleep(0.01)
            emit(phase, stamps=stamps, connected=r.isConnected())
        finish()
        """
    )
    client.expect("ready")
    emulator.freeze_clock(True)
    sent = emulator.packages_sent
    client.go()
    frozen = client.expect("frozen")
    assert frozen["connected"]
    assert len(set(frozen["stamps"])) == 1
    assert emulator.packages_sent - sent >= 20  # 0.35 s at 125 Hz: the stream goes on
    emulator.freeze_clock(False)
    client.go()
    thawed = client.expect("thawed")
    assert thawed["stamps"][-1] - thawed["stamps"][0] > 0.2
    assert thawed["stamps"][0] > frozen["stamps"][0]


# Rejected by validation before any socket exists: nothing is ever sent to these.
@pytest.mark.parametrize("host", ["0.0.0.0", "::1", "10.0.0.5", "robot.example"])
def test_non_loopback_host_is_rejected(host: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="127"):
        UrEmulator(host=host)
    with pytest.raises(SystemExit) as exit_info:
        main(["--host", host])
    assert exit_info.value.code == 2
    assert "127.x.x.x" in capsys.readouterr().err


def test_loopback_hosts_are_accepted() -> None:
    assert check_loopback("127.0.0.1") == "127.0.0.1"
    assert check_loopback("127.3.2.1") == "127.3.2.1"
    assert check_loopback("localhost") == "127.0.0.1"


def _rtde_request(sock: socket.socket, packet_type: int, payload: bytes = b"") -> bytes:
    """Sends one RTDE request and returns the payload of the reply of the same type."""
    sock.sendall(rtde.packet(packet_type, payload))
    return _rtde_receive(sock, packet_type)


def _rtde_receive(sock: socket.socket, packet_type: int) -> bytes:
    """The payload of the next packet of `packet_type` (others are skipped)."""
    while True:
        size, reply_type = rtde.HEADER.unpack(_recv_exact(sock, 3))
        body = _recv_exact(sock, size - 3)
        if reply_type == packet_type:
            return body


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        assert chunk, "emulator closed the connection"
        data += chunk
    return data


def test_rtde_recipes_types_not_found_in_use_and_data(emulator: UrEmulator) -> None:
    setup_out, setup_in = rtde.CONTROL_PACKAGE_SETUP_OUTPUTS, rtde.CONTROL_PACKAGE_SETUP_INPUTS
    with (
        socket.create_connection((HOST, 30004), timeout=2.0) as a,
        socket.create_connection((HOST, 30004), timeout=2.0) as b,
    ):
        assert _rtde_request(a, rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == b"\x01"
        version = struct.unpack(">IIII", _rtde_request(a, rtde.GET_URCONTROL_VERSION))
        assert version == (3, 15, 7, 106331)
        frequency = struct.pack(">d", 125.0)
        reply = _rtde_request(a, setup_out, frequency + b"timestamp,bogus_variable")
        assert reply == b"\x00DOUBLE,NOT_FOUND"
        reply = _rtde_request(
            a, setup_out, frequency + b"timestamp,actual_q,robot_mode,runtime_state,joint_mode,"
        )
        assert reply == b"\x01DOUBLE,VECTOR6D,INT32,UINT32,VECTOR6INT32"
        assert _rtde_request(a, setup_in, b"input_int_register_0,input_double_register_0") == (
            b"\x01INT32,DOUBLE"
        )
        # Another connection cannot take input variables this one holds.
        assert _rtde_request(b, rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == b"\x01"
        assert _rtde_request(b, setup_in, b"input_int_register_0") == b"\x00IN_USE"
        assert _rtde_request(b, setup_in, b"input_int_register_1") == b"\x01INT32"

        assert _rtde_request(a, rtde.CONTROL_PACKAGE_START) == b"\x01"
        data = _rtde_receive(a, rtde.DATA_PACKAGE)
        assert data[0] == 1
        values = struct.unpack(">d6diI6i", data[1:])
        assert values[1:7] == pytest.approx(Q_INITIAL)
        assert values[7] == 7 and values[8] == RuntimeState.STOPPED
        assert values[9:] == (253,) * 6

        a.sendall(rtde.packet(rtde.DATA_PACKAGE, b"\x01" + struct.pack(">id", 42, 0.5)))
        assert _wait_for(lambda: emulator.register("input_int_register_0") == 42)
        assert emulator.register("input_double_register_0") == 0.5

    emulator.set_controller_version(5, 11, 1, 108318)
    with socket.create_connection((HOST, 30004), timeout=2.0) as c:
        version = struct.unpack(">IIII", _rtde_request(c, rtde.GET_URCONTROL_VERSION))
        assert version == (5, 11, 1, 108318)


def test_dashboard_replies(emulator: UrEmulator) -> None:
    with socket.create_connection((HOST, 29999), timeout=2.0) as sock:
        lines = sock.makefile("r", encoding="utf-8")
        assert lines.readline() == "Connected: Universal Robots Dashboard Server\n"

        def ask(command: str) -> str:
            sock.sendall(command.encode() + b"\n")
            return lines.readline().rstrip("\n")

        assert ask("PolyscopeVersion").startswith("URSoftware 3.15.7")
        assert ask("robotmode") == "Robotmode: RUNNING"
        assert ask("safetymode") == "Safetymode: NORMAL"
        assert ask("safetystatus") == "Safetystatus: NORMAL"
        assert ask("programState") == "STOPPED <unnamed>"
        assert ask("running") == "Program running: false"
        assert ask("is in remote control").startswith("could not understand")  # e-Series only
        assert ask("power off") == "Powering off"
        assert ask("robotmode") == "Robotmode: POWER_OFF"
        assert ask("power on") == "Powering on"
        assert ask("brake release") == "Brake releasing"
        assert ask("robotmode") == "Robotmode: RUNNING"
        assert ask("close safety popup") == "closing safety popup"
        assert ask("unlock protective stop") == "Protective stop releasing"
        assert ask("stop") == "Stopped"
        assert ask("get robot model") == "UR5"
        assert ask("quit") == "Disconnected"


def test_emulator_process_serves_an_in_process_client() -> None:
    import rtde_receive

    with UrEmulatorProcess(host=HOST, q_initial=Q_INITIAL) as emu:
        receiver = rtde_receive.RTDEReceiveInterface(HOST)
        try:
            assert receiver.getActualQ() == pytest.approx(Q_INITIAL)
            emu.freeze_clock(True)
            time.sleep(0.05)
            stamp = receiver.getTimestamp()
            time.sleep(0.1)
            assert receiver.getTimestamp() == stamp
            assert emu.timestamp == pytest.approx(stamp)
            np.testing.assert_allclose(emu.q, Q_INITIAL)
        finally:
            receiver.disconnect()
