"""Pinhole projection (eq. 21-28) against OpenCV."""

import cv2
import numpy as np
import pytest

from drake_swing.math.euler import rotation_xyz
from drake_swing.math.pinhole import (
    PinholeCamera,
    intrinsics,
    line_normals,
    look_at,
    segments_in_world,
)


def _camera() -> PinholeCamera:
    K = intrinsics(1100.0, 1080.0, 511.5, 383.5)
    return PinholeCamera.from_pose(K, look_at([1.8, -0.7, 1.3], [0.0, 0.55, 0.95]),
                                   np.array([1.8, -0.7, 1.3]), 1024, 768)


def test_projection_matches_cv2_project_points():
    camera = _camera()
    rng = np.random.default_rng(0)
    p_W = np.array([0.0, 0.55, 0.95]) + rng.uniform(-0.4, 0.4, (200, 3))
    rvec, _ = cv2.Rodrigues(camera.R_CW)
    expected, _ = cv2.projectPoints(p_W, rvec, camera.t_CW, camera.K, np.zeros(5))
    np.testing.assert_allclose(camera.project(p_W), expected[:, 0, :], atol=1e-9)


def test_look_at_puts_the_target_on_the_principal_point():
    camera = _camera()
    R_WC, p_WC = camera.X_WC
    np.testing.assert_allclose(R_WC.T @ R_WC, np.eye(3), atol=1e-12)
    assert np.linalg.det(R_WC) == pytest.approx(1.0)
    np.testing.assert_allclose(camera.project([0.0, 0.55, 0.95]), [511.5, 383.5], atol=1e-9)
    # Image y points down: a point above the target projects above the principal point.
    assert camera.project([0.0, 0.55, 1.2])[1] < 383.5
    np.testing.assert_allclose(p_WC, [1.8, -0.7, 1.3], atol=1e-12)


def test_look_at_rejects_vertical_axis():
    with pytest.raises(ValueError, match="parallel to up_W"):
        look_at([0, 0, 2], [0, 0, 0])


def test_segments_in_world_vectorised_over_particles():
    rng = np.random.default_rng(1)
    phi = rng.normal(0.0, 0.1, (5, 3))
    segments_B = rng.normal(0.0, 0.5, (4, 2, 3))
    p_WP = np.array([0.1, 0.2, 1.5])
    out = segments_in_world(rotation_xyz(phi), p_WP, segments_B)
    assert out.shape == (5, 4, 2, 3)
    for i in range(5):
        R = rotation_xyz(phi[i])
        np.testing.assert_allclose(out[i], p_WP + segments_B @ R.T, atol=1e-12)


def test_line_normals_are_the_normalised_cross_product_line():
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 1000, (50, 2))
    q = rng.uniform(0, 1000, (50, 2))
    n = line_normals(p, q)
    # eq. 28: l = S(q~) p~ = q~ x p~; n = (a, b) / |(a, b)| up to sign.
    lines = np.cross(np.c_[q, np.ones(50)], np.c_[p, np.ones(50)])
    ab = lines[:, :2] / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(n * ab, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(n * (p - q), axis=1), 0.0, atol=1e-9)
