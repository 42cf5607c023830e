r"""The rest tilt of a swinging trolley from its tracked angles: the estimator's acquisition.

Why. theta1, theta2 (the centre of mass's direction, eq. 11 / rigid_pendulum R1) start at the
estimator's `theta_initial`, upright. A load that tilts the rest pose by 20 deg then puts ~7
deg/s per frame of model error on the rates, more than the rate noise covers, and the filter
loses the trolley within half a second, before the ascent (eq. 7) has learned the tilt (README
"The trolley model", open failure of issue 11). The images pin the angles to ~0.1 deg per frame
whatever the dynamics, so with a rate noise large enough for any rest tilt the filter follows;
what it then sees tells the rest tilt directly.

How. The gravity direction seen from the trolley, g_B = R_WB(phi)^T (0, 0, -1) (R_WB =
Rx Ry Rz, rigid_pendulum), swings about the centre of mass's direction u = p_BCm / |p_BCm|:
at rest g_B = u, and a small swing moves g_B on the unit sphere about u, in each component an
oscillation of zero mean. Over a window of at least one swing period the midpoint of each
component's extremes, (min + max) / 2, is that component of u up to the swing's decay and its
non-linearity; it does not depend on the phase at which the window starts or ends (a plain mean
over a fractional period is off by up to amplitude / (pi periods)). Turning about the hook
(phi_z) turns the frame B about the vertical through the pivot, which for a trolley at rest is
the direction of u itself, so yaw leaves g_B at rest unchanged and only turns the swing's
deviation. R1 inverted gives the tilt:

    theta1 = asin(u_y),  theta2 = atan2(-u_x, -u_z).                                  (A1)

The point-mass model (eq. 13) has no yaw dynamics and eq. 11's tilt does not turn with phi_z,
so for it g_B is taken at phi_z = 0: then A1 is (-phi_x, -phi_y) of the rest pose.
"""

from dataclasses import dataclass

import numpy as np

from drake_swing.math.euler import rotation_xyz


def gravity_in_body(phi: np.ndarray, with_yaw: bool = True) -> np.ndarray:
    """g_B (3,), the unit gravity direction in the trolley frame at the angles phi (3,)."""
    angles = np.array(phi[:3], dtype=float)
    if not with_yaw:
        angles[2] = 0.0
    return rotation_xyz(angles).T @ np.array([0.0, 0.0, -1.0])


def tilt_from_direction(u: np.ndarray) -> tuple[float, float]:
    """(theta1, theta2) rad of A1 for the centre of mass's direction u (3,), any length > 0."""
    u = np.asarray(u, dtype=float)
    norm = float(np.linalg.norm(u))
    if not norm > 0.0:
        raise ValueError(f"centre-of-mass direction must be non-zero, got {u}")
    u = u / norm
    return float(np.arcsin(np.clip(u[1], -1.0, 1.0))), float(np.arctan2(-u[0], -u[2]))


@dataclass(frozen=True)
class RestWindow:
    """The extremes of g_B over the frames seen since `t_start_s` (immutable: fits a Context)."""

    t_start_s: float
    t_last_s: float
    low: np.ndarray  # (3,) componentwise minimum of g_B
    high: np.ndarray  # (3,) componentwise maximum

    @staticmethod
    def start(t_s: float, phi: np.ndarray, with_yaw: bool = True) -> "RestWindow":
        g = gravity_in_body(phi, with_yaw)
        return RestWindow(t_s, t_s, g, g)

    def add(self, t_s: float, phi: np.ndarray, with_yaw: bool = True) -> "RestWindow":
        g = gravity_in_body(phi, with_yaw)
        return RestWindow(self.t_start_s, t_s, np.minimum(self.low, g), np.maximum(self.high, g))

    @property
    def span_s(self) -> float:
        return self.t_last_s - self.t_start_s

    @property
    def direction(self) -> np.ndarray:
        """u (3,), unit: the midpoint of the extremes, normalised."""
        mid = 0.5 * (self.low + self.high)
        return mid / np.linalg.norm(mid)

    def tilt(self) -> tuple[float, float]:
        """(theta1, theta2) rad (A1) of the window's rest direction."""
        return tilt_from_direction(self.direction)
