"""Pinhole camera model: intrinsics, extrinsics and projection of the trolley segments.

Implements the paper's eq. 21-28 with the world frame W not at the pivot P:

    p_W = p_WP + R_WB p_B                       (eq. 21, plus the pivot position)
    p_C = R_CW p_W + t_CW                       (eq. 22; t_CW = p_CoW_C, the world origin in C)
    p_z [u, v, 1]^T = K p_C                      (eq. 23-25)
    l_j = gamma S(q~_j) p~_j, n_j = (a, b)/|(a, b)|   (eq. 28: the image line of segment j)

Camera frame C follows Drake and OpenCV: origin at the optical centre, z along the optical axis,
x to the right and y down in the image. Pixel coordinates put integer values at pixel centres
(OpenCV's convention): the principal point of a W x H image centred on the axis is
((W - 1) / 2, (H - 1) / 2). Everything is vectorised over leading dimensions.
"""

from dataclasses import dataclass

import numpy as np


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The calibration matrix K of eq. 23."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def look_at(p_WC: np.ndarray, p_WT: np.ndarray, up_W: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """R_WC of a camera at p_WC whose optical axis passes through p_WT, image 'up' towards up_W."""
    z = np.asarray(p_WT, float) - np.asarray(p_WC, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_W, float))
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("look_at: the optical axis is parallel to up_W; choose another p_WT")
    x /= norm
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera: K (eq. 23) and the world-to-camera transform R_CW, t_CW (eq. 22)."""

    K: np.ndarray
    R_CW: np.ndarray
    t_CW: np.ndarray
    width: int
    height: int

    @staticmethod
    def from_pose(K: np.ndarray, R_WC: np.ndarray, p_WC: np.ndarray, width: int,
                  height: int) -> "PinholeCamera":
        R_CW = np.asarray(R_WC, float).T
        return PinholeCamera(np.asarray(K, float), R_CW, -R_CW @ np.asarray(p_WC, float),
                             int(width), int(height))

    @property
    def X_WC(self) -> tuple[np.ndarray, np.ndarray]:
        """(R_WC, p_WC)."""
        return self.R_CW.T, -self.R_CW.T @ self.t_CW

    def to_camera(self, p_W: np.ndarray) -> np.ndarray:
        """p_C (..., 3) of world points p_W (..., 3), eq. 22."""
        return np.asarray(p_W, float) @ self.R_CW.T + self.t_CW

    def project(self, p_W: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of world points (..., 3) in front of the camera, eq. 24-25."""
        p_C = self.to_camera(p_W)
        uvw = p_C @ self.K.T
        return uvw[..., :2] / uvw[..., 2:3]


def segments_in_world(R_WB: np.ndarray, p_WP: np.ndarray, segments_B: np.ndarray) -> np.ndarray:
    """Segment endpoints in W, (..., G, 2, 3), for orientations R_WB (..., 3, 3), eq. 21.

    `segments_B` is (G, 2, 3): the trolley's visual model (drake_swing.math.trolley).
    """
    R = np.asarray(R_WB, float)[..., None, None, :, :]
    return np.asarray(p_WP, float) + (R @ np.asarray(segments_B, float)[..., None])[..., 0]


def line_normals(uv_p: np.ndarray, uv_q: np.ndarray) -> np.ndarray:
    """Unit image normals n_j (..., 2) of the lines through uv_p and uv_q (eq. 28).

    The cross product q~ x p~ of the homogeneous points is the line (a, b, c); scaling it so
    that (a, b) is a unit vector gives the normal. For two points with w = 1 this is the
    direction (p - q) rotated by 90 degrees.
    """
    d = np.asarray(uv_p, float) - np.asarray(uv_q, float)
    n = np.stack([-d[..., 1], d[..., 0]], -1)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return n / np.where(length > 0.0, length, 1.0)


def project_opencv(points_T: np.ndarray, R_CT: np.ndarray, p_CT: np.ndarray, K: np.ndarray,
            distortion: np.ndarray) -> np.ndarray:
    """OpenCV's camera model (as cv2.projectPoints) for n views at once: (n, N, 2) pixels.

    points_T (N, 3); R_CT (n, 3, 3); p_CT (n, 3); distortion [k1, k2, p1, p2, k3].
    """
    p_C = np.einsum("nij,kj->nki", R_CT, points_T) + p_CT[:, None, :]
    x, y = p_C[..., 0] / p_C[..., 2], p_C[..., 1] / p_C[..., 2]
    k1, k2, p1, p2, k3 = distortion
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=-1)
