"""The trajectory source of Figure 3: the Figure 6 program, mapped through the predicted pose.

Step 1 (t < start_s): the end effector holds its home pose X_WE_home while theta is estimated.
Step 2 (t = start_s): tracking starts; the end effector's pose in the trolley frame at that
instant, X_BE_start = X_WB(start)^-1 X_WE_home, is recorded, so the reference is continuous.
Steps 3-4: X_BE(t) from drake_swing.control.trajectory.LoadingProgram (eq. 33, 34, 36), and

    X_WE_desired(t) = X_WB(t) X_BE(t)                                            (eq. 35)

with X_WB(t) from the predicted trolley state (drake_swing.systems.predictor). Both factors are
evaluated `lookahead_s` ahead, the predictor's look-ahead, so the robot, which responds that
much later, arrives where the reference is at that time. The velocity and
acceleration feed-forward for the Cartesian filter are central differences over +-h of the same
construction, with the trolley angles taken along the model's own motion,
phi(t + tau) = phi + tau phi_dot + tau^2 / 2 phi_ddot (phi_ddot from eq. 13/17 at the predicted
state), so they carry no estimation noise of their own.

T1 and T2 (eq. 33) are built from a loading hook of the trolley model: the bore axis on the hook
axis pointing from the hook's tip to its root, T1 `standoff_m` in front of the tip, T2 with the
hook `insertion_m` deep in the bore.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from drake_swing.control.trajectory import LoadingProgram
from drake_swing.estimation import pendulum
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.so3 import so3_log
from drake_swing.math.trolley import Bar

_H = 0.002  # s, the central-difference step of the feed-forward


@dataclass
class ProgramConfig:
    """The robot program of Figure 6 (module docstring)."""

    start_s: float = 10.0  # step 2: tracking starts (t = 0 of eq. 36)
    hook: str = "hook_ur"  # which loading hook of models/trolley/trolley.yaml
    standoff_m: float = 0.06  # T1: bore mouth this far in front of the hook tip
    insertion_m: float = 0.04  # T2: hook this deep in the bore
    t_approach_s: float = 15.0  # step 3 (paper: 15 s)
    t_move_s: float = 5.0  # eq. 36 (paper: 5 s)
    t_hold_s: float = 5.0  # eq. 36 (paper: 5 s)
    steepness: float = 10.0  # k of the logistic beta (eq. 34)


def hook_poses(hook: Bar, standoff_m: float, insertion_m: float
               ) -> tuple[RigidTransform, RigidTransform]:
    """T1 (in front of the hook) and T2 (hook in the bore) of the end-effector frame in B."""
    z = (hook.p_B - hook.q_B) / hook.length  # tip -> root: the bore's axis into the part
    x = np.cross([0.0, 0.0, 1.0], z)
    if np.linalg.norm(x) < 1e-6:
        raise ValueError(f"hook {hook.name} is vertical: no loading direction")
    x /= np.linalg.norm(x)
    R_BE = RotationMatrix(np.column_stack([x, np.cross(z, x), z]))
    return (RigidTransform(R_BE, hook.q_B - standoff_m * z),
            RigidTransform(R_BE, hook.q_B + insertion_m * z))


@dataclass(frozen=True)
class ProgramSetup:
    program: LoadingProgram
    start_s: float
    T1: RigidTransform
    T2: RigidTransform
    steepness: float
    X_WE_home: RigidTransform
    p_WP: np.ndarray


class TrajectorySource(LeafSystem):
    """Desired end-effector motion at the robot rate (module docstring).

    .. pydrake_system::

        name: TrajectorySource
        input_ports:
        - x_predicted
        - theta
        output_ports:
        - X_WE_desired
        - V_WE_desired
        - A_WE_desired
        - program

    ``x_predicted`` (6) and ``theta`` (3) come from the predictor and the estimator.
    ``V_WE_desired`` = [omega, v] and ``A_WE_desired`` = [alpha, a] (6) are in W. ``program``
    (3) = [step (1-4, 5 after the program), s of eq. 36, 1 while in step 4].
    """

    def __init__(self, setup: ProgramSetup, period_s: float, lookahead_s: float) -> None:
        super().__init__()
        self._setup = setup
        self._lookahead = lookahead_s
        self.DeclareVectorInputPort("x_predicted", 6)
        self.DeclareVectorInputPort("theta", 3)
        # X_BE_start as [R (9), p (3)], NaN until tracking starts.
        self._start = self.DeclareDiscreteState(np.full(12, np.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        deps = {self.xd_ticket(), self.time_ticket(), self.all_input_ports_ticket()}
        self.DeclareAbstractOutputPort(
            "X_WE_desired", lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(self._poses(c)[1]), prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("V_WE_desired", 6, self._calc_velocity,
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("A_WE_desired", 6, self._calc_acceleration,
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("program", 3, self._calc_program,
                                     prerequisites_of_calc={self.time_ticket()})

    def _X_WB(self, context: Context, tau: float) -> RigidTransform:
        x = self.get_input_port(0).Eval(context)
        theta = self.get_input_port(1).Eval(context)
        phi_ddot = pendulum.derivatives(x, theta)[3:]
        phi = x[:3] + tau * x[3:] + 0.5 * tau * tau * phi_ddot
        return RigidTransform(RotationMatrix(rotation_xyz(phi)), self._setup.p_WP)

    def X_BE_start(self, context: Context) -> RigidTransform | None:
        """The end effector's pose in B recorded when tracking started (None before)."""
        v = context.get_discrete_state(self._start).value()
        if np.isnan(v[0]):
            return None
        return RigidTransform(RotationMatrix(v[:9].reshape(3, 3)), v[9:])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        if self.X_BE_start(context) is None and context.get_time() >= self._setup.start_s:
            X_BE = self._X_WB(context, 0.0).inverse() @ self._setup.X_WE_home
            discrete_state.set_value(np.r_[X_BE.rotation().matrix().ravel(), X_BE.translation()])

    def _poses(self, context: Context) -> list[RigidTransform]:
        """X_WE_desired at t - h, t, t + h."""
        s = self._setup
        start = self.X_BE_start(context)
        # The predicted trolley state is for t + lookahead; so is the program's reference.
        t = context.get_time() + self._lookahead - s.start_s
        if start is None:
            return [s.X_WE_home] * 3
        return [self._X_WB(context, tau) @ s.program.X_BE(t + tau, start, s.T1, s.T2,
                                                           s.steepness)
                for tau in (-_H, 0.0, _H)]

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        before, _, after = self._poses(context)
        omega = so3_log(after.rotation() @ before.rotation().inverse()) / (2 * _H)
        output.SetFromVector(np.r_[omega, (after.translation() - before.translation()) / (2 * _H)])

    def _calc_acceleration(self, context: Context, output: BasicVector) -> None:
        before, now, after = self._poses(context)
        w_after = so3_log(after.rotation() @ now.rotation().inverse())
        w_before = so3_log(now.rotation() @ before.rotation().inverse())
        a = (after.translation() - 2 * now.translation() + before.translation()) / _H**2
        output.SetFromVector(np.r_[(w_after - w_before) / _H**2, a])

    def _calc_program(self, context: Context, output: BasicVector) -> None:
        s = self._setup
        t = context.get_time() - s.start_s
        if t < 0:
            step = 1
        elif t < s.program.t_approach:
            step = 3
        elif s.program.in_step4(t):
            step = 4
        else:
            step = 5
        output.SetFromVector([step, s.program.s(t), float(s.program.in_step4(t))])
