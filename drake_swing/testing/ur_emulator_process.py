"""Runs a `UrEmulator` in a child process and forwards calls to it.

Needed because ur_rtde 1.6.5's Python bindings hold the GIL while they wait for the controller
(the RTDEReceiveInterface/RTDEControlInterface constructors, servoStop, stopScript, ...): an
emulator in the same interpreter as the client cannot answer, and the client deadlocks. With
this wrapper the code under test can use ur_rtde in-process while the emulator runs beside it.
"""

import multiprocessing
import multiprocessing.connection
import os
import signal
import time
from types import TracebackType
from typing import Any

import numpy as np

_CALL_TIMEOUT = 10.0  # s
# A controller is a real-time machine of its own; on a busy test machine its emulator asks for
# SCHED_FIFO above the client (80) and the control loop (70), where the OS permits.
EMULATOR_RT_PRIORITY = 90


def _serve(conn: multiprocessing.connection.Connection, kwargs: dict[str, Any]) -> None:
    """Child process: runs the emulator and executes (name, args, kwargs) requests."""
    from drake_swing.testing.ur_emulator import UrEmulator

    rt_priority = kwargs.pop("rt_priority", 0)
    if rt_priority > 0:
        # A real controller runs on its own real-time machine; on a shared, busy test machine
        # its emulator asks for SCHED_FIFO (threads started later inherit it), where permitted.
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        except (AttributeError, OSError):
            pass
    try:
        emulator = UrEmulator(**kwargs).start()
    except Exception as exc:  # report start failures (port in use, bad host) to the parent
        conn.send(("error", repr(exc)))
        return
    conn.send(("ok", emulator.ports))
    try:
        while True:
            try:
                name, args, call_kwargs = conn.recv()
            except EOFError:
                return  # parent gone
            if name == "__stop__":
                conn.send(("ok", None))
                return
            try:
                attr = getattr(emulator, name)
                result = attr(*args, **call_kwargs) if callable(attr) else attr
                conn.send(("ok", result))
            except Exception as exc:
                conn.send(("error", repr(exc)))
    finally:
        emulator.stop()


class UrEmulatorProcess:
    """A `UrEmulator(**kwargs)` in a spawned child process.

    `call(name, *args)` runs an emulator method (or reads an attribute) in the child; the fault
    injection methods and common state reads have direct wrappers.
    """

    def __init__(self, **kwargs: Any) -> None:
        self._kwargs = kwargs
        self._process: multiprocessing.process.BaseProcess | None = None
        self._conn: multiprocessing.connection.Connection | None = None
        self.ports: dict[str, int] = {}

    def start(self, timeout: float = 20.0, port_wait_s: float = 15.0) -> "UrEmulatorProcess":
        """Starts the child; while the controller's ports are still held (the previous test
        module's emulator shutting down) it retries for up to `port_wait_s`."""
        deadline = time.monotonic() + port_wait_s
        while True:
            try:
                return self._start(timeout)
            except RuntimeError as e:
                if "Address already in use" not in str(e) or time.monotonic() > deadline:
                    raise
                time.sleep(0.5)

    def _start(self, timeout: float) -> "UrEmulatorProcess":
        # spawn, not fork: the parent may hold ur_rtde threads and locks.
        context = multiprocessing.get_context("spawn")
        parent, child = context.Pipe()
        self._process = context.Process(
            target=_serve, args=(child, self._kwargs), name="ur-emulator", daemon=True
        )
        self._process.start()
        child.close()
        self._conn = parent
        if not parent.poll(timeout):
            self.stop()
            raise TimeoutError("UR emulator process did not start")
        status, value = parent.recv()
        if status != "ok":
            self.stop()
            raise RuntimeError(f"UR emulator process failed to start: {value}")
        self.ports = value
        return self

    def call(self, name: str, *args: Any, timeout: float = _CALL_TIMEOUT, **kwargs: Any) -> Any:
        if self._conn is None:
            raise RuntimeError("UR emulator process is not running")
        self._conn.send((name, args, kwargs))
        if not self._conn.poll(timeout):
            raise TimeoutError(f"UR emulator process did not answer {name}")
        status, value = self._conn.recv()
        if status != "ok":
            raise RuntimeError(f"UR emulator {name} failed: {value}")
        return value

    def stop(self) -> None:
        process, conn = self._process, self._conn
        self._process = self._conn = None
        if conn is not None:
            try:
                conn.send(("__stop__", (), {}))
                conn.poll(5.0)
            except (OSError, EOFError):
                pass
            conn.close()
        if process is not None:
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
                process.join(timeout=2.0)

    def kill(self) -> None:
        """SIGKILL the emulator process (a controller that vanishes): its sockets close."""
        if self._process is not None and self._process.pid is not None:
            os.kill(self._process.pid, signal.SIGKILL)
            self._process.join(timeout=5.0)
        if self._conn is not None:
            self._conn.close()
        self._process = self._conn = None

    def emergency_stop(self) -> None:
        self.call("emergency_stop")

    def clear_emergency_stop(self) -> None:
        self.call("clear_emergency_stop")

    def since_fault(self, after: float | None = None) -> dict[str, Any]:
        return self.call("since_fault", after)

    def __enter__(self) -> "UrEmulatorProcess":
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def q(self) -> np.ndarray:
        return self.call("q")

    @property
    def timestamp(self) -> float:
        return self.call("timestamp")

    def drop_connections(self, keep_listening: bool = True, reset: bool = True) -> None:
        self.call("drop_connections", keep_listening, reset)

    def resume_listening(self) -> None:
        self.call("resume_listening")

    def protective_stop(self) -> None:
        self.call("protective_stop")

    def clear_protective_stop(self) -> None:
        self.call("clear_protective_stop")

    def freeze_clock(self, frozen: bool = True, repeat_state: bool = False) -> None:
        self.call("freeze_clock", frozen, repeat_state)

    def set_controller_version(
        self, major: int, minor: int, bugfix: int = 0, build: int = 0
    ) -> None:
        self.call("set_controller_version", major, minor, bugfix, build)
