"""The damped differential IK (drake_swing.systems.damped_ik)."""

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator

from drake_swing.scenario import load_scenario
from drake_swing.stations.ur5 import TOOL_FRAME, make_control_plant, tool_pose
from drake_swing.systems.damped_ik import (
    DampedDifferentialIk,
    DampingConfig,
    smallest_singular_value,
)

PERIOD = 0.008
V_MAX = np.full(6, 2.0)
A_MAX = np.full(6, 15.0)
HOME = np.radians(load_scenario().robot.home_q_deg)
# Envelope trial 5 of seed 0 drove the exact inverse to this pose, 0.3 s from sigma_min 0.024.
NEAR_SINGULAR = np.radians([81.6, -42.3, -100.7, -37.2, 36.2, -10.3])


def _dut(free_roll: bool = False):
    """The IK with the whole 6-row task (free_roll: the roll about the bore left out)."""
    plant = make_control_plant(load_scenario())
    return plant, DampedDifferentialIk(plant, TOOL_FRAME, PERIOD, V_MAX, A_MAX,
                                       plant.GetPositionLowerLimits(),
                                       plant.GetPositionUpperLimits(),
                                       DampingConfig(free_roll=free_roll))


def _simulated(q0, free_roll: bool = False):
    """The dut at rest at q0 in a Simulator: (plant, dut, simulator, dut's context)."""
    plant, dut = _dut(free_roll)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.set_positions(context, q0)
    return plant, dut, simulator, context


def _jacobian(plant, q):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.CalcJacobianSpatialVelocity(
        context, JacobianWrtVariable.kV, plant.GetFrameByName(TOOL_FRAME), np.zeros(3),
        plant.world_frame(), plant.world_frame())


def test_away_from_singularities_it_is_the_exact_inverse():
    plant, dut = _dut()
    assert smallest_singular_value(plant, TOOL_FRAME, HOME) > 0.15
    X = tool_pose(plant, HOME)
    target = RigidTransform(X.rotation(), X.translation() + [0.002, -0.001, 0.001])
    v = dut.joint_velocity(HOME, target)
    V = np.r_[0.0, 0.0, 0.0, 0.002, -0.001, 0.001] / PERIOD
    np.testing.assert_allclose(v, np.linalg.solve(_jacobian(plant, HOME), V), rtol=1e-9,
                               atol=1e-12)


def test_near_a_singularity_the_joint_speed_stays_bounded():
    """Asked to move along the Jacobian's weakest direction, the exact inverse needs joint
    speeds of 1 / sigma_min; the damped one moves the tool less instead."""
    plant, dut = _dut()
    q = np.radians([75.3, -43.7, -100.6, -36.0, 42.6, -10.3])  # sigma_min 0.008 on the way
    J = _jacobian(plant, q)
    U, sigma, _ = np.linalg.svd(J)
    assert sigma[-1] < 0.01
    V = 0.05 * U[:, -1]  # 5 cm/s (or rad/s) along the weak direction
    exact = np.linalg.solve(J, V)
    X = tool_pose(plant, q)
    from pydrake.math import RotationMatrix

    from drake_swing.math.so3 import so3_exp

    target = RigidTransform(RotationMatrix(so3_exp(PERIOD * V[:3]) @ X.rotation().matrix()),
                            X.translation() + PERIOD * V[3:])
    damped = dut.joint_velocity(q, target)
    print(f"\nsigma_min {sigma[-1]:.4f}: exact inverse {np.abs(exact).max():.2f} rad/s, damped "
          f"{np.abs(damped).max():.3f} rad/s")
    assert np.abs(exact).max() > V_MAX[0]  # 4.3 rad/s: past the limit
    assert np.abs(damped).max() < 0.1 * np.abs(exact).max()


def test_dut_follows_a_moving_pose_and_is_not_drawn_into_the_singularity():
    plant, dut, simulator, context = _simulated(HOME)
    X0 = tool_pose(plant, HOME)
    for k in range(1, 126):  # 1 s: 5 cm along x at 5 cm/s
        target = RigidTransform(X0.rotation(), X0.translation() + [0.05 * k / 125, 0.0, 0.0])
        dut.get_input_port(0).FixValue(context, target)
        simulator.AdvanceTo(k * PERIOD)
    q = dut.get_output_port(0).Eval(context)
    np.testing.assert_allclose(tool_pose(plant, q).translation(), target.translation(),
                               atol=1e-4)
    # From next to the singularity, a target beyond it: the joints stay within their limit and
    # sigma_min does not go to zero.
    dut.set_positions(context, NEAR_SINGULAR + np.radians([-6.0, 0, 0, 0, 6.0, 0]))
    X = tool_pose(plant, NEAR_SINGULAR)
    dut.get_input_port(0).FixValue(context, X)
    q_before = dut.get_output_port(0).Eval(context).copy()
    simulator.AdvanceTo(context.get_time() + 0.5)
    q = dut.get_output_port(0).Eval(context)
    assert np.all(np.abs(q - q_before) <= 0.5 * V_MAX + 1e-9)
    assert smallest_singular_value(plant, TOOL_FRAME, q) > 0.005


def test_the_joints_accelerate_within_the_limit():
    """A 10 cm jump of the target: the joints' speed ramps up at most A_MAX * T a period."""
    plant, dut, simulator, context = _simulated(HOME)
    X0 = tool_pose(plant, HOME)
    dut.get_input_port(0).FixValue(context, RigidTransform(X0.rotation(),
                                                           X0.translation() + [0.1, 0, 0]))
    qs = [HOME]
    for k in range(1, 40):
        simulator.AdvanceTo(k * PERIOD)
        qs.append(dut.get_output_port(0).Eval(context).copy())
    v = np.diff(qs, axis=0) / PERIOD
    a = np.diff(np.vstack([np.zeros(6), v]), axis=0) / PERIOD
    assert np.abs(v).max() <= V_MAX[0] + 1e-9
    assert np.abs(a).max() <= A_MAX[0] + 1e-6


def test_a_joint_slows_down_before_its_end_of_travel():
    """Wrist 3 driven towards its limit (as in envelope trial 22, at 360 deg): it arrives at
    rest instead of being clipped there at speed (a jump the UR5 refuses)."""
    q0 = HOME.copy()
    q0[5] = make_control_plant(load_scenario()).GetPositionUpperLimits()[5] - 0.05
    plant, dut, simulator, context = _simulated(q0)
    X0 = tool_pose(plant, q0)
    from pydrake.math import RotationMatrix

    q_log = [q0]
    for k in range(1, 60):  # roll the tool about its own axis at 1 rad/s, past the limit
        roll = RotationMatrix.MakeZRotation(1.0 * k * PERIOD)
        dut.get_input_port(0).FixValue(context, RigidTransform(X0.rotation() @ roll,
                                                               X0.translation()))
        simulator.AdvanceTo(k * PERIOD)
        q_log.append(np.array(dut.get_output_port(0).Eval(context)))
    v = np.diff(q_log, axis=0) / PERIOD
    a = np.diff(np.vstack([np.zeros(6), v]), axis=0) / PERIOD
    print(f"\nwrist 3 peak speed {np.abs(v[:, 5]).max():.2f} rad/s, last {v[-1, 5]:.4f} rad/s, "
          f"{plant.GetPositionUpperLimits()[5] - q_log[-1][5]:.2e} rad from its limit")
    assert q_log[-1][5] <= plant.GetPositionUpperLimits()[5] + 1e-12
    assert np.abs(a).max() <= A_MAX[0] + 1e-6  # no period's speed change beyond the limit
    assert abs(v[-1, 5]) < 0.05  # at rest at the limit


def test_with_free_roll_wrist_3_holds_and_the_mouth_and_bore_follow():
    """The tube is round: a target rolled about the bore moves no joint, and a target moved
    and tilted is followed by the mouth and the bore axis with wrist 3 where it was."""
    from pydrake.math import RotationMatrix

    plant, dut = _dut(free_roll=True)
    X = tool_pose(plant, HOME)
    rolled = RigidTransform(X.rotation() @ RotationMatrix.MakeZRotation(0.3), X.translation())
    np.testing.assert_allclose(dut.joint_velocity(HOME, rolled), 0.0, atol=1e-9)
    plant, dut, simulator, context = _simulated(HOME, free_roll=True)
    target = RigidTransform(X.rotation() @ RotationMatrix.MakeXRotation(0.1)
                            @ RotationMatrix.MakeZRotation(1.0),
                            X.translation() + [0.03, -0.02, 0.01])
    dut.get_input_port(0).FixValue(context, target)
    simulator.AdvanceTo(1.5)
    q = dut.get_output_port(0).Eval(context)
    X_q = tool_pose(plant, q)
    np.testing.assert_allclose(X_q.translation(), target.translation(), atol=1e-5)
    bore, bore_target = X_q.rotation().matrix()[:, 2], target.rotation().matrix()[:, 2]
    assert np.degrees(np.arccos(min(1.0, bore @ bore_target))) < 0.01
    assert abs(q[5] - HOME[5]) < 1e-12  # wrist 3: the roll alone, never moved
