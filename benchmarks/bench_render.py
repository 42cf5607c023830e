"""Time to render one scenario camera image, with either renderer.

Run: `.venv/bin/python benchmarks/bench_render.py [--frames 30] [--renderer vtk|raster]`. Prints
the median and 90th percentile time per 1024 x 768 colour image over a swinging trolley (first
render, which sets the renderer up, excluded), by the wall clock and in CPU time of the process
(all its threads: VTK renders on llvmpipe's; on a machine shared with other jobs the CPU time is
the one that measures the renderer).
"""

import argparse
import time

import numpy as np

from drake_swing.scenario import RENDERERS, load_scenario
from drake_swing.stations.simulated_world import build_world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--renderer", choices=RENDERERS, default=None,
                        help="simulation.renderer (default: the scenario's)")
    args = parser.parse_args()
    text = f"{{simulation: {{renderer: {args.renderer}}}}}" if args.renderer else None
    scenario = load_scenario(scenario_text=text)
    world = build_world(scenario)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, scenario)
    plant_context = world.plant.GetMyMutableContextFromRoot(context)
    for config in scenario.cameras:
        sensor = world.diagram.GetSubsystemByName(config.name)
        sensor_context = sensor.GetMyContextFromRoot(context)
        wall, cpu = [], []
        for k in range(args.frames + 1):
            world.plant.SetPositions(plant_context, world.trolley,
                                     np.radians([4.0 * np.sin(0.3 * k), 0.0, 0.0]))
            start, start_cpu = time.perf_counter(), time.process_time()
            sensor.color_image_output_port().Eval(sensor_context)
            wall.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        wall_ms, cpu_ms = 1e3 * np.array(wall[1:]), 1e3 * np.array(cpu[1:])
        print(f"{scenario.simulation.renderer} {config.name} {config.width}x{config.height}: "
              f"median {np.median(wall_ms):.1f} ms, p90 {np.percentile(wall_ms, 90):.1f} ms per "
              f"image (CPU median {np.median(cpu_ms):.1f} ms, p90 "
              f"{np.percentile(cpu_ms, 90):.1f} ms)")


if __name__ == "__main__":
    main()
