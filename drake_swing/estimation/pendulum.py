r"""Spherical-pendulum model of the trolley: dynamics, Jacobians, sensitivities (paper sec. 3.1).

Everything here is a pure, vectorised numpy function. Arrays carry any number of leading
(particle) dimensions; the per-particle arithmetic is elementwise on arrays of shape (N,).
`step` and `step_with_sensitivity` run compiled numba kernels (same expressions, see "Compiled
kernels" below) for the filter's case, particles x (N, 6) with shared theta (3,), and the numpy
implementations otherwise; `warm_up` compiles or loads the kernels ahead of the first frame.

Conventions
-----------
State (eq. 14), shape (..., 6)::

    x = [phi_x, phi_y, phi_z, dphi_x, dphi_y, dphi_z]

``phi`` are the *geometry* angles of the trolley: the orientation the cameras see is
``R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` (`drake_swing.math.euler.rotation_xyz`), W with z up.

Parameters (eq. 15), shape (3,) or (..., 3), broadcasting against the state::

    theta = [theta1, theta2, theta3]

``theta1``, ``theta2`` (rad) are the angular offsets of the centre of mass about x and y, and
``theta3`` (m, > 0) is the distance from the pivot to the centre of mass.

The dynamics are written in the offset angles of eq. 11,

    Phi_x = phi_x + theta1,    Phi_y = phi_y + theta2,    phi_z,

i.e. the centre of mass hangs along the frame ``R_M = Rx(Phi_x) Ry(Phi_y) Rz(phi_z)``, which
differs from the geometry frame by the fixed offsets. (The paper writes eq. 11 for R_WB itself;
we read it as the centre-of-mass frame so that a trolley at rest shows its tilt ``-theta1``,
``-theta2`` to the cameras, which is what lets the offsets be identified from a stationary
target, sec. 1.) Because theta is constant, ``dPhi = dphi`` and ``ddPhi = ddphi``.

Derivation (eq. 12 -> 13, with the gravity sign corrected)
----------------------------------------------------------
Write ``a = Phi_x``, ``b = Phi_y``, ``s_ = sin``, ``c_ = cos``. Since ``Rz(phi_z) e_z = e_z``,
the third column of R_M does not depend on phi_z::

    r3 = Rx(a) Ry(b) e_z = [s_b, -s_a c_b, c_a c_b]^T.

The trolley is a point mass m at ``p = -theta3 r3`` from the pivot: ``p = (0, 0, -theta3)``
for Phi = 0, i.e. *below* the pivot. Its speed follows from

    dr3/dt = [c_b db, -c_a c_b da + s_a s_b db, -s_a c_b da - c_a s_b db]^T,
    |dr3/dt|^2 = db^2 + c_b^2 da^2,

and its potential energy is ``V = m g e_z^T p = -m g theta3 c_a c_b``. The Lagrangian is

    L = 1/2 m theta3^2 |dr3/dt|^2 + m g theta3 e_z^T r3                                   (12)
      = m theta3^2 [1/2 (db^2 + c_b^2 da^2) + (g / theta3) c_a c_b].

The paper's eq. 12 has ``- m g theta3 e_z^T r3``, which puts the mass above the pivot and makes
the hanging pose an unstable equilibrium; its eq. 13 inherits that sign. With the correct sign
the Euler-Lagrange equations are

    a:  d/dt(c_b^2 da) = -(g/theta3) s_a c_b  ->  c_b^2 dda - 2 s_b c_b da db = -(g/theta3) s_a c_b
    b:  ddb = -s_b c_b da^2 - (g/theta3) s_b c_a

so (eq. 13, corrected; the first line is the paper's form, the second the one computed here,
obtained by dividing numerator and denominator by ``2 theta3 c_b^2``)::

    ddphi_x = (2 dphi_x dphi_y theta3 sin 2Phi_y - 2 g sin Phi_x cos Phi_y)
              / (theta3 cos 2Phi_y + theta3)
            = 2 tan(Phi_y) dphi_x dphi_y - (g/theta3) sin(Phi_x) / cos(Phi_y)
    ddphi_y = -(g/theta3) sin(Phi_y) cos(Phi_x) - 1/2 dphi_x^2 sin 2Phi_y
    ddphi_z = 0

A point mass has no inertia about its own pendulum axis, so phi_z is a free rotation at constant
rate; in the filter it is driven only by the process noise v^3 (eq. 16). The model is singular
at ``cos Phi_y = 0`` (gimbal lock of the XYZ angles, 90 deg swing); there it returns non-finite
values rather than clamping. The paper's amplitudes are below 10 deg.

Equilibrium and small oscillations
----------------------------------
``x = [-theta1, -theta2, phi_z, 0, 0, 0]`` is an equilibrium for any phi_z. Linearised there,
``ddPhi_x = -(g/theta3) Phi_x`` and ``ddPhi_y = -(g/theta3) Phi_y``: stable, with eigenvalues
``+-i sqrt(g/theta3)`` and period ``2 pi sqrt(theta3/g)`` (plus a double zero for phi_z).

Jacobians
---------
With ``k = g / theta3``, ``u = dphi_x``, ``v = dphi_y``, the non-constant entries of
``A = dF/dx`` (rows/columns ordered as x; rows 0-2 are ``[0 | I]``, row 5 is zero) are::

    A[3,0] = -k c_a / c_b                A[3,1] = (2 u v - k s_a s_b) / c_b^2
    A[3,3] = 2 tan(b) v                  A[3,4] = 2 tan(b) u
    A[4,0] = k s_a s_b                   A[4,1] = -cos(2b) u^2 - k c_a c_b
    A[4,3] = -sin(2b) u

Since theta1, theta2 enter only through Phi, ``dF/dtheta1 = A[:, 0]`` and
``dF/dtheta2 = A[:, 1]``; theta3 enters through ``dk/dtheta3 = -k/theta3``::

    dF/dtheta3 = [0, 0, 0, k s_a / (theta3 c_b), k s_b c_a / theta3, 0]^T.

Discretisation and sensitivity (eq. 17-20)
------------------------------------------
F_d (eq. 1) integrates ``xdot = F(x, theta)`` (eq. 17) over the frame interval dt. `step` uses
classic RK4 with ``substeps`` equal substeps; `step_euler` is the paper's explicit Euler (sec.
5.1) at step ``h`` = 0.2 ms, using ``n = ceil(dt/h)`` equal substeps of ``dt/n <= h`` (with a
1e-9 tolerance so that an exact multiple does not gain an extra substep).

Eq. 19 needs ``dF_d/dtheta``. The sensitivity ``S = dx/dtheta`` (shape (..., 6, 3)) obeys eq. 20,

    dS/dt = A(x, theta) S + dF/dtheta(x, theta),    S(t_{k-1}) = 0,

which is integrated jointly with the state by the same scheme on the augmented system (x, S).
For Runge-Kutta methods, including explicit Euler, applying the scheme to the augmented system
gives exactly the derivative of the discrete map, so ``S_next`` is the Jacobian of the F_d that
produced ``x_next`` (to rounding), not just an approximation of the continuous sensitivity.
"""

import math

import numpy as np
from numba import njit, prange

from drake_swing.estimation.kernels import kernel_array, use_parallel

GRAVITY = 9.81  # m/s^2, as in the paper (eq. 13)
EULER_STEP = 2e-4  # s, the paper's Euler step size (sec. 5.1)

# Guards ceil(dt/h) against rounding: 0.002 / 2e-4 = 10.000000000000002 must give 10 substeps.
_SUBSTEP_TOLERANCE = 1e-9


# ---------------------------------------------------------------------------------------------
# Input validation
# ---------------------------------------------------------------------------------------------


def _as_state(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0 or x.shape[-1] != 6:
        raise ValueError(
            f"x must have shape (..., 6) = [phi_x, phi_y, phi_z, dphi_x, dphi_y, dphi_z], got "
            f"shape {x.shape}; stack the particle states along the leading dimensions"
        )
    return x


def _as_theta(theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=np.float64)
    if theta.ndim == 0 or theta.shape[-1] != 3:
        raise ValueError(
            f"theta must have shape (3,) or (..., 3) = [theta1, theta2, theta3], got shape "
            f"{theta.shape}"
        )
    if not np.all(theta[..., 2] > 0.0):
        raise ValueError(
            "theta[..., 2] (theta3, pivot-to-centre-of-mass distance in m) must be > 0, got "
            f"min {np.min(theta[..., 2])}; pass a positive distance (the model divides by theta3 "
            "and a mass at or above the pivot is not a hanging pendulum)"
        )
    return theta


def _as_sensitivity(S: np.ndarray) -> np.ndarray:
    S = np.asarray(S, dtype=np.float64)
    if S.ndim < 2 or S.shape[-2:] != (6, 3):
        raise ValueError(
            f"S (sensitivity dx/dtheta) must have shape (..., 6, 3), got shape {S.shape}; pass "
            "np.zeros(x.shape[:-1] + (6, 3)) to get dF_d/dtheta for one step"
        )
    return S


def _leading_shape(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError:
        raise ValueError(
            f"leading (particle) dimensions {shapes} of x, theta (and S) do not broadcast; "
            "pass theta of shape (3,) for shared parameters or matching x's leading shape"
        ) from None


def _check_step_args(dt: float, name: str = "dt") -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"{name} must be a finite time step > 0 s, got {dt}")
    return dt


def _check_substeps(substeps: int) -> int:
    if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    return int(substeps)


def _euler_substeps(dt: float, h: float) -> int:
    return max(1, math.ceil(dt / h - _SUBSTEP_TOLERANCE))


# ---------------------------------------------------------------------------------------------
# Elementwise per-particle maths (arrays of shape (N,) or any common shape)
# ---------------------------------------------------------------------------------------------


def _accelerations(
    Phi_x: np.ndarray, Phi_y: np.ndarray, u: np.ndarray, v: np.ndarray, theta3: np.ndarray, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """(ddphi_x, ddphi_y) of the corrected eq. 13, elementwise."""
    k = g / theta3
    sa, ca = np.sin(Phi_x), np.cos(Phi_x)
    sb, cb = np.sin(Phi_y), np.cos(Phi_y)
    ddx = 2.0 * (sb / cb) * u * v - k * sa / cb
    ddy = -k * sb * ca - sb * cb * u * u
    return ddx, ddy


def _partials(
    Phi_x: np.ndarray, Phi_y: np.ndarray, u: np.ndarray, v: np.ndarray, theta3: np.ndarray, g: float
) -> tuple[np.ndarray, ...]:
    """Non-constant entries of dF/dx and the theta3 column of dF/dtheta, elementwise.

    Returns (a30, a31, a33, a34, a40, a41, a43, b3, b4); see the module docstring.
    """
    k = g / theta3
    sa, ca = np.sin(Phi_x), np.cos(Phi_x)
    sb, cb = np.sin(Phi_y), np.cos(Phi_y)
    tb = sb / cb
    a30 = -k * ca / cb
    a31 = (2.0 * u * v - k * sa * sb) / (cb * cb)
    a33 = 2.0 * tb * v
    a34 = 2.0 * tb * u
    a40 = k * sa * sb
    a41 = -(cb * cb - sb * sb) * u * u - k * ca * cb
    a43 = -2.0 * sb * cb * u
    b3 = k * sa / (cb * theta3)
    b4 = k * sb * ca / theta3
    return a30, a31, a33, a34, a40, a41, a43, b3, b4


def _offset_angles(x: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, ...]:
    """Phi_x, Phi_y (eq. 11) and the rates used by the dynamics."""
    return x[..., 0] + theta[..., 0], x[..., 1] + theta[..., 1], x[..., 3], x[..., 4]


def _xdot(x: np.ndarray, theta: np.ndarray, g: float, lead: tuple[int, ...]) -> np.ndarray:
    Phi_x, Phi_y, u, v = _offset_angles(x, theta)
    ddx, ddy = _accelerations(Phi_x, Phi_y, u, v, theta[..., 2], g)
    out = np.empty(lead + (6,))
    out[..., 0:3] = x[..., 3:6]
    out[..., 3] = ddx
    out[..., 4] = ddy
    out[..., 5] = 0.0
    return out


def _sdot(
    x: np.ndarray, S: np.ndarray, theta: np.ndarray, g: float, lead: tuple[int, ...]
) -> np.ndarray:
    """dS/dt = A S + dF/dtheta (eq. 20), exploiting the sparsity of A."""
    Phi_x, Phi_y, u, v = _offset_angles(x, theta)
    a30, a31, a33, a34, a40, a41, a43, b3, b4 = _partials(Phi_x, Phi_y, u, v, theta[..., 2], g)
    out = np.empty(lead + (6, 3))
    out[..., 0:3, :] = S[..., 3:6, :]
    out[..., 3, :] = (
        a30[..., None] * S[..., 0, :]
        + a31[..., None] * S[..., 1, :]
        + a33[..., None] * S[..., 3, :]
        + a34[..., None] * S[..., 4, :]
    )
    out[..., 4, :] = (
        a40[..., None] * S[..., 0, :]
        + a41[..., None] * S[..., 1, :]
        + a43[..., None] * S[..., 3, :]
    )
    out[..., 5, :] = 0.0
    # dF/dtheta: columns 0, 1 equal A[:, 0], A[:, 1] (theta1, theta2 enter only through Phi).
    out[..., 3, 0] += a30
    out[..., 3, 1] += a31
    out[..., 3, 2] += b3
    out[..., 4, 0] += a40
    out[..., 4, 1] += a41
    out[..., 4, 2] += b4
    return out


# ---------------------------------------------------------------------------------------------
# Numpy reference integrators (any broadcastable shapes; the fallback of `step` and
# `step_with_sensitivity`, and the reference the compiled kernels are tested against)
# ---------------------------------------------------------------------------------------------


def _step_numpy(
    x: np.ndarray, theta: np.ndarray, dt: float, substeps: int = 4, g: float = GRAVITY
) -> np.ndarray:
    """`step` in numpy: RK4 over dt in `substeps` equal substeps, any broadcast shapes."""
    x, theta = _as_state(x), _as_theta(theta)
    dt, n, g = _check_step_args(dt), _check_substeps(substeps), float(g)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1])
    x = np.broadcast_to(x, lead + (6,))
    h = dt / n
    for _ in range(n):
        # Same expressions, in the same order, as step_with_sensitivity: bitwise-equal states.
        k1 = _xdot(x, theta, g, lead)
        k2 = _xdot(x + (0.5 * h) * k1, theta, g, lead)
        k3 = _xdot(x + (0.5 * h) * k2, theta, g, lead)
        k4 = _xdot(x + h * k3, theta, g, lead)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def _step_with_sensitivity_numpy(
    x: np.ndarray,
    S: np.ndarray,
    theta: np.ndarray,
    dt: float,
    substeps: int = 4,
    g: float = GRAVITY,
) -> tuple[np.ndarray, np.ndarray]:
    """`step_with_sensitivity` in numpy, any broadcast shapes."""
    x, theta, S = _as_state(x), _as_theta(theta), _as_sensitivity(S)
    dt, n, g = _check_step_args(dt), _check_substeps(substeps), float(g)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1], S.shape[:-2])
    x = np.broadcast_to(x, lead + (6,))
    S = np.broadcast_to(S, lead + (6, 3))
    h = dt / n
    for _ in range(n):
        k1, K1 = _xdot(x, theta, g, lead), _sdot(x, S, theta, g, lead)
        x2, S2 = x + (0.5 * h) * k1, S + (0.5 * h) * K1
        k2, K2 = _xdot(x2, theta, g, lead), _sdot(x2, S2, theta, g, lead)
        x3, S3 = x + (0.5 * h) * k2, S + (0.5 * h) * K2
        k3, K3 = _xdot(x3, theta, g, lead), _sdot(x3, S3, theta, g, lead)
        x4, S4 = x + h * k3, S + h * K3
        k4, K4 = _xdot(x4, theta, g, lead), _sdot(x4, S4, theta, g, lead)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        S = S + (h / 6.0) * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
    return x, S


# ---------------------------------------------------------------------------------------------
# Compiled kernels (numba)
# ---------------------------------------------------------------------------------------------
# Layout: particles are processed in blocks of _LANES. A block is transposed into a work array W
# of _ROWS rows of _LANES contiguous doubles (row r, lane b at W[r * _LANES + b]): rows 0-5 the
# state, rows 6-23 the sensitivity (row 6 + 3 i + j = S[i, j]), row 24 a running sum of |sin/cos
# argument|. The lane loop has no calls and constant row offsets, so LLVM vectorises it across
# particles (4 lanes per AVX2 instruction). That needs sin/cos without a libm call:
# `_nb_sincos` below. Everything else repeats the numpy expressions term for term, in the same
# order and without fast-math, so the only difference from the numpy path is sin/cos (within 2
# ulp of libm; the results agree to ~1e-15), and the `step` and `step_with_sensitivity` kernels
# give bitwise-equal states. Terms the numpy path adds as exact zeros (row 5 of xdot and of
# dS/dt) are skipped.
#
# error_model="numpy": float division by zero gives inf/nan, as numpy does, instead of raising.
# nogil: the estimator may run other threads while a frame propagates.
_JIT = {"cache": True, "error_model": "numpy", "nogil": True}
_INLINE = {"cache": True, "error_model": "numpy", "inline": "always"}
_LANES = 16
_ROW_S, _ROW_ARGS, _ROWS = 6, 24, 25

# pi/2 in three parts of 33 significant bits: k * part is exact for |k| < 2^20, so the reduction
# a - k pi/2 is accurate to ~1 ulp of the result for |a| well beyond _TRIG_LIMIT (Cody-Waite).
_PIO2_HI = float.fromhex("0x1.921fb544p+0")
_PIO2_MID = float.fromhex("0x1.0b4611a6p-34")
_PIO2_LO = float.fromhex("0x1.3198a2e037073p-69")
_TWO_OVER_PI = 2.0 / math.pi
# Particles whose sin/cos arguments sum (over all stages) beyond this, or are not finite, are
# recomputed by the numpy path (libm sin/cos): exact fallback for wild or diverged particles.
_TRIG_LIMIT = 1e5
# Taylor coefficients (-1)^n / (2n+1)! (n = 1..8) and (-1)^n / (2n)! (n = 2..8). On |r| <= pi/4
# the first omitted terms, r^19/19! and r^18/18!, are below 1e-19 and 3e-18: under 0.05 ulp.
_SIN_TAYLOR = tuple((-1.0) ** n / math.factorial(2 * n + 1) for n in range(1, 9))
_COS_TAYLOR = tuple((-1.0) ** n / math.factorial(2 * n) for n in range(2, 9))


@njit(**_INLINE)
def _nb_sincos(a):
    """(sin a, cos a) in branch-free arithmetic, so that it vectorises; see _TRIG_LIMIT."""
    # np.floor stays float (math.floor returns an int in numba, as in Python).
    k = np.floor(a * _TWO_OVER_PI + 0.5)  # nearest multiple of pi/2
    r = ((a - k * _PIO2_HI) - k * _PIO2_MID) - k * _PIO2_LO  # |r| <= pi/4 (+ rounding)
    z = r * r
    # Horner in z; written out (a loop would stop the lane loop from being the innermost one).
    ps = _SIN_TAYLOR[6] + z * _SIN_TAYLOR[7]
    ps = _SIN_TAYLOR[5] + z * ps
    ps = _SIN_TAYLOR[4] + z * ps
    ps = _SIN_TAYLOR[3] + z * ps
    ps = _SIN_TAYLOR[2] + z * ps
    ps = _SIN_TAYLOR[1] + z * ps
    ps = _SIN_TAYLOR[0] + z * ps
    pc = _COS_TAYLOR[5] + z * _COS_TAYLOR[6]
    pc = _COS_TAYLOR[4] + z * pc
    pc = _COS_TAYLOR[3] + z * pc
    pc = _COS_TAYLOR[2] + z * pc
    pc = _COS_TAYLOR[1] + z * pc
    pc = _COS_TAYLOR[0] + z * pc
    s = r + r * z * ps  # r - r^3/3! + ...
    c = 1.0 - 0.5 * z + z * z * pc  # 1 - r^2/2! + r^4/4! - ...
    q = k - 4.0 * np.floor(0.25 * k)  # quadrant, k mod 4
    odd = (q == 1.0) | (q == 3.0)
    sin_a = (c if odd else s) * (-1.0 if q >= 2.0 else 1.0)
    cos_a = (s if odd else c) * (-1.0 if (q == 1.0) | (q == 2.0) else 1.0)
    return sin_a, cos_a


@njit(**_INLINE)
def _nb_slope(x0, x1, u, v, th1, th2, k):
    """ddphi_x, ddphi_y of `_accelerations` at one stage, with the trig `_nb_partials` needs."""
    Phi_x, Phi_y = x0 + th1, x1 + th2
    sa, ca = _nb_sincos(Phi_x)
    sb, cb = _nb_sincos(Phi_y)
    ddx = 2.0 * (sb / cb) * u * v - k * sa / cb
    ddy = -k * sb * ca - sb * cb * u * u
    return ddx, ddy, (sa, ca, sb, cb, u, v), abs(Phi_x) + abs(Phi_y)


@njit(**_INLINE)
def _nb_partials(stage, k, th3):
    """`_partials` at one stage: (a30, a31, a33, a34, a40, a41, a43, b3, b4)."""
    sa, ca, sb, cb, u, v = stage
    tb = sb / cb
    a30 = -k * ca / cb
    a31 = (2.0 * u * v - k * sa * sb) / (cb * cb)
    a33 = 2.0 * tb * v
    a34 = 2.0 * tb * u
    a40 = k * sa * sb
    a41 = -(cb * cb - sb * sb) * u * u - k * ca * cb
    a43 = -2.0 * sb * cb * u
    b3 = k * sa / (cb * th3)
    b4 = k * sb * ca / th3
    return (a30, a31, a33, a34, a40, a41, a43, b3, b4)


@njit(**_INLINE)
def _nb_state_substep(W, b, th1, th2, k, h):
    """One RK4 substep of `_step_numpy` on lane b of W, in place; returns the four stages."""
    c, e = 0.5 * h, h / 6.0
    x0, x1, x2 = W[b], W[_LANES + b], W[2 * _LANES + b]
    x3, x4, x5 = W[3 * _LANES + b], W[4 * _LANES + b], W[5 * _LANES + b]
    a1, b1, st1, m1 = _nb_slope(x0, x1, x3, x4, th1, th2, k)
    # Stage states: only rows 0, 1, 3, 4 feed the slopes (phi_z and its rate do not).
    y0, y1, y3, y4 = x0 + c * x3, x1 + c * x4, x3 + c * a1, x4 + c * b1
    a2, b2, st2, m2 = _nb_slope(y0, y1, y3, y4, th1, th2, k)
    z0, z1, z3, z4 = x0 + c * y3, x1 + c * y4, x3 + c * a2, x4 + c * b2
    a3, b3, st3, m3 = _nb_slope(z0, z1, z3, z4, th1, th2, k)
    w0, w1, w3, w4 = x0 + h * z3, x1 + h * z4, x3 + h * a3, x4 + h * b3
    a4, b4, st4, m4 = _nb_slope(w0, w1, w3, w4, th1, th2, k)
    W[b] = x0 + e * (x3 + 2.0 * y3 + 2.0 * z3 + w3)
    W[_LANES + b] = x1 + e * (x4 + 2.0 * y4 + 2.0 * z4 + w4)
    W[2 * _LANES + b] = x2 + e * (x5 + 2.0 * x5 + 2.0 * x5 + x5)
    W[3 * _LANES + b] = x3 + e * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    W[4 * _LANES + b] = x4 + e * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    W[_ROW_ARGS * _LANES + b] += m1 + m2 + m3 + m4
    return st1, st2, st3, st4


@njit(**_INLINE)
def _nb_sdot_rows(t0, t1, t3, t4, p, forcing):
    """Rows 3, 4 of `_sdot` for one column s (rows t0, t1, t3, t4 used): A s + dF/dtheta_j."""
    f3, f4 = forcing
    d3 = p[0] * t0 + p[1] * t1 + p[2] * t3 + p[3] * t4 + f3
    d4 = p[4] * t0 + p[5] * t1 + p[6] * t3 + f4
    return d3, d4


@njit(**_INLINE)
def _nb_forcing(p, j):
    """Rows 3, 4 of dF/dtheta_j from the partials p: theta1, theta2 enter only through Phi
    (columns A[:, 0], A[:, 1]); theta3 through k (b3, b4). Literal indices (no tuple lookup)."""
    if j == 0:
        return p[0], p[4]
    if j == 1:
        return p[1], p[5]
    return p[7], p[8]


@njit(**_INLINE)
def _nb_column_substep(W, b, j, p1, p2, p3, p4, h):
    """One RK4 substep of sensitivity column j (dx/dtheta_j) on lane b of W, in place."""
    c, e = 0.5 * h, h / 6.0
    o = (_ROW_S + j) * _LANES + b  # row i of the column at o + 3 i _LANES
    s0, s1, s2 = W[o], W[o + 3 * _LANES], W[o + 6 * _LANES]
    s3, s4, s5 = W[o + 9 * _LANES], W[o + 12 * _LANES], W[o + 15 * _LANES]
    d3, d4 = _nb_sdot_rows(s0, s1, s3, s4, p1, _nb_forcing(p1, j))
    t0, t1, t3, t4 = s0 + c * s3, s1 + c * s4, s3 + c * d3, s4 + c * d4
    f3, f4 = _nb_sdot_rows(t0, t1, t3, t4, p2, _nb_forcing(p2, j))
    u0, u1, u3, u4 = s0 + c * t3, s1 + c * t4, s3 + c * f3, s4 + c * f4
    g3, g4 = _nb_sdot_rows(u0, u1, u3, u4, p3, _nb_forcing(p3, j))
    w0, w1, w3, w4 = s0 + h * u3, s1 + h * u4, s3 + h * g3, s4 + h * g4
    q3, q4 = _nb_sdot_rows(w0, w1, w3, w4, p4, _nb_forcing(p4, j))
    W[o] = s0 + e * (s3 + 2.0 * t3 + 2.0 * u3 + w3)
    W[o + 3 * _LANES] = s1 + e * (s4 + 2.0 * t4 + 2.0 * u4 + w4)
    W[o + 6 * _LANES] = s2 + e * (s5 + 2.0 * s5 + 2.0 * s5 + s5)
    W[o + 9 * _LANES] = s3 + e * (d3 + 2.0 * f3 + 2.0 * g3 + q3)
    W[o + 12 * _LANES] = s4 + e * (d4 + 2.0 * f4 + 2.0 * g4 + q4)


@njit(**_JIT)
def _nb_state_block(W, th1, th2, th3, h, n, g):
    k = g / th3
    for _ in range(n):
        for b in range(_LANES):
            _nb_state_substep(W, b, th1, th2, k, h)


@njit(**_JIT)
def _nb_sensitivity_block(W, th1, th2, th3, h, n, g):
    k = g / th3
    for _ in range(n):
        for b in range(_LANES):
            st1, st2, st3, st4 = _nb_state_substep(W, b, th1, th2, k, h)
            p1, p2 = _nb_partials(st1, k, th3), _nb_partials(st2, k, th3)
            p3, p4 = _nb_partials(st3, k, th3), _nb_partials(st4, k, th3)
            # Written out, not a loop over j: the lane loop must stay innermost to vectorise.
            _nb_column_substep(W, b, 0, p1, p2, p3, p4, h)
            _nb_column_substep(W, b, 1, p1, p2, p3, p4, h)
            _nb_column_substep(W, b, 2, p1, p2, p3, p4, h)


@njit(**_JIT)
def _nb_load(a, start, W, row0):
    """Rows row0.. of W from a[start:start + _LANES] (N, m); the last particle pads the block."""
    last = a.shape[0] - 1
    for b in range(_LANES):
        i = min(start + b, last)
        for r in range(a.shape[1]):
            W[(row0 + r) * _LANES + b] = a[i, r]


@njit(**_JIT)
def _nb_store(W, row0, out, start):
    for b in range(min(_LANES, out.shape[0] - start)):
        for r in range(out.shape[1]):
            out[start + b, r] = W[(row0 + r) * _LANES + b]


@njit(**_JIT)
def _nb_flag(W, start, flagged):
    """Marks the block's particles whose sin/cos arguments left the fast range; returns count."""
    count = 0
    for b in range(min(_LANES, flagged.shape[0] - start)):
        # Written as "not <=" so that nan counts as out of range.
        bad = not W[_ROW_ARGS * _LANES + b] <= _TRIG_LIMIT
        flagged[start + b] = bad
        count += bad
    return count


@njit(**_JIT)
def _nb_step_one_block(x, theta, h, n, g, x_out, flagged, start, W):
    _nb_load(x, start, W, 0)
    W[_ROW_ARGS * _LANES : (_ROW_ARGS + 1) * _LANES] = 0.0
    _nb_state_block(W, theta[0], theta[1], theta[2], h, n, g)
    _nb_store(W, 0, x_out, start)
    return _nb_flag(W, start, flagged)


@njit(**_JIT)
def _nb_sensitivity_one_block(x, S, theta, h, n, g, x_out, S_out, flagged, start, W):
    _nb_load(x, start, W, 0)
    _nb_load(S, start, W, _ROW_S)
    W[_ROW_ARGS * _LANES : (_ROW_ARGS + 1) * _LANES] = 0.0
    _nb_sensitivity_block(W, theta[0], theta[1], theta[2], h, n, g)
    _nb_store(W, 0, x_out, start)
    _nb_store(W, _ROW_S, S_out, start)
    return _nb_flag(W, start, flagged)


# Kernels. x, x_out (N, 6); S, S_out (N, 18) = (N, 6, 3) reshaped; theta (3,); all C-contiguous
# float64; flagged (N,) bool. Each block is read completely before it is written, so the outputs
# may be the inputs. Return the number of flagged particles (to be redone by the numpy path).
@njit(**_JIT)
def _step_kernel(x, theta, h, n, g, x_out, flagged):
    W = np.empty(_ROWS * _LANES)
    count = 0
    for start in range(0, x.shape[0], _LANES):
        count += _nb_step_one_block(x, theta, h, n, g, x_out, flagged, start, W)
    return count


@njit(**_JIT)
def _sensitivity_kernel(x, S, theta, h, n, g, x_out, S_out, flagged):
    W = np.empty(_ROWS * _LANES)
    count = 0
    for start in range(0, x.shape[0], _LANES):
        count += _nb_sensitivity_one_block(x, S, theta, h, n, g, x_out, S_out, flagged, start, W)
    return count


@njit(parallel=True, **_JIT)
def _step_kernel_parallel(x, theta, h, n, g, x_out, flagged):
    count = 0
    for blk in prange((x.shape[0] + _LANES - 1) // _LANES):
        W = np.empty(_ROWS * _LANES)
        count += _nb_step_one_block(x, theta, h, n, g, x_out, flagged, blk * _LANES, W)
    return count


@njit(parallel=True, **_JIT)
def _sensitivity_kernel_parallel(x, S, theta, h, n, g, x_out, S_out, flagged):
    count = 0
    for blk in prange((x.shape[0] + _LANES - 1) // _LANES):
        W = np.empty(_ROWS * _LANES)
        count += _nb_sensitivity_one_block(
            x, S, theta, h, n, g, x_out, S_out, flagged, blk * _LANES, W
        )
    return count


# Parallel kernels (prange over blocks) are used from this many particles on (None: never) when
# numba has more than one thread, the rule of all the estimator's kernels. On the 2-core target
# they are up to ~2x faster on an idle machine, but when another process keeps a core busy a
# parallel call waits for its descheduled worker thread and can take several times longer than
# the serial one (benchmarks/bench_pendulum.py --busy-core): such runs should use one numba
# thread, as the main job does for its two experiments in parallel processes.
PARALLEL_MIN_PARTICLES: int | None = 512


def _use_parallel(n_particles: int) -> bool:
    return PARALLEL_MIN_PARTICLES is not None and use_parallel(n_particles,
                                                               PARALLEL_MIN_PARTICLES)


def warm_up() -> None:
    """Compile the kernels, or load them from numba's on-disk cache, on tiny inputs.

    The first call in a fresh environment compiles (seconds) and writes the cache next to this
    module; later processes load it (well under a second). Call at estimator construction so
    that the first live frame does not stall.
    """
    x, S, theta = np.zeros((1, 6)), np.zeros((1, 18)), np.array([0.0, 0.0, 1.0])
    x_out, S_out, flagged = np.empty((1, 6)), np.empty((1, 18)), np.empty(1, dtype=np.bool_)
    for kernel in (_step_kernel, _step_kernel_parallel):
        kernel(x, theta, 0.01, 1, GRAVITY, x_out, flagged)
    for kernel in (_sensitivity_kernel, _sensitivity_kernel_parallel):
        kernel(x, S, theta, 0.01, 1, GRAVITY, x_out, S_out, flagged)


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def derivatives(x: np.ndarray, theta: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """Continuous-time model xdot = F(x, theta) (eq. 13, gravity sign corrected; eq. 17).

    x: (..., 6) states (eq. 14); theta: (3,) or (..., 3) parameters (eq. 15), broadcasting
    against x's leading dimensions. Returns xdot of the broadcast shape (..., 6).
    """
    x, theta = _as_state(x), _as_theta(theta)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1])
    return _xdot(x, theta, float(g), lead)


def jacobian_x(x: np.ndarray, theta: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """Analytic dF/dx of eq. 17, shape (..., 6, 6); the A(x, theta) of eq. 20."""
    x, theta = _as_state(x), _as_theta(theta)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1])
    Phi_x, Phi_y, u, v = _offset_angles(x, theta)
    a30, a31, a33, a34, a40, a41, a43, _, _ = _partials(Phi_x, Phi_y, u, v, theta[..., 2], float(g))
    A = np.zeros(lead + (6, 6))
    A[..., 0, 3] = A[..., 1, 4] = A[..., 2, 5] = 1.0
    A[..., 3, 0], A[..., 3, 1], A[..., 3, 3], A[..., 3, 4] = a30, a31, a33, a34
    A[..., 4, 0], A[..., 4, 1], A[..., 4, 3] = a40, a41, a43
    return A


def jacobian_theta(x: np.ndarray, theta: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """Analytic dF/dtheta of eq. 17, shape (..., 6, 3); the forcing term of eq. 20."""
    x, theta = _as_state(x), _as_theta(theta)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1])
    Phi_x, Phi_y, u, v = _offset_angles(x, theta)
    a30, a31, _, _, a40, a41, _, b3, b4 = _partials(Phi_x, Phi_y, u, v, theta[..., 2], float(g))
    B = np.zeros(lead + (6, 3))
    B[..., 3, 0], B[..., 3, 1], B[..., 3, 2] = a30, a31, b3
    B[..., 4, 0], B[..., 4, 1], B[..., 4, 2] = a40, a41, b4
    return B


def step(
    x: np.ndarray, theta: np.ndarray, dt: float, substeps: int = 4, g: float = GRAVITY
) -> np.ndarray:
    """F_d of eq. 1: integrates eq. 17 over dt with classic RK4 in `substeps` equal substeps.

    Returns x_next of shape (..., 6) (x and theta leading dimensions broadcast). Particles
    x (N, 6) with shared theta (3,) run in the compiled kernel (see `warm_up`), which agrees
    with the numpy path to rounding (sin/cos); other shapes use the numpy path.
    """
    x, theta = _as_state(x), _as_theta(theta)
    dt, n, g = _check_step_args(dt), _check_substeps(substeps), float(g)
    if not (x.ndim == 2 and theta.ndim == 1):
        return _step_numpy(x, theta, dt, n, g)
    x, theta = kernel_array(x), kernel_array(theta)
    x_out = np.empty(x.shape)
    flagged = np.empty(x.shape[0], dtype=np.bool_)
    kernel = _step_kernel_parallel if _use_parallel(x.shape[0]) else _step_kernel
    if kernel(x, theta, dt / n, n, g, x_out, flagged):
        x_out[flagged] = _step_numpy(x[flagged], theta, dt, n, g)
    return x_out


def step_with_sensitivity(
    x: np.ndarray,
    S: np.ndarray,
    theta: np.ndarray,
    dt: float,
    substeps: int = 4,
    g: float = GRAVITY,
) -> tuple[np.ndarray, np.ndarray]:
    """RK4 over dt on the state (eq. 17) jointly with the sensitivity ODE (eq. 20).

    S: (..., 6, 3) sensitivity dx/dtheta at the start of the step. With S = 0 the returned
    S_next is dF_d/dtheta, the gradient eq. 19 needs; x_next equals `step` (same arguments).
    Returns (x_next (..., 6), S_next (..., 6, 3)). x (N, 6) with shared theta (3,) and S of shape
    (N, 6, 3) (or broadcasting to it) run in the compiled kernel, as in `step`; other shapes use
    the numpy path.
    """
    x, theta, S = _as_state(x), _as_theta(theta), _as_sensitivity(S)
    dt, n, g = _check_step_args(dt), _check_substeps(substeps), float(g)
    if not (
        x.ndim == 2
        and theta.ndim == 1
        and _leading_shape(x.shape[:-1], S.shape[:-2]) == x.shape[:-1]
    ):
        return _step_with_sensitivity_numpy(x, S, theta, dt, n, g)
    if S.shape != x.shape + (3,):
        S = np.broadcast_to(S, x.shape + (3,))  # e.g. one S for all: same kernel as `step`
    x, S, theta = kernel_array(x), kernel_array(S), kernel_array(theta)
    N = x.shape[0]
    x_out, S_out = np.empty(x.shape), np.empty(S.shape)
    flagged = np.empty(N, dtype=np.bool_)
    kernel = _sensitivity_kernel_parallel if _use_parallel(N) else _sensitivity_kernel
    S_rows, S_out_rows = S.reshape(N, 18), S_out.reshape(N, 18)  # views
    if kernel(x, S_rows, theta, dt / n, n, g, x_out, S_out_rows, flagged):
        x_out[flagged], S_out[flagged] = _step_with_sensitivity_numpy(
            x[flagged], S[flagged], theta, dt, n, g
        )
    return x_out, S_out


def step_euler(
    x: np.ndarray, theta: np.ndarray, dt: float, h: float = EULER_STEP, g: float = GRAVITY
) -> np.ndarray:
    """The paper's F_d (sec. 5.1): explicit Euler on eq. 17 over dt.

    Uses n = ceil(dt/h) equal substeps of dt/n <= h, so dt need not be a multiple of h.
    """
    x, theta = _as_state(x), _as_theta(theta)
    dt, h, g = _check_step_args(dt), _check_step_args(h, "h"), float(g)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1])
    x = np.broadcast_to(x, lead + (6,))
    n = _euler_substeps(dt, h)
    hn = dt / n
    for _ in range(n):
        x = x + hn * _xdot(x, theta, g, lead)
    return x


def step_euler_with_sensitivity(
    x: np.ndarray,
    S: np.ndarray,
    theta: np.ndarray,
    dt: float,
    h: float = EULER_STEP,
    g: float = GRAVITY,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's explicit Euler on eq. 13 and eq. 20 jointly (sec. 5.1), ceil(dt/h) substeps.

    Same conventions as `step_with_sensitivity`; x_next equals `step_euler`.
    """
    x, theta, S = _as_state(x), _as_theta(theta), _as_sensitivity(S)
    dt, h, g = _check_step_args(dt), _check_step_args(h, "h"), float(g)
    lead = _leading_shape(x.shape[:-1], theta.shape[:-1], S.shape[:-2])
    x = np.broadcast_to(x, lead + (6,))
    S = np.broadcast_to(S, lead + (6, 3))
    n = _euler_substeps(dt, h)
    hn = dt / n
    for _ in range(n):
        # Both increments from the start-of-substep values (explicit Euler on the pair).
        x, S = x + hn * _xdot(x, theta, g, lead), S + hn * _sdot(x, S, theta, g, lead)
    return x, S


def equilibrium_angles(theta: np.ndarray) -> np.ndarray:
    """Geometry angles of the trolley at rest: Phi = 0, i.e. phi = (-theta1, -theta2, phi_z).

    phi_z is arbitrary at rest (no restoring torque about the pendulum axis); 0 is returned.
    theta: (3,) or (..., 3). Returns (..., 3).
    """
    theta = _as_theta(theta)
    out = np.zeros(theta.shape)
    out[..., 0] = -theta[..., 0]
    out[..., 1] = -theta[..., 1]
    return out
