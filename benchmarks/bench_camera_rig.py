"""CPU time of the simulated camera rig's world per simulated second (`--camera sim`).

Run: `.venv/bin/python benchmarks/bench_camera_rig.py [--renderer raster] [--duration 5]
[--busy]`. Builds what the rig's child runs (drake_swing.stations.simulated_world.build_world
with hold_home: the trolley swinging, the robot locked at home, both cameras at the scenario's
resolution, OpenCV on one thread as in the rig), simulates `--duration` s as fast as it can
after a 0.5 s start and prints the CPU seconds per simulated second: what the rig needs of a
core to keep real time. `--busy` keeps the other core busy with a spinning process meanwhile
(on a VM whose cores share a physical one, the rig's cost grows).
"""

import argparse
import subprocess
import sys
import time

import cv2
from pydrake.systems.analysis import Simulator

from drake_swing.scenario import RENDERERS, load_scenario
from drake_swing.stations.simulated_world import build_world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--renderer", choices=RENDERERS, default=None,
                        help="simulation.renderer (default: the scenario's)")
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--busy", action="store_true", help="spin on the other core meanwhile")
    args = parser.parse_args()
    text = f"{{simulation: {{renderer: {args.renderer}}}}}" if args.renderer else None
    scenario = load_scenario(scenario_text=text)
    world = build_world(scenario, hold_home=True)
    simulator = Simulator(world.diagram)
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    cv2.setNumThreads(1)
    simulator.Initialize()
    simulator.AdvanceTo(0.5)
    spinner = (subprocess.Popen([sys.executable, "-c", "while 1: pass"]) if args.busy
               else None)
    try:
        cpu, wall = time.process_time(), time.perf_counter()
        simulator.AdvanceTo(0.5 + args.duration)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    finally:
        if spinner is not None:
            spinner.kill()
    c = scenario.cameras[0]
    print(f"renderer {scenario.simulation.renderer}, {len(scenario.cameras)} cameras "
          f"{c.width} x {c.height}, "
          f"{args.duration:.1f} s simulated{', the other core busy' if args.busy else ''}: "
          f"{cpu / args.duration:.3f} CPU s and {wall / args.duration:.3f} wall s per "
          f"simulated second")


if __name__ == "__main__":
    main()
