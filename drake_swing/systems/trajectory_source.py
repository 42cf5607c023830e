"""The trajectory source of Figure 3: the Figure 6 program, mapped through the predicted pose.

Step 1 (t < start_s): the end effector holds its home pose X_WE_home while theta is estimated.
Step 2 (t = t0 >= start_s): tracking starts; the end effector's pose in the trolley frame at
that instant, X_BE_start = X_WB(t0)^-1 X_WE_home, is recorded, so the reference is continuous,
and over the first `blend_s` the reference blends from X_WE_home (fixed in W) into the tracked
one with the logistic beta of eq. 34, so it starts at rest: the paper's step from rest to the
trolley's velocity asks the joints for more acceleration than a UR5 controller accepts.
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

Safety (`safety.enabled`, drake_swing.systems.estimate_monitor for the health input):

- go / no-go: tracking starts at the first update at or after start_s with a healthy estimate;
  until then the robot holds its home pose, and after `go_timeout_s` the run is aborted there;
- abort and retreat: when the health fails while tracking (approach, insertion, hold, unload),
  the program turns back on the update that sees it: the reference runs back along the path
  it came, in the trolley frame, faster (out of the hook along the hook's axis to the
  stand-off T1 `exit_speed_factor` times, then the approach back to X_BE_start
  `retreat_speed_factor` times: on the hook and in front of it speed buys different things,
  README "Safety") until it can go home
  round the trolley (below); else it holds X_BE_start (in front of the trolley, following it)
  until the way home is open, and then blends back to X_WE_home in W. The path is the
  program's own, so it clears the bars as the way in did; a retreat is not cancelled;
- the way home round the trolley: at every update of the retreat (after the way out of the
  hook, where the tube is within the trolley's reach anyway) the reference's pose in W is
  tried as the start of a way home round the vertical through the pivot
  (drake_swing.control.trajectory.around_axis: radius, angle and height interpolated, so it
  never comes nearer to that line than its two ends). If the tube's mouth and far end keep
  `reach_margin_m` from every place a bar can take, the trolley turned any way and tilted up
  to its `reach` (drake_swing.math.trolley.TrolleyReach), at poses along it at most
  `_ROUND_SPACING_M` apart, the
  reference leaves the trolley frame there and goes home that way in W, in `blend_s` or at
  `home_speed_m_s` on average if longer. Nothing the trolley does within that tilt can then
  reach the tube, and the arm no longer follows a trolley that it may not be able to follow
  (envelope trial 22 of seed 0, turned 50 deg: following X_BE_start in B wound wrist 1 to
  its end of travel, 150 mm behind its reference, until Drake's contact solver failed);
- the way home otherwise: the blend to X_WE_home is a straight line in W, so it starts only
  when home lies in front of the trolley's plane with the bore facing it (`approach_open`,
  the go's own check). A trolley turned on its hook while the robot was in it can put home
  behind its plane, and the arm then swept through the frame on its way home (envelope trial
  22 of seed 0 at session 7's defaults: the upper arm grazed the trolley 4.5 s after the
  abort). The wait is bounded by `home_wait_s`: after it the robot goes home anyway, since
  following an estimate that is not healthy in front of the trolley is no safer for long;
- retry: back home, the program starts again from step 2 (a new t0 and X_BE_start) once the
  estimate has been healthy for `retry_healthy_s`, at most `max_retries` times and only within
  `go_timeout_s` of reaching home; a no-go is not retried (it has waited its timeout already).
  `finished` says when the program has nothing left to do.
"""

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import (
    BasicVector,
    Context,
    EventStatus,
    LeafSystem,
    State,
    ValueProducer,
)

from drake_swing.control.trajectory import (
    LoadingProgram,
    Segment,
    around_axis,
    around_axis_length,
    beta,
)
from drake_swing.estimation.dynamics import PORT_SIZE
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.so3 import geodesic, so3_log
from drake_swing.math.trolley import Bar, MassProperties, TrolleyReach
from drake_swing.systems.context_value import ContextValue, write_if_changed
from drake_swing.systems.estimate_monitor import HEALTH_SIZE
from drake_swing.systems.predictor import derivatives

_H = 0.002  # s, the central-difference step of the feed-forward
# The way home round the trolley is checked against the trolley's reach at poses where the
# tube's mouth and far end move at most this far from one to the next (at least 17 poses;
# around_axis_length bounds the mouth's speed, the turn the far end's): a distance moves no
# more than its point, so between them the tube keeps the margin less 5 mm.
_ROUND_SPACING_M = 0.01
_TUBE_LENGTH_M = 0.15  # the tube behind its mouth, along -z_E (models/ur5/README.md)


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
    blend_s: float = 1.0  # step 2: from rest into tracking (0: the paper's step)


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
    blend_s: float = 0.0
    safety: bool = False  # go / no-go and abort on the health input (module docstring)
    go_timeout_s: float = np.inf
    retreat_speed_factor: float = 1.0
    max_retries: int = 0
    retry_healthy_s: float = 1.0
    approach_front_m: float = -np.inf  # go only with home this far in front of B's plane
    home_wait_s: float = 0.0  # after a retreat: wait this long at most for the way home
    # The way home round the trolley (module docstring; None: never taken): where its bars
    # can be, the tube's least distance from there, and the mean speed.
    reach: TrolleyReach | None = None
    reach_margin_m: float = np.inf
    home_speed_m_s: float = 0.2
    exit_speed_factor: float = 1.0  # the same for the retreat's way out of the hook


# Program modes (the `status` output).
WAIT, TRACK, RETREAT, ABORTED = 1.0, 2.0, 3.0, 4.0


@dataclass(frozen=True)
class ProgramState(ContextValue):
    """Where the program is: its mode, when tracking started, and an abort if any."""

    mode: float = WAIT
    t0: float = np.nan  # tracking start (program time 0)
    X_BE_start: RigidTransform | None = None
    t_abort: float = np.nan
    tau_abort: float = np.nan  # program time of the abort
    health_at_abort: tuple[float, ...] = ()  # the monitor's health vector then
    retries: int = 0  # how often the program started again after a retreat
    earlier_aborts: tuple[tuple[float, tuple[float, ...]], ...] = ()  # (t_abort, health) each
    healthy_since: float = np.nan  # at home after a retreat: since when the estimate is healthy
    t_home: float = np.nan  # a retreat's way home starts (NaN: not yet decided)
    earlier_home_waits: tuple[float, ...] = ()  # each earlier retreat's wait for the way home
    # The way home round the trolley, when the retreat took it: its start pose (in W, at
    # t_home) and its duration (None, NaN: the blend home from X_BE_start, if any).
    X_WE_round: RigidTransform | None = None
    round_s: float = np.nan
    round_homes: int = 0  # retreats so far (this one included) that went home round it
    # Waiting with a healthy estimate: why the approach may not start (a no-go's reason).
    blocked: str = ""

    @property
    def aborted(self) -> bool:
        return not np.isnan(self.t_abort)


class TrajectorySource(LeafSystem):
    """Desired end-effector motion at the robot rate (module docstring).

    .. pydrake_system::

        name: TrajectorySource
        input_ports:
        - x_predicted
        - theta
        - health
        output_ports:
        - X_WE_desired
        - V_WE_desired
        - A_WE_desired
        - X_WE_reference
        - program
        - status

    ``x_predicted`` (6) and ``theta`` (4) come from the predictor and the estimator, ``health``
    (HEALTH_SIZE) from the EstimateMonitor (only its first entry, healthy, is read;
    unconnected: healthy). ``V_WE_desired`` = [omega, v] and ``A_WE_desired`` = [alpha, a] (6)
    are in W. ``X_WE_reference`` is the reference at the current time (the desired pose is
    `lookahead_s` ahead), for the monitor's tracking check. ``program``
    (3) = [step (1-4, 5 after the program), s of eq. 36, 1 while in step 4]. ``status`` (3) =
    [mode (1 wait, 2 track, 3 retreat, 4 aborted at home), tracking start t0, abort time].
    """

    def __init__(self, setup: ProgramSetup, period_s: float, lookahead_s: float,
                 trolley: MassProperties | None = None) -> None:
        """`trolley`: the empty trolley's mass properties (default: the station's)."""
        super().__init__()
        self._trolley = trolley
        self._setup = setup
        self._lookahead = lookahead_s
        self._period = period_s
        self._insertion = Segment(setup.T1, setup.T2)
        self._approach_memo: Segment | None = None
        self.DeclareVectorInputPort("x_predicted", 6)
        self.DeclareVectorInputPort("theta", PORT_SIZE)
        self.DeclareVectorInputPort("health", HEALTH_SIZE)
        self._state = self.DeclareAbstractState(AbstractValue.Make(ProgramState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        deps = {self.abstract_state_ticket(self._state), self.time_ticket(),
                self.all_input_ports_ticket()}
        # The poses behind the pose outputs, computed once per context (issue 14: the outputs
        # computed them three times each).
        self._poses_cache = self.DeclareCacheEntry(
            "X_WE_desired at t - h, t, t + h, and the reference now", ValueProducer(
                allocate=lambda: AbstractValue.Make([RigidTransform()] * 4),
                calc=lambda c, v: v.set_value(self._calc_poses(c))),
            prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort(
            "X_WE_desired", lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(self._poses(c)[1]), prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("V_WE_desired", 6, self._calc_velocity,
                                     prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("A_WE_desired", 6, self._calc_acceleration,
                                     prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort(
            "X_WE_reference", lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(self._poses(c)[3]), prerequisites_of_calc=deps)
        state_deps = {self.abstract_state_ticket(self._state), self.time_ticket()}
        self.DeclareVectorOutputPort("program", 3, self._calc_program,
                                     prerequisites_of_calc=state_deps)
        self.DeclareVectorOutputPort("status", 3, self._calc_status,
                                     prerequisites_of_calc=state_deps)

    def _approach(self, X_BE_start: RigidTransform) -> Segment:
        """Step 3's segment, X_BE_start to T1, made once per start (a frozen ProgramState's
        pose, never changed in place)."""
        if self._approach_memo is None or self._approach_memo.T1 is not X_BE_start:
            self._approach_memo = Segment(X_BE_start, self._setup.T1)
        return self._approach_memo

    def program_state(self, context: Context) -> ProgramState:
        return context.get_abstract_state(self._state).get_value()

    def _motion(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        """The predicted state x and its angular accelerations phi_ddot (the model's)."""
        x = self.get_input_port(0).Eval(context)
        theta = self.get_input_port(1).Eval(context)
        return x, derivatives(x, theta, self._trolley)[3:]

    def _X_WB(self, context: Context, tau: float,
              motion: tuple[np.ndarray, np.ndarray] | None = None) -> RigidTransform:
        x, phi_ddot = self._motion(context) if motion is None else motion
        phi = x[:3] + tau * x[3:] + 0.5 * tau * tau * phi_ddot
        return RigidTransform(RotationMatrix(rotation_xyz(phi)), self._setup.p_WP)

    def _X_BE_home(self, context: Context) -> RigidTransform:
        """W's home pose in the predicted trolley frame (at t + lookahead)."""
        return self._X_WB(context, 0.0).inverse() @ self._setup.X_WE_home

    def X_BE_start(self, context: Context) -> RigidTransform | None:
        """The end effector's pose in B recorded when tracking started (None before)."""
        return self.program_state(context).X_BE_start

    def _healthy(self, context: Context) -> bool:
        port = self.get_input_port(2)
        return not port.HasValue(context) or bool(port.Eval(context)[0] > 0.5)

    def _update(self, context: Context, state: State) -> EventStatus:
        s, setup, t = self.program_state(context), self._setup, context.get_time()
        new = s
        if s.mode == WAIT and t >= setup.start_s:
            healthy = not setup.safety or self._healthy(context)
            # The pose in B and the approach check only with a healthy estimate to judge.
            X_BE = self._X_BE_home(context) if healthy else None
            blocked = self.approach_blocked(X_BE) if setup.safety and healthy else ""
            if healthy and not blocked:
                # Program time 0 is start_s when tracking starts on time (the paper's).
                t0 = setup.start_s if t - setup.start_s < self._period else t
                new = replace(s, mode=TRACK, t0=t0, X_BE_start=X_BE, blocked="")
            elif t - setup.start_s > setup.go_timeout_s:
                new = replace(s, mode=ABORTED, t_abort=t, tau_abort=0.0,
                              health_at_abort=self._health(context), blocked=blocked)
        elif s.mode == TRACK and setup.safety and not self._healthy(context):
            tau = t - s.t0
            if tau < setup.program.t_end:
                new = replace(s, mode=RETREAT, t_abort=t, tau_abort=tau,
                              health_at_abort=self._health(context))
        elif s.mode == RETREAT and np.isnan(s.t_home):
            new = self._leave_for_home(context, s, t)
        elif s.mode == RETREAT and t >= self._home_since(s):
            new = replace(s, mode=ABORTED)
        elif s.mode == ABORTED and self._may_retry(s, t):
            new = self._retry(context, s, t)
        return write_if_changed(state, self._state, s, new)

    def _leave_for_home(self, context: Context, s: ProgramState, t: float) -> ProgramState:
        """Back at X_BE_start: the blend home starts once the way home is open (module
        docstring), at the reference's time t + lookahead so that the reference is continuous."""
        t_hold = s.t_abort + self._retreat_hold_after(s.tau_abort)
        t_ref = t + self._lookahead
        round_home = self._round_home_from(context, s, t_ref)
        if round_home is not None:
            return replace(s, t_home=t_ref, X_WE_round=round_home[0], round_s=round_home[1],
                           round_homes=s.round_homes + 1)
        if t_ref < t_hold:
            return s
        waited_out = t_ref - t_hold >= self._setup.home_wait_s
        if waited_out or self.approach_open(self._X_BE_home(context)):
            return replace(s, t_home=max(t_ref, t_hold))
        return s

    def _round_home_from(self, context: Context, s: ProgramState, t_ref: float
                         ) -> tuple[RigidTransform, float] | None:
        """The retreat's reference at t_ref in W and the way home's duration, if the way
        round the trolley from there is clear of its reach (module docstring); else None."""
        setup = self._setup
        if setup.reach is None:
            return None
        X_WE = self._X_WB(context, 0.0) @ self._retreat_X_BE(s, t_ref)[0]
        # The start first: within the reach (in the hook, near it) the rest is not needed.
        if not self._clear_of_reach([X_WE]):
            return None
        length = around_axis_length(X_WE, setup.X_WE_home, setup.p_WP)
        turn = np.linalg.norm(so3_log(X_WE.rotation().inverse() @ setup.X_WE_home.rotation()))
        poses = max(17, int(np.ceil((length + _TUBE_LENGTH_M * turn) / _ROUND_SPACING_M)) + 1)
        if not self._clear_of_reach([around_axis(X_WE, setup.X_WE_home, setup.p_WP, u)
                                     for u in np.linspace(0.0, 1.0, poses)[1:]]):
            return None
        return X_WE, max(setup.blend_s, length / setup.home_speed_m_s, 1e-3)

    def _clear_of_reach(self, poses: list[RigidTransform]) -> bool:
        """Whether the tube's mouth and far end keep the margin from the trolley's reach at
        every one of the poses of E."""
        setup = self._setup
        points = [X.translation() - depth * X.rotation().col(2) for X in poses
                  for depth in (0.0, _TUBE_LENGTH_M)]
        return bool(setup.reach.distance(np.array(points) - setup.p_WP).min()
                    >= setup.reach_margin_m)

    def round_home_X_WE(self, context: Context, t: float) -> RigidTransform | None:
        """The reference at t on the way home round the trolley, in W (None: not on it)."""
        s = self.program_state(context)
        if s.X_WE_round is None or t < s.t_home or s.mode not in (RETREAT, ABORTED):
            return None
        u = float(beta(min(1.0, (t - s.t_home) / s.round_s), self._setup.steepness))
        return around_axis(s.X_WE_round, self._setup.X_WE_home, self._setup.p_WP, u)

    def home_wait_s(self, s: ProgramState) -> float:
        """The longest wait of any retreat so far in front of the trolley for the way home
        (NaN: no retreat has started home yet)."""
        return max(self._home_waits(s), default=float("nan"))

    def _home_waits(self, s: ProgramState) -> tuple[float, ...]:
        if np.isnan(s.t0) or np.isnan(s.t_home):
            return s.earlier_home_waits
        # Negative when the way round the trolley was clear before X_BE_start: no wait.
        wait = max(0.0, s.t_home - s.t_abort - self._retreat_hold_after(s.tau_abort))
        return (*s.earlier_home_waits, wait)

    def _home_since(self, s: ProgramState) -> float:
        """When a retreat reached home (NaN while its way home has not started)."""
        if s.X_WE_round is not None:
            return s.t_home + s.round_s
        return s.t_home + self._retreat_phases(s.tau_abort)[4]

    def _may_retry(self, s: ProgramState, t: float) -> bool:
        setup = self._setup
        return (s.retries < setup.max_retries and not np.isnan(s.t0)
                and t - self._home_since(s) <= setup.go_timeout_s)

    def _retry(self, context: Context, s: ProgramState, t: float) -> ProgramState:
        """At home after a retreat: step 2 again once healthy for retry_healthy_s."""
        if not self._healthy(context):
            return s if np.isnan(s.healthy_since) else replace(s, healthy_since=np.nan)
        if np.isnan(s.healthy_since):
            return replace(s, healthy_since=t)
        if t - s.healthy_since < self._setup.retry_healthy_s - 1e-9:
            return s
        X_BE = self._X_BE_home(context)
        if self.approach_blocked(X_BE):
            return s
        return ProgramState(mode=TRACK, t0=t, X_BE_start=X_BE, retries=s.retries + 1,
                            earlier_aborts=(*s.earlier_aborts, (s.t_abort, s.health_at_abort)),
                            earlier_home_waits=self._home_waits(s),
                            round_homes=s.round_homes)

    def approach_blocked(self, X_BE_home: RigidTransform) -> str:
        """Why the approach from home may not start now ("" if it may): `approach_blocked`."""
        return approach_blocked(X_BE_home, self._setup.approach_front_m)

    def approach_open(self, X_BE_home: RigidTransform) -> bool:
        """Whether the approach from home may start now: `approach_open`."""
        return approach_open(X_BE_home, self._setup.approach_front_m)

    def finished(self, context: Context) -> float:
        """When the program ended: its unload done, or aborted at home for good (NaN: not)."""
        s, t = self.program_state(context), context.get_time()
        if s.mode == TRACK and t >= s.t0 + self._setup.program.t_end:
            return s.t0 + self._setup.program.t_end
        if s.mode == ABORTED and not self._may_retry(s, t):
            return s.t_abort if np.isnan(s.t0) else self._home_since(s)
        return np.nan

    def _health(self, context: Context) -> tuple[float, ...]:
        port = self.get_input_port(2)
        return tuple(port.Eval(context)) if port.HasValue(context) else ()

    # The retreat (module docstring): out of the hook, back along the approach, then home.
    def _retreat_phases(self, tau_abort: float) -> tuple[float, float, float, float, float]:
        """(s at the abort, out-of-hook time, u at the abort, approach-back time, blend time)."""
        p, f = self._setup.program, self._setup.retreat_speed_factor
        s_abort = p.s(tau_abort) if p.in_step4(tau_abort) else 0.0
        u_abort = min(1.0, max(0.0, tau_abort / p.t_approach))
        t_out = s_abort * p.t_move / self._setup.exit_speed_factor
        return (s_abort, t_out, u_abort, u_abort * p.t_approach / f,
                max(self._setup.blend_s, 1e-3))

    def _retreat_hold_after(self, tau_abort: float) -> float:
        """How long after the abort the retreat is back at X_BE_start."""
        _, t_out, _, t_back, _ = self._retreat_phases(tau_abort)
        return t_out + t_back

    def _retreat_X_BE(self, s: ProgramState, t: float) -> tuple[RigidTransform, float]:
        """The retreat's reference in B at t, and the weight of W's home pose (0 until home)."""
        setup = self._setup
        s_abort, t_out, u_abort, t_back, t_blend = self._retreat_phases(s.tau_abort)
        r = t - s.t_abort
        if r < t_out:
            return self._insertion.at(s_abort * (1.0 - r / t_out), setup.steepness), 0.0
        r -= t_out
        if r < t_back:
            return self._approach(s.X_BE_start).at(u_abort * (1.0 - r / t_back),
                                                   setup.steepness), 0.0
        if np.isnan(s.t_home) or t <= s.t_home:
            return s.X_BE_start, 0.0  # in front of the trolley, until the way home is open
        return s.X_BE_start, float(beta(min(1.0, (t - s.t_home) / t_blend), setup.steepness))

    def reference_X_BE(self, context: Context, t: float) -> tuple[RigidTransform | None, float]:
        """The program's reference of E in B at time t (None while it is W's home pose), and
        the weight of the home pose blended in (1: at home). On the way home round the
        trolley the reference is in W instead: `round_home_X_WE`."""
        s, setup = self.program_state(context), self._setup
        if s.mode in (WAIT, ABORTED) and s.X_BE_start is None:
            return None, 1.0
        if s.mode == ABORTED or (s.mode == RETREAT and t >= s.t_abort):
            if s.mode == ABORTED and t >= self._home_since(s):
                return s.X_BE_start, 1.0
            return self._retreat_X_BE(s, t)
        tau = t - s.t0
        X_BE = setup.program.X_BE_on(tau, self._approach(s.X_BE_start), self._insertion,
                                     setup.steepness)
        if setup.blend_s > 0 and tau < setup.blend_s:
            return X_BE, 1.0 - float(beta(max(tau, 0.0) / setup.blend_s, setup.steepness))
        return X_BE, 0.0

    def reference_X_WE(self, context: Context, t: float, X_WB: Callable[[], RigidTransform]
                       ) -> RigidTransform:
        """The program's reference at t in W with the trolley at X_WB(), which is asked for
        only while the reference is in the trolley frame (the desired pose: the prediction;
        the recorder: the true pose)."""
        round_home = self.round_home_X_WE(context, t)
        if round_home is not None:
            return round_home
        X_BE, home = self.reference_X_BE(context, t)
        if X_BE is None or home >= 1.0:
            return self._setup.X_WE_home
        X_WE = X_WB() @ X_BE
        if home <= 0.0:
            return X_WE
        # Blend in W between the home pose and the tracked one (eq. 33's form, weight given).
        return blend_with_home(X_WE, self._setup.X_WE_home, home)

    def _pose(self, context: Context, t: float, tau: float,
              motion: list[tuple[np.ndarray, np.ndarray]]) -> RigidTransform:
        """X_WE_desired at t; `motion` holds the predicted motion once a pose has needed it
        (at home none does: the predictor's look-ahead is then not evaluated at all)."""
        def X_WB() -> RigidTransform:
            if not motion:
                motion.append(self._motion(context))
            return self._X_WB(context, tau, motion[0])

        return self.reference_X_WE(context, t, X_WB)

    def _poses(self, context: Context) -> list[RigidTransform]:
        """X_WE_desired at t - h, t, t + h, and the reference at the current time (cached)."""
        return self._poses_cache.Eval(context)

    def _calc_poses(self, context: Context) -> list[RigidTransform]:
        # The predicted trolley state is for t + lookahead; so is the program's reference. The
        # reference now takes the model's motion back by the look-ahead.
        t = context.get_time() + self._lookahead
        motion: list[tuple[np.ndarray, np.ndarray]] = []  # evaluated when first needed
        return [self._pose(context, t + tau, tau, motion)
                for tau in (-_H, 0.0, _H, -self._lookahead)]

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        before, _, after, _ = self._poses(context)
        omega = so3_log(after.rotation() @ before.rotation().inverse()) / (2 * _H)
        output.SetFromVector(np.concatenate(
            (omega, (after.translation() - before.translation()) / (2 * _H))))

    def _calc_acceleration(self, context: Context, output: BasicVector) -> None:
        before, now, after, _ = self._poses(context)
        w_after = so3_log(after.rotation() @ now.rotation().inverse())
        w_before = so3_log(now.rotation() @ before.rotation().inverse())
        a = (after.translation() - 2 * now.translation() + before.translation()) / _H**2
        output.SetFromVector(np.concatenate(((w_after - w_before) / _H**2, a)))

    def in_step4(self, context: Context, t: float) -> bool:
        """Whether t is in step 4 of a program that is tracking (not retreating)."""
        s = self.program_state(context)
        if s.mode != TRACK and not (s.aborted and t < s.t_abort):
            return False
        return not np.isnan(s.t0) and self._setup.program.in_step4(t - s.t0)

    def _calc_program(self, context: Context, output: BasicVector) -> None:
        s, p = self.program_state(context), self._setup.program
        if np.isnan(s.t0):
            output.SetFromVector([1.0, 0.0, 0.0])
            return
        t = context.get_time() - s.t0
        step = 3 if t < p.t_approach else (4 if p.in_step4(t) else 5)
        output.SetFromVector([step, p.s(t), float(p.in_step4(t))])

    def _calc_status(self, context: Context, output: BasicVector) -> None:
        s = self.program_state(context)
        output.SetFromVector([s.mode, s.t0, s.t_abort])


def approach_open(X_BE_home: RigidTransform, approach_front_m: float) -> bool:
    """Whether the approach from home (X_BE_home: the home pose in B now) may start: the mouth
    must lie `approach_front_m` in front of the trolley's plane y_B = 0 and the bore face it,
    so that the straight line in B to T1 (in front of the hook) stays in front of every bar and
    hook."""
    return bool(X_BE_home.translation()[1] <= -approach_front_m
                and X_BE_home.rotation().matrix()[1, 2] > 0.0)


def approach_blocked(X_BE_home: RigidTransform, approach_front_m: float) -> str:
    """Why the approach from home may not start (`approach_open`), "" if it may."""
    if approach_open(X_BE_home, approach_front_m):
        return ""
    y_B, bore_y = X_BE_home.translation()[1], X_BE_home.rotation().matrix()[1, 2]
    return (f"the approach from home would cross the trolley (home at y_B = {y_B:+.3f} m, "
            f"bore facing the frame {bore_y:+.2f}; safety.approach_front_m = "
            f"{approach_front_m} m)")


def blend_with_home(X_WE: RigidTransform, X_WE_home: RigidTransform, home: float) -> RigidTransform:
    """(1 - home) X_WE + home X_WE_home, by eq. 33's interpolation with a given weight."""
    p = (1.0 - home) * X_WE.translation() + home * X_WE_home.translation()
    return RigidTransform(geodesic(X_WE.rotation(), X_WE_home.rotation(), home), p)
