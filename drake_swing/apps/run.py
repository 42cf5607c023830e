"""`drake-swing run`: the loading station of Figure 3 on a real UR5 (or the emulator).

`run()` builds the hardware world (drake_swing.stations.hardware_world), wires
`build_loading_station(scenario, hw.diagram, hw.cameras, hw.geometry)` around it and runs it
with the Simulator at realtime rate 1 for `duration_s`, printing a status line every
`status_period_s`. The driver connects before Simulator.Initialize and the realtime clock is
reset right after it, so connecting is not "caught up" at full speed afterwards.

The estimate watchdog is the driver's: build_loading_station connects the estimator's `t_hat`
and `spread` to the hardware world's inputs of the same names
(drake_swing.hardware.ur_driver.check_estimate).

Whatever ends the run (duration reached, a stop, SIGINT, SIGTERM, SIGHUP, an exception), the
robot is stopped first (servoStop and stopScript over a good link, the client process killed
otherwise), then the summary is filled and the cameras and the recording are closed. A signal
is an orderly stop: during the run it only sets a flag, which a Simulator monitor turns into
the end of AdvanceTo at the next step (never in the middle of a request to the ur_rtde
client); before the run (connecting, --move-home) it raises `Interrupted` at once. A failed
run raises `RunFailed` naming the cause (`RunInterrupted` for a signal, with the exit code
128 + signal number); `output/run_summary.json` is written either way, and an error while
closing is added to the message instead of hiding the one that ended the run.

Before the driver connects (arming the controller's watchdog and the driver's cycle checks),
the simulated camera rig of ``--camera sim`` is started and has rendered once (the filter step
then gets one numba thread fewer: the rig has a core of its own), `warm_up` runs
one estimator step on a full-size frame in a scratch context, the garbage collector is frozen,
and the process's threads ask for real-time scheduling (`control_rt_priority`, restored after
the run): nothing slow is left for the first cycles.
"""

import argparse
import gc
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numba
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, EventStatus

from drake_swing.apps.output import OutputError, check_output_dir, replace_file
from drake_swing.hardware.cameras import CameraSpecError, RecordingError
from drake_swing.hardware.ur_client_process import (
    UrConnectionError,
    restore_scheduling,
    scheduling_snapshot,
    set_realtime_priority,
)
from drake_swing.hardware.ur_driver import (
    STATUS_NAMES,
    RobotStopped,
    UrDriverConfig,
)
from drake_swing.scenario import Scenario, ScenarioError, load_scenario
from drake_swing.stations.camera_rig import CameraRigError
from drake_swing.stations.hardware_world import HardwareWorld, build_hardware_world
from drake_swing.stations.loading_station import LoadingStation, build_loading_station
from drake_swing.systems.camera_source import CameraFrame

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
CONTROL_RT_PRIORITY = 70  # below the ur_rtde client's (UrDriverConfig.client_rt_priority)


class RunFailed(RuntimeError):  # noqa: N818  (the run failed; it is not a programming error)
    """The hardware run could not start or was stopped; the message names the cause."""

    exit_code = 1


class RunInterrupted(RunFailed):
    """The run ended on a signal (orderly stop); exit code 128 + the signal number."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + signum


class Interrupted(Exception):  # noqa: N818  (like KeyboardInterrupt, for any stop signal)
    """A stop signal arrived outside AdvanceTo (connecting, moving home, closing)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _StopSignals:
    """SIGINT, SIGTERM and SIGHUP as a stop request (module docstring); main thread only."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.defer = False  # True inside AdvanceTo and while stopping: only set the flag

    def _handle(self, signum: int, frame: object) -> None:
        if self.received is None:
            self.received = signum
        if not self.defer:
            raise Interrupted(signum)

    @contextmanager
    def installed(self) -> Iterator["_StopSignals"]:
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def monitor(self, system: object) -> Callable[[Context], EventStatus]:
        def check(context: Context) -> EventStatus:
            if self.received is not None:
                return EventStatus.ReachedTermination(system, "stop signal")
            return EventStatus.DidNothing()
        return check


def warm_up(station: LoadingStation, scenario: Scenario) -> None:
    """Runs one estimator step on a full-size frame in a scratch context (module docstring):
    the first full-size filter step (allocations, numba's thread pool) happens here, before
    anything is armed, not in the first control cycles. (The simulated camera rig renders its
    first images before it says it is ready: drake_swing.stations.camera_rig.)"""
    names = tuple(c.name for c in scenario.cameras)
    images = [np.full((c.height, c.width), 128, np.uint8) for c in scenario.cameras]
    estimator = station.estimator
    frame = CameraFrame(0, 0.0, 0.0, names, tuple(images))
    estimator.step(estimator.estimator_state(estimator.CreateDefaultContext()), frame)


def _estimator_threads(hw: HardwareWorld) -> int:
    """numba threads for the filter step: one fewer with the simulated camera rig, which needs
    a core of its own (with two threads, the step then in the control thread at its real-time
    priority, the rig fell to 0.93 of real time and the estimate went stale, README "Live
    run")."""
    if hw.camera_rig is not None:
        numba.set_num_threads(max(1, numba.get_num_threads() - 1))
    return numba.get_num_threads()


@dataclass
class RunSummary:
    robot_ip: str
    camera_spec: str
    duration_s: float
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    realtime_factor: float = math.nan  # simulated seconds per wall-clock second
    controller_version: str = ""
    commands_sent: int = 0
    frames_delivered: int = 0
    images_dropped: int = 0
    estimates: int = 0  # frames processed by the estimator
    estimates_skipped: int = 0  # frames that came while it was busy (it takes the newest)
    stopped: bool = False
    stop_kind: str | None = None
    stop_cause: str | None = None
    servo_stop_acknowledged: bool = False  # at the end of the run (False after a loss)
    scheduling: str = ""  # what the control loop and the ur_rtde client got (README)
    driver_timing: dict[str, float] = field(default_factory=dict)
    camera_rig: dict | None = None  # the simulated cameras' own statistics (--camera sim)
    recording: str | None = None


def _status_line(hw: HardwareWorld, station: LoadingStation, context: Context,
                 wall: float) -> str:
    wc = station.world.GetMyContextFromRoot(context)
    status = dict(zip(STATUS_NAMES, hw.diagram.GetOutputPort("robot_status").Eval(wc),
                      strict=True))
    captured, delivered, dropped = hw.diagram.GetOutputPort("camera_stats").Eval(wc)
    controller_t = hw.diagram.GetOutputPort("controller_time").Eval(wc)[0]
    processed = station.estimator.GetOutputPort("stats").Eval(
        station.estimator.GetMyContextFromRoot(context))[0]
    state = "STOPPED" if status["stopped"] else ("ok" if status["connected"] else "not connected")
    return (f"t {context.get_time():6.2f} s  wall {wall:6.2f} s  robot {state}  commands "
            f"{int(status['commands_sent'])}  controller t {controller_t:.3f} s  frames "
            f"{int(delivered)} (dropped images {int(dropped)})  estimates {int(processed)}")


def _fill(summary: RunSummary, hw: HardwareWorld, station: LoadingStation,
          context: Context) -> None:
    wc = station.world.GetMyContextFromRoot(context)
    dc = hw.driver.GetMyContextFromRoot(context)
    status = dict(zip(STATUS_NAMES, hw.diagram.GetOutputPort("robot_status").Eval(wc),
                      strict=True))
    _, delivered, dropped = hw.diagram.GetOutputPort("camera_stats").Eval(wc)
    summary.sim_time_s = context.get_time()
    summary.commands_sent = int(status["commands_sent"])
    summary.frames_delivered = int(delivered)
    summary.images_dropped = int(dropped)
    processed, skipped, _ = station.estimator.GetOutputPort("stats").Eval(
        station.estimator.GetMyContextFromRoot(context))
    summary.estimates, summary.estimates_skipped = int(processed), int(skipped)
    summary.driver_timing = hw.driver.cycle_statistics(dc)
    state = hw.driver.driver_state(dc)
    if state.kind is not None:
        summary.stopped, summary.stop_kind, summary.stop_cause = True, state.kind, state.cause


def run_live(scenario: Scenario, robot_ip: str, camera_spec: str, duration_s: float,
        output: Path | None = None, *, move_home: bool = False, record: bool = False,
        driver_config: UrDriverConfig | None = None, status_period_s: float = 0.5,
        control_rt_priority: int = CONTROL_RT_PRIORITY, log=print) -> RunSummary:
    """Runs the loading station on the robot at `robot_ip` (module docstring).

    `driver_config` defaults to hardware_world.make_driver_config(scenario). The output
    directory (and the recording in it) are checked before anything is built.
    """
    if not duration_s > 0:
        raise RunFailed(f"duration {duration_s} s: must be > 0")
    if record and output is None:
        raise RunFailed("recording needs an output directory (--output DIR)")
    record_dir = None
    if output is not None:
        try:
            check_output_dir(Path(output))
            Path(output).mkdir(parents=True, exist_ok=True)
        except (OutputError, OSError) as e:
            raise RunFailed(str(e)) from e
        if record:
            record_dir = Path(output) / "recording"
            if record_dir.exists() and any(record_dir.iterdir()):
                raise RunFailed(f"{record_dir} already holds a recording: give another "
                                f"--output or move it away (a new one would mix with it)")
    summary = RunSummary(robot_ip, camera_spec, duration_s)
    signals = _StopSignals()
    with signals.installed():
        return _run(scenario, robot_ip, camera_spec, duration_s, output, record_dir,
                    move_home, driver_config, status_period_s, control_rt_priority, log,
                    summary, signals)


def _run(scenario: Scenario, robot_ip: str, camera_spec: str, duration_s: float,
         output: Path | None, record_dir: Path | None, move_home: bool,
         driver_config: UrDriverConfig | None, status_period_s: float,
         control_rt_priority: int, log, summary: RunSummary, signals: _StopSignals
         ) -> RunSummary:
    hw: HardwareWorld | None = None
    station: LoadingStation | None = None
    context: Context | None = None
    failure: BaseException | None = None
    start = time.perf_counter()
    gc_frozen = False
    scheduling_before: dict | None = None
    threads_before = numba.get_num_threads()
    try:
        hw = build_hardware_world(scenario, robot_ip, camera_spec, driver_config,
                                  record_dir=record_dir)
        if output is not None:
            hw.driver.client_log = Path(output) / "ur_rtde.log"
        # Cameras in real time (live or the dry run's rig): a replay stays deterministic.
        station = build_loading_station(scenario, hw.diagram, hw.cameras, hw.geometry,
                                        background_estimator=hw.real_time_cameras)
        simulator = Simulator(station.diagram)
        context = simulator.get_mutable_context()
        station.set_initial_conditions(context, scenario)
        simulator.set_target_realtime_rate(1.0)
        simulator.set_monitor(signals.monitor(station.diagram))
        hw.start_cameras()
        threads = _estimator_threads(hw)
        warm_up(station, scenario)
        gc.collect()
        gc.freeze()  # what exists now is never scanned again: shorter collector pauses
        gc_frozen = True
        scheduling_before = scheduling_snapshot(all_threads=True)
        scheduling = set_realtime_priority(control_rt_priority, all_threads=True)
        hw.driver.open()
        summary.scheduling = (f"control loop {scheduling}, ur_rtde client "
                              f"{hw.driver.client_scheduling}")
        if hw.camera_rig is not None:
            summary.scheduling += (f", camera rig {hw.camera_rig.scheduling}, estimator in "
                                   f"the background on {threads} numba "
                                   f"thread{'s' if threads > 1 else ''}")
        info = hw.driver.controller
        if info is not None:
            summary.controller_version = ".".join(str(v) for v in info.version)
            log(f"connected to UR controller {summary.controller_version} ({info.model}) at "
                f"{robot_ip}; {summary.scheduling}")
        if move_home:
            log("moving to the home pose robot.home_q_deg")
            hw.driver.move_to(np.radians(scenario.robot.home_q_deg))
        signals.defer = True  # from here a signal ends AdvanceTo through the monitor
        simulator.Initialize()
        simulator.ResetStatistics()
        start = time.perf_counter()
        t = 0.0
        while t < duration_s and signals.received is None:
            t = min(t + status_period_s, duration_s)
            simulator.AdvanceTo(t)
            log(_status_line(hw, station, context, time.perf_counter() - start))
        if signals.received is not None:
            raise Interrupted(signals.received)
    except BaseException as e:  # noqa: BLE001  (the robot is stopped below, then it is raised)
        failure = e
    signals.defer = True
    summary.wall_time_s = time.perf_counter() - start
    problems = _stop_and_close(hw, station, context, summary)
    if scheduling_before is not None:
        restore_scheduling(scheduling_before)
    if gc_frozen:
        gc.unfreeze()
    numba.set_num_threads(threads_before)
    if failure is not None and not summary.stopped:
        summary.stopped = True
        summary.stop_kind = ("interrupted" if isinstance(failure, Interrupted) else
                             getattr(failure, "kind", type(failure).__name__))
        summary.stop_cause = str(failure)
    if output is not None:
        try:
            replace_file(Path(output) / "run_summary.json",
                         json.dumps(asdict(summary), indent=2, default=float))
        except OSError as e:
            problems.append(f"writing {Path(output) / 'run_summary.json'}: {e}")
    also = f" (while closing: {'; '.join(problems)})" if problems else ""
    if isinstance(failure, Interrupted):
        raise RunInterrupted(_interrupted_message(failure.signum, summary) + also,
                             failure.signum) from None
    if isinstance(failure, RobotStopped | UrConnectionError | CameraSpecError | RecordingError
                  | CameraRigError | OutputError | OSError):
        raise RunFailed(f"{failure}{also}") from failure
    if failure is not None:
        if problems:
            log(f"while closing: {'; '.join(problems)}")
        raise failure  # a bug: its traceback is the report (the robot is stopped already)
    if problems:
        raise RunFailed(f"the run completed but closing failed: {'; '.join(problems)}")
    timing = summary.driver_timing
    log(f"done: {summary.sim_time_s:.2f} s in {summary.wall_time_s:.2f} s wall (realtime "
        f"factor {summary.realtime_factor:.2f}); {summary.commands_sent} commands, cycle "
        f"{timing.get('interval_mean_ms', math.nan):.2f} +- "
        f"{timing.get('interval_std_ms', math.nan):.2f} ms (max "
        f"{timing.get('interval_max_ms', math.nan):.1f} ms){_rig_line(summary.camera_rig)}")
    return summary


def _rig_line(report: dict | None) -> str:
    if report is None:
        return ""
    return (f"; camera rig realtime factor {report['realtime_factor']:.2f}, "
            f"{report['frames_sent']} frames, sent {report['send_lag_mean_ms']:.1f} ms (max "
            f"{report['send_lag_max_ms']:.1f} ms) after their delivery time")


def _stop_and_close(hw: HardwareWorld | None, station: LoadingStation | None,
                    context: Context | None, summary: RunSummary) -> list[str]:
    """Robot first, then the summary, then cameras and recording; returns what failed."""
    problems: list[str] = []
    if hw is None:
        return problems
    try:
        # servoStop and stopScript over a good link, else the client is killed unasked
        summary.servo_stop_acknowledged = hw.driver.close()
    except Exception as e:  # noqa: BLE001  (reported; closing goes on)
        problems.append(f"stopping the robot: {e}")
    try:
        if station is not None and context is not None:
            _fill(summary, hw, station, context)
            summary.realtime_factor = summary.sim_time_s / max(summary.wall_time_s, 1e-9)
    except Exception as e:  # noqa: BLE001
        problems.append(f"reading the final state: {e}")
    try:
        hw.close()  # the driver again (no-op), the captures, the recording's final manifest
    except Exception as e:  # noqa: BLE001
        problems.append(str(e))
    if station is not None:
        station.estimator.close()  # its worker thread, after a step under way
    if hw.camera_rig is not None:
        summary.camera_rig = hw.camera_rig.report
    if hw.recorder is not None:
        summary.recording = str(hw.recorder.directory)
    return problems


def _interrupted_message(signum: int, summary: RunSummary) -> str:
    name = signal.Signals(signum).name
    if summary.stop_kind not in (None, "interrupted"):
        robot = f"robot stopped earlier ({summary.stop_cause})"
    elif summary.servo_stop_acknowledged:
        robot = "robot stopped (servoStop acknowledged, stopScript sent)"
    else:
        robot = ("servoStop not acknowledged: client killed, the controller's RTDE watchdog "
                 "stops the script")
    where = f"; recording in {summary.recording}" if summary.recording else ""
    return f"interrupted by {name} at t = {summary.sim_time_s:.2f} s: {robot}{where}"


def main(args: argparse.Namespace) -> int:
    """`drake-swing run`: the live run; a failure is one line on stderr and exit code 1, a
    stop signal (SIGINT, SIGTERM, SIGHUP) exit code 128 + its number after an orderly stop."""
    scenario = load_scenario(args.scenario, args.scenario_text)
    if args.duration <= 0:
        raise ScenarioError(f"--duration {args.duration}: must be > 0 s")
    try:
        run_live(scenario, args.robot_ip, args.camera, args.duration, args.output,
            move_home=args.move_home, record=args.record)
    except RunFailed as e:
        print(f"drake-swing run: {e}", file=sys.stderr)
        return e.exit_code
    return 0
