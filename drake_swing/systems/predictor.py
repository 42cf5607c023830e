"""The predictor: the pendulum model bridges the camera rate to the robot rate (paper 4.1).

Between estimates the trolley state is the solution of the model ODE (eq. 17) started from the
latest estimate,

    x_hat(t) = x_hat_k + integral_{t_k}^{t} F(x, theta) dt,                          (eq. 32)

where t_k is the *acquisition* time of the frame the estimate used, so the latency between
acquisition and the estimate is compensated. The system holds x_hat(t_s) at the last update
t_s as discrete state, updated every `check_period_s` (the robot period): a newer estimate is
integrated from t_k to t (RK4) and replaces it, else the held state is integrated on by one
period; the outputs integrate from t_s to their time. (It held x_hat(t) as continuous state
before, which made the Simulator integrate between the plant's 1 ms steps, ~3000 derivative
evaluations per simulated second: issue 14.) The two integrations behind the outputs, to t and
to t + lookahead, are cache entries of the Context (state and time): each is computed once per
Context for all the outputs and the update that read it, e.g. the state at t that a monitor
reads after a step is the one the next step's update holds. The outputs look `lookahead_s` ahead
(x_hat(t + lookahead)), so the command arrives where the trolley will be when the robot acts on
it: the servo delay plus its lag (paper abstract).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import (
    BasicVector,
    Context,
    LeafSystem,
    State,
    ValueProducer,
)

from drake_swing.estimation.dynamics import PORT_SIZE, default_trolley, from_port
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.trolley import MassProperties

_MAX_SUBSTEP_S = 0.004  # RK4 substep for catch-up and look-ahead (error < 1e-9 rad)


def integrate(x: np.ndarray, theta: np.ndarray, dt: float,
              trolley: MassProperties | None = None) -> np.ndarray:
    """x_hat(t_k + dt) from x_hat(t_k) by eq. 32 (RK4); dt may be 0.

    theta is the estimator's ``theta`` port value, which also selects the model (point mass or
    rigid body, drake_swing.estimation.dynamics); `trolley` the empty trolley's mass properties
    (default: the station's).
    """
    if dt <= 0.0:
        return np.array(x, dtype=float)
    dynamics, own = from_port(theta, default_trolley() if trolley is None else trolley)
    # The state as one particle runs in the compiled kernel: a quarter of the numpy path's
    # time, equal to it to rounding (the last bit of ~5 % of states; issue 14).
    x = np.asarray(x, dtype=float).reshape(1, 6)
    return dynamics.step(x, own, dt, max(1, int(np.ceil(dt / _MAX_SUBSTEP_S))))[0]


def derivatives(x: np.ndarray, theta: np.ndarray, trolley: MassProperties | None = None
                ) -> np.ndarray:
    """F(x, theta) (eq. 17) of the model the ``theta`` port value selects (see `integrate`)."""
    dynamics, own = from_port(theta, default_trolley() if trolley is None else trolley)
    return dynamics.derivatives(np.asarray(x, dtype=float), own)


class Predictor(LeafSystem):
    """Continuous-time prediction of the trolley state and pose (eq. 32, module docstring).

    .. pydrake_system::

        name: Predictor
        input_ports:
        - x_hat
        - theta
        - t_hat
        output_ports:
        - x_predicted
        - X_WB
        - valid
        - x_now

    ``x_hat`` (6) and ``theta`` (4) are the latest estimate and parameters (the estimator's
    port, which selects the model: drake_swing.estimation.dynamics), ``t_hat`` (1) the
    acquisition time of the frame behind them (NaN before the first). ``x_predicted`` (6) is the
    state at t + lookahead, ``X_WB`` the trolley pose there (origin at the pivot p_WP),
    ``valid`` (1) is 1 once an estimate has arrived, ``x_now`` (6) the state at t itself.
    """

    def __init__(self, p_WP: np.ndarray, lookahead_s: float, check_period_s: float,
                 x_initial: np.ndarray | None = None,
                 trolley: MassProperties | None = None) -> None:
        """`trolley`: the empty trolley's mass properties (default: the station's)."""
        super().__init__()
        self._trolley = default_trolley() if trolley is None else trolley
        if lookahead_s < 0:
            raise ValueError(f"Predictor: lookahead_s = {lookahead_s} must be >= 0")
        self._p_WP = np.asarray(p_WP, dtype=float)
        self._lookahead = float(lookahead_s)
        self.DeclareVectorInputPort("x_hat", 6)
        self.DeclareVectorInputPort("theta", PORT_SIZE)
        self.DeclareVectorInputPort("t_hat", 1)
        x0 = np.zeros(6) if x_initial is None else np.asarray(x_initial, float)
        # [x_hat at t_s (6), t_s]
        self._held = self.DeclareDiscreteState(np.r_[x0, 0.0])
        # [theta (PORT_SIZE), t_hat of the estimate in use (NaN: none yet)].
        self._info = self.DeclareDiscreteState(np.full(PORT_SIZE + 1, np.nan))
        self.DeclarePeriodicUnrestrictedUpdateEvent(check_period_s, 0.0, self._take_estimate)
        deps = {self.xd_ticket(), self.time_ticket()}
        # x_hat(t) and x_hat(t + lookahead), once per Context (module docstring); read-only.
        self._now_cache = self.DeclareCacheEntry("x_hat(t)", ValueProducer(
            allocate=lambda: AbstractValue.Make(np.zeros(6)),
            calc=lambda c, v: v.set_value(_read_only(self._calc_state(c, 0.0)))),
            prerequisites_of_calc=deps)
        self._predicted_cache = self.DeclareCacheEntry("x_hat(t + lookahead)", ValueProducer(
            allocate=lambda: AbstractValue.Make(np.zeros(6)),
            calc=lambda c, v: v.set_value(_read_only(self._calc_state(c, self._lookahead)))),
            prerequisites_of_calc=deps)
        predicted = {self._predicted_cache.ticket()}
        self.DeclareVectorOutputPort("x_predicted", 6, self._calc_x,
                                     prerequisites_of_calc=predicted)
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc=predicted)
        self.DeclareVectorOutputPort("valid", 1, self._calc_valid,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("x_now", 6, self._calc_now,
                                     prerequisites_of_calc={self._now_cache.ticket()})

    def _theta(self, context: Context) -> np.ndarray | None:
        info = context.get_discrete_state(self._info).value()
        return None if np.isnan(info[PORT_SIZE]) else info[:PORT_SIZE]

    def _take_estimate(self, context: Context, state: State) -> None:
        t = context.get_time()
        t_hat = float(self.get_input_port(2).Eval(context)[0])
        info = context.get_discrete_state(self._info).value()
        if np.isnan(t_hat) or (not np.isnan(info[PORT_SIZE]) and t_hat <= info[PORT_SIZE]):
            state.get_mutable_discrete_state(self._held).set_value(np.append(self._now(context), t))
            return
        theta = np.array(self.get_input_port(1).Eval(context))
        x_now = integrate(self.get_input_port(0).Eval(context), theta, t - t_hat, self._trolley)
        state.get_mutable_discrete_state(self._held).set_value(np.append(x_now, t))
        state.get_mutable_discrete_state(self._info).set_value(np.append(theta, t_hat))

    def _now(self, context: Context) -> np.ndarray:
        """x_hat(t): the held state integrated from its time t_s (eq. 32); cached, read-only."""
        return self._now_cache.Eval(context)

    def _predicted(self, context: Context) -> np.ndarray:
        """x_hat(t + lookahead); cached, read-only."""
        return self._predicted_cache.Eval(context)

    def _calc_state(self, context: Context, ahead_s: float) -> np.ndarray:
        """x_hat(t + ahead_s) from the held state at t_s (eq. 32)."""
        held = context.get_discrete_state(self._held).value()
        theta = self._theta(context)
        if theta is None:
            return held[:6].copy()
        return integrate(held[:6], theta, context.get_time() - held[6] + ahead_s,
                         self._trolley)

    def _calc_x(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._predicted(context))

    def _calc_pose(self, context: Context, output: AbstractValue) -> None:
        phi = self._predicted(context)[:3]
        output.set_value(RigidTransform(RotationMatrix(rotation_xyz(phi)), self._p_WP))

    def _calc_now(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._now(context))

    def _calc_valid(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([0.0 if self._theta(context) is None else 1.0])


def _read_only(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x
