"""The exponential and logarithm of SO(3) for rotation vectors: the one implementation.

Used by the trajectory interpolation (eq. 33), the Cartesian filter's coordinates, and the
calibration's rotation perturbations and residuals.
"""

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix


def so3_exp(w: np.ndarray) -> RotationMatrix:
    """exp: so(3) -> SO(3) of a rotation vector w (rad)."""
    w = np.asarray(w, dtype=float).reshape(3)
    angle = float(np.linalg.norm(w))
    if angle == 0.0:
        return RotationMatrix()
    return RotationMatrix(AngleAxis(angle, w / angle))


def so3_log(R: RotationMatrix) -> np.ndarray:
    """log: SO(3) -> so(3) as a rotation vector (angle in [0, pi])."""
    angle_axis = R.ToAngleAxis()
    return angle_axis.angle() * angle_axis.axis()


def geodesic(R_A: RotationMatrix, R_C: RotationMatrix, s: float) -> RotationMatrix:
    """The rotation a fraction s of the way from R_A to R_C along the geodesic:
    R_A exp(s log(R_A^T R_C))."""
    return R_A @ so3_exp(s * so3_log(R_A.inverse() @ R_C))
