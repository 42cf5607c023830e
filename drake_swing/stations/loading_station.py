"""The control diagram of Figure 3 around a robot world, simulated or real.

    world.camera_frame -> estimator -> predictor -> trajectory source -> Cartesian filter
        -> differential IK -> joint limiter -> world.q_desired

The estimator runs at the camera rate (one step per frame); the predictor, the trajectory
source, filter, IK (`control.differential_ik.method`: damped least squares, or Drake's
integrator) and limiter at the robot rate (125 Hz). `build_loading_station` takes
any world that exports `q_desired` (in), `q_measured` and `camera_frame` (out): the simulated
one of drake_swing.stations.simulated_world, or the hardware one (drake_swing.hardware), with no
other change;
a world that also takes `t_hat` and `spread` (the hardware driver's watchdog) gets them from the
estimator.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource

from drake_swing.control.trajectory import LoadingProgram
from drake_swing.math.pinhole import PinholeCamera
from drake_swing.math.trolley import TrolleyGeometry, TrolleyReach
from drake_swing.scenario import DifferentialIkConfig, Scenario
from drake_swing.stations.cameras import estimator_cameras
from drake_swing.stations.simulated_world import World
from drake_swing.stations.ur5 import (
    BORE_RADIUS_M,
    TOOL_FRAME,
    command_limits,
    make_control_plant,
    tool_pose,
)
from drake_swing.systems.cartesian_filter import CartesianFilter
from drake_swing.systems.damped_ik import DampedDifferentialIk, DampingConfig
from drake_swing.systems.estimate_monitor import EstimateMonitor, HookClearance
from drake_swing.systems.estimator import EstimatorSetup, ParticleFilterEstimator
from drake_swing.systems.joint_limiter import JointLimiter
from drake_swing.systems.predictor import Predictor
from drake_swing.systems.trajectory_source import ProgramSetup, TrajectorySource, hook_poses


@dataclass
class LoadingStation:
    """The whole diagram and handles to its blocks (handles only; state lives in the Context)."""

    diagram: Diagram
    world: Diagram
    estimator: ParticleFilterEstimator
    predictor: Predictor
    trajectory: TrajectorySource
    monitor: EstimateMonitor
    cartesian_filter: CartesianFilter
    ik: DampedDifferentialIk | DifferentialInverseKinematicsIntegrator
    limiter: JointLimiter
    control_plant: MultibodyPlant
    program: ProgramSetup

    def set_initial_conditions(self, root_context: Context, scenario: Scenario) -> None:
        q_home = np.radians(scenario.robot.home_q_deg)
        ik_context = self.ik.GetMyMutableContextFromRoot(root_context)
        if isinstance(self.ik, DampedDifferentialIk):
            self.ik.set_positions(ik_context, q_home)
        else:
            self.ik.SetPositions(ik_context, q_home)
        self.limiter.set_initial_positions(
            self.limiter.GetMyMutableContextFromRoot(root_context), q_home)


def estimator_setup(scenario: Scenario, cameras: list[PinholeCamera],
                    geometry: TrolleyGeometry) -> EstimatorSetup:
    """The estimator's setup in the station: `cameras` is the calibration, and the empty
    trolley's mass properties are those the rigid-body model adds the learned load to."""
    return EstimatorSetup.create(scenario.estimator, geometry.segments_B, scenario.trolley.p_WP,
                                 cameras, scenario.random_seed, geometry.mass_properties())


def build_loading_station(scenario: Scenario, world: Diagram, cameras: list[PinholeCamera],
                          geometry: TrolleyGeometry, background_estimator: bool = False
                          ) -> LoadingStation:
    """Wires Figure 3 around `world` (module docstring). `cameras` is the calibration.

    `background_estimator` runs each filter step in a worker thread, for a live run's control
    cycle (drake_swing.systems.estimator, "In the background"); a simulation and a replay keep
    it off, so that their estimates take no simulated time and the run is reproducible."""
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world)
    period = scenario.robot.servo.period_s
    c = scenario.control

    trolley = geometry.mass_properties()  # the empty trolley's, for the models below
    estimator = builder.AddNamedSystem("estimator", ParticleFilterEstimator(
        estimator_setup(scenario, cameras, geometry), scenario.simulation.time_step_s,
        background=background_estimator))
    builder.Connect(world.GetOutputPort("camera_frame"), estimator.get_input_port(0))

    predictor = builder.AddNamedSystem("predictor", Predictor(
        scenario.trolley.p_WP, c.predictor_lookahead_s, period, trolley=trolley))
    for name in ("x_hat", "theta", "t_hat"):
        builder.Connect(estimator.GetOutputPort(name), predictor.GetInputPort(name))

    plant = make_control_plant(scenario)
    q_home = np.radians(scenario.robot.home_q_deg)
    X_WE_home = tool_pose(plant, q_home)
    p = scenario.program
    T1, T2 = hook_poses(geometry.hook(p.hook), p.standoff_m, p.insertion_m)
    safety = scenario.safety
    program = ProgramSetup(LoadingProgram(p.t_approach_s, p.t_move_s, p.t_hold_s), p.start_s,
                           T1, T2, p.steepness, X_WE_home, np.asarray(scenario.trolley.p_WP),
                           p.blend_s, safety.enabled, safety.go_timeout_s,
                           safety.retreat_speed_factor, safety.max_retries,
                           safety.retry_healthy_s, safety.approach_front_m,
                           safety.home_wait_s,
                           exit_speed_factor=safety.exit_speed_factor,
                           reach=TrolleyReach.of(geometry.bar_points_B(),
                                                 np.radians(safety.reach_tilt_deg)),
                           reach_margin_m=safety.reach_margin_m,
                           home_speed_m_s=safety.home_speed_m_s)
    trajectory = builder.AddNamedSystem("trajectory_source", TrajectorySource(
        program, period, c.predictor_lookahead_s, trolley))
    builder.Connect(predictor.GetOutputPort("x_predicted"), trajectory.GetInputPort("x_predicted"))
    builder.Connect(estimator.GetOutputPort("theta"), trajectory.GetInputPort("theta"))

    hook = geometry.hook(p.hook)
    monitor = builder.AddNamedSystem("estimate_monitor", EstimateMonitor(
        safety, scenario.estimator.num_particles, len(cameras), period, scenario.trolley.p_WP,
        plant, TOOL_FRAME, HookClearance(hook.q_B, (hook.p_B - hook.q_B) / hook.length,
                                         hook.length, BORE_RADIUS_M,
                                         geometry.bar_width / np.sqrt(2.0), p.standoff_m)))
    for name in ("t_hat", "spread", "ess", "camera_health"):
        builder.Connect(estimator.GetOutputPort(name), monitor.GetInputPort(name))
    builder.Connect(predictor.GetOutputPort("x_now"), monitor.GetInputPort("x_now"))
    builder.Connect(world.GetOutputPort("q_measured"), monitor.GetInputPort("q_measured"))
    builder.Connect(monitor.GetOutputPort("health"), trajectory.GetInputPort("health"))
    builder.Connect(trajectory.GetOutputPort("X_WE_reference"),
                    monitor.GetInputPort("X_WE_reference"))

    cartesian = builder.AddNamedSystem("cartesian_filter", CartesianFilter(
        period, c.cartesian_filter, X_WE_home))
    for name in ("X_WE_desired", "V_WE_desired", "A_WE_desired"):
        builder.Connect(trajectory.GetOutputPort(name), cartesian.GetInputPort(name))

    ik = builder.AddNamedSystem("differential_ik", _differential_ik(
        plant, period, c.differential_ik, q_home))
    builder.Connect(cartesian.GetOutputPort("X_WE_filtered"), ik.get_input_port(0))
    if isinstance(ik, DifferentialInverseKinematicsIntegrator):
        # Open-loop integration of the IK (the servo tracks it); the measured state is not fed
        # back.
        no_feedback = builder.AddSystem(ConstantValueSource(AbstractValue.Make(False)))
        builder.Connect(no_feedback.get_output_port(), ik.GetInputPort("use_robot_state"))
    # Every command within the checks of the live driver and the simulated controller.
    limiter = builder.AddNamedSystem("joint_limiter", JointLimiter(
        q_home, command_limits(scenario), c.joint_limiter))
    builder.Connect(ik.GetOutputPort("joint_positions"), limiter.GetInputPort("q_ik"))
    builder.Connect(limiter.GetOutputPort("q_desired"), world.GetInputPort("q_desired"))
    # A hardware world watches the estimate (drake_swing.hardware.ur_driver's watchdog).
    for name in ("t_hat", "spread"):
        if world.HasInputPort(name):
            builder.Connect(estimator.GetOutputPort(name), world.GetInputPort(name))
    diagram = builder.Build()
    diagram.set_name("loading_station")
    return LoadingStation(diagram, world, estimator, predictor, trajectory, monitor, cartesian,
                          ik, limiter, plant, program)


def _differential_ik(plant: MultibodyPlant, period: float, config: DifferentialIkConfig,
                     q_home: np.ndarray) -> LeafSystem:
    """The IK of `config.method` (DifferentialIkConfig) on the tool frame."""
    limits = (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
    v_max = np.full(6, config.joint_velocity_limit_rad_s)
    if config.method == "damped":
        a_max = np.full(6, config.joint_acceleration_limit_rad_s2)
        return DampedDifferentialIk(plant, TOOL_FRAME, period, v_max, a_max, *limits,
                                    DampingConfig(config.singular_value_threshold,
                                                  config.max_damping, config.free_roll))
    params = DifferentialInverseKinematicsParameters(6, 6)
    params.set_joint_position_limits(limits)
    params.set_joint_velocity_limits((-v_max, v_max))
    params.set_nominal_joint_position(q_home)
    params.set_joint_centering_gain(config.joint_centering_gain * np.eye(6))
    return DifferentialInverseKinematicsIntegrator(
        plant, plant.world_frame(), plant.GetFrameByName(TOOL_FRAME), period, params)


def simulated_station(scenario: Scenario, meshcat: Meshcat | None = None
                      ) -> tuple[World, LoadingStation, Simulator]:
    """The loading station around the simulated world, in a Simulator at its initial state."""
    from drake_swing.stations.simulated_world import build_world

    world = build_world(scenario, meshcat)
    station = build_loading_station(scenario, world.diagram,
                                    estimator_cameras(scenario, world.cameras), world.geometry)
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    world.set_initial_conditions(context, scenario)
    station.set_initial_conditions(context, scenario)
    simulator.set_target_realtime_rate(scenario.simulation.realtime_rate)
    return world, station, simulator
