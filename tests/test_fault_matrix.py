"""The fault matrix: `drake-swing run` as a user runs it, against the loopback UR emulator, with
one fault per case while it servoes (README "Failing safe").

Each case starts `drake-swing run --camera sim --record` in its own process group (as a
terminal does), waits until the emulator has received servoJ for a while, injects the fault
and asserts: the exit code and the single line on stderr (no traceback); the robot stopped
(the control script is no longer running; servoStop and stopScript received where the link
was alive); how many servoJ reached the controller after the fault, against the documented
bound; no script re-uploaded after the fault; a replayable recording; no process left behind.
"""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from drake_swing.hardware.cameras import load_recording
from drake_swing.scenario import load_scenario
from drake_swing.stations.hardware_world import make_driver_config
from drake_swing.testing.support import HOME, HOST, child_pids, is_running, small_cameras
from drake_swing.testing.ur_emulator import Command
from drake_swing.testing.ur_emulator_process import EMULATOR_RT_PRIORITY, UrEmulatorProcess

pytestmark = pytest.mark.slow  # drives the emulator in real time

# The raster (the default renderer) renders the simulated cameras.
SMALL = small_cameras(128, 96) + "estimator: {num_particles: 200}\n"
NAMES = ["camera_left", "camera_right"]
SIZES = [(128, 96), (128, 96)]
RUN_TIMEOUT_S = 600.0  # start-up on a loaded machine, numba compiling, included; each case ends
# servoJ that may reach the controller after a fault (README "Failing safe"): the cycle
# under way when it happens; for a frozen clock (frozen_clock_bound), the 125 Hz cycles within
# the time the driver took to see it (its line says how long: at least link_timeout_s, 100 ms,
# and at most DETECTION_SLACK_S more), the one under way, and one more for the test's mark
# preceding the freeze by up to a cycle (15 for 97-104 ms; 15 counted in session 13, at 104).
# For a signal the count starts when the test sends it (the emulator's receipt times against
# the test's clock read just before the kill; counted from the mark's reply it was once 4 under
# `make test`, session 14): the cycle under way, and one more, since Python runs a handler
# only between the main thread's bytecodes (after a compiled filter step, say); SIGKILL: the
# client's cycle under way when the pipe closes, and one more as for the other signals.
# A safety stop reaches the driver in the next state package, which on a loaded machine can
# come after the driver's next cycle has sent its servoJ: one more too (2 under `make test`
# in session 11, protective and emergency stop once each; 1 alone and with a core kept busy).
SERVOJ_BOUND = {"SIGINT": 2, "SIGTERM": 2, "SIGKILL": 2,
                "protective_stop": 2, "emergency_stop": 2}
SERVOJ_BOUND_DEFAULT = 1
DRIVER = make_driver_config(load_scenario(scenario_text=SMALL))  # what the run drives with
# The driver sees a frozen clock within this of its link timeout: its next cycle, 8 ms on, or
# a late one (104 ms frozen when seen, in sessions 13 and 20).
DETECTION_SLACK_S = 0.05


def frozen_clock_bound(line: str) -> int:
    """The servoJ bound after a frozen clock, from how long the driver saw it frozen."""
    # The README's bound is for the default timeout; a change of it needs the README too.
    assert DRIVER.link_timeout_s == 0.1, "README 'Failing safe': the frozen clock's bound"
    found = re.search(r"frozen at [0-9.]+ s for ([0-9]+) ms", line)
    assert found, line
    frozen_s = float(found.group(1)) / 1e3
    # It waits the timeout, never less, and stops within the slack of it.
    assert DRIVER.link_timeout_s - 1e-3 <= frozen_s <= DRIVER.link_timeout_s + \
        DETECTION_SLACK_S, line
    return math.ceil(frozen_s / DRIVER.period_s) + 2


class Emulators:
    """The module's emulator, restarted when a case killed it."""

    def __init__(self) -> None:
        self.current: UrEmulatorProcess | None = None

    def get(self) -> UrEmulatorProcess:
        if self.current is None:
            self.current = UrEmulatorProcess(host=HOST, q_initial=tuple(HOME),
                                             rt_priority=EMULATOR_RT_PRIORITY).start()
        emu = self.current
        emu.resume_listening()
        emu.clear_protective_stop()
        emu.clear_emergency_stop()
        emu.freeze_clock(False)
        emu.call("set_q", tuple(HOME))
        return emu

    def killed(self) -> None:
        if self.current is not None:
            self.current.kill()
            self.current = None


@pytest.fixture(scope="module")
def emulators() -> Iterator[Emulators]:
    holder = Emulators()
    yield holder
    if holder.current is not None:
        holder.current.stop()


@dataclass
class Outcome:
    code: int
    stderr: str
    stdout: str
    since: dict | None  # emulator.since_fault() after the exit (None: emulator killed)
    running: bool | None  # control script still running after the exit
    children: list[int]
    output: Path
    sent_at: float | None  # a signal's monotonic send time (None: counted from the mark)

    @property
    def summary(self) -> dict:
        return json.loads((self.output / "run_summary.json").read_text())


def _run_with_fault(emulators: Emulators, tmp_path: Path,
                    fault: Callable[[UrEmulatorProcess, subprocess.Popen], float | None],
                    when: Command = Command.SERVOJ, count: int = 60, *extra: str) -> Outcome:
    emu = emulators.get()
    output = tmp_path / "run"
    if when == Command.MOVEJ:
        emu.call("set_q", tuple(HOME + 0.6))  # a move home of about 2 s at 0.3 rad/s
    start = emu.call("command_counts").get(when, 0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "drake_swing.apps.cli", "run", "--robot-ip", HOST, "--camera",
         "sim", "--duration", "60", "--scenario_text", SMALL, "--output", str(output),
         "--record", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)  # its own process group, as a terminal's foreground job
    children: list[int] = []
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while emu.call("command_counts").get(when, 0) - start < count:  # servoJ: ~0.5 s
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the run never started servoing"
            time.sleep(0.05)
        children = child_pids(proc.pid)
        sent_at = fault(emu, proc)  # a signal's monotonic send time; None: the mark's
        stdout, stderr = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    alive = emulators.current is not None
    running = None
    if alive:
        # After a loss only the controller's RTDE watchdog (4 Hz) stops the script.
        deadline = time.monotonic() + 1.0
        while (running := emu.call("program_running")) and time.monotonic() < deadline:
            time.sleep(0.02)
    return Outcome(proc.returncode, stderr, stdout, emu.since_fault(sent_at) if alive else None,
                   running, children, output, sent_at)


def _one_line(outcome: Outcome, expected: str) -> str:
    lines = [line for line in outcome.stderr.splitlines() if line.strip()]
    assert "Traceback" not in outcome.stderr, outcome.stderr[-3000:]
    assert len(lines) == 1, outcome.stderr[-3000:]
    assert lines[0].startswith("drake-swing run: ") and expected in lines[0], lines[0]
    return lines[0]


def _common(outcome: Outcome, case: str, bound: int | None = None) -> None:
    print(f"\n{case}: exit {outcome.code}, after the fault {outcome.since}; "
          f"{outcome.stderr.strip()}")
    # Nothing left running: the ur_rtde client and any other child of the run.
    assert outcome.children, "the run had no ur_rtde client process"
    time.sleep(0.2)
    assert not [pid for pid in outcome.children if is_running(pid)]
    # The recording replays (frames up to the fault).
    frames = load_recording(outcome.output / "recording", NAMES, SIZES)
    assert len(frames) >= 3
    summary_path = outcome.output / "run_summary.json"
    if summary_path.exists():  # every frame the run delivered (the last may be mid-write)
        assert len(frames) >= outcome.summary["frames_delivered"] - 1
    if outcome.since is not None:
        servoj = outcome.since["servoj_sent"]
        print(f"{case}: {servoj} servoJ after the fault, {len(frames)} frames recorded")
        assert servoj <= (bound or SERVOJ_BOUND.get(case, SERVOJ_BOUND_DEFAULT))
        assert outcome.since["programs"] == []  # no script re-uploaded after the fault
        assert outcome.running is False  # the robot is stopped


def test_link_drop(emulators, tmp_path) -> None:
    # Listeners stay open: ur_rtde's own reconnect could succeed, so nothing may be resent.
    outcome = _run_with_fault(emulators, tmp_path, lambda emu, proc: emu.drop_connections())
    assert outcome.code == 1
    line = _one_line(outcome, "connection lost")
    # The cycle's request times out on the lost link, unless the client crashes first (ur_rtde's
    # reconnect threads can segfault, drake_swing.hardware.ur_client_process; CI of 4a5f867:
    # killed by signal 11): the same stop either way, its cause named as it was seen.
    link = "(link): connection lost" in line
    assert link or "(client): connection lost: the ur_rtde client process died" in line, line
    _common(outcome, "link_drop")
    assert outcome.summary["stop_kind"] == ("link" if link else "client")


def test_frozen_clock(emulators, tmp_path) -> None:
    outcome = _run_with_fault(emulators, tmp_path, lambda emu, proc: emu.freeze_clock())
    assert outcome.code == 1
    line = _one_line(outcome, "controller timestamp frozen")
    _common(outcome, "frozen_clock", frozen_clock_bound(line))


def test_protective_stop(emulators, tmp_path) -> None:
    outcome = _run_with_fault(emulators, tmp_path, lambda emu, proc: emu.protective_stop())
    assert outcome.code == 1
    _one_line(outcome, "protective stop: controller safety mode PROTECTIVE_STOP")
    _common(outcome, "protective_stop")


def test_emergency_stop(emulators, tmp_path) -> None:
    outcome = _run_with_fault(emulators, tmp_path, lambda emu, proc: emu.emergency_stop())
    assert outcome.code == 1
    _one_line(outcome, "safety stop: controller safety mode ROBOT_EMERGENCY_STOP")
    _common(outcome, "emergency_stop")


def test_emulator_killed(emulators, tmp_path) -> None:
    outcome = _run_with_fault(emulators, tmp_path, lambda emu, proc: emulators.killed())
    assert outcome.code == 1
    _one_line(outcome, "connection lost")
    _common(outcome, "emulator_killed")


def _signal(signum: int, group: bool = True
            ) -> Callable[[UrEmulatorProcess, subprocess.Popen], float]:
    """The fault of sending `signum` to the run (its whole group, as Ctrl-C in a terminal
    does, or the run alone), marked first; returns the send time to count servoJ from."""
    def send(emu: UrEmulatorProcess, proc: subprocess.Popen) -> float:
        emu.call("mark_fault")
        sent_at = time.monotonic()
        (os.killpg if group else os.kill)(proc.pid, signum)
        return sent_at
    return send


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
def test_stop_signal_to_the_process_group(emulators, tmp_path, signum, code) -> None:
    outcome = _run_with_fault(emulators, tmp_path, _signal(signum))
    assert outcome.code == code
    name = signal.Signals(signum).name
    _one_line(outcome, f"interrupted by {name} at t = ")
    assert "robot stopped (servoStop acknowledged, stopScript sent)" in outcome.stderr
    _common(outcome, name)
    # The stop came from the run, over the live link: servoStop then stopScript.
    assert outcome.since["commands"].get("SERVO_STOP", 0) == 1
    assert outcome.since["commands"].get("STOP_SCRIPT", 0) == 1
    summary = outcome.summary
    assert summary["stop_kind"] == "interrupted" and summary["servo_stop_acknowledged"]
    manifest = json.loads((outcome.output / "recording" / "manifest.json").read_text())
    assert manifest["complete"] is True


def test_sigint_while_moving_home_brakes_the_move(emulators, tmp_path) -> None:
    outcome = _run_with_fault(emulators, tmp_path, _signal(signal.SIGINT), Command.MOVEJ,
                              1, "--move-home")
    assert outcome.code == 130
    _one_line(outcome, "interrupted by SIGINT at t = 0.00 s: robot stopped (servoStop "
                       "acknowledged, stopScript sent)")
    commands = outcome.since["commands"]
    print(f"\nSIGINT during --move-home: {commands} after the signal, {outcome.stderr.strip()}")
    assert commands.get("STOPJ", 0) == 1  # the client braked the move at once
    assert commands.get("SERVOJ", 0) == 0 and outcome.since["servoj_sent"] == 0
    assert commands.get("STOP_SCRIPT", 0) == 1
    assert outcome.since["seconds"] < 5.0 and outcome.running is False
    time.sleep(0.2)
    assert not [pid for pid in outcome.children if is_running(pid)]


def test_killed_run_leaves_a_replayable_recording_and_the_client_stops_the_arm(
        emulators, tmp_path) -> None:
    # SIGKILL: no handler runs in the run; its client sees the pipe close and stops the arm.
    outcome = _run_with_fault(emulators, tmp_path, _signal(signal.SIGKILL, group=False))
    assert outcome.code == -signal.SIGKILL
    deadline = time.monotonic() + 5.0
    while any(is_running(pid) for pid in outcome.children) and time.monotonic() < deadline:
        time.sleep(0.05)
    emu = emulators.get()
    since = emu.since_fault(outcome.sent_at)
    assert since["commands"].get("SERVO_STOP", 0) == 1
    assert since["commands"].get("STOP_SCRIPT", 0) == 1
    assert not emu.call("program_running")
    outcome.since, outcome.running = since, False
    manifest = json.loads((outcome.output / "recording" / "manifest.json").read_text())
    assert manifest["complete"] is False  # the run never closed it: read from the index
    _common(outcome, "SIGKILL")
