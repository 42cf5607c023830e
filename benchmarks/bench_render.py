"""Time to render one scenario camera image with the station's VTK renderer.

Run: `.venv/bin/python benchmarks/bench_render.py [--frames 30]`. Prints the median and 90th
percentile wall-clock time per 1024 x 768 colour image over a swinging trolley (first render,
which sets VTK up, excluded).
"""

import argparse
import time

import numpy as np

from drake_swing.scenario import load_scenario
from drake_swing.stations.simulated_world import build_world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    scenario = load_scenario()
    world = build_world(scenario)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, scenario)
    plant_context = world.plant.GetMyMutableContextFromRoot(context)
    for config in scenario.cameras:
        sensor = world.diagram.GetSubsystemByName(config.name)
        sensor_context = sensor.GetMyContextFromRoot(context)
        times = []
        for k in range(args.frames + 1):
            world.plant.SetPositions(plant_context, world.trolley,
                                     np.radians([4.0 * np.sin(0.3 * k), 0.0, 0.0]))
            start = time.perf_counter()
            sensor.color_image_output_port().Eval(sensor_context)
            times.append(time.perf_counter() - start)
        ms = 1e3 * np.array(times[1:])
        print(f"{config.name} {config.width}x{config.height}: median {np.median(ms):.1f} ms, "
              f"p90 {np.percentile(ms, 90):.1f} ms per image")


if __name__ == "__main__":
    main()
