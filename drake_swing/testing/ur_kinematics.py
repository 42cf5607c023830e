"""UR5 forward kinematics from the nominal Denavit-Hartenberg parameters (Universal Robots).

Used by the emulator to report `actual_TCP_pose` / `elbow_position`; poses are UR style
`[x, y, z, rx, ry, rz]` with a rotation vector (axis times angle) in the base frame.
"""

import numpy as np

# Nominal UR5 DH parameters (m, rad); no per-robot calibration.
UR5_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
UR5_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
UR5_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def joint_frames(q: np.ndarray) -> list[np.ndarray]:
    """Homogeneous transforms base->frame i for i = 1..6 (frame 6 is the tool flange)."""
    T = np.eye(4)
    frames = []
    for i in range(6):
        T = T @ _dh(float(q[i]), UR5_D[i], UR5_A[i], UR5_ALPHA[i])
        frames.append(T)
    return frames


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of rotation matrix `R` (angle in [0, pi])."""
    cos_angle = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos_angle))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:
        # Near pi the antisymmetric part vanishes; take the axis from the diagonal instead.
        axis = np.sqrt(np.clip((np.diag(R) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(axis))
        signs = np.sign(R[k, :] + R[:, k])
        signs[k] = 1.0
        return angle * axis * np.where(signs == 0, 1.0, signs)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return angle * w / (2.0 * np.sin(angle))


def tcp_pose(q: np.ndarray) -> np.ndarray:
    """Tool flange pose `[x, y, z, rx, ry, rz]` of a UR5 at joint angles `q` (no TCP offset)."""
    T = joint_frames(q)[-1]
    return np.concatenate([T[:3, 3], rotation_vector(T[:3, :3])])


def elbow_position(q: np.ndarray) -> np.ndarray:
    """Position of the elbow joint (origin of DH frame 2) in the base frame."""
    return joint_frames(q)[1][:3, 3].copy()
