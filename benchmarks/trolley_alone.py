"""Where a sweep's trolleys turn on their hooks, and when the robot could start its approach.

Run: `.venv/bin/python benchmarks/trolley_alone.py [--space F] [--trials 30] [--seed 0]
[--duration-s 120]`. Each trial's trolley (its load, release and hook damping, sampled as the
sweep samples them) swings alone: a continuous plant without the robot or cameras, seconds per
trial. Prints the yaw at a few times and, for the go window (program.start_s to start_s +
safety.go_timeout_s) and the whole replay, the share of 0.1 s samples at which the approach
check (drake_swing.systems.trajectory_source.approach_open) passes on the true pose. A
trolley with 0 % in its go window faced away from the robot the whole time: no estimate could
have started the approach (the sweep's `approach_open_s` is 0).
"""

import argparse
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_swing.math.trolley import TROLLEY_BODY
from drake_swing.resources import add_package
from drake_swing.scenario import Scenario, load_scenario
from drake_swing.stations.simulated_world import add_trolley
from drake_swing.stations.ur5 import make_control_plant, tool_pose
from drake_swing.sweeps.sampling import sample_trial
from drake_swing.sweeps.space import load_space, scenario_path
from drake_swing.systems.trajectory_source import approach_open

STEP_S = 0.1
YAW_AT_S = (10.0, 20.0, 60.0)


def replay(scenario: Scenario, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample times, the trolley's yaw (deg) and whether the approach check passes."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    parser = Parser(plant)
    add_package(parser.package_map())
    trolley, _, _ = add_trolley(plant, parser, scenario)
    plant.Finalize()
    simulator = Simulator(builder.Build())
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetPositions(context, trolley, np.radians(scenario.trolley.initial_angles_deg))
    plant.SetVelocities(context, trolley, np.radians(scenario.trolley.initial_rates_deg_s))
    body = plant.GetBodyByName(TROLLEY_BODY, trolley)
    X_WE_home = tool_pose(make_control_plant(scenario), np.radians(scenario.robot.home_q_deg))
    times = np.arange(0.0, duration_s + 1e-9, STEP_S)
    yaw, open_ = np.empty(times.size), np.empty(times.size, bool)
    for i, t in enumerate(times):
        simulator.AdvanceTo(t)
        X_BE_home = plant.EvalBodyPoseInWorld(context, body).inverse() @ X_WE_home
        open_[i] = approach_open(X_BE_home, scenario.safety.approach_front_m)
        yaw[i] = np.degrees(plant.GetPositions(context, trolley)[2])
    return times, yaw, open_


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--space", default="drake_swing/scenarios/sweeps/envelope.yaml")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration-s", type=float, default=120.0)
    args = parser.parse_args()
    space = load_space(args.space)
    overlays = [scenario_path(name, Path(args.space).parent) for name in space.scenarios]
    base = load_scenario(overlays, space.scenario_text or None)
    print("trial | " + " | ".join(f"yaw {t:g} s" for t in YAW_AT_S)
          + f" | yaw {args.duration_s:g} s | approach open: go window | whole replay")
    for k in range(args.trials):
        s = sample_trial(space, base, args.seed, k).scenario
        times, yaw, open_ = replay(s, args.duration_s)
        start, end = s.program.start_s, s.program.start_s + s.safety.go_timeout_s
        window = (times >= start - 1e-9) & (times <= end + 1e-9)
        at = [yaw[np.searchsorted(times, t - 1e-9)] for t in YAW_AT_S if t <= args.duration_s]
        print(f"{k:5d} | " + " | ".join(f"{y:8.1f}" for y in at) + f" | {yaw[-1]:8.1f} | "
              f"{100 * open_[window].mean():5.1f} % | {100 * open_.mean():5.1f} %", flush=True)


if __name__ == "__main__":
    main()
