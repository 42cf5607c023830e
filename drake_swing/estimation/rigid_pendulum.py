r"""Rigid-body model of the trolley on its hook: dynamics, Jacobians, sensitivities (issue 11).

The paper's model (drake_swing.estimation.pendulum, eq. 13) is a point mass: it has no inertia
about its own pendulum axis, so it predicts no yaw, and one length theta3 for both swing axes.
The trolley is a plane frame that turns tens of degrees on its hook in a two-axis swing, with
different inertia about x and y. This module models it as what it is: a rigid body B hanging
from the pivot P (= Bo, the origin of B) on the revolute joints x -> y -> z, so its generalised
coordinates are the same geometry angles phi as the paper's (eq. 11, `rotation_xyz`) and the
image model is unchanged.

Conventions
-----------
State (eq. 14), shape (..., 6): ``x = [phi_x, phi_y, phi_z, dphi_x, dphi_y, dphi_z]`` with
``R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z)``, W with z up, as in `pendulum`.

Parameters, shape (4,)::

    theta = [theta1, theta2, theta3, theta4]

theta1, theta2 (rad) and theta3 (m) place the centre of mass Bcm with the meaning of eq. 11 in
`pendulum`: the trolley at rest (phi_z = 0) shows the tilt ``phi = (-theta1, -theta2)``, and
theta3 is the pivot-to-centre-of-mass distance. With ``Rx(-theta1) Ry(-theta2) p_BCm =
(0, 0, -theta3)``,

    p_BCm = theta3 (-sin theta2 cos theta1, sin theta1, -cos theta1 cos theta2).        (R1)

theta4 (-) is the mass fraction of an unknown load, m_L / (m_T + m_L), on the empty trolley T
whose mass properties come from its geometry (drake_swing.math.trolley): m_T, p_BTcm, I_BBo^T.

Why not a general inertia. The dynamics (R3 below) are homogeneous of degree one in the pair
(I_BBo / m, p_BCm): scaling both by any lambda > 0 changes nothing. A general rigid body with a
learned inertia therefore cannot identify its centre-of-mass distance theta3 at all, only
I_BBo / (m theta3) (the "equivalent lengths" matrix) and the direction of p_BCm, whatever the
motion. The scale is fixed by what is known: the empty trolley's own mass and inertia. So the
unknown is a load, a point mass m_L at p_BL, which with the trolley has the centre of mass R1
(that fixes p_BL given theta4) and the inertia about the pivot

    p_BL = (p_BCm - (1 - theta4) p_BTcm) / theta4,
    I_BBo / m = (1 - theta4) I_BBo^T / m_T + theta4 (|p_BL|^2 1 - p_BL p_BL^T),          (R2)

positive definite and satisfying the triangle inequality by construction (a sum of two
physical inertias). It models the simulated station's loads (steel spheres) up to the sphere's
own inertia, 0.4 m_L r^2, which it leaves out: for 5 kg at most 0.3 % of I_BBo about x and y,
1-4 % about z, the yaw axis. theta4 -> 0 needs p_BL -> infinity unless p_BCm = p_BTcm, so
theta4 is bounded away from 0, and by the trolley's extent: p_BL must lie within the
trolley's bounding box (`min_load_fraction`).

Which motion identifies what (Fisher information, tests/test_rigid_pendulum.py): at rest only
theta1, theta2 (the tilt); a swing about one axis adds one combination of (theta3, theta4),
the equivalent length about that axis; a twisted two-axis swing identifies all four.

Dynamics (Euler's equations about the fixed pivot)
--------------------------------------------------
The angular velocity of B in W, expressed in B, is ``w_WB_B = E(phi) dphi`` with (joint axes
e_x, Rx e_y, Rx Ry e_z mapped into B)

    E = [[cos(phi_y) cos(phi_z),  sin(phi_z), 0],
         [-cos(phi_y) sin(phi_z), cos(phi_z), 0],
         [sin(phi_y),             0,          1]],        det E = cos(phi_y).

Euler's equations about Bo, divided by the total mass m (J = I_BBo / m),

    J dw + w x J w = p_BCm x g_B,    g_B = R_WB^T (0, 0, -g),                             (R3)

with ``dw = E ddphi + dE dphi``, give

    ddphi = E^-1 (J^-1 (p_BCm x g_B - w x J w) - dE dphi).                               (R4)

E^-1 is closed form (a'' = (cos phi_z y0 - sin phi_z y1) / cos phi_y, b'' = sin phi_z y0 +
cos phi_z y1, c'' = y2 - sin phi_y a''), singular only at phi_y = 90 deg (gimbal lock of the
XYZ angles, as the paper's model). ``g_B = -g (R_WB^T e_z)``, the third row of R_WB:
``(-cos a sin b cos c + sin a sin c, cos a sin b sin c + sin a cos c, cos a cos b)`` for
(a, b, c) = phi. The hook's viscous friction is not modelled (a decay time of 30 s or more;
the process noise covers it).

At rest ``p_BCm x g_B = 0``: the equilibria are the poses with the centre of mass below the
pivot, for phi_z = 0 exactly ``(-theta1, -theta2, 0)`` (R1). Any phi_z is an equilibrium too
(there is no restoring torque in yaw), but then (phi_x, phi_y) differ from -theta.

Jacobians and sensitivity (eq. 20)
----------------------------------
dF/dx, dF/dtheta and the sensitivity S = dx/dtheta (eq. 20) are computed by forward-mode
differentiation of R1, R2 and R4: every quantity of the compiled kernel is a dual number
(value, d/dtheta1 .. d/dtheta4), the state's tangents are the columns of S and the parameters'
tangents dJ/dtheta, d(J^-1)/dtheta = -J^-1 dJ J^-1 and dp_BCm/dtheta, derived in closed form
from R1 and R2 in `parameter_duals` once per step (theta is shared by all particles). This is
the chain rule, exact to rounding (no finite differences). RK4 on dual numbers is RK4 on the
augmented system (x, S), so S_next is the Jacobian of the discrete map that produced x_next,
as in `pendulum`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from drake_swing.estimation.kernels import kernel_array, use_parallel

GRAVITY = 9.81  # m/s^2, as pendulum.GRAVITY
NUM_PARAMETERS = 4
_D = NUM_PARAMETERS + 1  # a dual number: value and the four theta-derivatives

_JIT = {"cache": True, "error_model": "numpy", "nogil": True}
_INLINE = {"cache": True, "error_model": "numpy", "inline": "always"}
# _accelerations is inlined in numba's IR once per kernel: `_rk4_substep` runs its four stages
# in a loop. Inlined four times (the stages written out) it took numba 218 s to compile the
# kernels on a busy 2-core machine; called (no inlining), RK4 took 12 % more CPU.


# ---------------------------------------------------------------------------------------------
# Parameters: theta -> (J, J^-1, p_BCm) and their derivatives (R1, R2)
# ---------------------------------------------------------------------------------------------


def _as_theta(theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape != (NUM_PARAMETERS,):
        raise ValueError(f"theta must have shape (4,) = [theta1 rad, theta2 rad, theta3 m, "
                         f"theta4 load mass fraction], got shape {theta.shape}")
    if not (theta[2] > 0.0 and 0.0 < theta[3] < 1.0):
        raise ValueError(f"theta3 (pivot to centre of mass, m) must be > 0 and theta4 (load "
                         f"mass fraction) in (0, 1), got {theta[2]}, {theta[3]}")
    return theta


def _com_direction(theta: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """p_BCm / theta3 of R1 (3,), and (sin, cos) of theta1 and theta2."""
    t1, t2 = theta[0], theta[1]
    s1, c1, s2, c2 = math.sin(t1), math.cos(t1), math.sin(t2), math.cos(t2)
    return np.array([-s2 * c1, s1, -c1 * c2]), (s1, c1, s2, c2)


def com_position(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p_BCm (3,) of R1 and its derivative (3, 4) with respect to theta."""
    t3 = theta[2]
    u, (s1, c1, s2, c2) = _com_direction(theta)
    du = np.zeros((3, NUM_PARAMETERS))
    du[:, 0] = [s2 * s1, c1, s1 * c2]
    du[:, 1] = [-c2 * c1, 0.0, c1 * s2]
    du[:, 2] = u
    return t3 * u, np.column_stack([t3 * du[:, 0], t3 * du[:, 1], du[:, 2], du[:, 3]])


def _point_inertia(p: np.ndarray) -> np.ndarray:
    """|p|^2 1 - p p^T: the unit inertia of a point at p about the origin."""
    return np.dot(p, p) * np.eye(3) - np.outer(p, p)


def pivot_inertia(theta: np.ndarray, m_T: float, p_BTcm: np.ndarray, I_BBo_T: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """J = I_BBo / m (R2), dJ/dtheta (3, 3, 4), p_BCm (R1) and dp_BCm/dtheta (3, 4)."""
    theta = _as_theta(theta)
    c, dc = com_position(theta)
    mu = theta[3]
    J_T = np.asarray(I_BBo_T, dtype=float) / m_T
    p_T = np.asarray(p_BTcm, dtype=float)
    p_L = (c - (1.0 - mu) * p_T) / mu
    dp_L = dc / mu
    dp_L[:, 3] = (p_T - p_L) / mu
    P_L = _point_inertia(p_L)
    J = (1.0 - mu) * J_T + mu * P_L
    dJ = np.empty((3, 3, NUM_PARAMETERS))
    for j in range(NUM_PARAMETERS):
        d = dp_L[:, j]
        dP = 2.0 * np.dot(p_L, d) * np.eye(3) - np.outer(d, p_L) - np.outer(p_L, d)
        dJ[:, :, j] = mu * dP
    dJ[:, :, 3] += P_L - J_T
    return J, dJ, c, dc


def min_load_fraction(theta: np.ndarray, p_BTcm: np.ndarray, box_min: np.ndarray,
                      box_max: np.ndarray) -> float:
    """The smallest theta4 whose load p_BL (R2) lies in the box [box_min, box_max] of B.

    p_BL = p_BTcm + (p_BCm - p_BTcm) / theta4 runs out along the ray from the empty trolley's
    centre of mass as theta4 falls; a load hangs on the trolley, so it must stay within the
    trolley's extent. Without this bound a wrong tilt can be "explained" by a tiny load far
    away (theta4 -> 0, I_BBo -> infinity: a trolley too slow to move), which at rest is the
    ascent's easiest way out (tests/test_rigid_pendulum.py). p_BTcm must lie in the box.
    """
    c = theta[2] * _com_direction(theta)[0]  # p_BCm (com_position's, without the derivative)
    d = c - np.asarray(p_BTcm, dtype=float)
    s_max = np.inf  # largest 1 / theta4 with p_BTcm + s d in the box
    for i in range(3):
        if d[i] > 0:
            s_max = min(s_max, (box_max[i] - p_BTcm[i]) / d[i])
        elif d[i] < 0:
            s_max = min(s_max, (box_min[i] - p_BTcm[i]) / d[i])
    return 0.0 if not np.isfinite(s_max) else 1.0 / max(s_max, 1e-12)


_SYM = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # xx, yy, zz, xy, xz, yz


def parameter_duals(theta: np.ndarray, m_T: float, p_BTcm: np.ndarray, I_BBo_T: np.ndarray
                    ) -> np.ndarray:
    """The kernels' parameters (15, 5): rows J (6, `_SYM` order), J^-1 (6), p_BCm (3); columns
    the value and its derivatives with respect to theta1..theta4."""
    J, dJ, c, dc = pivot_inertia(theta, m_T, p_BTcm, I_BBo_T)
    return physical_duals(J, c, dJ, dc)


def physical_duals(J: np.ndarray, p_BCm: np.ndarray, dJ: np.ndarray | None = None,
                   dc: np.ndarray | None = None) -> np.ndarray:
    """`parameter_duals` from a unit inertia J = I_BBo / m and p_BCm directly (any rigid body),
    with optional derivatives dJ (3, 3, 4), dc (3, 4) (default zero)."""
    J = np.asarray(J, dtype=float)
    # (array_equal first: R2's J is symmetric to the bit; allclose costs ~29 us, it ~4 us)
    if J.shape != (3, 3) or not (np.array_equal(J, J.T) or np.allclose(J, J.T)) \
            or np.linalg.eigvalsh(J).min() <= 0:
        raise ValueError(f"J (I_BBo / m) must be a symmetric positive definite 3 x 3, got {J}")
    dJ = np.zeros((3, 3, NUM_PARAMETERS)) if dJ is None else dJ
    dc = np.zeros((3, NUM_PARAMETERS)) if dc is None else dc
    K = np.linalg.inv(J)
    K = 0.5 * (K + K.T)
    dK = -np.einsum("ab,bcj,cd->adj", K, dJ, K)
    P = np.zeros((15, _D))
    for r, (i, k) in enumerate(_SYM):
        P[r, 0], P[r, 1:] = J[i, k], dJ[i, k]
        P[6 + r, 0], P[6 + r, 1:] = K[i, k], dK[i, k]
    P[12:15, 0] = p_BCm
    P[12:15, 1:] = dc
    return P


# ---------------------------------------------------------------------------------------------
# Dual numbers (value, four tangents) as tuples: numba keeps them in registers
# ---------------------------------------------------------------------------------------------


@njit(**_INLINE)
def _add(x, y):
    return (x[0] + y[0], x[1] + y[1], x[2] + y[2], x[3] + y[3], x[4] + y[4])


@njit(**_INLINE)
def _sub(x, y):
    return (x[0] - y[0], x[1] - y[1], x[2] - y[2], x[3] - y[3], x[4] - y[4])


@njit(**_INLINE)
def _mul(x, y):
    return (x[0] * y[0], x[0] * y[1] + x[1] * y[0], x[0] * y[2] + x[2] * y[0],
            x[0] * y[3] + x[3] * y[0], x[0] * y[4] + x[4] * y[0])


@njit(**_INLINE)
def _scale(k, x):
    return (k * x[0], k * x[1], k * x[2], k * x[3], k * x[4])


@njit(**_INLINE)
def _axpy(x, k, y):
    """x + k y, k a float."""
    return (x[0] + k * y[0], x[1] + k * y[1], x[2] + k * y[2], x[3] + k * y[3], x[4] + k * y[4])


@njit(**_INLINE)
def _dot3(a0, a1, a2, b0, b1, b2):
    return _add(_add(_mul(a0, b0), _mul(a1, b1)), _mul(a2, b2))


@njit(**_INLINE)
def _sincos(x):
    s, c = math.sin(x[0]), math.cos(x[0])
    return ((s, c * x[1], c * x[2], c * x[3], c * x[4]),
            (c, -s * x[1], -s * x[2], -s * x[3], -s * x[4]))


@njit(**_INLINE)
def _div(x, y):
    inv = 1.0 / y[0]
    q = x[0] * inv
    return (q, (x[1] - q * y[1]) * inv, (x[2] - q * y[2]) * inv, (x[3] - q * y[3]) * inv,
            (x[4] - q * y[4]) * inv)


@njit(**_INLINE)
def _params(P):
    return ((P[0, 0], P[0, 1], P[0, 2], P[0, 3], P[0, 4]),
            (P[1, 0], P[1, 1], P[1, 2], P[1, 3], P[1, 4]),
            (P[2, 0], P[2, 1], P[2, 2], P[2, 3], P[2, 4]),
            (P[3, 0], P[3, 1], P[3, 2], P[3, 3], P[3, 4]),
            (P[4, 0], P[4, 1], P[4, 2], P[4, 3], P[4, 4]),
            (P[5, 0], P[5, 1], P[5, 2], P[5, 3], P[5, 4]),
            (P[6, 0], P[6, 1], P[6, 2], P[6, 3], P[6, 4]),
            (P[7, 0], P[7, 1], P[7, 2], P[7, 3], P[7, 4]),
            (P[8, 0], P[8, 1], P[8, 2], P[8, 3], P[8, 4]),
            (P[9, 0], P[9, 1], P[9, 2], P[9, 3], P[9, 4]),
            (P[10, 0], P[10, 1], P[10, 2], P[10, 3], P[10, 4]),
            (P[11, 0], P[11, 1], P[11, 2], P[11, 3], P[11, 4]),
            (P[12, 0], P[12, 1], P[12, 2], P[12, 3], P[12, 4]),
            (P[13, 0], P[13, 1], P[13, 2], P[13, 3], P[13, 4]),
            (P[14, 0], P[14, 1], P[14, 2], P[14, 3], P[14, 4]))


@njit(**_INLINE)
def _accelerations(a, b, c, pa, pb, pc, P, g):
    """ddphi of R4 in dual numbers; P the (15, 5) array of `parameter_duals`."""
    Jxx, Jyy, Jzz, Jxy, Jxz, Jyz, Kxx, Kyy, Kzz, Kxy, Kxz, Kyz, cx, cy, cz = _params(P)
    sa, ca = _sincos(a)
    sb, cb = _sincos(b)
    sc, cc = _sincos(c)
    cbcc, cbsc = _mul(cb, cc), _mul(cb, sc)
    # w = E dphi (B frame)
    w0 = _add(_mul(cbcc, pa), _mul(sc, pb))
    w1 = _sub(_mul(cc, pb), _mul(cbsc, pa))
    w2 = _add(_mul(sb, pa), pc)
    # R_WB^T e_z; the gravity torque per mass p_BCm x g_B = -g p_BCm x z
    casb = _mul(ca, sb)
    z0 = _sub(_mul(sa, sc), _mul(casb, cc))
    z1 = _add(_mul(casb, sc), _mul(sa, cc))
    z2 = _mul(ca, cb)
    t0 = _scale(-g, _sub(_mul(cy, z2), _mul(cz, z1)))
    t1 = _scale(-g, _sub(_mul(cz, z0), _mul(cx, z2)))
    t2 = _scale(-g, _sub(_mul(cx, z1), _mul(cy, z0)))
    # r = torque - w x J w
    L0 = _dot3(Jxx, Jxy, Jxz, w0, w1, w2)
    L1 = _dot3(Jxy, Jyy, Jyz, w0, w1, w2)
    L2 = _dot3(Jxz, Jyz, Jzz, w0, w1, w2)
    r0 = _sub(t0, _sub(_mul(w1, L2), _mul(w2, L1)))
    r1 = _sub(t1, _sub(_mul(w2, L0), _mul(w0, L2)))
    r2 = _sub(t2, _sub(_mul(w0, L1), _mul(w1, L0)))
    # dE dphi
    papb, papc, pbpc = _mul(pa, pb), _mul(pa, pc), _mul(pb, pc)
    e0 = _add(_sub(_scale(-1.0, _mul(_mul(sb, cc), papb)), _mul(cbsc, papc)), _mul(cc, pbpc))
    e1 = _sub(_sub(_mul(_mul(sb, sc), papb), _mul(cbcc, papc)), _mul(sc, pbpc))
    e2 = _mul(cb, papb)
    # y = J^-1 r - dE dphi, then ddphi = E^-1 y
    y0 = _sub(_dot3(Kxx, Kxy, Kxz, r0, r1, r2), e0)
    y1 = _sub(_dot3(Kxy, Kyy, Kyz, r0, r1, r2), e1)
    y2 = _sub(_dot3(Kxz, Kyz, Kzz, r0, r1, r2), e2)
    qa = _div(_sub(_mul(cc, y0), _mul(sc, y1)), cb)
    qb = _add(_mul(sc, y0), _mul(cc, y1))
    qc = _sub(y2, _mul(sb, qa))
    return qa, qb, qc


@njit(**_INLINE)
def _load(x, S, i, r):
    return (x[i, r], S[i, r, 0], S[i, r, 1], S[i, r, 2], S[i, r, 3])


@njit(**_INLINE)
def _rk4_substep(X0, X1, X2, X3, X4, X5, P, h, g):
    """One RK4 step of length h: stages Y in a loop (one inlined copy of _accelerations), slopes
    K1 (first stage), K2 (second), S = K2 + K3, and the last stage's slope in (Y3..Y5, a, b, d);
    the same operations in the same order as the four stages written out."""
    c, e = 0.5 * h, h / 6.0
    Y0, Y1, Y2, Y3, Y4, Y5 = X0, X1, X2, X3, X4, X5
    K10, K11, K12, K13, K14, K15 = X0, X1, X2, X3, X4, X5
    K20, K21, K22, K23, K24, K25 = X0, X1, X2, X3, X4, X5
    S0, S1, S2, S3, S4, S5 = X0, X1, X2, X3, X4, X5
    for stage in range(4):
        a, b, d = _accelerations(Y0, Y1, Y2, Y3, Y4, Y5, P, g)
        if stage == 0:
            K10, K11, K12, K13, K14, K15 = Y3, Y4, Y5, a, b, d
        elif stage == 1:
            K20, K21, K22, K23, K24, K25 = Y3, Y4, Y5, a, b, d
        elif stage == 2:
            S0, S1, S2 = _add(K20, Y3), _add(K21, Y4), _add(K22, Y5)
            S3, S4, S5 = _add(K23, a), _add(K24, b), _add(K25, d)
        else:
            break
        k = c if stage < 2 else h
        Y0, Y1, Y2 = _axpy(X0, k, Y3), _axpy(X1, k, Y4), _axpy(X2, k, Y5)
        Y3, Y4, Y5 = _axpy(X3, k, a), _axpy(X4, k, b), _axpy(X5, k, d)
    N0 = _axpy(X0, e, _add(_add(K10, Y3), _scale(2.0, S0)))
    N1 = _axpy(X1, e, _add(_add(K11, Y4), _scale(2.0, S1)))
    N2 = _axpy(X2, e, _add(_add(K12, Y5), _scale(2.0, S2)))
    N3 = _axpy(X3, e, _add(_add(K13, a), _scale(2.0, S3)))
    N4 = _axpy(X4, e, _add(_add(K14, b), _scale(2.0, S4)))
    N5 = _axpy(X5, e, _add(_add(K15, d), _scale(2.0, S5)))
    return N0, N1, N2, N3, N4, N5


@njit(**_INLINE)
def _store(X, x_out, S_out, i, r):
    x_out[i, r] = X[0]
    S_out[i, r, 0], S_out[i, r, 1], S_out[i, r, 2], S_out[i, r, 3] = X[1], X[2], X[3], X[4]


@njit(**_INLINE)
def _one_particle(x, S, P, h, n, g, x_out, S_out, i):
    X0, X1, X2 = _load(x, S, i, 0), _load(x, S, i, 1), _load(x, S, i, 2)
    X3, X4, X5 = _load(x, S, i, 3), _load(x, S, i, 4), _load(x, S, i, 5)
    for _ in range(n):
        X0, X1, X2, X3, X4, X5 = _rk4_substep(X0, X1, X2, X3, X4, X5, P, h, g)
    _store(X0, x_out, S_out, i, 0)
    _store(X1, x_out, S_out, i, 1)
    _store(X2, x_out, S_out, i, 2)
    _store(X3, x_out, S_out, i, 3)
    _store(X4, x_out, S_out, i, 4)
    _store(X5, x_out, S_out, i, 5)


_BLOCK = 32  # particles per `_block` call (a task of the parallel kernel)


# Kernels: x, x_out (N, 6); S, S_out (N, 6, 4); P (15, 5); C-contiguous float64. Each particle
# is read before it is written, so the outputs may be the inputs. Both kernels run blocks
# through one non-inlined function: numba's parfor analysis does not take the inlined tuple
# code, and one copy of the inlined RK4 compiles in about half the time of two.
@njit(**_JIT)
def _block(x, S, P, h, n, g, x_out, S_out, start):
    for i in range(start, min(start + _BLOCK, x.shape[0])):
        _one_particle(x, S, P, h, n, g, x_out, S_out, i)


@njit(**_JIT)
def _sensitivity_kernel(x, S, P, h, n, g, x_out, S_out):
    for start in range(0, x.shape[0], _BLOCK):
        _block(x, S, P, h, n, g, x_out, S_out, start)


@njit(parallel=True, **_JIT)
def _sensitivity_kernel_parallel(x, S, P, h, n, g, x_out, S_out):
    for b in prange((x.shape[0] + _BLOCK - 1) // _BLOCK):
        _block(x, S, P, h, n, g, x_out, S_out, b * _BLOCK)


@njit(**_JIT)
def _derivative_kernel(x, T, P, g, out):
    """out[i, r] = (F_r, dF_r . (T_i, theta-tangents of P)) for tangents T (N, 6, 4)."""
    for i in range(x.shape[0]):
        X0, X1, X2 = _load(x, T, i, 0), _load(x, T, i, 1), _load(x, T, i, 2)
        X3, X4, X5 = _load(x, T, i, 3), _load(x, T, i, 4), _load(x, T, i, 5)
        qa, qb, qc = _accelerations(X0, X1, X2, X3, X4, X5, P, g)
        for k, v in enumerate((X3, X4, X5, qa, qb, qc)):
            for j in range(_D):
                out[i, k, j] = v[j]


# Parallel from this many particles when numba has more than one thread (kernels.use_parallel).
PARALLEL_MIN_PARTICLES: int | None = 256


def warm_up() -> None:
    """Compile the kernels, or load them from numba's cache (see pendulum.warm_up)."""
    P = physical_duals(np.eye(3), np.array([0.0, 0.0, -1.0]))
    x, S = np.zeros((1, 6)), np.zeros((1, 6, NUM_PARAMETERS))
    for kernel in (_sensitivity_kernel, _sensitivity_kernel_parallel):
        kernel(x, S, P, 0.01, 1, GRAVITY, np.empty((1, 6)), np.empty((1, 6, 4)))
    _derivative_kernel(x, S, P, GRAVITY, np.empty((1, 6, _D)))


# ---------------------------------------------------------------------------------------------
# Public API (on the kernels' parameter array P of `parameter_duals` / `physical_duals`)
# ---------------------------------------------------------------------------------------------


def _as_states(x: np.ndarray) -> tuple[np.ndarray, bool]:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim not in (1, 2) or x.shape[-1] != 6:
        raise ValueError(f"x must have shape (6,) or (N, 6) = [phi_x, phi_y, phi_z, dphi_x, "
                         f"dphi_y, dphi_z], got shape {x.shape}")
    return kernel_array(np.atleast_2d(x)), x.ndim == 1


def _check_P(P: np.ndarray) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (15, _D):
        raise ValueError(f"P must be the (15, 5) array of parameter_duals, got {P.shape}")
    return kernel_array(P)


def _evaluate(x: np.ndarray, T: np.ndarray, P: np.ndarray, g: float) -> np.ndarray:
    out = np.empty(x.shape[:1] + (6, _D))
    _derivative_kernel(x, kernel_array(T), P, float(g), out)
    return out


def derivatives(x: np.ndarray, P: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """xdot = F(x) of R4 (eq. 17 for the rigid body); x (6,) or (N, 6)."""
    xs, single = _as_states(x)
    out = _evaluate(xs, np.zeros(xs.shape + (NUM_PARAMETERS,)), _check_P(P), g)[..., 0]
    return out[0] if single else out


def jacobian_x(x: np.ndarray, P: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """dF/dx (..., 6, 6) by forward-mode differentiation (module docstring)."""
    xs, single = _as_states(x)
    P0 = _check_P(P).copy()
    P0[:, 1:] = 0.0
    A = np.empty(xs.shape[:1] + (6, 6))
    for cols in (range(0, 4), range(4, 6)):
        T = np.zeros(xs.shape + (NUM_PARAMETERS,))
        for j, col in enumerate(cols):
            T[:, col, j] = 1.0
        out = _evaluate(xs, T, P0, g)
        for j, col in enumerate(cols):
            A[:, :, col] = out[:, :, 1 + j]
    return A[0] if single else A


def jacobian_theta(x: np.ndarray, P: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """dF/dtheta (..., 6, 4) through the parameter tangents of P (module docstring)."""
    xs, single = _as_states(x)
    out = _evaluate(xs, np.zeros(xs.shape + (NUM_PARAMETERS,)), _check_P(P), g)[..., 1:]
    return out[0] if single else out


def step_with_sensitivity(x: np.ndarray, S: np.ndarray, P: np.ndarray, dt: float,
                          substeps: int = 4, g: float = GRAVITY
                          ) -> tuple[np.ndarray, np.ndarray]:
    """RK4 over dt on R4 jointly with eq. 20: (x_next (N, 6), S_next (N, 6, 4)).

    S (N, 6, 4) or broadcasting to it: dx/dtheta at the start; with S = 0, S_next = dF_d/dtheta.
    """
    xs, single = _as_states(x)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite time step > 0 s, got {dt}")
    if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    shape = xs.shape + (NUM_PARAMETERS,)
    # A scalar (`step`'s 0.0) is filled, not broadcast and copied: a third of a one-state step's
    # time (the predictor integrates one state a few hundred times a second).
    if np.ndim(S) == 0:
        S = np.full(shape, float(S))
    else:  # read only: an S of the full shape is taken as it is, not broadcast and copied
        S = np.asarray(S, dtype=np.float64)
        S = kernel_array(S if S.shape == shape else np.broadcast_to(S, shape))
    P = _check_P(P)
    x_out, S_out = np.empty(xs.shape), np.empty(S.shape)
    n = int(substeps)
    parallel = (PARALLEL_MIN_PARTICLES is not None
                and use_parallel(xs.shape[0], PARALLEL_MIN_PARTICLES))
    kernel = _sensitivity_kernel_parallel if parallel else _sensitivity_kernel
    kernel(xs, S, P, dt / n, n, float(g), x_out, S_out)
    return (x_out[0], S_out[0]) if single else (x_out, S_out)


def step(x: np.ndarray, P: np.ndarray, dt: float, substeps: int = 4, g: float = GRAVITY
         ) -> np.ndarray:
    """F_d of eq. 1 for the rigid body: RK4 over dt in `substeps` equal substeps."""
    return step_with_sensitivity(x, 0.0, P, dt, substeps, g)[0]
