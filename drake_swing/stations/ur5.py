"""The UR5 of the loading station: its model, base pose and tool frame, added in one place.

The simulated world, the controller's plant, the calibration's forward kinematics and the
rendered calibration set all load the arm through `add_ur5`, so the model URL, the base frame
and the scenario's base pose cannot drift apart.
"""

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from drake_swing.resources import add_package
from drake_swing.scenario import Scenario
from drake_swing.systems.command_limits import UR5_JOINT_SPEED_RAD_S, CommandLimits

UR5_URL = "package://drake_swing/ur5/ur5.urdf"
UR5_BASE = "base_link"
TOOL_FRAME = "cylinder_mouth"  # on the bore's axis at the tube's open face
BORE_RADIUS_M = 0.011  # the carried tube: 22 mm bore, 40 mm outer diameter (ur5.urdf)


def robot_base_pose(scenario: Scenario) -> RigidTransform:
    """X_WR: the UR5 base in W, from `robot.p_WR` and `robot.yaw_WR_deg`."""
    r = scenario.robot
    return RigidTransform(RotationMatrix.MakeZRotation(np.radians(r.yaw_WR_deg)), r.p_WR)


def add_ur5(plant: MultibodyPlant, X_WR: RigidTransform | None = None,
            parser: Parser | None = None) -> ModelInstanceIndex:
    """Adds the UR5 model to `plant` with its base welded at X_WR (default: at W)."""
    parser = parser or Parser(plant)
    add_package(parser.package_map())
    robot = parser.AddModels(url=UR5_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(UR5_BASE, robot),
                     X_WR or RigidTransform())
    return robot


def make_control_plant(scenario: Scenario) -> MultibodyPlant:
    """The UR5 alone, base where the scenario puts it: the model the controller uses."""
    plant = MultibodyPlant(0.0)
    add_ur5(plant, robot_base_pose(scenario))
    plant.Finalize()
    return plant


def tool_pose(plant: MultibodyPlant, q: np.ndarray) -> RigidTransform:
    """X_WE of the tool frame at joint positions q."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.GetFrameByName(TOOL_FRAME).CalcPoseInWorld(context)


def command_limits(scenario: Scenario) -> CommandLimits:
    """The limits every joint command of `scenario` must keep, live and simulated: the servo
    period, a UR5's joint range and acceleration limit, and 1.5x the IK's joint speed (at most
    the UR5's)."""
    v = min(1.5 * scenario.control.differential_ik.joint_velocity_limit_rad_s,
            UR5_JOINT_SPEED_RAD_S)
    return CommandLimits(period_s=scenario.robot.servo.period_s, velocity_limit_rad_s=(v,) * 6)
