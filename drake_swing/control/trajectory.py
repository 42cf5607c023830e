"""End-effector reference in the trolley frame: logistic interpolation on SE(3) (eq. 33-36).

Interpolation (eq. 33). Between two poses of the end effector E in the trolley frame B,
T1 = (R1, t1) and T2 = (R2, t2),

    E_d^B(T1, T2, s) = ( R1 exp( log(R1^T R2) beta(s) ),  (t2 - t1) beta(s) + t1 ),

where exp/log are the SO(3) exponential and logarithm (Murray, Li and Sastry). The printed
"R_beta^H R_2^B" in eq. 33 is read as R1^T R2, the rotation from T1 to T2; with it E_d(0) = T1
and E_d(1) = T2.

Timing (eq. 34). beta is a linear function of the logistic function chosen so that beta(0) = 0
and beta(1) = 1. As printed, beta(s) = a / (1 + exp(-k s)) - b is the upper half of the logistic:
it would leave s = 0 at its steepest slope, a velocity step. The intent ("excessive acceleration
is avoided") needs the S-curve centred on s = 1/2, which is what is implemented:

    beta(s) = a sigma(k (s - 1/2)) - b,   a = 1 / (sigma(k/2) - sigma(-k/2)),   b = a sigma(-k/2),

with sigma the logistic. Its slope at the ends is a k sigma(k/2) sigma(-k/2) (0.067 at k = 10),
so with the Cartesian filter downstream the robot starts and stops smoothly.

World reference (eq. 35). E_d^W = T_B^W E_d^B, with T_B^W the predicted trolley pose.

The Figure 6 program (eq. 36), with t = 0 when tracking starts (step 2):
step 3, t in [0, t_approach): E moves from its pose in B at t = 0 to T1, s = t / t_approach;
step 4: s = (t - t_approach) / t_move up to 1, holds for t_hold, then back to 0 over t_move
(15, 5, 5, 5 s in the paper: load at 20 s, unload from 25 s, back at T1 at 30 s).
"""

import functools
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from drake_swing.math.so3 import geodesic, so3_exp, so3_log


def logistic(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


@functools.cache
def _beta_constants(k: float) -> tuple[np.float64, np.float64]:
    """a and b of eq. 34 for steepness k (the trajectory source needs them 500 times a second)."""
    a = 1.0 / (logistic(k / 2) - logistic(-k / 2))
    return a, a * logistic(-k / 2)


def beta(s: np.ndarray, k: float = 10.0) -> np.ndarray:
    """The logistic interpolation function of eq. 34 (module docstring): beta(0)=0, beta(1)=1."""
    if not k > 0:
        raise ValueError(f"beta: steepness k = {k} must be > 0")
    s = np.asarray(s, dtype=float)
    a, b = _beta_constants(float(k))
    return a * logistic(k * (s - 0.5)) - b


@dataclass(frozen=True)
class Segment:
    """The path of eq. 33 from T1 to T2, with what does not depend on s computed once: the
    program evaluates the same segment four times a robot period (issue 14)."""

    T1: RigidTransform
    T2: RigidTransform
    _R1: RotationMatrix = field(init=False, repr=False, compare=False)
    _w12: np.ndarray = field(init=False, repr=False, compare=False)  # log(R1^T R2)

    def __post_init__(self) -> None:
        R1 = self.T1.rotation()
        object.__setattr__(self, "_R1", R1)
        object.__setattr__(self, "_w12", so3_log(R1.inverse() @ self.T2.rotation()))

    def at(self, s: float, k: float = 10.0) -> RigidTransform:
        """E_d^B(T1, T2, s) with beta of eq. 34; s outside [0, 1] is an error."""
        if not 0.0 <= s <= 1.0:
            raise ValueError(f"interpolate: s = {s} must be in [0, 1]")
        b = float(beta(s, k))
        t1 = self.T1.translation()
        return RigidTransform(self._R1 @ so3_exp(b * self._w12),
                              (self.T2.translation() - t1) * b + t1)


def interpolate(T1: RigidTransform, T2: RigidTransform, s: float, k: float = 10.0
                ) -> RigidTransform:
    """E_d^B(T1, T2, s) of eq. 33 with beta of eq. 34; s outside [0, 1] is an error."""
    return Segment(T1, T2).at(s, k)


@dataclass(frozen=True)
class LoadingProgram:
    """Times of the Figure 6 program after tracking starts (t = 0 at step 2), in seconds.

    Built from the scenario's `program` (drake_swing.systems.trajectory_source.ProgramConfig),
    which holds the values.
    """

    t_approach: float
    t_move: float
    t_hold: float

    def __post_init__(self) -> None:
        for name in ("t_approach", "t_move", "t_hold"):
            if not getattr(self, name) > 0:
                raise ValueError(f"LoadingProgram.{name} = {getattr(self, name)} must be > 0 s")

    @property
    def t_end(self) -> float:
        return self.t_approach + 2 * self.t_move + self.t_hold

    def s(self, t: float) -> float:
        """s(t) of eq. 36 (step 4); 0 before step 4 and after it."""
        t4 = t - self.t_approach
        if t4 < 0.0 or t4 >= 2 * self.t_move + self.t_hold:
            return 0.0
        if t4 < self.t_move:
            return t4 / self.t_move
        if t4 < self.t_move + self.t_hold:
            return 1.0
        return (2 * self.t_move + self.t_hold - t4) / self.t_move

    def in_step4(self, t: float) -> bool:
        return self.t_approach <= t < self.t_end

    def X_BE(self, t: float, X_BE_start: RigidTransform, T1: RigidTransform,
             T2: RigidTransform, k: float = 10.0) -> RigidTransform:
        """The reference of E in B at time t of the program (step 3 then step 4)."""
        return self.X_BE_on(t, Segment(X_BE_start, T1), Segment(T1, T2), k)

    def X_BE_on(self, t: float, approach: Segment, insertion: Segment, k: float = 10.0
                ) -> RigidTransform:
        """`X_BE` on step 3's segment (X_BE_start to T1) and step 4's (T1 to T2)."""
        if t < 0.0:
            return approach.T1
        if t < self.t_approach:
            return approach.at(t / self.t_approach, k)
        return insertion.at(self.s(t), k)


def _about_axis(X_WA: RigidTransform, X_WC: RigidTransform, p_WO: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, float, float, float, float]:
    """The two positions from p_WO, their distances from the vertical through it, the first
    one's angle about it and the angle to the second the shorter way round."""
    a, c = X_WA.translation() - p_WO, X_WC.translation() - p_WO
    angle_a = float(np.arctan2(a[1], a[0]))
    delta = float((np.arctan2(c[1], c[0]) - angle_a + np.pi) % (2.0 * np.pi) - np.pi)
    return a, c, float(np.hypot(a[0], a[1])), float(np.hypot(c[0], c[1])), angle_a, delta


def around_axis(X_WA: RigidTransform, X_WC: RigidTransform, p_WO: np.ndarray, s: float
                ) -> RigidTransform:
    """The pose a fraction s in [0, 1] of the way from X_WA to X_WC round the vertical line
    through p_WO: the position in cylinder coordinates about it (radius, angle the shorter way
    round, height) and the orientation along the geodesic, each interpolated linearly in s.
    Its distance from the line is then between the two ends' throughout, where a straight
    line would cut in towards it (to r cos(delta / 2) for ends delta apart)."""
    a, c, r_a, r_c, angle_a, delta = _about_axis(X_WA, X_WC, p_WO)
    r, angle = (1.0 - s) * r_a + s * r_c, angle_a + s * delta
    p = p_WO + np.array([r * np.cos(angle), r * np.sin(angle), (1.0 - s) * a[2] + s * c[2]])
    return RigidTransform(geodesic(X_WA.rotation(), X_WC.rotation(), s), p)


def around_axis_length(X_WA: RigidTransform, X_WC: RigidTransform, p_WO: np.ndarray) -> float:
    """An upper bound of the length of `around_axis`'s path of the position, and of the
    position's speed in s anywhere on it: the sum of its arc at the larger radius, its change
    of radius and its change of height."""
    a, c, r_a, r_c, _, delta = _about_axis(X_WA, X_WC, p_WO)
    return float(max(r_a, r_c) * abs(delta) + abs(r_c - r_a) + abs(c[2] - a[2]))
