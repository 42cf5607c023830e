"""The simulated loading station: UR5, trolley, load and cameras as one Drake diagram.

`build_world(scenario)` returns a `World`: a Diagram with the same ports as the hardware world
(drake_swing.hardware), so the control diagram cannot tell them apart:

    inputs:  q_desired (6)             joint set-points, sampled by the servo at 125 Hz
    outputs: q_measured (6)            UR5 joint positions
             v_measured (6)            UR5 joint velocities
             camera_frame (abstract)   latest delivered CameraFrame
             (drake_swing.systems.camera_source)
             camera_stats (3)          frames captured, delivered, images dropped
             trolley_state (6)         ground truth [phi, phi_dot] of the trolley joints
             X_WB                      ground truth trolley pose (RigidTransform)
             query_object              for clearance checks (contact: the plant's contact results)

Inside: a discrete MultibodyPlant (point contact, SAP) with the UR5 (gravity compensated, stiff
joint PD drives fed by the `UrServo` model of servoJ), the trolley hanging from its pivot through
the x -> y -> z revolute joints, an optional steel-sphere load welded to the trolley, and a
sensor per camera rendering with the engine `simulation.renderer` names
(drake_swing.stations.scene_renderer's `RasterCamera`, the default, or an `RgbdSensor` with
`RenderEngineVtk`), polled by the `CameraSource`.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    Cylinder,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    RenderEngineVtkParams,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    JointActuatorIndex,
    ModelInstanceIndex,
    PdControllerGains,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer

from drake_swing.math.pinhole import PinholeCamera
from drake_swing.math.trolley import (
    TROLLEY_BODY,
    TROLLEY_JOINTS,
    TROLLEY_SDF_URL,
    MassProperties,
    TrolleyGeometry,
    load_geometry,
    load_mass_properties,
    load_radius,
)
from drake_swing.resources import add_package
from drake_swing.scenario import Scenario
from drake_swing.stations.cameras import BACKGROUND_RGB, VTK_RENDERER, add_camera, camera_model
from drake_swing.stations.ur5 import UR5_URL, add_ur5, command_limits, robot_base_pose
from drake_swing.systems.camera_source import CameraSource
from drake_swing.systems.servo import UrServo

LOAD_BODY = "load"
PEDESTAL_RADIUS = 0.08


class _PoseOutput(LeafSystem):
    """Publishes the pose of one body from the plant's body_poses port as a RigidTransform."""

    def __init__(self, body_index: int) -> None:
        super().__init__()
        self._index = body_index
        self.DeclareAbstractInputPort("body_poses", _abstract([RigidTransform()]))
        self.DeclareAbstractOutputPort("X_WB", lambda: _abstract(RigidTransform()), self._calc)

    def _calc(self, context: Context, output) -> None:
        output.set_value(self.get_input_port(0).Eval(context)[self._index])


def _abstract(value):
    from pydrake.common.value import AbstractValue

    return AbstractValue.Make(value)


@dataclass
class World:
    """The world diagram and handles into it (handles only; all state is in the Context)."""

    diagram: Diagram
    plant: MultibodyPlant
    robot: ModelInstanceIndex
    trolley: ModelInstanceIndex
    servo: UrServo | None  # None when built with hold_home
    camera_source: CameraSource
    cameras: dict[str, PinholeCamera]
    geometry: TrolleyGeometry
    mass_properties: MassProperties  # trolley with load, in B

    def set_initial_conditions(self, root_context: Context, scenario: Scenario) -> None:
        """Trolley angles/rates and robot home pose from the scenario, everything at rest else."""
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        t = scenario.trolley
        self.plant.SetPositions(plant_context, self.trolley, np.radians(t.initial_angles_deg))
        self.plant.SetVelocities(plant_context, self.trolley, np.radians(t.initial_rates_deg_s))
        q_home = np.radians(scenario.robot.home_q_deg)
        self.plant.SetPositions(plant_context, self.robot, q_home)
        self.plant.SetVelocities(plant_context, self.robot, np.zeros(6))
        if self.servo is not None:
            self.servo.set_initial_positions(
                self.servo.GetMyMutableContextFromRoot(root_context), q_home)
            return
        # hold_home: locked joints leave the plant's solver the trolley's three.
        for index in self.plant.GetJointIndices(self.robot):
            joint = self.plant.get_joint(index)
            if joint.num_velocities() > 0:
                joint.Lock(plant_context)


def add_trolley(plant: MultibodyPlant, parser: Parser, scenario: Scenario
                ) -> tuple[ModelInstanceIndex, TrolleyGeometry, MassProperties]:
    """The scenario's trolley (with its load and hook damping) on its pivot in `plant`."""
    trolley = parser.AddModels(url=TROLLEY_SDF_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("pivot", trolley),
                     RigidTransform(scenario.trolley.p_WP))
    for name in TROLLEY_JOINTS:
        plant.GetJointByName(name, trolley).set_default_damping(
            scenario.trolley.joint_damping_N_m_s)
    geometry = load_geometry()
    mass_properties = geometry.mass_properties()
    load = scenario.trolley.load
    if load is not None:
        radius = load_radius(load.mass_kg, geometry.density)
        body = plant.AddRigidBody(LOAD_BODY, trolley, SpatialInertia(
            load.mass_kg, np.zeros(3), UnitInertia.SolidSphere(radius)))
        plant.WeldFrames(plant.GetBodyByName(TROLLEY_BODY, trolley).body_frame(),
                         body.body_frame(), RigidTransform(load.p_BL))
        plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(radius), "load_visual",
                                     np.array([0.75, 0.45, 0.15, 1.0]))
        plant.RegisterCollisionGeometry(body, RigidTransform(), Sphere(radius), "load_collision",
                                        CoulombFriction(0.5, 0.4))
        mass_properties = mass_properties.combined(
            load_mass_properties(load.mass_kg, load.p_BL, geometry.density))
    return trolley, geometry, mass_properties


def _add_robot(plant: MultibodyPlant, parser: Parser, scenario: Scenario) -> ModelInstanceIndex:
    X_WR = robot_base_pose(scenario)
    robot = add_ur5(plant, X_WR, parser)
    height = X_WR.translation()[2]
    if height > 0.0:
        pedestal = Cylinder(PEDESTAL_RADIUS, height)
        X_WPedestal = RigidTransform(X_WR.translation() - [0.0, 0.0, height / 2])
        plant.RegisterVisualGeometry(plant.world_body(), X_WPedestal, pedestal, "pedestal",
                                     np.array([0.35, 0.37, 0.40, 1.0]))
        plant.RegisterCollisionGeometry(plant.world_body(), X_WPedestal, pedestal, "pedestal",
                                        CoulombFriction(0.5, 0.4))
    # The UR controller compensates gravity; the drives below only track the servo reference.
    plant.set_gravity_enabled(robot, False)
    servo = scenario.robot.servo
    # (GetJointActuatorIndices(instance) is empty before Finalize, so filter all of them.)
    actuators = [plant.get_mutable_joint_actuator(JointActuatorIndex(i))
                 for i in range(plant.num_actuators())]
    actuators = [a for a in actuators if a.model_instance() == robot]
    if len(actuators) != 6:
        raise ValueError(f"{UR5_URL} must have 6 actuated joints, found {len(actuators)}")
    for a, kp, kd in zip(actuators, servo.kp, servo.kd, strict=True):
        a.set_controller_gains(PdControllerGains(p=kp, d=kd))
    return robot


def build_world(scenario: Scenario, meshcat: Meshcat | None = None, hold_home: bool = False
                ) -> World:
    """Builds the simulated world diagram of `scenario` (module docstring).

    With `meshcat`, the scene is also drawn there at 30 Hz (e.g. for a recording). With
    `hold_home` the robot has no servo and no q_desired input: it stays at its home pose, its
    joints locked (set_initial_conditions), for a world that only swings the trolley in front
    of the cameras (drake_swing.stations.camera_rig).
    """
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=scenario.simulation.time_step_s,
                             discrete_contact_approximation="sap", contact_model="point"),
        builder)
    parser = Parser(plant)
    add_package(parser.package_map())
    trolley, geometry, mass_properties = add_trolley(plant, parser, scenario)
    robot = _add_robot(plant, parser, scenario)
    plant.Finalize()

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                       MeshcatVisualizerParams(publish_period=1 / 30))
    renderer = scenario.simulation.renderer
    if renderer == VTK_RENDERER:
        params = RenderEngineVtkParams()
        params.default_clear_color = list(BACKGROUND_RGB)
        scene_graph.AddRenderer(VTK_RENDERER, MakeRenderEngineVtk(params))
    # (The raster cameras draw from the QueryObject themselves: no SceneGraph engine.)

    servo_config = scenario.robot.servo
    q_home = np.radians(scenario.robot.home_q_deg)
    if hold_home:
        servo = None
        x_home = builder.AddNamedSystem("robot_home", ConstantVectorSource(
            np.concatenate([q_home, np.zeros(6)])))
        builder.Connect(x_home.get_output_port(), plant.get_desired_state_input_port(robot))
    else:
        # The simulated controller checks every command as the live driver does.
        servo = builder.AddNamedSystem("ur_servo", UrServo(
            q_home, servo_config.period_s, servo_config.delay_s, servo_config.time_constant_s,
            command_limits(scenario)))
        builder.Connect(servo.GetOutputPort("x_reference"),
                        plant.get_desired_state_input_port(robot))

    source = builder.AddNamedSystem("camera_source", CameraSource(
        [c.name for c in scenario.cameras], scenario.camera_timing,
        scenario.simulation.time_step_s, scenario.random_seed, scenario.camera_faults))
    for config in scenario.cameras:
        sensor = add_camera(builder, scene_graph, config, renderer)
        builder.Connect(sensor.color_image_output_port(),
                        source.GetInputPort(f"{config.name}_rgba"))

    pose = builder.AddNamedSystem("trolley_pose", _PoseOutput(
        int(plant.GetBodyByName(TROLLEY_BODY, trolley).index())))
    builder.Connect(plant.get_body_poses_output_port(), pose.get_input_port(0))

    if servo is not None:
        builder.ExportInput(servo.GetInputPort("q_desired"), "q_desired")
    demux = builder.AddNamedSystem("robot_state_split", Demultiplexer([6, 6]))
    builder.Connect(plant.get_state_output_port(robot), demux.get_input_port(0))
    builder.ExportOutput(demux.get_output_port(0), "q_measured")
    builder.ExportOutput(demux.get_output_port(1), "v_measured")
    builder.ExportOutput(source.GetOutputPort("frame"), "camera_frame")
    builder.ExportOutput(source.GetOutputPort("stats"), "camera_stats")
    builder.ExportOutput(plant.get_state_output_port(trolley), "trolley_state")
    builder.ExportOutput(pose.get_output_port(0), "X_WB")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    diagram = builder.Build()
    diagram.set_name("simulated_world")
    cameras = {c.name: camera_model(c) for c in scenario.cameras}
    return World(diagram, plant, robot, trolley, servo, source, cameras, geometry,
                 mass_properties)


def build_open_loop(scenario: Scenario) -> tuple[Diagram, World]:
    """The world with its robot commanded to hold the home pose."""
    builder = DiagramBuilder()
    world = build_world(scenario)
    builder.AddNamedSystem("world", world.diagram)
    hold = builder.AddNamedSystem("q_home", ConstantVectorSource(
        np.radians(scenario.robot.home_q_deg)))
    builder.Connect(hold.get_output_port(), world.diagram.GetInputPort("q_desired"))
    diagram = builder.Build()
    diagram.set_name("open_loop_station")
    return diagram, world
