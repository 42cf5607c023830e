"""The UR controller under servoJ, as the simulated robot's joint servo.

A UR controller takes a joint set-point every 8 ms (UR5 CB3, 125 Hz) and moves the joints towards
it. Seen from the command stream we model it as

    q_ref[k] = q_ref[k-1] + alpha (q_cmd[k - n] - q_ref[k-1]),   alpha = 1 - exp(-T / tau),

a transport delay of n = delay_s / T periods followed by a first-order lag of time constant tau
(bandwidth 1 / (2 pi tau) Hz), sampled exactly at the command period T. Between samples the joint
reference ramps linearly from q_ref[k-1] to q_ref[k] with velocity (q_ref[k] - q_ref[k-1]) / T,
so the drives see a continuous reference. At the sample instants this is exactly a transport
delay of delay_s followed by a continuous first-order lag tau: a step commanded at t = 0 gives
q(kT) = step (1 - exp(-(kT - delay_s) / tau)) for kT >= delay_s. The stiff joint PD drives of the
MultibodyPlant (gravity compensated, like the real controller) then follow that reference.

With `limits`, every command first passes the checks the live driver applies
(drake_swing.systems.command_limits). The first command that breaks one stops the simulated
robot as the real one would be stopped (a protective stop): the reference holds where it is and
no later command is applied; `stop_reason` names the joint and limit.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from drake_swing.systems.command_limits import CommandLimits, check_command


@dataclass
class ServoConfig:
    """The UR controller under servoJ, seen from the command stream (UrServo), and the gains
    of the simulated joint drives that follow its reference."""

    period_s: float = 0.008  # command period (UR5 CB3: 0.008 s)
    delay_s: float = 0.008  # transport delay, a whole number of periods
    time_constant_s: float = 0.02  # first-order lag of the joint response
    kp: list[float] = field(default_factory=lambda: [20000.0, 20000.0, 10000.0, 500.0, 500.0,
                                                     200.0])  # joint PD gains, simulated drives
    kd: list[float] = field(default_factory=lambda: [400.0, 400.0, 200.0, 10.0, 10.0, 4.0])


class UrServo(LeafSystem):
    """Delay plus first-order lag of the UR joint servo, at the command rate (module docstring).

    .. pydrake_system::

        name: UrServo
        input_ports:
        - q_desired
        output_ports:
        - x_reference
        - q_reference
        - stopped

    ``q_desired`` (6) is sampled every ``period_s``. ``x_reference`` (12) = [q, v], the
    interpolated joint reference for the plant's ``desired_state`` port; ``q_reference`` (6) is
    its position part; ``stopped`` (1) the time of the protective stop (NaN while running).
    """

    def __init__(self, q_initial: np.ndarray, period_s: float, delay_s: float,
                 time_constant_s: float, limits: CommandLimits | None = None) -> None:
        super().__init__()
        self._limits = limits
        q0 = np.asarray(q_initial, float)
        self._n = q0.size
        self._period = period_s
        self._delay_cycles = int(round(delay_s / period_s))
        self._alpha = 1.0 - np.exp(-period_s / time_constant_s)
        self.DeclareVectorInputPort("q_desired", self._n)
        # Discrete state: [command FIFO (delay_cycles x n), q_ref[k-1], q_ref[k], t_k].
        self._state = self.DeclareDiscreteState(
            np.concatenate([np.tile(q0, self._delay_cycles), q0, q0, [0.0]])
        )
        # Command checks: [t_stop (NaN: running), have_prev, q_prev, v_prev, q_bad].
        self._checks = self.DeclareDiscreteState(np.r_[np.nan, 0.0, np.zeros(3 * self._n)])
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("x_reference", 2 * self._n, self._calc_x,
                                     prerequisites_of_calc={self.xd_ticket(), self.time_ticket()})
        self.DeclareVectorOutputPort("q_reference", self._n, self._calc_q,
                                     prerequisites_of_calc={self.xd_ticket(), self.time_ticket()})
        self.DeclareVectorOutputPort(
            "stopped", 1, lambda c, o: o.SetFromVector(self._check_state(c)[:1]),
            prerequisites_of_calc={self.xd_ticket()})

    def set_initial_positions(self, context: Context, q: np.ndarray) -> None:
        """Starts the servo at rest at `q` (fills the delay line and the filter)."""
        q = np.asarray(q, float)
        context.SetDiscreteState(
            0, np.concatenate([np.tile(q, self._delay_cycles), q, q, [context.get_time()]]))
        context.SetDiscreteState(1, np.r_[np.nan, 0.0, np.zeros(3 * self._n)])

    def _check_state(self, context: Context) -> np.ndarray:
        return context.get_discrete_state(self._checks).value()

    def stop_reason(self, context: Context) -> str | None:
        """Why the simulated robot stopped (the limit the command broke), or None."""
        s = self._check_state(context)
        if np.isnan(s[0]) or self._limits is None:
            return None
        n = self._n
        q_prev = s[2:2 + n] if s[1] else None
        _, _, q_ref, _ = self._split(context.get_discrete_state(self._state).value())
        reason = check_command(s[2 + 2 * n:], q_prev, s[2 + n:2 + 2 * n], q_ref, self._limits)
        return f"protective stop at t = {s[0]:.3f} s: {reason}"

    def _split(self, xd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        n, m = self._n, self._delay_cycles * self._n
        return xd[:m].reshape(-1, n), xd[m:m + n], xd[m + n:m + 2 * n], float(xd[-1])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        fifo, _, q_ref, _ = self._split(context.get_discrete_state(self._state).value())
        q_cmd = np.array(self.get_input_port(0).Eval(context))
        checks = self._check_state(context).copy()
        if self._limits is not None and np.isnan(checks[0]):
            checks = self._check(context.get_time(), q_cmd, q_ref, checks)
            discrete_state.set_value(self._checks, checks)
        if not np.isnan(checks[0]):  # stopped: hold where the reference is
            fifo = np.tile(q_ref, (self._delay_cycles, 1))
            q_cmd = q_ref
        if self._delay_cycles:
            # The FIFO holds the commands of periods k-n .. k-1; the oldest takes effect now.
            q_applied = fifo[0]
            fifo = np.vstack([fifo[1:], q_cmd])
        else:
            q_applied = q_cmd
        q_next = q_ref + self._alpha * (q_applied - q_ref)
        if not np.isnan(checks[0]):
            q_next = q_ref
        discrete_state.set_value(
            self._state, np.concatenate([fifo.ravel(), q_ref, q_next, [context.get_time()]]))

    def _check(self, t: float, q_cmd: np.ndarray, q_ref: np.ndarray, checks: np.ndarray
               ) -> np.ndarray:
        """The command checks of one sample: accepted commands update q_prev, v_prev."""
        n = self._n
        q_prev = checks[2:2 + n] if checks[1] else None
        v_prev = checks[2 + n:2 + 2 * n]
        if check_command(q_cmd, q_prev, v_prev, q_ref, self._limits) is not None:
            return np.concatenate(([t], checks[1:2 + 2 * n], q_cmd))
        base = q_cmd if q_prev is None else q_prev
        return np.concatenate(((np.nan, 1.0), q_cmd, (q_cmd - base) / self._period, np.zeros(n)))

    def _reference(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        """The ramp from q_ref[k-1] to q_ref[k] at t (module docstring); the plant reads it
        every step, so it takes the state's slices directly (issue 14)."""
        xd = context.get_discrete_state(self._state).value()
        n, m = self._n, self._delay_cycles * self._n
        q_prev = xd[m:m + n]
        v = (xd[m + n:m + 2 * n] - q_prev) / self._period
        s = min(max(context.get_time() - float(xd[-1]), 0.0), self._period)
        return q_prev + v * s, v

    def _calc_x(self, context: Context, output: BasicVector) -> None:
        q, v = self._reference(context)
        output.SetFromVector(np.concatenate([q, v]))

    def _calc_q(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._reference(context)[0])
