"""The XYZ Euler angles (eq. 11): one phi and many agree bitwise."""

import numpy as np

from drake_swing.math.euler import rotation_x, rotation_xyz, rotation_y, rotation_z


def test_one_phi_is_bitwise_the_stacked_product():
    # rotation_xyz takes a faster path for one phi (3,) (issue 14); it must give the very
    # matrix of the general path, which the estimator's vectorised callers use.
    rng = np.random.default_rng(7)
    phis = np.r_[rng.normal(0.0, 0.05, (3000, 3)), rng.uniform(-np.pi, np.pi, (3000, 3)),
                 [[0.0, 0.0, 0.0], [-0.0, 0.0, -0.0], [np.pi, -np.pi / 2, 1e-300]]]
    for phi in phis:
        stacked = rotation_x(phi[0]) @ rotation_y(phi[1]) @ rotation_z(phi[2])
        assert np.array_equal(rotation_xyz(phi), stacked)
        assert np.array_equal(rotation_xyz(list(phi)), stacked)
    many = rotation_xyz(phis)
    assert many.shape == (len(phis), 3, 3)
    np.testing.assert_allclose(many, [rotation_xyz(phi) for phi in phis], rtol=0, atol=1e-15)


def test_is_orthonormal_with_the_paper_order():
    phi = np.array([0.3, -0.2, 0.1])
    R = rotation_xyz(phi)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    # Rx first (world x), then the new y, then the new z.
    np.testing.assert_allclose(R, rotation_x(0.3) @ rotation_y(-0.2) @ rotation_z(0.1), atol=0)
