"""Where a rendered bar lies against the projection of the segment model (tests of renderers).

`bar_offsets` samples each projected segment of the model at `fractions` of its length (away
from other segments' images: junctions, hooks and crossings are ambiguous) and measures, along
the segment's image normal, the offset of the middle of the dark run across the bar: the
half-depth crossings of a bilinearly interpolated profile, interpolated between samples.
"""

import numpy as np

from drake_swing.math.pinhole import PinholeCamera, line_normals

_PROFILE_PX = np.arange(-10.0, 10.01, 0.25)  # samples along the normal
_CLEAR_PX = 12.0  # a sample nearer another segment's image is skipped


def bar_centre_offset(grey: np.ndarray, uv: np.ndarray, n: np.ndarray) -> float | None:
    """Offset along n (px) of the middle of the dark run across a bar at uv, or None if the
    bar is unseen there or the window holds two bars."""
    s = _PROFILE_PX
    pts = uv + s[:, None] * n
    x, y = pts[:, 0], pts[:, 1]
    if x.min() < 1 or y.min() < 1 or x.max() > grey.shape[1] - 2 or y.max() > grey.shape[0] - 2:
        return None
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    g = grey.astype(float)
    values = ((1 - fx) * (1 - fy) * g[y0, x0] + fx * (1 - fy) * g[y0, x0 + 1]
              + (1 - fx) * fy * g[y0 + 1, x0] + fx * fy * g[y0 + 1, x0 + 1])
    background = np.median(grey)
    level = background - 0.5 * (background - values.min())
    dark = values < level
    if values.min() > background - 40 or not dark.any():
        return None
    idx = np.flatnonzero(dark)
    if idx[-1] - idx[0] + 1 != idx.size or idx[0] == 0 or idx[-1] == len(s) - 1:
        return None
    # The two crossings of the half level, linearly interpolated between samples.
    a, b = idx[0], idx[-1]
    left = s[a - 1] + (values[a - 1] - level) / (values[a - 1] - values[a]) * (s[a] - s[a - 1])
    right = s[b] + (values[b] - level) / (values[b] - values[b + 1]) * (s[b + 1] - s[b])
    return 0.5 * (left + right)


def bar_offsets(grey: np.ndarray, camera: PinholeCamera, segments_W: np.ndarray,
                fractions: np.ndarray) -> np.ndarray:
    """Per segment and fraction (flattened), the bar's offset from the projection (px); NaN
    where skipped or unseen."""
    uv = camera.project(segments_W)  # (G, 2, 2)
    offsets = []
    for j in range(len(uv)):
        n = line_normals(uv[j, 0], uv[j, 1])
        others = [k for k in range(len(uv)) if k != j]
        a, b = uv[others, 0], uv[others, 1]
        for f in fractions:
            point = (1 - f) * uv[j, 0] + f * uv[j, 1]
            t = np.clip(np.sum((point - a) * (b - a), 1) / np.sum((b - a) ** 2, 1), 0, 1)
            if np.min(np.linalg.norm(a + t[:, None] * (b - a) - point, axis=1)) < _CLEAR_PX:
                offsets.append(np.nan)
                continue
            offset = bar_centre_offset(grey, point, n)
            offsets.append(np.nan if offset is None else offset)
    return np.array(offsets)
