"""The simulated world: ports, rendering vs the segment model, servo tracking, contact."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, Sine

from drake_swing.math.euler import rotation_xyz
from drake_swing.math.pinhole import segments_in_world
from drake_swing.scenario import RENDERERS, load_scenario
from drake_swing.stations.simulated_world import build_world
from drake_swing.stations.ur5 import TOOL_FRAME
from drake_swing.systems.camera_source import to_grey
from drake_swing.testing.bar_offsets import bar_offsets
from drake_swing.testing.support import small_cameras

pytestmark = pytest.mark.slow  # renders the station's cameras and simulates the plant

# Small cameras keep the closed-loop tests fast; the rendering test uses the real ones.
SMALL_CAMERAS = small_cameras(128, 96, count=1) + "camera_timing: {noise_std: 0.0}\n"


def _simulate(scenario, q_command, duration, ramp_s=0.0):
    """The world commanded to q_command, reached from home by a cubic over ramp_s (0: at once).

    A command far from the measured pose, or a jump, is one the UR5 controller refuses (and the
    simulated one protective-stops on, drake_swing.systems.command_limits): ramp to reach it.
    """
    world = build_world(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world.diagram)
    if ramp_s > 0:
        from pydrake.systems.primitives import TrajectorySource
        from pydrake.trajectories import PiecewisePolynomial

        q_home = np.radians(scenario.robot.home_q_deg)
        ramp = PiecewisePolynomial.CubicHermite(
            [0.0, ramp_s, ramp_s + 1.0], np.column_stack([q_home, q_command, q_command]),
            np.zeros((6, 3)))
        source = builder.AddSystem(TrajectorySource(ramp))
    else:
        source = builder.AddSystem(ConstantVectorSource(q_command))
    builder.Connect(source.get_output_port(), world.diagram.GetInputPort("q_desired"))
    simulator = Simulator(builder.Build())
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    return world, simulator


def test_world_exports_the_hardware_ports():
    world = build_world(load_scenario(scenario_text=SMALL_CAMERAS))
    d = world.diagram
    assert d.num_input_ports() == 1 and d.GetInputPort("q_desired").size() == 6
    for name in ("q_measured", "v_measured", "camera_frame", "camera_stats", "trolley_state",
                 "X_WB", "query_object", "contact_results"):
        assert d.HasOutputPort(name), name
    assert d.GetOutputPort("trolley_state").size() == 6


def _render_offsets(phi_true_deg, phi_model_deg, renderer) -> dict[str, np.ndarray]:
    """Renders the trolley at phi_true and measures, per camera, how far each bar's silhouette
    centre lies from the projection of the segment model posed at phi_model (px, along n)."""
    # Robot far away so nothing occludes the trolley; no image noise.
    scenario = load_scenario(scenario_text=f"""
simulation: {{renderer: {renderer}}}
robot: {{p_WR: [4.0, 4.0, 0.5]}}
camera_timing: {{noise_std: 0.0}}
trolley: {{initial_angles_deg: {list(phi_true_deg)}}}
""")
    world = build_world(scenario)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, scenario)
    segments_W = segments_in_world(rotation_xyz(np.radians(phi_model_deg)),
                                   scenario.trolley.p_WP, world.geometry.segments_B)
    result = {}
    for config in scenario.cameras:
        sensor = world.diagram.GetSubsystemByName(config.name)
        rgba = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(context))
        grey = to_grey(rgba.data)
        offsets = bar_offsets(grey, world.cameras[config.name], segments_W,
                              np.linspace(0.15, 0.85, 8))
        result[config.name] = offsets[np.isfinite(offsets)]
    return result


# Every engine the world can render with: each gets the station's CameraInfo (cx + 0.5, VTK's
# pixel corners) and must read it the same way.
ON_EVERY_RENDERER = pytest.mark.parametrize("renderer", RENDERERS)


@ON_EVERY_RENDERER
def test_rendered_bars_lie_where_the_segment_model_projects_them(renderer):
    phi = [3.0, -2.0, 4.0]
    for name, offsets in _render_offsets(phi, phi, renderer).items():
        assert offsets.size >= 40, f"{name}: too few bar samples ({offsets.size})"
        assert np.max(np.abs(offsets)) <= 1.0, f"{name}: {np.abs(offsets).max():.2f} px"
        # No systematic offset either: the renderer's pixel convention is accounted for.
        assert abs(np.mean(offsets)) < 0.1, f"{name}: mean offset {np.mean(offsets):+.3f} px"
        print(f"{name}: {offsets.size} samples, max |offset| {np.abs(offsets).max():.3f} px, "
              f"mean {offsets.mean():+.3f} px")


@ON_EVERY_RENDERER
def test_the_render_check_detects_a_half_degree_error(renderer):
    # The same measurement must see a model posed 0.5 deg off about x.
    for name, offsets in _render_offsets([3.0, -2.0, 4.0], [3.5, -2.0, 4.0], renderer).items():
        assert np.max(np.abs(offsets)) > 1.5, f"{name}: {np.abs(offsets).max():.2f} px"


def test_robot_tracks_the_servo_reference():
    # A smooth joint motion like the closed loop commands, starting at rest:
    # q = q_home + A (1 - cos(pi t)) with A = 5 deg on every joint.
    scenario = load_scenario(scenario_text=SMALL_CAMERAS)
    q_home = np.radians(scenario.robot.home_q_deg)
    world = build_world(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world.diagram)
    wave = builder.AddSystem(Sine(np.radians(5.0) * np.ones(6), np.pi * np.ones(6),
                                  -np.pi / 2 * np.ones(6)))
    offset = builder.AddSystem(Adder(2, 6))
    home = builder.AddSystem(ConstantVectorSource(q_home + np.radians(5.0)))
    builder.Connect(wave.get_output_port(0), offset.get_input_port(0))
    builder.Connect(home.get_output_port(), offset.get_input_port(1))
    builder.Connect(offset.get_output_port(), world.diagram.GetInputPort("q_desired"))
    simulator = Simulator(builder.Build())
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    context = simulator.get_context()
    world_context = world.diagram.GetMyContextFromRoot(context)
    servo_context = world.servo.GetMyContextFromRoot(context)
    errors, excursion = [], np.zeros(6)
    for t in np.arange(0.01, 2.0, 0.01):
        simulator.AdvanceTo(t)
        q = world.diagram.GetOutputPort("q_measured").Eval(world_context)
        q_ref = world.servo.GetOutputPort("q_reference").Eval(servo_context)
        errors.append(np.max(np.abs(q - q_ref)))
        excursion = np.maximum(excursion, q - q_home)
    # The bound includes one plant step (2 ms) of sampling lag at the peak rate 15.7 deg/s.
    assert max(errors) < np.radians(0.05), f"tracking error {np.degrees(max(errors)):.4f} deg"
    assert np.all(excursion > np.radians(9.9)), "the joints did not follow the 10 deg motion"


def _ik(world, p_WE: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
    plant = world.plant
    context = plant.CreateDefaultContext()
    ik = InverseKinematics(plant, context)
    frame = plant.GetFrameByName(TOOL_FRAME)
    ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), p_WE - 1e-4, p_WE + 1e-4)
    R_WE = RotationMatrix(np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]]))
    ik.AddOrientationConstraint(plant.world_frame(), R_WE, frame, RotationMatrix(), 1e-3)
    seed = plant.GetPositions(context)
    plant.SetPositions(context, world.robot, q_seed)
    result = Solve(ik.prog(), plant.GetPositions(context))
    assert result.is_success()
    plant.SetPositions(context, result.GetSolution(ik.q()))
    del seed
    return plant.GetPositions(context, world.robot)


def test_collision_with_the_cylinder_pushes_the_trolley():
    scenario = load_scenario(scenario_text=SMALL_CAMERAS + """
trolley: {initial_angles_deg: [0.0, 0.0, 0.0]}
""")
    world = build_world(scenario)
    # Drive the cylinder mouth through the upper cross bar (B z = -0.45, at y = 0.55 in W).
    p_WP = np.array(scenario.trolley.p_WP)
    target = p_WP + [0.0, 0.10, -0.45]
    q_push = _ik(world, target, np.radians(scenario.robot.home_q_deg))
    world, simulator = _simulate(scenario, q_push, 3.0, ramp_s=1.5)
    world_context = world.diagram.GetMyContextFromRoot(simulator.get_context())
    max_rate, contacts = 0.0, 0
    for t in np.arange(0.02, 3.0, 0.02):
        simulator.AdvanceTo(t)
        x = world.diagram.GetOutputPort("trolley_state").Eval(world_context)
        max_rate = max(max_rate, np.max(np.abs(x[3:])))
        contacts += world.diagram.GetOutputPort("contact_results").Eval(
            world_context).num_point_pair_contacts()
    assert world.servo.stop_reason(world.servo.GetMyContextFromRoot(simulator.get_context())) \
        is None
    assert contacts > 0
    assert max_rate > np.radians(1.0), f"trolley barely moved: {np.degrees(max_rate):.3f} deg/s"


@pytest.mark.parametrize("load", [None, [0.20, 0.05, -0.55]])
def test_loaded_trolley_rests_at_the_predicted_equilibrium(load):
    text = SMALL_CAMERAS + "trolley: {joint_damping_N_m_s: 0.5, initial_angles_deg: [0, 0, 0]"
    text += ", load: null}" if load is None else f", load: {{mass_kg: 3.0, p_BL: {load}}}}}"
    scenario = load_scenario(scenario_text=text)
    world = build_world(scenario)
    phi_eq = world.mass_properties.equilibrium_angles()
    # Start at the predicted equilibrium: the trolley must stay there.
    scenario.trolley.initial_angles_deg = np.degrees(np.r_[phi_eq, 0.0]).tolist()
    world, simulator = _simulate(scenario, np.radians(scenario.robot.home_q_deg), 0.5)
    simulator.AdvanceTo(0.5)
    world_context = world.diagram.GetMyContextFromRoot(simulator.get_context())
    x = world.diagram.GetOutputPort("trolley_state").Eval(world_context)
    np.testing.assert_allclose(x[:2], phi_eq, atol=np.radians(0.01))
    # Off the equilibrium it does swing: the check above can fail.
    assert np.max(np.abs(phi_eq)) > np.radians(0.1)
    X_WB = world.diagram.GetOutputPort("X_WB").Eval(world_context)
    assert isinstance(X_WB, RigidTransform)
    np.testing.assert_allclose(X_WB.translation(), scenario.trolley.p_WP, atol=1e-9)


def _robot_trolley_distance(world, context, phi: np.ndarray) -> tuple[float, str]:
    """The smallest signed distance (m) between any robot and any trolley geometry, and the
    robot body it is to, with the trolley at the angles phi."""
    plant = world.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, world.trolley, phi)
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    inspector = query.inspector()
    best, body = np.inf, ""
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.3):
        a = plant.GetBodyFromFrameId(inspector.GetFrameId(pair.id_A))
        b = plant.GetBodyFromFrameId(inspector.GetFrameId(pair.id_B))
        if {a.model_instance(), b.model_instance()} == {world.robot, world.trolley} \
                and pair.distance < best:
            best, body = pair.distance, (a if a.model_instance() == world.robot else b).name()
    return best, body


def test_the_robot_waiting_at_home_clears_the_trolley_turned_any_way():
    """The hook lets the trolley turn freely (trolley.sdf has no yaw limit) and the envelope
    starts it turning at up to 10 deg/s: waiting at home (before a go, after a retreat), the
    robot must stay out of the cylinder the trolley sweeps. Checked at every 5 deg of yaw,
    tilted up to 10 deg about x (towards the robot) and 30 deg about y (the envelope's loads
    tilt it up to 28 deg about y, its swing adds 10)."""
    scenario = load_scenario()
    world = build_world(scenario)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, scenario)
    assert np.isinf(world.plant.GetJointByName("trolley_z").position_upper_limits()[0])
    worst = min((*_robot_trolley_distance(world, context, np.radians([ax, ay, yaw])),
                 (ax, ay, yaw))
                for yaw in range(-180, 180, 5) for ax in (-10, -5, 0, 5, 10)
                for ay in range(-30, 31, 10))
    print(f"\nclosest: {1e3 * worst[0]:.1f} mm, robot body {worst[1]}, trolley at {worst[2]} deg")
    assert worst[0] > 0.005


def test_following_the_swing_from_home_is_within_the_iks_joint_speed():
    """At the go the reference follows the trolley from the home pose (the program's step 2):
    a trolley swinging 10 deg at its natural frequency turns at up to ~0.6 rad/s about the
    pivot, and the joints must follow that within the differential IK's speed limit with
    margin. The old home (bore mouth at (0, 0.30, 1.10)) needed 2.3 rad/s against the 2 rad/s
    limit (envelope trial 0 from there: a joint-limiter stop 2.5 s after the go)."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from drake_swing.stations.ur5 import make_control_plant

    scenario = load_scenario()
    plant = make_control_plant(scenario)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.radians(scenario.robot.home_q_deg))
    tool = plant.GetFrameByName(TOOL_FRAME)
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, tool, np.zeros(3),
                                          plant.world_frame(), plant.world_frame())
    p_PE = tool.CalcPoseInWorld(context).translation() - scenario.trolley.p_WP
    speeds = [np.abs(np.linalg.solve(J, np.r_[w, np.cross(w, p_PE)])).max()
              for w in 0.6 * np.eye(3)]
    limit = scenario.control.differential_ik.joint_velocity_limit_rad_s
    print(f"\njoint speed to follow 0.6 rad/s about x, y, z: {np.round(speeds, 2)} rad/s "
          f"(IK limit {limit})")
    assert max(speeds) < 0.8 * limit
