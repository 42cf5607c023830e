"""`drake-swing world`: the simulated world alone, and a report of what it did.

The station runs open loop: the robot holds its home pose while the trolley swings and the
cameras produce frames. `run_world()` does the work and returns the summary.
"""

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from drake_swing.scenario import Scenario, ScenarioError, load_scenario
from drake_swing.stations.simulated_world import build_open_loop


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


def run_world(scenario: Scenario, output: Path | None = None, progress: bool = True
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


def main(args: argparse.Namespace) -> int:
    """`drake-swing world`: runs the open-loop world and prints its summary."""
    scenario = load_scenario(args.scenario, args.scenario_text)
    if args.duration is not None:
        if args.duration <= 0:
            raise ScenarioError(f"--duration {args.duration}: must be > 0 s")
        scenario.simulation.duration_s = args.duration
    summary = run_world(scenario, args.output, progress=not args.no_progress)
    width = max(len(k) for k in vars(summary))
    for key, value in vars(summary).items():
        print(f"{key:<{width}}  {value:.4g}" if isinstance(value, float) else
              f"{key:<{width}}  {value}")
    return 0
