r"""Differential IK with singularity-robust damping: the joints that follow the filtered pose.

Why not Drake's `DifferentialInverseKinematicsIntegrator` alone. Its QP follows the commanded
spatial velocity exactly in direction (J v = alpha V) and so, near a singularity, by joint
velocities that grow as 1 / sigma_min. Following a trolley turned on its hook, the UR5 with the
long tube runs into its shoulder singularity (the wrist over the base's axis): envelope trial
5 of seed 0, 3.9 s after the go, drove base and wrist 2 at the 2 rad/s limit towards it, the
smallest singular value of the tool's Jacobian fell from 0.19 to 0.000 in 0.3 s, the IK
reported "stuck" and chattered there, and the joint limiter stopped the robot. Resolved-rate
control with the exact inverse is attracted by singularities; damped least squares is not.

Each period T, with X = FK(q) the tool pose of the integrated joints q (open loop: the servo
tracks q) and X_d the filtered pose,

    V = [log(R_d R^T); p_d - p] / T                      (the motion to X_d in one period)
    J = U diag(sigma) W^T                                 (tool Jacobian at q, in W)
    v = W diag(sigma / (sigma^2 + lambda^2)) U^T V,
    lambda^2 = lambda_max^2 (1 - (sigma_min / eps)^2) for sigma_min < eps, else 0,

(Nakamura and Hanafusa's damped least squares with Maciejewski's adaptive damping), scaled as
a whole to the joint velocity limit and to the speed from which each joint can still stop
before its end of travel, its change from the last period's v scaled as a whole to
the acceleration limit (the damping switching in and out must not jerk the joints: the joint
limiter stopped the robot on that), q <- q + T v within the joint range. Away from
singularities (sigma_min >= eps) it is the exact inverse, the same as Drake's; near one, the
tool lags its reference along the weak direction instead of the joints running away, and the
lag is what the estimate monitor's clearance check and the tool-error metric see.

Free roll (`free_roll`, off by default). The tube is round and its mouth lies on wrist 3's
axis (ur5.urdf), so the roll about the bore moves nothing the program cares about: the task is
then the other five rows, J and V projected onto the tool's x and y axes for the rotation
(the bore's error taken as the rotation turning z onto z_d) and kept whole for the position.
Wrist 3's column projects to zero and the minimum-norm solution leaves it where it is.
Tracking the roll too wound wrist 3 to its -360 deg end of travel following a trolley turning
on its hook (fault trial 1 of seed 0, with the go at 21 s): the braking then stopped every
joint with the tube 60 mm in front of the swinging hook. But as the default it turned the
blackout fault's trial 2, a robot lagging 33-40 mm in its retried insertion, from a retreat
that cleared the hook by 2.9 mm into one that touched it (-1.7 mm), and envelope trial 5 from
loaded to aborted (README "The tube's roll"), so it stays an option until it is understood.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from drake_swing.math.so3 import so3_log


@dataclass(frozen=True)
class DampingConfig:
    """The damping of `DampedDifferentialIk` (module docstring)."""

    # sigma_min below which the damping starts: the UR5 with the tube has 0.18-0.19 at home
    # and at the stand-off, and ran away from 0.1 down.
    singular_value_threshold: float = 0.1
    max_damping: float = 0.1  # lambda_max (the Jacobian's mixed units: rad and m)
    free_roll: bool = False  # the roll about the bore is not a task (module docstring)


class DampedDifferentialIk(LeafSystem):
    """Joint positions that follow a tool pose by damped least squares (module docstring).

    .. pydrake_system::

        name: DampedDifferentialIk
        input_ports:
        - X_WE_desired
        output_ports:
        - joint_positions

    ``X_WE_desired`` is the tool frame's desired pose in W (a RigidTransform), ``joint_positions``
    (6) the integrated joints q, updated every `period_s`.
    """

    def __init__(self, plant: MultibodyPlant, tool_frame: str, period_s: float,
                 velocity_limit_rad_s: np.ndarray, acceleration_limit_rad_s2: np.ndarray,
                 q_lower: np.ndarray, q_upper: np.ndarray,
                 config: DampingConfig | None = None) -> None:
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._tool = plant.GetFrameByName(tool_frame)
        self._period = period_s
        self._v_max = np.asarray(velocity_limit_rad_s, dtype=float)
        self._a_max = np.asarray(acceleration_limit_rad_s2, dtype=float)
        self._q_lower, self._q_upper = np.asarray(q_lower, float), np.asarray(q_upper, float)
        self._config = config or DampingConfig()
        n = plant.num_positions()
        self.DeclareAbstractInputPort("X_WE_desired", AbstractValue.Make(RigidTransform()))
        self._q = self.DeclareDiscreteState(n)
        self._v = self.DeclareDiscreteState(n)  # the last period's joint velocity
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "joint_positions", n,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._q).value()),
            prerequisites_of_calc={self.xd_ticket()})

    def set_positions(self, context: Context, q: np.ndarray) -> None:
        """Sets q, at rest."""
        context.get_mutable_discrete_state(self._q).SetFromVector(q)
        context.get_mutable_discrete_state(self._v).SetFromVector(np.zeros(len(q)))

    def joint_velocity(self, q: np.ndarray, X_WE_desired: RigidTransform,
                       v_previous: np.ndarray | None = None) -> np.ndarray:
        """v of the module docstring at q towards X_WE_desired, within the velocity limit and
        (given the last period's `v_previous`) the acceleration limit."""
        self._plant.SetPositions(self._plant_context, q)
        X = self._tool.CalcPoseInWorld(self._plant_context)
        V = np.concatenate((so3_log(X_WE_desired.rotation() @ X.rotation().inverse()),
                            X_WE_desired.translation() - X.translation())) / self._period
        J = self._plant.CalcJacobianSpatialVelocity(
            self._plant_context, JacobianWrtVariable.kV, self._tool, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())
        if self._config.free_roll:
            J, V = _without_roll(X, X_WE_desired, J, V, self._period)
        U, sigma, Wt = np.linalg.svd(J, full_matrices=False)
        eps, lam = self._config.singular_value_threshold, self._config.max_damping
        damping = lam**2 * max(0.0, 1.0 - (sigma[-1] / eps) ** 2)
        v = Wt.T @ ((sigma / (sigma**2 + damping)) * (U.T @ V))
        # Each joint no faster than it can stop from before its end of travel: clipped at the
        # limit instead, its speed fell to zero in one period (envelope trial 22: wrist 3 at
        # 360 deg, -81 rad/s^2, a protective stop).
        # (The speed from which braking at half the limit, a period at a time, stops at the
        # end: the discrete v^2 = 2 a d, as the joint limiter brakes.)
        room = np.maximum(np.where(v > 0.0, self._q_upper - q, q - self._q_lower), 0.0)
        a_b, T = 0.5 * self._a_max, self._period
        v_stop = np.sqrt((0.5 * a_b * T) ** 2 + 2.0 * a_b * room) - 0.5 * a_b * T
        v_max = np.minimum(self._v_max, v_stop)
        over = float(np.max(np.abs(v) / np.maximum(v_max, 1e-12)))
        v = v / over if over > 1.0 else v
        if v_previous is None:
            return v
        change = v - v_previous
        over = float(np.max(np.abs(change) / (self._a_max * self._period)))
        return v_previous + change / over if over > 1.0 else v

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        q = context.get_discrete_state(self._q).value()
        v = self.joint_velocity(q, self.get_input_port(0).Eval(context),
                                context.get_discrete_state(self._v).value())
        q_next = np.clip(q + self._period * v, self._q_lower, self._q_upper)
        discrete_state.get_mutable_vector(self._q).SetFromVector(q_next)
        discrete_state.get_mutable_vector(self._v).SetFromVector((q_next - q) / self._period)


def _without_roll(X_WE: RigidTransform, X_WE_desired: RigidTransform, J: np.ndarray,
                  V: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The task's rows without the roll about the tool's z axis (module docstring). The
    rotation to make is the one that turns the bore onto the desired bore (about z x z_d):
    the log of R_d R^T, projected, mixes a large roll into it and stalls short of the target."""
    R = X_WE.rotation().matrix()
    z, z_d = R[:, 2], X_WE_desired.rotation().matrix()[:, 2]
    axis = np.cross(z, z_d)
    s = np.linalg.norm(axis)
    w = np.zeros(3) if s < 1e-15 else axis * (np.arctan2(s, z @ z_d) / s)
    P = np.zeros((5, 6))
    P[:2, :3] = R[:, :2].T
    P[2:, 3:] = np.eye(3)
    return P @ J, np.concatenate((R[:, :2].T @ w / period_s, V[3:]))


def smallest_singular_value(plant: MultibodyPlant, tool_frame: str, q: np.ndarray) -> float:
    """sigma_min of the tool's spatial Jacobian in W at q (the distance to a singularity)."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV,
                                          plant.GetFrameByName(tool_frame), np.zeros(3),
                                          plant.world_frame(), plant.world_frame())
    return float(np.linalg.svd(J, compute_uv=False)[-1])
