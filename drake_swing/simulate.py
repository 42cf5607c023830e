"""`drake-swing simulate`: run the simulated loading station and report what it did.

At this stage the station runs open loop: the robot holds its home pose while the trolley swings
and the cameras produce frames. `run()` does the work and returns the summary; `main` in
drake_swing.cli only parses arguments (the shape of Drake's hardware_sim).
"""

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from tqdm import tqdm

from drake_swing.scenario import Scenario
from drake_swing.station import World, build_world


@dataclass
class WorldRunSummary:
    sim_time_s: float
    wall_time_s: float
    realtime_factor: float  # simulated seconds per wall-clock second
    frames_captured: int
    frames_delivered: int
    images_dropped: int
    frame_rate_hz: float  # delivered frames per simulated second
    mean_latency_ms: float  # acquisition to delivery, of the last frame
    trolley_amplitude_deg: list[float]  # max |phi| about x, y, z over the run
    trolley_mass_kg: float
    trolley_equivalent_length_m: list[float]  # about x and y, at the equilibrium


def build_open_loop(scenario: Scenario) -> tuple[Diagram, World]:
    """The world with its robot commanded to hold the home pose."""
    builder = DiagramBuilder()
    world = build_world(scenario)
    builder.AddNamedSystem("world", world.diagram)
    hold = builder.AddNamedSystem("q_home", ConstantVectorSource(
        np.radians(scenario.robot.home_q_deg)))
    builder.Connect(hold.get_output_port(), world.diagram.GetInputPort("q_desired"))
    diagram = builder.Build()
    diagram.set_name("open_loop_station")
    return diagram, world


def run(scenario: Scenario, output: Path | None = None, progress: bool = True
        ) -> WorldRunSummary:
    diagram, world = build_open_loop(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    world.set_initial_conditions(context, scenario)
    simulator.set_target_realtime_rate(scenario.simulation.realtime_rate)
    simulator.Initialize()
    world_context = world.diagram.GetMyContextFromRoot(context)
    trolley_port = world.diagram.GetOutputPort("trolley_state")

    duration = scenario.simulation.duration_s
    step = 0.05
    amplitude = np.zeros(3)
    latencies = []
    last_seq = -1
    start = time.perf_counter()
    with tqdm(total=duration, unit="sim s", disable=not progress,
              bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]") as bar:
        for t in np.arange(step, duration + 0.5 * step, step):
            simulator.AdvanceTo(min(t, duration))
            amplitude = np.maximum(amplitude, np.abs(trolley_port.Eval(world_context)[:3]))
            frame = world.diagram.GetOutputPort("camera_frame").Eval(world_context)
            if frame is not None and frame.seq != last_seq:
                latencies.append(frame.t_delivered - frame.t_acquired)
                last_seq = frame.seq
            bar.update(min(t, duration) - bar.n)
    wall = time.perf_counter() - start
    captured, delivered, dropped = world.diagram.GetOutputPort("camera_stats").Eval(world_context)
    summary = WorldRunSummary(
        sim_time_s=duration,
        wall_time_s=wall,
        realtime_factor=duration / wall,
        frames_captured=int(captured),
        frames_delivered=int(delivered),
        images_dropped=int(dropped),
        frame_rate_hz=delivered / duration,
        mean_latency_ms=1e3 * float(np.mean(latencies)) if latencies else float("nan"),
        trolley_amplitude_deg=np.degrees(amplitude).round(3).tolist(),
        trolley_mass_kg=world.mass_properties.mass,
        trolley_equivalent_length_m=world.mass_properties.equivalent_length().round(5).tolist(),
    )
    if output is not None:
        output.mkdir(parents=True, exist_ok=True)
        (output / "world_summary.json").write_text(json.dumps(asdict(summary), indent=2))
    return summary
