"""The estimator alone on the simulated world's images, the robot holding home (tests)."""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_swing.scenario import Scenario
from drake_swing.stations.cameras import estimator_cameras
from drake_swing.stations.loading_station import estimator_setup
from drake_swing.stations.simulated_world import World, build_world
from drake_swing.systems.estimator import EstimatorSetup, EstimatorState, ParticleFilterEstimator


@dataclass
class EstimatorRun:
    world: World
    states: list[EstimatorState]  # after each processed frame
    truth_t: np.ndarray  # (K,) s, the trolley's true state at 1 kHz
    truth_x: np.ndarray  # (K, 6)

    @property
    def t(self) -> np.ndarray:
        return np.array([s.t_frame for s in self.states])

    def truth_at_frames(self) -> np.ndarray:
        """The true state at each processed frame's acquisition time, (N, 6)."""
        t = self.t
        return np.stack([np.interp(t, self.truth_t, self.truth_x[:, i]) for i in range(6)], 1)


def run_estimator(scenario: Scenario, duration_s: float,
                  setup: EstimatorSetup | None = None, as_station: bool = False
                  ) -> EstimatorRun:
    """Simulates the world for `duration_s` with the estimator (`setup`, default: the
    scenario's on the ideal cameras; `as_station`: as the loading station builds it, with the
    scenario's calibration errors and the trolley's mass properties) as the only consumer of
    the camera frames."""
    world = build_world(scenario)
    if as_station:
        setup = estimator_setup(scenario, estimator_cameras(scenario, world.cameras),
                                world.geometry)
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world.diagram)
    hold = builder.AddSystem(ConstantVectorSource(np.radians(scenario.robot.home_q_deg)))
    builder.Connect(hold.get_output_port(), world.diagram.GetInputPort("q_desired"))
    if setup is None:
        setup = EstimatorSetup.create(scenario.estimator, world.geometry.segments_B,
                                      scenario.trolley.p_WP,
                                      [world.cameras[c.name] for c in scenario.cameras],
                                      scenario.random_seed)
    dut = builder.AddNamedSystem("dut", ParticleFilterEstimator(
        setup, scenario.simulation.time_step_s))
    builder.Connect(world.diagram.GetOutputPort("camera_frame"), dut.get_input_port(0))
    log = LogVectorOutput(world.diagram.GetOutputPort("trolley_state"), builder, 0.001)
    simulator = Simulator(builder.Build())
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    states, last = [], -1
    for t in np.arange(0.01, duration_s + 1e-9, 0.01):
        simulator.AdvanceTo(t)
        s = dut.estimator_state(context)
        if s.last_seq != last:
            last = s.last_seq
            states.append(s)
    truth = log.FindLog(simulator.get_context())
    return EstimatorRun(world, states, truth.sample_times(), truth.data().T)
