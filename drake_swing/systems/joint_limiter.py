"""Joint command limiter: every command stays within what the UR5 controller accepts.

The differential IK (drake_swing.systems.damped_ik, or Drake's integrator) maps the Cartesian
filter's smooth pose into joint positions. Near a wrist singularity (wrist 2 near zero, wrist 1
and wrist 3 axes aligned) its joint velocities can reverse within one period although the pose
moves smoothly: envelope trial 1 (seed 0) retreating on a lost yaw estimate, wrist 1 went from
-0.17 to +0.16 rad/s in 8 ms, 41 rad/s^2 against the controller's 30, and the simulated robot
protective-stopped (drake_swing.systems.command_limits). Whatever the IK asks, the limiter
sends only commands the checks accept, so the robot is never stopped by its own command.

Each period T, per joint, with the IK's command q_ik[k], the limiter's last command q[k-1] and
its velocity v[k-1]:

1. pass-through: with v_req = (q_ik[k] - q[k-1]) / T and the target's velocity
   v_t = (q_ik[k] - q_ik[k-1]) / T, if |v_req| <= v_max, |v_req - v[k-1]| <= a_max T and
   |v_req - v_t| <= a_max T (so the next period can match the target again), then
   q[k] = q_ik[k] exactly: the usual case, where q[k-1] = q_ik[k-1] and v_req = v_t;
2. otherwise the limiter tracks the IK's command time-optimally: with the gap
   d = q_ik[k-1] - q[k-1] it left last period, it asks
   v_des = v_t + sign(d) min(|d| / T, v_b(|d|)) -- close the gap this period, or no faster
   than it can brake to a stop at the target, period by period, with a_b = a_max / 2 (the
   margin absorbs the target's own motion): v_b^2 / (2 a_b) + v_b T / 2 = |d|, the distance
   covered by v_b, v_b - a_b T, ... -- and takes v = clip(v_des, v[k-1] +- a_max T),
   |v| <= v_max, q[k] = q[k-1] + v T.

v_max and a_max are the command checks' limits times `velocity_fraction` and
`acceleration_fraction`, so the commands clear the checks with that margin. The `limited`
output counts the periods in which step 2 acted: a shaped command is a deviation from the IK.
A short transient (the reversal above: one period; a 25 rad/s^2 blip of the IK near the wrist
singularity; the IK's "stuck" periods) is shaped and the command is back on the IK's. An IK
running away -- a shaped command more than `max_deviation_rad` off the IK's on any joint, or
shaped for `max_shaped_s` in a row -- is no transient: the limiter then
stops the robot as the controller's protective stop would, but within the limits -- every
joint brakes at a_max to rest and holds there -- and `stopped` gives the time (NaN: running).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    LeafSystem,
    ValueProducer,
)

from drake_swing.systems.command_limits import CommandLimits


@dataclass
class JointLimiterConfig:
    """The limiter's margins below the command checks' velocity and acceleration limits."""

    velocity_fraction: float = 0.95
    acceleration_fraction: float = 0.8
    # Stop (module docstring) after this long shaped in a row, or a shaped command this far off
    # the IK's. A stop next to the trolley is no safe place either (the trolley swings into a
    # stopped tube), so these catch a runaway, not the IK's blips: 0.01 rad and 0.5 s stopped
    # 4 of 6 trials of a fault sweep, one of them on the hook.
    max_shaped_s: float = 2.0
    max_deviation_rad: float = 0.05

    def validate(self) -> None:
        """Raises ValueError starting with the name of the first bad field."""
        for name in ("velocity_fraction", "acceleration_fraction"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 < value <= 1):
                raise ValueError(f"{name} = {value!r}: must be in (0, 1]")
        for name in ("max_shaped_s", "max_deviation_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: must be > 0")


def limit_step(q_ik: np.ndarray, q_ik_prev: np.ndarray, q_prev: np.ndarray,
               v_prev: np.ndarray, T: float, v_max: np.ndarray, a_max: np.ndarray,
               q_range: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray, bool]:
    """One period of the module docstring's law: (q[k], v[k], whether step 2 acted). With
    `q_range` (q_min, q_max) a shaped command is also kept inside the joint range."""
    v_req = (q_ik - q_prev) / T
    v_target = (q_ik - q_ik_prev) / T
    if (np.all(np.abs(v_req) <= v_max) and np.all(np.abs(v_req - v_prev) <= a_max * T)
            and np.all(np.abs(v_req - v_target) <= a_max * T)):
        return np.array(q_ik, dtype=float), v_req, False
    # The gap to close: where the target was at the last period. (Its motion this period is
    # v_target's, added below; counting it in the gap too would close it twice.)
    d = q_ik_prev - q_prev
    a_b = 0.5 * a_max
    # The speed from which braking at a_b, one period at a time, stops exactly at |d|.
    braking = np.sqrt((0.5 * a_b * T) ** 2 + 2.0 * a_b * np.abs(d)) - 0.5 * a_b * T
    closing = np.minimum(np.abs(d) / T, braking)
    v = np.clip(v_target + np.sign(d) * closing, v_prev - a_max * T, v_prev + a_max * T)
    v = np.clip(v, -v_max, v_max)
    q = q_prev + v * T
    if q_range is not None:  # shaping may run past a target that sits at the joint's end
        q = np.clip(q, q_range[0], q_range[1])
        v = (q - q_prev) / T
    return q, v, True


class JointLimiter(LeafSystem):
    """Shapes the IK's joint command into one the UR5 controller accepts (module docstring).

    .. pydrake_system::

        name: JointLimiter
        input_ports:
        - q_ik
        output_ports:
        - q_desired
        - limited
        - stopped

    ``q_ik`` (n) is the IK's command, ``q_desired`` (n) the command sent to the robot,
    ``limited`` (1) the number of periods shaped so far, ``stopped`` (1) when the limiter
    stopped the robot (NaN: it did not). ``q_desired`` is computed from the
    input and the state of the last period (direct feedthrough), so the limiter adds no delay:
    the robot samples it at the period's event, where the update stores the same value.
    """

    def __init__(self, q_initial: np.ndarray, limits: CommandLimits,
                 config: JointLimiterConfig) -> None:
        super().__init__()
        q0 = np.asarray(q_initial, dtype=float)
        n = q0.size
        self._T = limits.period_s
        self._v_max = config.velocity_fraction * np.asarray(limits.velocity_limit_rad_s)
        self._a_max = config.acceleration_fraction * np.asarray(limits.acceleration_limit_rad_s2)
        self._max_run = max(1, int(round(config.max_shaped_s / self._T)))
        self._max_deviation = config.max_deviation_rad
        self._q_range = (np.asarray(limits.q_min), np.asarray(limits.q_max))
        self.DeclareVectorInputPort("q_ik", n)
        # [q (n), v (n), q_ik of the last period (n), periods shaped, shaped in a row, t_stop]
        self._state = self.DeclareDiscreteState(self._initial(q0))
        self._n = n
        self.DeclarePeriodicDiscreteUpdateEvent(self._T, 0.0, self._update)
        # The period's step, once per Context for the output and the update that stores it
        # (the servo samples the output at the update's time: one computation, issue 14).
        self._step_cache = self.DeclareCacheEntry("step", ValueProducer(
            allocate=lambda: AbstractValue.Make(np.zeros(3 * n + 3)),
            calc=lambda c, v: v.set_value(self._step(c))),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket(),
                                   self.time_ticket()})
        self.DeclareVectorOutputPort("q_desired", n, self._calc_q,
                                     prerequisites_of_calc={self._step_cache.ticket()})
        self.DeclareVectorOutputPort("limited", 1, self._calc_limited,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "stopped", 1, lambda c, o: o.SetFromVector(
                [c.get_discrete_state(self._state).value()[-1]]),
            prerequisites_of_calc={self.xd_ticket()})

    def _initial(self, q: np.ndarray) -> np.ndarray:
        return np.r_[q, np.zeros(q.size), q, 0.0, 0.0, np.nan]

    def set_initial_positions(self, context: Context, q: np.ndarray) -> None:
        """Starts at rest at `q` (the robot's measured start pose)."""
        context.SetDiscreteState(0, self._initial(np.asarray(q, dtype=float)))

    def _step(self, context: Context) -> np.ndarray:
        """The state after this period; its first n entries are the command."""
        x = context.get_discrete_state(self._state).value()
        n = self._n
        q_prev, v_prev, q_ik_prev = x[:n], x[n:2 * n], x[2 * n:3 * n]
        count, run, t_stop = x[3 * n], x[3 * n + 1], x[3 * n + 2]
        q_ik = np.array(self.get_input_port(0).Eval(context))
        if np.isnan(t_stop):
            q, v, shaped = limit_step(q_ik, q_ik_prev, q_prev, v_prev, self._T, self._v_max,
                                      self._a_max, self._q_range)
            run = run + 1 if shaped else 0
            count += shaped
            if shaped and (run >= self._max_run
                           or np.max(np.abs(q - q_ik)) > self._max_deviation):
                t_stop = context.get_time()
        if not np.isnan(t_stop):  # brake to rest at a_max and hold
            v = np.clip(0.0, v_prev - self._a_max * self._T, v_prev + self._a_max * self._T)
            q = q_prev + v * self._T
        return np.concatenate((q, v, q_ik, (count, run, t_stop)))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._state, self._step_cache.Eval(context))

    def _calc_q(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._step_cache.Eval(context)[:self._n])

    def _calc_limited(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([context.get_discrete_state(self._state).value()[3 * self._n]])
