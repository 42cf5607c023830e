"""Realtime factor of one closed-loop experiment on one core, and where its wall time goes.

Run: `.venv/bin/python benchmarks/bench_closed_loop.py [--experiment moving] [--renderer raster]
[--duration S] [--meshcat] [--scenario_text YAML]`. Builds the main job's loading station
(drake_swing.apps.simulate: same diagram, same robot-rate recorder as a Simulator monitor), pins
the process to one CPU with one numba thread, and simulates the experiment's whole program (or
`--duration` s). Prints the realtime factor (simulated seconds over the process's CPU seconds,
i.e. on a core of its own; and by the wall clock, which on a shared machine is lower) and the
CPU time of each part:

    rendering         colour images of both cameras (inside the camera source's acquisition)
    conversion/noise  RGBA -> grey and the sensor noise (camera_source.to_grey, add_noise)
    estimator         ParticleFilterEstimator's callbacks (the SIR step on each frame, polling)
    other LeafSystems every other Python callback of drake_swing's systems and the recorder
    plant + framework the rest: MultibodyPlant's discrete step (SAP), SceneGraph, the
                      Simulator and Drake's C++ systems (IK integrator, servo wiring, ...)

The parts are measured by timing wrappers installed on the drake_swing classes before the
diagram is built (each Python callback is timed once, at its outermost call); their own cost is
about a microsecond per call (two CPU-clock reads), about half a million calls in the whole
program, which the factor includes. `--no-breakdown` runs without them: the factor alone, as
the program runs.
"""

import argparse
import os
import time
from collections import defaultdict

# One numba thread, before anything imports numba (README: the demo runs one per experiment).
os.environ.setdefault("NUMBA_NUM_THREADS", "1")


class _Clock:
    """CPU time of the process per part (all its threads: VTK renders on llvmpipe's), so that
    the shares hold on a machine shared with other jobs; a part's nested calls count in the
    innermost part only."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.by_function: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
        self._stack: list[list] = []  # [part, start, time of nested parts]

    def wrap(self, part: str, fn):
        clock = self
        name = fn.__qualname__

        def timed(*args, **kwargs):
            start = time.process_time()
            clock._stack.append([part, start, 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                _, _, nested = clock._stack.pop()
                elapsed = time.process_time() - start
                clock.total[part] += elapsed - nested
                clock.calls[part] += 1
                entry = clock.by_function[name]
                entry[0] += elapsed - nested
                entry[1] += 1
                if clock._stack:
                    clock._stack[-1][2] += elapsed

        timed.__wrapped__ = fn
        return timed


def _instrument(clock: _Clock) -> None:
    """Wraps the Python callbacks of drake_swing's LeafSystems, the camera source's image
    steps, the renderer and the recorder, on their classes (before any system is built)."""
    import importlib
    import inspect
    import pkgutil

    from pydrake.systems.framework import LeafSystem

    import drake_swing.stations
    import drake_swing.systems
    from drake_swing.apps import simulate
    from drake_swing.stations import scene_renderer
    from drake_swing.systems import camera_source, estimator

    special = {estimator.ParticleFilterEstimator: "estimator"}
    for package in (drake_swing.systems, drake_swing.stations):
        for info in pkgutil.iter_modules(package.__path__):
            module = importlib.import_module(f"{package.__name__}.{info.name}")
            for _, cls in inspect.getmembers(module, inspect.isclass):
                if not issubclass(cls, LeafSystem) or not cls.__module__.startswith(
                        "drake_swing") or cls.__module__ != module.__name__:
                    continue
                part = special.get(cls, "other LeafSystems")
                for name, fn in list(vars(cls).items()):
                    if inspect.isfunction(fn) and name.startswith("_") and not name.startswith(
                            "__"):
                        setattr(cls, name, clock.wrap(part, fn))
    # The acquisition holds the rendering: the colour image is evaluated there; conversion and
    # noise are timed apart (module functions, looked up at call time).
    source = camera_source.CameraSource
    source._acquire = clock.wrap("rendering", source._acquire.__wrapped__)
    camera_source.to_grey = clock.wrap("conversion/noise", camera_source.to_grey)
    camera_source.add_noise = clock.wrap("conversion/noise", camera_source.add_noise)
    raster = scene_renderer.RasterCamera
    for name in ("_calc_color", "_view"):
        setattr(raster, name, clock.wrap("rendering", getattr(raster, name).__wrapped__))
    simulate.LoadingRecorder.monitor = clock.wrap("other LeafSystems",
                                                  simulate.LoadingRecorder.monitor)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="moving", choices=["moving", "stationary"])
    parser.add_argument("--renderer", default=None, help="simulation.renderer (default: the "
                        "scenario's)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds (default: the whole program)")
    parser.add_argument("--meshcat", action="store_true", help="also record to Meshcat, as "
                        "`drake-swing simulate` does")
    parser.add_argument("--functions", type=int, default=8, help="list this many of the "
                        "costliest timed functions (default 8)")
    parser.add_argument("--cpu", type=int, default=None, help="the CPU to pin to (default: "
                        "the first allowed)")
    parser.add_argument("--no-breakdown", action="store_true", help="no timing wrappers: "
                        "the realtime factor alone, without their own cost")
    parser.add_argument("--scenario_text", default=None, help="YAML overlaid last, e.g. "
                        "\"{simulation: {time_step_s: 0.001}}\" (one block changed, measured)")
    args = parser.parse_args()
    if args.renderer and args.scenario_text:
        parser.error("--renderer with --scenario_text: give simulation.renderer in the text")
    cpu = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})

    clock = _Clock()
    if not args.no_breakdown:
        _instrument(clock)
    from pydrake.geometry import Meshcat, MeshcatParams

    from drake_swing.apps.simulate import EXPERIMENTS, LoadingRecorder
    from drake_swing.scenario import load_scenario
    from drake_swing.stations.loading_station import simulated_station

    text = f"{{simulation: {{renderer: {args.renderer}}}}}" if args.renderer else None
    scenario = load_scenario(EXPERIMENTS[args.experiment], text or args.scenario_text)
    meshcat = Meshcat(MeshcatParams(host="localhost")) if args.meshcat else None
    build_start = time.perf_counter()
    world, station, simulator = simulated_station(scenario, meshcat)
    program = station.program
    duration = args.duration or program.start_s + program.program.t_end + 1.0
    recorder = LoadingRecorder(world, station, scenario.robot.servo.period_s)
    simulator.set_monitor(recorder.monitor)
    simulator.Initialize()
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=30.0, set_visualizations_while_recording=False)
    clock.total.clear()
    clock.calls.clear()
    clock.by_function.clear()
    start = time.perf_counter()
    cpu_start = time.process_time()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    cpu_time = time.process_time() - cpu_start
    frames = int(world.camera_source.GetOutputPort("stats").Eval(
        world.camera_source.GetMyContextFromRoot(simulator.get_context()))[0])

    load = os.getloadavg()[0]
    print(f"{args.experiment}, renderer {scenario.simulation.renderer}, "
          f"{scenario.cameras[0].width} x {scenario.cameras[0].height} x "
          f"{len(scenario.cameras)} cameras, {duration:.1f} s simulated, {frames} frames; "
          f"CPU {cpu} only, load average {load:.2f} on {os.cpu_count()} cores; "
          f"build {start - build_start:.1f} s")
    print(f"realtime factor {duration / cpu_time:.3f} on a core of its own (simulated / CPU "
          f"seconds: {cpu_time:.1f} s), {duration / wall:.3f} by the wall clock here "
          f"({wall:.1f} s)")
    if args.no_breakdown:
        return
    python = sum(clock.total.values())
    parts = dict(clock.total)
    parts["plant + framework"] = cpu_time - python
    images = max(frames * len(scenario.cameras), 1)
    print(f"{'part':<18} {'CPU s':>8} {'share':>7} {'per sim s':>10}  per call")
    for part in ("rendering", "conversion/noise", "estimator", "other LeafSystems",
                 "plant + framework"):
        seconds = parts.get(part, 0.0)
        if part in ("rendering", "conversion/noise"):
            per = f"{1e3 * seconds / images:.2f} ms per image"
        elif part == "plant + framework":
            steps = round(duration / scenario.simulation.time_step_s)
            per = f"{1e3 * seconds / steps:.3f} ms per plant step"
        else:
            per = f"{1e6 * seconds / max(clock.calls[part], 1):.0f} us x {clock.calls[part]}"
        print(f"{part:<18} {seconds:8.2f} {100 * seconds / cpu_time:6.1f}% "
              f"{1e3 * seconds / duration:8.1f}ms  {per}")

    if args.functions:
        print(f"costliest timed functions (own time; {args.functions} of them)")
        ranked = sorted(clock.by_function.items(), key=lambda kv: -kv[1][0])
        for name, (seconds, calls) in ranked[:args.functions]:
            print(f"  {name:<48} {seconds:7.2f} s  {calls:7d} calls  "
                  f"{1e6 * seconds / max(calls, 1):7.1f} us")


if __name__ == "__main__":
    main()
