"""XYZ Euler angles, the paper's kinematic convention (eq. 11).

The trolley orientation is R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z): rotate about the world x axis,
then about the new y axis, then about the new z axis. The simulated trolley hangs from its pivot
through three revolute joints x -> y -> z, so its joint angles are exactly these angles.
Functions are vectorised over leading dimensions.
"""

import numpy as np


def rotation_x(a: np.ndarray) -> np.ndarray:
    """Rx(a) for angles of shape (...,), returns (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1), np.stack([zero, s, c], -1)],
        -2,
    )


def rotation_y(a: np.ndarray) -> np.ndarray:
    """Ry(a) for angles of shape (...,), returns (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)],
        -2,
    )


def rotation_z(a: np.ndarray) -> np.ndarray:
    """Rz(a) for angles of shape (...,), returns (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)],
        -2,
    )


def rotation_xyz(phi: np.ndarray) -> np.ndarray:
    """R = Rx(phi[..., 0]) Ry(phi[..., 1]) Rz(phi[..., 2]) for phi of shape (..., 3)."""
    phi = np.asarray(phi, dtype=float)
    if phi.shape == (3,):
        return _rotation_xyz_one(phi)
    return rotation_x(phi[..., 0]) @ rotation_y(phi[..., 1]) @ rotation_z(phi[..., 2])


def _rotation_xyz_one(phi: np.ndarray) -> np.ndarray:
    """`rotation_xyz` of one phi (3,): the same factors, entry for entry, and products, without
    the stacking (the control loop's systems call it at the robot rate: issue 14)."""
    a, b, g = phi[..., 0], phi[..., 1], phi[..., 2]
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    return (np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
            @ np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
            @ np.array([[cg, -sg, 0.0], [sg, cg, 0.0], [0.0, 0.0, 1.0]]))
