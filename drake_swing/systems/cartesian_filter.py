"""Online Cartesian trajectory filter (paper 4.3): ruckig, the open successor of Reflexxes.

The desired end-effector pose X_WE_desired (eq. 35) carries the particle filter's small
estimation noise, and jumps a little at each new estimate (35 Hz). The filter turns it into a
jerk-limited motion at the robot rate. Each period T, in coordinates c = (r, p) (below), ruckig's
velocity interface plans the time-optimal jerk-limited motion from the filter's state
(c, c_dot, c_ddot) to the target velocity and acceleration

    c_dot_target  = c_dot_desired + K (c_desired - c),    c_ddot_target = c_ddot_desired,

and the filter advances one period along it. The feed-forward c_dot_desired, c_ddot_desired
comes from the trajectory source, which differentiates the desired pose through the pendulum
model (the same estimate, so it carries no estimation noise): with it the filter tracks a
swinging trolley with no lag, while the low position gain K (1/s) passes position noise only
below K / (2 pi) Hz. ruckig's limits keep velocity, acceleration and jerk within the robot's
Cartesian limits; the target velocity is capped at the velocity limit, as ruckig requires.

Feed-forward bias. The feed-forward is trusted for the motion, not for its mean: the
particle filter's rate estimate of a trolley at rest is biased by a few tenths of a degree per
second while its angles do not drift (issue 11: in both models, whatever theta, at 1000 and
4000 particles alike), so the feed-forward says the reference moves and the reference does
not. Through the position loop alone a feed-forward bias b leaves the steady offset b / K (0.4
deg/s at 0.45 m below the pivot: 0.6 mm). So the filter compares the feed-forward with the
reference's own motion, per period

    d_k = (V_k + V_k-1) / 2 - [log(R_k R_k-1^T), p_k - p_k-1] / T           (trapezoid, in W)

low-passes it, b_k = b_k-1 + T / (tau + T) (d_k - b_k-1) with tau = `FEED_FORWARD_BIAS_TAU_S`,
and uses V - b: the feed-forward above 1 / (2 pi tau), the reference's own velocity below.
For a consistent feed-forward d is zero to O(T^2) and b carries only the reference's noise
divided by tau; a step of the reference is followed with an overshoot of ~1 / (K tau) of it.

Coordinates: the position p_WE and a rotation vector r with R_WE = R_ref exp(r) about a
reference R_ref, the orientation of the initial pose X_WE_initial, where the filter starts at
rest. For the small r of a loading motion (a few degrees) r_dot = R_ref^T omega_W to first
order, which is how the angular feed-forward is mapped. If |r| exceeds 0.5 rad the filter
re-anchors R_ref (R_ref <- R_ref exp(r), r <- 0, rates kept), so r never nears its singularity.
"""

from dataclasses import dataclass, field

import numpy as np
import ruckig
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from drake_swing.math.so3 import so3_exp, so3_log

_REANCHOR_RAD = 0.5
FEED_FORWARD_BIAS_TAU_S = 2.0  # s, low-pass of the feed-forward's bias (module docstring)


@dataclass
class CartesianFilterConfig:
    """Limits per axis as [translation, rotation] (m/s, m/s^2, m/s^3 and rad/s, rad/s^2,
    rad/s^3) and the gain on the position error of the velocity-interface tracking."""

    # The swing needs < 1 m/s^2 and < 1 rad/s^2 at a hook. These accelerations keep a transient
    # (a retreat reversing the motion) within what the UR5 controller accepts at the joints
    # (drake_swing.systems.command_limits), which 5 m/s^2 and 10 rad/s^2 did not (a wrist at
    # 31.8 rad/s^2). The jerk limits set how much estimation noise passes (tests).
    max_velocity: list[float] = field(default_factory=lambda: [0.5, 1.0])
    max_acceleration: list[float] = field(default_factory=lambda: [2.5, 4.0])
    max_jerk: list[float] = field(default_factory=lambda: [400.0, 800.0])
    position_gain: float = 5.0  # 1/s

    def validate(self) -> None:
        """Raises ValueError starting with the name of the first bad field."""
        for name in ("max_velocity", "max_acceleration", "max_jerk"):
            values = getattr(self, name)
            if len(values) != 2 or not all(np.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"{name} = {values}: needs two finite values > 0 "
                                 "[translation, rotation]")
        if not (np.isfinite(self.position_gain) and self.position_gain > 0):
            raise ValueError(f"position_gain = {self.position_gain!r}: must be > 0 1/s")

    def vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-coordinate limits in the filter's order: rotation vector (3), then position (3)."""
        return tuple(np.array([v[1]] * 3 + [v[0]] * 3) for v in
                     (self.max_velocity, self.max_acceleration, self.max_jerk))


# Discrete state layout: c (6), c_dot (6), c_ddot (6), R_ref (9); the previous period's input
# (R_WE 9, p_WE 3, V_WE 6), the feed-forward's bias in W (6) and whether that input is set (1).
_C, _CD, _CDD, _RREF = slice(0, 6), slice(6, 12), slice(12, 18), slice(18, 27)
_PREV_R, _PREV_P, _PREV_V, _BIAS, _HAVE_PREV = (slice(27, 36), slice(36, 39), slice(39, 45),
                                                slice(45, 51), 51)


class CartesianFilter(LeafSystem):
    """Jerk-limited online filtering of the desired end-effector pose (module docstring).

    .. pydrake_system::

        name: CartesianFilter
        input_ports:
        - X_WE_desired
        - V_WE_desired
        - A_WE_desired
        output_ports:
        - X_WE_filtered
        - c_dot_filtered

    Inputs are sampled every ``period_s``: ``X_WE_desired`` (RigidTransform) and its spatial
    velocity and acceleration in W, ``V_WE_desired`` = [omega, v] (6), ``A_WE_desired`` =
    [alpha, a] (6). ``X_WE_filtered`` (RigidTransform) is the filtered pose and
    ``c_dot_filtered`` (6) the rate of the filter's coordinates c = [r, p] (r: rotation vector
    from the reference orientation R_ref, p: position in W): [r_dot, v], not a spatial velocity.
    """

    def __init__(self, period_s: float, config: CartesianFilterConfig,
                 X_WE_initial: RigidTransform) -> None:
        super().__init__()
        try:
            config.validate()
        except ValueError as e:
            raise ValueError(f"CartesianFilter: {e}") from e
        self._period = period_s
        self._gain = config.position_gain
        self._v_max, self._a_max, self._j_max = config.vectors()
        self.DeclareAbstractInputPort("X_WE_desired", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorInputPort("V_WE_desired", 6)
        self.DeclareVectorInputPort("A_WE_desired", 6)
        self._state = self.DeclareDiscreteState(self.rest_state(X_WE_initial))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "X_WE_filtered", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("c_dot_filtered", 6, self._calc_rate,
                                     prerequisites_of_calc={self.xd_ticket()})

    @classmethod
    def rest_state(cls, X_WE: RigidTransform) -> np.ndarray:
        """The discrete state of the filter at rest at X_WE (R_ref = its orientation)."""
        c = cls._coordinates(X_WE, X_WE.rotation())
        return np.r_[c, np.zeros(12), X_WE.rotation().matrix().ravel(),
                     np.eye(3).ravel(), np.zeros(3 + 6 + 6), 0.0]

    @staticmethod
    def _coordinates(X: RigidTransform, R_ref: RotationMatrix) -> np.ndarray:
        return np.concatenate((so3_log(R_ref.inverse() @ X.rotation()), X.translation()))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        s = context.get_discrete_state(self._state).value().copy()
        R_ref = RotationMatrix(s[_RREF].reshape(3, 3))
        if np.linalg.norm(s[_C][:3]) > _REANCHOR_RAD:
            R_ref = R_ref @ so3_exp(s[_C][:3])
            s[_C][:3] = 0.0
            s[_RREF] = R_ref.matrix().ravel()
        R_refT = R_ref.inverse().matrix()
        X_desired = self.get_input_port(0).Eval(context)
        c_desired = self._coordinates(X_desired, R_ref)
        V, A = self.get_input_port(1).Eval(context), self.get_input_port(2).Eval(context)
        s[_BIAS] = self._feed_forward_bias(s, X_desired, V)
        V_ff = V - s[_BIAS]
        cd_ff = np.concatenate((R_refT @ V_ff[:3], V_ff[3:]))
        cdd_ff = np.concatenate((R_refT @ A[:3], A[3:]))
        inp = ruckig.InputParameter(6)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position, inp.current_velocity = s[_C].tolist(), s[_CD].tolist()
        inp.current_acceleration = s[_CDD].tolist()
        v_target = np.clip(cd_ff + self._gain * (c_desired - s[_C]), -self._v_max, self._v_max)
        inp.target_velocity = v_target.tolist()
        inp.target_acceleration = np.clip(cdd_ff, -self._a_max, self._a_max).tolist()
        inp.max_velocity = self._v_max.tolist()
        inp.max_acceleration, inp.max_jerk = self._a_max.tolist(), self._j_max.tolist()
        inp.synchronization = ruckig.Synchronization.No
        trajectory = ruckig.Trajectory(6)
        # A fresh calculator per period: ruckig then holds nothing between calls (the state is
        # in the Context), and no binding object outlives the diagram.
        result = ruckig.Ruckig(6).calculate(inp, trajectory)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise RuntimeError(f"CartesianFilter: ruckig failed ({result}) at t = "
                               f"{context.get_time():.3f} s for target {c_desired}")
        s[_C], s[_CD], s[_CDD] = trajectory.at_time(self._period)
        discrete_state.set_value(s)

    def _feed_forward_bias(self, s: np.ndarray, X_desired: RigidTransform, V: np.ndarray
                           ) -> np.ndarray:
        """b_k of the module docstring; records this period's input in `s` for the next."""
        bias = s[_BIAS].copy()
        R = X_desired.rotation()
        if s[_HAVE_PREV] > 0.5:
            R_prev = RotationMatrix(s[_PREV_R].reshape(3, 3))
            moved = np.concatenate((so3_log(R @ R_prev.inverse()),
                                    X_desired.translation() - s[_PREV_P])) / self._period
            d = 0.5 * (V + s[_PREV_V]) - moved
            bias += self._period / (FEED_FORWARD_BIAS_TAU_S + self._period) * (d - bias)
        s[_PREV_R], s[_PREV_P] = R.matrix().ravel(), X_desired.translation()
        s[_PREV_V], s[_HAVE_PREV] = V, 1.0
        return bias

    def _calc_pose(self, context: Context, output: AbstractValue) -> None:
        s = context.get_discrete_state(self._state).value()
        R_ref = RotationMatrix(s[_RREF].reshape(3, 3))
        output.set_value(RigidTransform(R_ref @ so3_exp(s[_C][:3]), s[_C][3:]))

    def _calc_rate(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).value()[_CD])
