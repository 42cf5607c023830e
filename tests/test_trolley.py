"""The trolley model: geometry description -> mass properties, SDF, segments; free swing."""

import numpy as np
import pytest
from pydrake.geometry import Box, Role
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_swing.math.trolley import (
    TROLLEY_BODY,
    TROLLEY_JOINTS,
    TROLLEY_SDF_URL,
    G,
    TrolleyReach,
    load_geometry,
    load_mass_properties,
    to_sdf,
)
from drake_swing.resources import add_package, resolve
from drake_swing.scenario import SimulationConfig


def _trolley_plant(time_step: float = 0.0):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=time_step)
    parser = Parser(plant)
    add_package(parser.package_map())
    model = parser.AddModels(url=TROLLEY_SDF_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("pivot", model), RigidTransform())
    plant.Finalize()
    return builder.Build(), plant, scene_graph, model


def test_committed_sdf_is_generated_from_the_geometry():
    assert resolve(TROLLEY_SDF_URL).read_text() == to_sdf(load_geometry()), (
        "models/trolley/trolley.sdf is stale: run `make models`")


def test_mass_properties_match_the_bars_and_the_plant():
    geometry = load_geometry()
    mp = geometry.mass_properties()
    total_length = sum(bar.length for bar in geometry.bars)
    assert mp.mass == pytest.approx(7850.0 * 0.008**2 * total_length, rel=1e-12)
    # Every bar hangs in the x-z plane or along -y, so Ixy vanishes and the hooks set Iyz.
    diagram, plant, _, model = _trolley_plant()
    context = plant.CreateDefaultContext()
    assert plant.CalcTotalMass(context, [model]) == pytest.approx(mp.mass, rel=1e-9)
    np.testing.assert_allclose(plant.CalcCenterOfMassPositionInWorld(context, [model]),
                               mp.p_BCm, atol=1e-9)
    body = plant.GetBodyByName(TROLLEY_BODY, model)
    M_BBo_B = plant.CalcSpatialInertia(context, body.body_frame(), [body.index()])
    np.testing.assert_allclose(M_BBo_B.CalcRotationalInertia().CopyToFullMatrix3(), mp.I_BP,
                               atol=1e-9)


def test_thin_rod_inertia_about_its_end():
    # The hanger alone is a rod of length L about its end: I = m L^2 / 3 (+ m w^2 / 12).
    geometry = load_geometry()
    hanger = geometry.bars[0]
    one = type(geometry)(geometry.bar_width, geometry.density, (hanger,)).mass_properties()
    m, L, w = one.mass, hanger.length, geometry.bar_width
    assert one.I_BP[0, 0] == pytest.approx(m * L * L / 3 + m * w * w / 12, rel=1e-12)
    assert one.I_BP[2, 2] == pytest.approx(m * w * w / 6, rel=1e-12)


def test_segments_are_the_centre_lines_of_the_sdf_boxes():
    geometry = load_geometry()
    diagram, plant, scene_graph, model = _trolley_plant()
    inspector = scene_graph.model_inspector()
    body = plant.GetBodyByName(TROLLEY_BODY, model)
    centre_lines = []
    for geometry_id in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()),
                                               Role.kIllustration):
        shape = inspector.GetShape(geometry_id)
        assert isinstance(shape, Box)
        X_BG = inspector.GetPoseInFrame(geometry_id)
        half = np.array([0.0, 0.0, shape.height() / 2])  # Box(width, depth, height): x, y, z
        centre_lines.append([X_BG @ -half, X_BG @ half])
    segments = geometry.segments_B
    assert len(centre_lines) == len(segments)
    for p, q in segments:
        assert min(min(np.linalg.norm(a - p) + np.linalg.norm(b - q),
                       np.linalg.norm(a - q) + np.linalg.norm(b - p))
                   for a, b in centre_lines) < 1e-9


@pytest.mark.parametrize("axis", [0, 1])
def test_free_swing_period_matches_equivalent_pendulum(axis):
    geometry = load_geometry()
    mp = geometry.mass_properties()
    L_eq = mp.equivalent_length()[axis]
    expected = 2 * np.pi * np.sqrt(L_eq / G)
    # The simulated world's discrete plant (its default step), small amplitude so theory
    # applies.
    diagram, plant, _, model = _trolley_plant(time_step=SimulationConfig().time_step_s)
    simulator = Simulator(diagram)
    plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    q0 = np.zeros(3)
    q0[axis] = np.radians(1.0)
    plant.SetPositions(plant_context, model, q0)
    times = np.arange(0.0, 4.0 * expected, 0.002)
    angle = []
    for t in times:
        simulator.AdvanceTo(t)
        angle.append(plant.GetPositions(plant_context, model)[axis])
    angle = np.array(angle)
    up = [times[i] - angle[i] * (times[i + 1] - times[i]) / (angle[i + 1] - angle[i])
          for i in range(len(angle) - 1) if angle[i] < 0.0 <= angle[i + 1]]
    period = np.mean(np.diff(up))
    assert len(up) >= 3
    assert period == pytest.approx(expected, rel=0.01)
    print(f"axis {'xy'[axis]}: L_eq {L_eq:.4f} m, period {period:.5f} s, theory {expected:.5f} s")


def test_load_shifts_the_equilibrium_as_the_mass_properties_say():
    geometry = load_geometry()
    mp = geometry.mass_properties().combined(
        load_mass_properties(3.0, [0.20, 0.05, -0.55], geometry.density))
    phi_eq = mp.equilibrium_angles()
    assert phi_eq[1] > np.radians(5) and phi_eq[0] < 0
    # Gravity torque about the pivot vanishes at the equilibrium: CoM straight below.
    from drake_swing.math.euler import rotation_xyz

    p_WCm = rotation_xyz(np.r_[phi_eq, 0.0]) @ mp.p_BCm
    np.testing.assert_allclose(p_WCm[:2], 0.0, atol=1e-12)
    assert p_WCm[2] < 0


def test_joint_names_are_the_euler_sequence():
    _, plant, _, model = _trolley_plant()
    axes = [plant.GetJointByName(n, model).revolute_axis() for n in TROLLEY_JOINTS]
    np.testing.assert_array_equal(axes, np.eye(3))


def test_geometry_errors_name_the_bar(tmp_path, monkeypatch):
    import drake_swing.math.trolley as trolley

    bad = tmp_path / "trolley.yaml"
    bad.write_text("bar_width_m: 0.008\ndensity_kg_m3: 7850\nbars:\n"
                   "  - {name: a, p_B: [0, 0, 0], q_B: [0, 0, 0]}\n")
    monkeypatch.setattr(trolley, "resolve", lambda url: bad)
    with pytest.raises(ValueError, match=r"bars\[0\] \(a\)"):
        trolley.load_geometry()
    bad.write_text("bar_width_m: 0.008\nbars: []\n")
    with pytest.raises(ValueError, match="density_kg_m3"):
        trolley.load_geometry()


def test_bar_points_lie_on_the_bars_at_most_the_spacing_apart():
    geometry = load_geometry()
    points = geometry.bar_points_B(0.01)
    for bar in geometry.bars:
        along = points[np.linalg.norm(np.cross(points - bar.p_B, bar.q_B - bar.p_B), axis=1)
                       < 1e-12]
        t = np.sort((along - bar.p_B) @ (bar.q_B - bar.p_B)) / bar.length**2
        t = t[(t > -1e-12) & (t < 1 + 1e-12)]
        assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(1.0)
        assert np.max(np.diff(t)) * bar.length <= 0.01 + 1e-12


def test_reach_distance_bounds_every_turned_and_tilted_pose_and_is_attained():
    """Against sampled trolley poses R = Rx Ry Rz (the joints' order): any yaw, B's z axis
    tilted about any horizontal axis by up to the bound (half of them by the bound itself)."""
    from drake_swing.math.euler import rotation_xyz

    rng = np.random.default_rng(3)
    points = load_geometry().bar_points_B(0.02)
    max_tilt = np.radians(25.0)
    poses = []
    for k in range(6000):
        axis_angle, yaw = rng.uniform(0, 2 * np.pi), rng.uniform(-np.pi, np.pi)
        tilt = max_tilt if k % 2 else rng.uniform(0, max_tilt)
        # The tilt about the horizontal axis at axis_angle, as x-y Euler angles (its
        # twist about z is one more yaw).
        k = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R_tilt = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K
        phi_y = np.arcsin(np.clip(R_tilt[0, 2], -1, 1))
        phi_x = np.arctan2(-R_tilt[1, 2], R_tilt[2, 2])
        poses.append(rotation_xyz(np.array([phi_x, phi_y, yaw])))
    reached = np.concatenate([points @ R.T for R in poses])
    queries = np.array([[0.5, -0.45, -0.45], [0.2, -0.1, -0.6], [0.0, -0.65, -1.15],
                        [0.9, 0.3, -0.2]])
    bounds = TrolleyReach.of(points, max_tilt).distance(queries)  # all at once
    for q, bound in zip(queries, bounds, strict=True):
        sampled = np.min(np.linalg.norm(reached - q, axis=1))
        assert bound <= sampled + 1e-9  # a lower bound of every pose's distance
        assert sampled - bound < 0.01, (q, bound, sampled)  # and nearly attained
        assert TrolleyReach.of(points, max_tilt).distance(q)[0] == bound  # one at a time
    # Inside the frame's own plane, on a bar: no distance.
    assert TrolleyReach.of(points, 0.0).distance(np.array([0.3, 0.0, -0.7]))[0] \
        == pytest.approx(0.0)
