"""The hardware world: a real UR5 (`UrDriver`) and cameras, with the simulated world's ports.

`build_hardware_world(scenario, robot_ip, camera_spec)` returns a `HardwareWorld` whose
``diagram`` exports what drake_swing.stations.simulated_world's world exports to the controller:

    inputs:  q_desired (6)            to UrDriver (servoJ at robot.servo.period_s)
             t_hat (1), spread (6)    optional: the estimator's, for the driver's watchdog
    outputs: q_measured, v_measured (6), camera_frame (CameraFrame or None), camera_stats (3),
             controller_time (1), robot_status (6) (UrDriver's status)

so `build_loading_station(scenario, hw.diagram, hw.cameras, hw.geometry)` wires Figure 3
around it unchanged. `camera_spec` picks the cameras:

* ``sim``: hardware in the loop. The simulated world's cameras and trolley run in a process
  of their own (drake_swing.stations.camera_rig.SimulatedCameraRig), on another core, and
  deliver their frames as live cameras would; the real robot comes from UrDriver. The simulated
  robot holds its home pose (it does not follow the real one, so the simulated trolley never
  feels the real tool). The rig runs at SCHED_FIFO RIG_DEFAULT_PRIORITY (66), above the run's
  background filter step and below its control loop's 70; ``sim:PRIORITY`` gives it another
  (1-69), ``sim:0`` normal scheduling (README "Live run").
* ``replay:DIR``: the frames of a FrameRecorder directory at their recorded times.
* ``opencv:SPEC[,SPEC]``: one OpenCV capture per scenario camera, in order (device index,
  video file or GStreamer pipeline; separate with ';' when a pipeline contains commas).

``cameras`` is the calibration the estimator uses: the calibration file of
estimator.camera_file when the scenario names one (`drake-swing calibrate`), else the pinhole
models of the scenario cameras (drake_swing.stations.cameras.camera_model), through
drake_swing.stations.cameras.estimator_cameras as for the simulated station. With
`record_dir`, a FrameRecorder inside the world writes the frames and q_measured.
"""

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from drake_swing.hardware.cameras import (
    CameraSpecError,
    FrameRecorder,
    OpenCvCameraSource,
    ReplayCameraSource,
    split_capture_specs,
)
from drake_swing.hardware.ur_driver import UrDriver, UrDriverConfig
from drake_swing.math.pinhole import PinholeCamera
from drake_swing.math.trolley import TrolleyGeometry, load_geometry
from drake_swing.scenario import Scenario
from drake_swing.stations.camera_rig import (
    RIG_DEFAULT_PRIORITY,
    RIG_MAX_PRIORITY,
    SimulatedCameraRig,
)
from drake_swing.stations.cameras import camera_model, estimator_cameras
from drake_swing.stations.ur5 import command_limits

CAMERA_SPEC_FORMS = "sim, sim:PRIORITY, replay:DIR or opencv:SPEC[,SPEC]"


def parse_camera_spec(text: str) -> tuple[str, str]:
    """("sim", "" or PRIORITY), ("replay", DIR) or ("opencv", SPECS); CameraSpecError
    otherwise (a sim PRIORITY must be 0 .. RIG_MAX_PRIORITY)."""
    kind, _, argument = text.partition(":")
    if text == "sim":
        return "sim", ""
    if kind == "sim":
        if not (argument.isdigit() and 0 <= int(argument) <= RIG_MAX_PRIORITY):
            raise CameraSpecError(
                f"camera spec {text!r}: the camera rig's SCHED_FIFO priority must be an integer "
                f"1-{RIG_MAX_PRIORITY}, below the control loop's "
                f"{RIG_MAX_PRIORITY + 1}, or 0 for normal scheduling; or give sim for "
                f"{RIG_DEFAULT_PRIORITY}")
        return kind, argument
    if kind in ("replay", "opencv") and argument.strip():
        return kind, argument
    raise CameraSpecError(f"camera spec {text!r}: expected {CAMERA_SPEC_FORMS}")


def make_driver_config(scenario: Scenario, **overrides: object) -> UrDriverConfig:
    """The driver for `scenario`: the command limits of drake_swing.stations.ur5.command_limits
    (the simulated robot checks the same); the estimate watchdog armed from program.start_s,
    when the robot starts following the estimate."""
    limits = command_limits(scenario)
    config = UrDriverConfig(period_s=limits.period_s, limits=limits,
                            estimate_grace_s=scenario.program.start_s)
    return replace(config, **overrides)


@dataclass
class HardwareWorld:
    """The diagram and handles into it (module docstring); `close()` ends the resources."""

    diagram: Diagram
    driver: UrDriver
    camera_source: LeafSystem
    cameras: list[PinholeCamera]
    geometry: TrolleyGeometry
    recorder: FrameRecorder | None = None

    @property
    def camera_rig(self) -> SimulatedCameraRig | None:
        """The simulated cameras' process (camera spec ``sim``), else None."""
        source = self.camera_source
        return source if isinstance(source, SimulatedCameraRig) else None

    @property
    def real_time_cameras(self) -> bool:
        """Cameras whose frames come in real time, as hardware's do (``sim``, ``opencv:``); a
        replay's come when the run asks for them."""
        return not isinstance(self.camera_source, ReplayCameraSource)

    def start_cameras(self) -> None:
        """Starts the simulated camera rig and waits until it is ready (others start at their
        first poll)."""
        if self.camera_rig is not None:
            self.camera_rig.start()

    def close(self) -> None:
        """Stops the robot link (servoStop, stopScript), the cameras and the recorder."""
        try:
            self.driver.close()
        finally:
            try:
                if isinstance(self.camera_source, OpenCvCameraSource | SimulatedCameraRig):
                    self.camera_source.close()
            finally:
                if self.recorder is not None:
                    self.recorder.close()


def build_hardware_world(scenario: Scenario, robot_ip: str, camera_spec: str,
                         driver_config: UrDriverConfig | None = None,
                         record_dir: Path | None = None) -> HardwareWorld:
    """Builds the hardware world (module docstring). Nothing connects until Initialize."""
    kind, argument = parse_camera_spec(camera_spec)
    names = [c.name for c in scenario.cameras]
    sizes = [(c.width, c.height) for c in scenario.cameras]
    tick = scenario.simulation.time_step_s
    q_home = np.radians(scenario.robot.home_q_deg)
    builder = DiagramBuilder()
    config = driver_config or make_driver_config(scenario)
    driver = builder.AddNamedSystem("ur_driver", UrDriver(robot_ip, config, q_home))
    if kind == "sim":
        priority = int(argument) if argument else RIG_DEFAULT_PRIORITY
        source: LeafSystem = SimulatedCameraRig(scenario, tick, priority)
    elif kind == "replay":
        source = ReplayCameraSource(Path(argument), names, tick, sizes)
    else:
        source = OpenCvCameraSource(split_capture_specs(argument), names, tick, sizes)
    builder.AddNamedSystem("camera_source", source)
    frame_port, stats_port = source.GetOutputPort("frame"), source.GetOutputPort("stats")

    recorder = None
    if record_dir is not None:
        recorder = builder.AddNamedSystem("frame_recorder", FrameRecorder(
            Path(record_dir), names, tick, scenario.robot.servo.period_s))
        builder.Connect(frame_port, recorder.GetInputPort("camera_frame"))
        builder.Connect(driver.GetOutputPort("q_measured"), recorder.GetInputPort("q_measured"))

    for name in ("q_desired", "t_hat", "spread"):
        builder.ExportInput(driver.GetInputPort(name), name)
    builder.ExportOutput(driver.GetOutputPort("q_measured"), "q_measured")
    builder.ExportOutput(driver.GetOutputPort("v_measured"), "v_measured")
    builder.ExportOutput(frame_port, "camera_frame")
    builder.ExportOutput(stats_port, "camera_stats")
    builder.ExportOutput(driver.GetOutputPort("controller_time"), "controller_time")
    builder.ExportOutput(driver.GetOutputPort("status"), "robot_status")
    diagram = builder.Build()
    diagram.set_name("hardware_world")
    cameras = estimator_cameras(scenario, {c.name: camera_model(c) for c in scenario.cameras})
    return HardwareWorld(diagram, driver, source, cameras, load_geometry(), recorder)
