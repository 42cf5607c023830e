r"""Spherical-pendulum model of the trolley: dynamics, Jacobians, sensitivities (paper sec. 3.1).

Everything here is a pure, vectorised numpy function. Arrays carry any number of leading
(particle) dimensions; the per-particle arithmetic is elementwise on arrays of shape (N,), so
the inner functions can later be compiled (e.g. numba) without changes to the maths.

Conventions
-----------
State (eq. 14), shape (..., 6)::

    x = [phi_x, phi_y, phi_z, dphi_x, dphi_y, dphi_z]

``phi`` are the *geometry* angles of the trolley: the orientation the cameras see is
``R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` (`drake_swing.euler.rotation_xyz`), W with z up.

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

    Returns x_next of shape (..., 6) (x and theta leading dimensions broadcast).
    """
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
    Returns (x_next (..., 6), S_next (..., 6, 3)).
    """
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
