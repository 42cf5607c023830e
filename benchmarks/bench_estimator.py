"""Per-frame time of the particle-filter estimator versus the number of particles.

Renders a few seconds of the moving experiment once (two 1024 x 768 cameras), then runs the
estimator over the same frames for each N, with the O(N^2) score of eq. 10 ("marginal") and
with the O(N) path-space score ("path"). Reports the median and 90th percentile wall-clock time
of a filter step (the first, the initial search, excluded) and whether 35 Hz is held (median
below 1/35 s). The load average and numba's thread count are printed first: both kernels of a
step (eq. 10 and eq. 29) run on numba's thread pool. Run:
`.venv/bin/python benchmarks/bench_estimator.py [--frames 120] [--n 1000 6000]`.
"""

import argparse
import dataclasses
import os
import time

import numba
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_swing.estimator import EstimatorSetup, EstimatorState, estimator_step
from drake_swing.experiment import EXPERIMENTS
from drake_swing.scenario import load_scenario
from drake_swing.station import build_world


def render_frames(count: int):
    scenario = load_scenario(EXPERIMENTS["moving"])
    world = build_world(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world.diagram)
    hold = builder.AddSystem(ConstantVectorSource(np.radians(scenario.robot.home_q_deg)))
    builder.Connect(hold.get_output_port(), world.diagram.GetInputPort("q_desired"))
    simulator = Simulator(builder.Build())
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    context = world.diagram.GetMyContextFromRoot(simulator.get_context())
    frames, last, t = [], -1, 0.0
    while len(frames) < count:
        t += 0.001
        simulator.AdvanceTo(t)
        frame = world.diagram.GetOutputPort("camera_frame").Eval(context)
        if frame is not None and frame.seq != last:
            frames.append(frame)
            last = frame.seq
    return scenario, world, frames


def time_estimator(scenario, world, frames, n: int, score: str) -> np.ndarray:
    config = dataclasses.replace(scenario.estimator, num_particles=n, score=score)
    setup = EstimatorSetup.create(config, world.geometry.segments_B, scenario.trolley.p_WP,
                                  [world.cameras[c.name] for c in scenario.cameras],
                                  scenario.random_seed)
    setup.observation.warm_up()
    state, times = EstimatorState(), []
    for frame in frames:
        start = time.perf_counter()
        state = estimator_step(setup, state, frame)
        times.append(time.perf_counter() - start)
    return 1e3 * np.array(times[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--n", type=int, nargs="*",
                        default=[250, 500, 1000, 2000, 4000, 6000, 8000, 12000, 16000])
    args = parser.parse_args()
    scenario, world, frames = render_frames(args.frames)
    # Compile every kernel before timing.
    time_estimator(scenario, world, frames[:3], 64, "marginal")
    time_estimator(scenario, world, frames[:3], 64, "path")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, "
          f"{numba.get_num_threads()} numba threads")
    print(f"{'N':>6} | {'O(N^2) median':>13} {'p90':>7} {'35 Hz':>5} | "
          f"{'O(N) median':>11} {'p90':>7} {'35 Hz':>5}   (ms per frame, {len(frames) - 1} frames)")
    for n in args.n:
        full = time_estimator(scenario, world, frames, n, "marginal")
        path = time_estimator(scenario, world, frames, n, "path")
        ok = lambda ms: "yes" if np.median(ms) < 1e3 / 35 else "no"  # noqa: E731
        print(f"{n:>6} | {np.median(full):>13.2f} {np.percentile(full, 90):>7.2f} "
              f"{ok(full):>5} | {np.median(path):>11.2f} {np.percentile(path, 90):>7.2f} "
              f"{ok(path):>5}", flush=True)


if __name__ == "__main__":
    main()
