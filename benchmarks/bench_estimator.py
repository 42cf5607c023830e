"""Per-frame time of the particle-filter estimator versus the number of particles.

Renders a few seconds of the moving experiment once (two 1024 x 768 cameras), then runs the
estimator over the same frames for each N, with the O(N^2) score of eq. 10 ("marginal") and
with the O(N) path-space score ("path"). Reports the median and 90th percentile wall-clock time
of a filter step (the first, the initial search, excluded) and whether 35 Hz is held (median
below 1/35 s). The load average and numba's thread count are printed first: the kernels of a
step (eq. 10, eq. 29, RK4) run on numba's thread pool. `--parts` adds, per N, the median time of
each part of a full-score step (timers around the calls) and the mean eq. 10 window (the share
of the ancestors each row evaluates, drake_swing.estimation.score_kernels). Run:
`.venv/bin/python benchmarks/bench_estimator.py [--frames 120] [--n 1000 6000] [--parts]
[--model point_mass|rigid_body]` (`estimator.model`, drake_swing.estimation.dynamics).
"""

import argparse
import collections
import contextlib
import dataclasses
import os
import time

import numba
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_swing.apps.simulate import EXPERIMENTS
from drake_swing.estimation import score_kernels, smc, transition
from drake_swing.estimation.observation import ObservationModel
from drake_swing.scenario import load_scenario
from drake_swing.stations.simulated_world import build_world
from drake_swing.systems.estimator import EstimatorSetup, EstimatorState, estimator_step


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


MODEL = "point_mass"  # --model


def time_estimator(scenario, world, frames, n: int, score: str) -> np.ndarray:
    config = dataclasses.replace(scenario.estimator, num_particles=n, score=score, model=MODEL)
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


@contextlib.contextmanager
def part_timers():
    """Times (s) of each call of the parts of a step, and the eq. 10 windows (share of N)."""
    parts, windows = collections.defaultdict(list), []

    def eq10(*args, **kwargs):
        alpha, window = score_kernels.marginal_alpha_gaussian(*args, **kwargs, return_window=True)
        windows.append(window.mean() / args[1].shape[0])
        return alpha

    def timed(label, fn):
        def call(*args, **kwargs):
            start = time.perf_counter()
            out = fn(*args, **kwargs)
            parts[label].append(time.perf_counter() - start)
            return out
        return call

    targets = [(ObservationModel, "prepare", "blur", None),
               (ObservationModel, "log_likelihood", "eq29", None),
               (transition.PendulumTransition, "transition_mean", "rk4", None),
               (smc, "marginal_alpha_gaussian", "eq10", eq10),
               (smc, "filter_step", "filter_step", None)]
    originals = [(owner, name, getattr(owner, name)) for owner, name, _, _ in targets]
    try:
        for (owner, name, label, fn), (_, _, original) in zip(targets, originals, strict=True):
            setattr(owner, name, timed(label, fn or original))
        yield parts, windows
    finally:
        for owner, name, original in originals:
            setattr(owner, name, original)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--n", type=int, nargs="*",
                        default=[250, 500, 1000, 2000, 4000, 6000, 8000, 12000, 16000])
    parser.add_argument("--parts", action="store_true",
                        help="also time the parts of a full-score step")
    parser.add_argument("--model", choices=("point_mass", "rigid_body"), default="point_mass",
                        help="the estimator's trolley model (estimator.model)")
    args = parser.parse_args()
    global MODEL
    MODEL = args.model
    scenario, world, frames = render_frames(args.frames)
    # Compile every kernel before timing.
    time_estimator(scenario, world, frames[:3], 64, "marginal")
    time_estimator(scenario, world, frames[:3], 64, "path")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, "
          f"{numba.get_num_threads()} numba threads, model {MODEL}")
    print(f"{'N':>6} | {'O(N^2) median':>13} {'p90':>7} {'35 Hz':>5} | "
          f"{'O(N) median':>11} {'p90':>7} {'35 Hz':>5}   (ms per frame, {len(frames) - 1} frames)")
    breakdown = []
    for n in args.n:
        full = time_estimator(scenario, world, frames, n, "marginal")
        path = time_estimator(scenario, world, frames, n, "path")
        ok = lambda ms: "yes" if np.median(ms) < 1e3 / 35 else "no"  # noqa: E731
        print(f"{n:>6} | {np.median(full):>13.2f} {np.percentile(full, 90):>7.2f} "
              f"{ok(full):>5} | {np.median(path):>11.2f} {np.percentile(path, 90):>7.2f} "
              f"{ok(path):>5}", flush=True)
        if args.parts:
            with part_timers() as (parts, windows):
                time_estimator(scenario, world, frames, n, "marginal")
            ms = {k: 1e3 * np.median(v[1:]) for k, v in parts.items()}  # [0]: first search
            rest = ms["filter_step"] - ms["eq29"] - ms["rk4"] - ms["eq10"]
            breakdown.append(f"{n:>6} | {ms['blur']:>5.2f} {ms['eq29']:>5.2f} {ms['rk4']:>5.2f} "
                             f"{ms['eq10']:>5.2f} {rest:>5.2f} | {100 * np.mean(windows):>4.1f} "
                             f"({100 * np.min(windows):.1f}-{100 * np.max(windows):.1f})")
    if breakdown:
        print("\nmedian ms of the parts of a full-score step (rest: resampling, noise, weights, "
              "moments)\n     N |  blur  eq29   rk4  eq10  rest | eq. 10 window, % of N "
              "(min-max)")
        print("\n".join(breakdown))


if __name__ == "__main__":
    main()
