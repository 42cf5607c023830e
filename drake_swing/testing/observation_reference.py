"""The eq. 29 contrast in plain numpy: the reference the compiled kernel is tested against.

Slow and simple on purpose: projection through `PinholeCamera` (eq. 21-28), bilinear sampling
by array indexing. Test tooling; the product never imports it.
"""

from collections.abc import Sequence

import numpy as np

from drake_swing.estimation.observation import ObservationConfig
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.pinhole import PinholeCamera


def _bilinear_reference(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of img (H, W) at pts (..., 2), clamped into the image."""
    H, W = img.shape
    u = np.clip(pts[..., 0], 0, W - 1)
    v = np.clip(pts[..., 1], 0, H - 1)
    x0 = np.minimum(np.floor(u).astype(int), W - 2)
    y0 = np.minimum(np.floor(v).astype(int), H - 2)
    fx, fy = u - x0, v - y0
    return ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x0 + 1])
            + fy * ((1 - fx) * img[y0 + 1, x0] + fx * img[y0 + 1, x0 + 1]))


def contrast_reference(phi: np.ndarray, p_WP: np.ndarray, points_B: np.ndarray,
                       segments_B: np.ndarray, cameras: Sequence[PinholeCamera],
                       images: Sequence[np.ndarray | None],
                       config: ObservationConfig | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`contrast` in plain numpy (slow, for tests): projection via PinholeCamera, eq. 21-28."""
    config = ObservationConfig() if config is None else config
    phi = np.asarray(phi, float)
    p_WP = np.asarray(p_WP, float)
    segments_B = np.asarray(segments_B, float)
    points_B = np.asarray(points_B, float)
    R_WB = rotation_xyz(phi)[:, None, None]  # (N, 1, 1, 3, 3)
    lam, cap = config.lambda_px, config.contrast_cap
    total = np.zeros(len(phi))
    count = np.zeros(len(phi), np.int64)
    for camera, image in zip(cameras, images, strict=True):
        if image is None:
            continue
        H, W = image.shape
        img = image.astype(float)
        # Homogeneous image points p~ = K p_C (eq. 25-27), (N, G, 2, 3) and (N, G, S, 3).
        ends = (camera.to_camera(p_WP + (R_WB @ segments_B[..., None])[..., 0])) @ camera.K.T
        h = (camera.to_camera(p_WP + (R_WB @ points_B[..., None])[..., 0])) @ camera.K.T
        line = np.cross(ends[:, :, 1], ends[:, :, 0])  # eq. 28: q~ x p~
        norm = np.linalg.norm(line[..., :2], axis=-1, keepdims=True)
        n = lam * line[..., :2] / np.where(norm > 0, norm, 1.0)  # (N, G, 2)
        ok = (norm > 0) & (h[..., 2] > 0)  # (N, G, 1) & (N, G, S)
        uv = h[..., :2] / np.where(h[..., 2:] > 0, h[..., 2:], 1.0)
        offsets = [uv + n[:, :, None], uv - n[:, :, None]][:config.sides]
        for pts in [uv, *offsets]:
            ok &= (pts[..., 0] >= 0) & (pts[..., 0] <= W - 1) & (pts[..., 1] >= 0) & \
                (pts[..., 1] <= H - 1)

        centre = _bilinear_reference(img, uv)
        for pts in offsets:
            d2 = (centre - _bilinear_reference(img, pts)) ** 2
            total += np.where(ok, np.minimum(d2, cap), 0.0).sum((1, 2))
        count += ok.sum((1, 2))
    score = np.where(count > 0, total / (config.sides * np.maximum(count, 1)), 0.0)
    return score, count
