"""Checks models/ur5/ur5.urdf against Universal Robots' published UR5 (CB3) parameters.

Source of the numbers: Universal Robots, "DH parameters for calculations of kinematics and
dynamics", UR5 / CB3 column (standard DH, masses, centres of mass in the DH frames).
"""

from typing import NamedTuple

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    Cylinder,
    GeometryId,
    GeometrySet,
    QueryObject,
    Role,
    SceneGraph,
    SceneGraphInspector,
    Shape,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, RevoluteJoint
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from drake_swing.resources import add_package

UR5_URL = "package://drake_swing/ur5/ur5.urdf"

# Standard DH, UR5 / CB3 (theta_i = q_i, no offsets).
DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

ARM_LINKS = [
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
]
ARM_JOINTS = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
]
PUBLISHED_MASSES = [3.7, 8.393, 2.275, 1.219, 1.219, 0.1879]
# Centre of mass of link i in DH frame i.
PUBLISHED_COMS = [
    [0.0, -0.02561, 0.00193],
    [0.2125, 0.0, 0.11336],
    [0.15, 0.0, 0.0265],
    [0.0, -0.0018, 0.01634],
    [0.0, 0.0018, 0.01634],
    [0.0, 0.0, -0.001159],
]
EFFORT_LIMITS = [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]
VELOCITY_LIMIT = 3.15  # rad/s, 180 deg/s on every UR5 joint.

# Hollow cylinder (paper 5.3: inner diameter 22 mm); tool0 z along its axis.
BORE_RADIUS = 0.011
OUTER_RADIUS = 0.020
CYLINDER_Z_RANGE = (0.10, 0.15)  # along tool0 z
HOOK_BAR_HALF_DIAGONAL = 0.004 * np.sqrt(2.0)  # 8 mm x 8 mm steel bar of the trolley
BLOCKED_ROD_RADIUS = 0.0125  # 25 mm rod


class Station(NamedTuple):
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    model: ModelInstanceIndex


def build_station(probe: Shape | None = None, X_WP: RigidTransform | None = None) -> Station:
    """UR5 with base_link welded to the world at identity, plus an optional anchored probe."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    parser = Parser(plant)
    add_package(parser.package_map())
    (model,) = parser.AddModels(url=UR5_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", model))
    if probe is not None:
        plant.RegisterCollisionGeometry(
            plant.world_body(), X_WP, probe, "probe", CoulombFriction(0.5, 0.5)
        )
    plant.Finalize()
    return Station(builder.Build(), plant, scene_graph, model)


@pytest.fixture(scope="module")
def station() -> Station:
    return build_station()


def dh_transform(q: float, d: float, a: float, alpha: float) -> np.ndarray:
    """A_i = Rz(q) Tz(d) Tx(a) Rx(alpha): pose of DH frame i in DH frame i-1."""
    cq, sq, ca, sa = np.cos(q), np.sin(q), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [cq, -sq * ca, sq * sa, a * cq],
            [sq, cq * ca, -cq * sa, a * sq],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """X_B6 = A1(q1) ... A6(q6), a plain-numpy reference independent of Drake."""
    X = np.eye(4)
    for qi, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        X = X @ dh_transform(qi, d, a, alpha)
    return X


def link_to_dh_frame(i: int) -> RigidTransform:
    """X_LiFi = Tz(d_i) Tx(a_i) Rx(alpha_i): DH frame i in the URDF frame of link i (0-based)."""
    return RigidTransform(RollPitchYaw(DH_ALPHA[i], 0.0, 0.0), [DH_A[i], 0.0, DH_D[i]])


def arm_positions(plant: MultibodyPlant, context: Context, q: np.ndarray) -> None:
    for name, qi in zip(ARM_JOINTS, q, strict=True):
        plant.GetJointByName(name).set_angle(context, qi)


def test_forward_kinematics_matches_dh_product(station: Station) -> None:
    plant = station.plant
    context = plant.CreateDefaultContext()
    frame_B = plant.GetFrameByName("base_link")
    frame_T = plant.GetFrameByName("tool0")
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, size=(25, 6)):
        arm_positions(plant, context, q)
        X_BT = plant.CalcRelativeTransform(context, frame_B, frame_T).GetAsMatrix4()
        X_BT_dh = dh_forward_kinematics(q)
        np.testing.assert_allclose(X_BT[:3, 3], X_BT_dh[:3, 3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(X_BT[:3, :3], X_BT_dh[:3, :3], rtol=0, atol=1e-9)


def test_zero_configuration_matches_ur5_reach(station: Station) -> None:
    # Independent of the DH code above: at q = 0 the UR5 flange is at
    # (a2 + a3, -(d4 + d6), d1 - d5) with z6 = -y0.
    plant = station.plant
    context = plant.CreateDefaultContext()
    X_BT = plant.CalcRelativeTransform(
        context, plant.GetFrameByName("base_link"), plant.GetFrameByName("tool0")
    )
    np.testing.assert_allclose(X_BT.translation(), [-0.81725, -0.19145, -0.005491], atol=1e-12)
    np.testing.assert_allclose(X_BT.rotation().col(2), [0.0, -1.0, 0.0], atol=1e-12)


def test_published_masses_and_centres_of_mass(station: Station) -> None:
    plant = station.plant
    for i, name in enumerate(ARM_LINKS):
        body = plant.GetBodyByName(name)
        assert body.default_mass() == pytest.approx(PUBLISHED_MASSES[i], abs=1e-12), name
        # The URDF stores the CoM in the link frame Li; the UR page gives it in DH frame i.
        p_FiCm = link_to_dh_frame(i).inverse() @ body.default_com()
        np.testing.assert_allclose(p_FiCm, PUBLISHED_COMS[i], atol=1e-9, err_msg=name)


def test_total_mass_and_payload(station: Station) -> None:
    plant = station.plant
    arm_mass = sum(plant.GetBodyByName(n).default_mass() for n in ["base_link", *ARM_LINKS])
    # UR5 datasheet: 18.4 kg; the 4 kg base is nominal.
    assert 15.0 < arm_mass < 25.0
    tube_mass = 2700.0 * np.pi * (OUTER_RADIUS**2 - BORE_RADIUS**2) * 0.05
    assert plant.GetBodyByName("cylinder").default_mass() == pytest.approx(tube_mass, rel=1e-5)
    payload = plant.GetBodyByName("gripper").default_mass() + tube_mass
    assert 0.5 < payload < 5.0  # UR5 payload limit is 5 kg


def test_spatial_inertias_are_physically_valid(station: Station) -> None:
    plant = station.plant
    for name in ["base_link", *ARM_LINKS, "gripper", "cylinder"]:
        M_BBo_B = plant.GetBodyByName(name).default_spatial_inertia()
        assert M_BBo_B.IsPhysicallyValid(), name
        # About the CoM: strictly positive principal moments (positive definite).
        I_BBcm_B = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia()
        assert np.all(I_BBcm_B.CalcPrincipalMomentsOfInertia() > 0.0), name
    for name in ["tool0", "cylinder_mouth"]:  # frame-only links
        assert plant.GetBodyByName(name).default_mass() == 0.0


def test_joint_limits(station: Station) -> None:
    plant = station.plant
    for name in ARM_JOINTS:
        joint = plant.GetJointByName(name)
        assert isinstance(joint, RevoluteJoint), name
        np.testing.assert_allclose(joint.revolute_axis(), [0.0, 0.0, 1.0])
        np.testing.assert_allclose(joint.position_lower_limits(), [-2 * np.pi], rtol=1e-15)
        np.testing.assert_allclose(joint.position_upper_limits(), [2 * np.pi], rtol=1e-15)
        np.testing.assert_allclose(joint.velocity_lower_limits(), [-VELOCITY_LIMIT])
        np.testing.assert_allclose(joint.velocity_upper_limits(), [VELOCITY_LIMIT])


def test_six_actuators_with_effort_limits(station: Station) -> None:
    plant = station.plant
    assert plant.num_actuators() == 6
    assert plant.num_positions() == 6
    actuated = {
        plant.get_joint_actuator(i).joint().name(): plant.get_joint_actuator(i).effort_limit()
        for i in plant.GetJointActuatorIndices()
    }
    assert actuated == dict(zip(ARM_JOINTS, EFFORT_LIMITS, strict=True))


def test_cylinder_mouth_frame(station: Station) -> None:
    plant = station.plant
    context = plant.CreateDefaultContext()
    arm_positions(plant, context, np.array([0.3, -1.1, 1.4, -0.5, 1.2, 2.0]))
    X_TM = plant.CalcRelativeTransform(
        context, plant.GetFrameByName("tool0"), plant.GetFrameByName("cylinder_mouth")
    )
    np.testing.assert_allclose(X_TM.translation(), [0.0, 0.0, CYLINDER_Z_RANGE[1]], atol=1e-12)
    np.testing.assert_allclose(X_TM.rotation().matrix(), np.eye(3), atol=1e-12)


def distance_to_rectangle(p_xy: np.ndarray, half_xy: np.ndarray) -> float:
    """Distance from a point to an axis-aligned rectangle centred at the origin (0 inside)."""
    return float(np.linalg.norm(np.maximum(np.abs(p_xy) - half_xy, 0.0)))


def box_corners(X_TG: RigidTransform, half: np.ndarray) -> np.ndarray:
    """The four corners of a z-prism box's cross-section at its mid-plane, in T (4 x 3)."""
    signs = [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    return np.array([X_TG @ np.array([sx * half[0], sy * half[1], 0.0]) for sx, sy in signs])


def cylinder_wall_boxes(station: Station) -> list[tuple[RigidTransform, np.ndarray]]:
    """(X_TG, half-size) of every collision box of the `cylinder` body, in tool0 (T)."""
    plant = station.plant
    inspector: SceneGraphInspector = station.scene_graph.model_inspector()
    context = plant.CreateDefaultContext()
    body_C = plant.GetBodyByName("cylinder")
    X_TC = plant.CalcRelativeTransform(context, plant.GetFrameByName("tool0"), body_C.body_frame())
    boxes = []
    for geometry_id in plant.GetCollisionGeometriesForBody(body_C):
        shape = inspector.GetShape(geometry_id)
        assert isinstance(shape, Box), "the tube wall must be boxes (no solid primitive)"
        X_CG = inspector.GetPoseInFrame(geometry_id)
        boxes.append((X_TC @ X_CG, 0.5 * np.array([shape.width(), shape.depth(), shape.height()])))
    return boxes


def test_cylinder_bore_admits_hook_bar_but_not_25mm_rod(station: Station) -> None:
    boxes = cylinder_wall_boxes(station)
    assert len(boxes) == 16
    bore_radii = []
    for X_TG, half in boxes:
        # Prisms along the tube axis (tool0 z) spanning the tube length, so the 2-D
        # cross-section decides what passes along the axis.
        np.testing.assert_allclose(X_TG.rotation().col(2), [0.0, 0.0, 1.0], atol=1e-12)
        z_lo, z_hi = X_TG.translation()[2] - half[2], X_TG.translation()[2] + half[2]
        np.testing.assert_allclose([z_lo, z_hi], CYLINDER_Z_RANGE, atol=1e-12)
        p_GAxis = X_TG.inverse() @ np.zeros(3)  # the axis point, in the box frame G
        radii = np.linalg.norm(box_corners(X_TG, half)[:, :2], axis=1)
        nearest_corner = float(np.min(radii))
        nearest_point = distance_to_rectangle(p_GAxis[:2], half[:2])
        assert nearest_point <= nearest_corner
        assert np.max(radii) < OUTER_RADIUS + 1e-3
        bore_radii.append(nearest_point)
    bore = min(bore_radii)
    assert bore > HOOK_BAR_HALF_DIAGONAL  # the 8 mm x 8 mm bar enters at any roll angle
    assert BORE_RADIUS - 1e-9 <= bore and max(bore_radii) <= 0.0115
    assert max(bore_radii) < BLOCKED_ROD_RADIUS  # every wall box stops a 25 mm rod

    # Closed ring: sorted by angle, each box's counter-clockwise inner corner touches the
    # next box, so no radial slot lets anything out sideways.
    angles = [np.arctan2(X.translation()[1], X.translation()[0]) for X, _ in boxes]
    ring = [boxes[k] for k in np.argsort(angles)]
    for k, (X_TG, half) in enumerate(ring):
        X_TN, half_N = ring[(k + 1) % len(ring)]
        ccw = [c for c in box_corners(X_TG, half) if np.cross(X_TG.translation(), c)[2] > 0]
        inner_ccw = min(ccw, key=lambda c: np.linalg.norm(c[:2]))
        p_N = X_TN.inverse() @ inner_ccw
        assert distance_to_rectangle(p_N[:2], half_N[:2]) < 1e-9


@pytest.mark.parametrize(
    ("probe", "expect_contact"),
    [
        (Box(0.008, 0.008, 0.07), False),  # trolley hook bar
        (Cylinder(BLOCKED_ROD_RADIUS, 0.07), True),
    ],
    ids=["8mm_bar", "25mm_rod"],
)
def test_probe_along_bore_through_drake_collision_query(probe: Shape, expect_contact: bool) -> None:
    # Same check as above, end to end through SceneGraph: a probe anchored in the world along
    # the tube axis (centred at the tube's middle, rolled 10 deg) at a generic arm pose.
    q = np.array([0.4, -1.2, 1.5, -1.9, -1.4, 0.7])
    X_WT = RigidTransform(dh_forward_kinematics(q))
    X_TP = RigidTransform(RotationMatrix.MakeZRotation(np.radians(10.0)), [0.0, 0.0, 0.125])
    station = build_station(probe, X_WT @ X_TP)
    context = station.diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    arm_positions(station.plant, plant_context, q)
    query_object: QueryObject = station.plant.get_geometry_query_input_port().Eval(plant_context)
    inspector = query_object.inspector()
    cylinder_ids = set(
        station.plant.GetCollisionGeometriesForBody(station.plant.GetBodyByName("cylinder"))
    )
    touched = set()
    for pair in query_object.ComputePointPairPenetration():
        touched |= {pair.id_A, pair.id_B}
    names = {inspector.GetName(g) for g in touched}
    assert bool(touched & cylinder_ids) == expect_contact, names
    if not expect_contact:
        assert not touched, names  # the bar also clears the fingers and palm


def robot_collision_ids(station: Station) -> list[GeometryId]:
    inspector = station.scene_graph.model_inspector()
    return [
        g
        for g in inspector.GetAllGeometryIds(Role.kProximity)
        if station.plant.GetBodyFromFrameId(inspector.GetFrameId(g)).model_instance()
        == station.model
    ]


def test_robot_self_collision_is_filtered(station: Station) -> None:
    inspector = station.scene_graph.model_inspector()
    ids = robot_collision_ids(station)
    assert len(ids) > 20
    for i, id_A in enumerate(ids):
        for id_B in ids[i + 1 :]:
            assert inspector.CollisionFiltered(id_A, id_B), (
                inspector.GetName(id_A),
                inspector.GetName(id_B),
            )

    context = station.diagram.CreateDefaultContext()
    plant_context = station.plant.GetMyContextFromRoot(context)
    query_object: QueryObject = station.plant.get_geometry_query_input_port().Eval(plant_context)
    assert query_object.ComputePointPairPenetration() == []

    # Not vacuous: with the filters lifted (in this context only), the model's overlapping
    # housings and the fingers clamping the tube do produce contacts.
    scene_graph_context = station.scene_graph.GetMyMutableContextFromRoot(context)
    station.scene_graph.collision_filter_manager(scene_graph_context).Apply(
        CollisionFilterDeclaration().AllowWithin(GeometrySet(ids))
    )
    query_object = station.plant.get_geometry_query_input_port().Eval(plant_context)
    assert len(query_object.ComputePointPairPenetration()) > 0
