"""`drake-swing run`: the loading station of Figure 3 on a real UR5 (or the emulator).

`run()` builds the hardware world (drake_swing.stations.hardware_world), wires
`build_loading_station(scenario, hw.diagram, hw.cameras, hw.geometry)` around it and runs it
with the Simulator at realtime rate 1 for `duration_s`, printing a status line every
`status_period_s`. The driver connects before Simulator.Initialize and the realtime clock is
reset right after it, so connecting is not "caught up" at full speed afterwards.

The estimate watchdog is the driver's: build_loading_station connects the estimator's `t_hat`
and `spread` to the hardware world's inputs of the same names
(drake_swing.hardware.ur_driver.check_estimate).

Whatever ends the run (duration reached, a stop, Ctrl-C, an exception), the world is closed:
servoStop and stopScript over a good link, the client process killed otherwise. A failed run
raises `RunFailed` naming the cause; `output/run_summary.json` is written either way.
"""

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context

from drake_swing.hardware.cameras import CameraSpecError, RecordingError
from drake_swing.hardware.ur_client_process import UrConnectionError
from drake_swing.hardware.ur_driver import (
    STATUS_NAMES,
    RobotStopped,
    UrDriverConfig,
)
from drake_swing.scenario import Scenario, ScenarioError, load_scenario
from drake_swing.stations.hardware_world import HardwareWorld, build_hardware_world
from drake_swing.stations.loading_station import LoadingStation, build_loading_station


class RunFailed(RuntimeError):  # noqa: N818  (the run failed; it is not a programming error)
    """The hardware run could not start or was stopped; the message names the cause."""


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
    stopped: bool = False
    stop_kind: str | None = None
    stop_cause: str | None = None
    driver_timing: dict[str, float] = field(default_factory=dict)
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
    summary.estimates = int(station.estimator.GetOutputPort("stats").Eval(
        station.estimator.GetMyContextFromRoot(context))[0])
    summary.driver_timing = hw.driver.cycle_statistics(dc)
    state = hw.driver.driver_state(dc)
    if state.kind is not None:
        summary.stopped, summary.stop_kind, summary.stop_cause = True, state.kind, state.cause


def run_live(scenario: Scenario, robot_ip: str, camera_spec: str, duration_s: float,
        output: Path | None = None, *, move_home: bool = False, record: bool = False,
        driver_config: UrDriverConfig | None = None, status_period_s: float = 0.5,
        log=print) -> RunSummary:
    """Runs the loading station on the robot at `robot_ip` (module docstring).

    `driver_config` defaults to hardware_world.make_driver_config(scenario).
    """
    if not duration_s > 0:
        raise RunFailed(f"duration {duration_s} s: must be > 0")
    if record and output is None:
        raise RunFailed("recording needs an output directory (--output DIR)")
    summary = RunSummary(robot_ip, camera_spec, duration_s)
    try:
        hw = build_hardware_world(scenario, robot_ip, camera_spec, driver_config,
                                  record_dir=Path(output) / "recording" if record else None)
    except (CameraSpecError, RecordingError) as e:
        raise RunFailed(str(e)) from e
    station: LoadingStation | None = None
    context: Context | None = None
    failure: BaseException | None = None
    start = time.perf_counter()
    try:
        station = build_loading_station(scenario, hw.diagram, hw.cameras, hw.geometry)
        simulator = Simulator(station.diagram)
        context = simulator.get_mutable_context()
        hw.set_initial_conditions(context, scenario)
        station.set_initial_conditions(context, scenario)
        simulator.set_target_realtime_rate(1.0)
        hw.driver.open()
        info = hw.driver.controller
        if info is not None:
            summary.controller_version = ".".join(str(v) for v in info.version)
            log(f"connected to UR controller {summary.controller_version} ({info.model}) at "
                f"{robot_ip}")
        if move_home:
            log("moving to the home pose robot.home_q_deg")
            hw.driver.move_to(np.radians(scenario.robot.home_q_deg))
        simulator.Initialize()
        simulator.ResetStatistics()
        start = time.perf_counter()
        t = 0.0
        while t < duration_s:
            t = min(t + status_period_s, duration_s)
            simulator.AdvanceTo(t)
            log(_status_line(hw, station, context, time.perf_counter() - start))
    except (RobotStopped, UrConnectionError, CameraSpecError, RecordingError) as e:
        failure = e
    except BaseException as e:  # Ctrl-C or a bug: still stop the robot below, then re-raise
        failure = e
        raise
    finally:
        summary.wall_time_s = time.perf_counter() - start
        try:
            if station is not None and context is not None:
                _fill(summary, hw, station, context)
                summary.realtime_factor = summary.sim_time_s / max(summary.wall_time_s, 1e-9)
        finally:
            hw.close()
            if hw.recorder is not None:
                summary.recording = str(hw.recorder.directory)
            if failure is not None and not summary.stopped:
                summary.stopped = True
                summary.stop_kind = getattr(failure, "kind", type(failure).__name__)
                summary.stop_cause = str(failure)
            if output is not None:
                Path(output).mkdir(parents=True, exist_ok=True)
                (Path(output) / "run_summary.json").write_text(
                    json.dumps(asdict(summary), indent=2, default=float))
    if failure is not None:
        raise RunFailed(str(failure)) from failure
    timing = summary.driver_timing
    log(f"done: {summary.sim_time_s:.2f} s in {summary.wall_time_s:.2f} s wall (realtime "
        f"factor {summary.realtime_factor:.2f}); {summary.commands_sent} commands, cycle "
        f"{timing.get('interval_mean_ms', math.nan):.2f} +- "
        f"{timing.get('interval_std_ms', math.nan):.2f} ms (max "
        f"{timing.get('interval_max_ms', math.nan):.1f} ms)")
    return summary


def main(args: argparse.Namespace) -> int:
    """`drake-swing run`: the live run; a failure is one line on stderr and exit code 1."""
    scenario = load_scenario(args.scenario, args.scenario_text)
    if args.duration <= 0:
        raise ScenarioError(f"--duration {args.duration}: must be > 0 s")
    try:
        run_live(scenario, args.robot_ip, args.camera, args.duration, args.output,
            move_home=args.move_home, record=args.record)
    except RunFailed as e:
        print(f"drake-swing run: {e}", file=sys.stderr)
        return 1
    return 0
