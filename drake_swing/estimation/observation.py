"""The observation model: the paper's edge-contrast score (eq. 29) and particle log-weights.

Geometry (eq. 21-28)
--------------------
A particle's geometry angles phi = (phi_x, phi_y, phi_z) give R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z)
(drake_swing.math.euler), and a trolley point p_B maps into camera c as

    p~ = K (R_CW (p_WP + R_WB p_B) + t_CW) = A p_B + b,   A = K R_CW R_WB,  b = K (R_CW p_WP + t_CW)

(eq. 21-22 with the pivot p_WP, eq. 25-27), with u = p~_x / p~_z and v = p~_y / p~_z. The image
line of a segment (p_j, q_j) is l_j = S(q~_j) p~_j = q~_j x p~_j = (a, b, c) (eq. 28), and n_j =
(a, b) / |(a, b)| is its unit normal. For endpoints in front of the camera this is
`drake_swing.math.pinhole.line_normals(p_j, q_j)`. A segment seen end-on (|(a, b)| = 0) is skipped.
theta does not enter (eq. 30), so only phi is needed.

Score (eq. 29, with three changes)
----------------------------------
Eq. 29 compares the image at p_j with the image at p_j + lambda n_j, with lambda = 5 px, and sums
over the segments. The model's segments run along the bars' centre lines, so the score is high
when the model lies on the dark bars against the light background. The difference is squared, so
light bars on a dark background work too.

1. Sample points. The paper evaluates only the endpoint p_j. On this trolley every endpoint sits
   on a welded junction, where the normal of one bar runs along another bar, so that difference
   says little. We take S points evenly spaced strictly inside each segment, at fractions
   (s + 0.5) / S for s = 0 .. S - 1 (`sample_points`), which gives G x S samples per camera.

2. Symmetric difference (`sides = 2`). Take a 1-D profile across a bar of contrast C and width
   w < lambda, with the model offset by delta along n. The one-sided score (I(p) - I(p +
   lambda n))^2 is C^2 at delta = 0 (p on the bar, p + lambda n off it). It is C^2 again at delta =
   -lambda (p off the bar, p + lambda n on it): an equally high ghost one lambda away, which the
   filter cannot tell from the truth. The symmetric score (I(p) - I(p + lambda n))^2 + (I(p) -
   I(p - lambda n))^2 is 2 C^2 at delta = 0 and C^2 at delta = +-lambda, so its ghosts are half as
   high. `sides = 1` keeps the paper's form.

3. Robust cap. Each squared difference is clipped at `contrast_cap_grey`^2. A feature
   that is not the trolley (an occluding robot link, a specular edge) then adds at most the cap,
   however high its contrast. The cap sits a little below the bars' own contrast: C ~ 190-200 in
   the rendered scene (background 213, bars ~10-30), so cap = 150^2 ~ (0.75 C)^2. A cap far below
   C^2 saturates the bar samples and flattens the score. The rendered scene (phi = (3, -2, 4) deg,
   sigma_n = 2) gives these drops in mean score for whole-model misalignments of 1 / 2 / 5 px RMS
   (median over directions), next to the score's standard deviation from image noise:

       cap 60^2:   15 /  107 /  476   noise std  0.7   (the bars saturate: nearly flat)
       cap 150^2: 320 / 1362 / 4516   noise std  1.7
       no cap:    619 / 2614 / 8139   noise std 31

   The 1-px drop relative to the largest term a single sample can add (the cap, or 255^2) is
   highest near cap = C^2. Below the bars' contrast, that is 150^2.

A sample is used only if it is in front of the camera and all its evaluation points (p and p +-
lambda n) lie in the image, [0, W - 1] x [0, H - 1]. As in drake_swing.math.pinhole, integer pixel
coordinates are pixel centres. The image is read with bilinear interpolation. `contrast` returns
per particle the mean capped squared difference per used (sample, side) pair, taken over all
cameras that delivered a frame, together with the number of used samples n_visible:

    score(x) = 1 / (sides n_visible) sum_{c, j, s used} sum_{+-} min((I_c(p) - I_c(p +- lambda
               n_j))^2, cap),   and 0 when n_visible = 0.

Dividing by `sides` puts the one-sided and symmetric scores on the same scale, so `temperature`
means the same for both.

Why the mean, and no -inf for occlusion. Eq. 29 is a sum. A sum favours particles that keep more
samples inside the image over particles whose model is partly outside it, for reasons that have
nothing to do with fit. The mean scores each particle by how well the visible part of its model
fits. An occluder (the robot) covers a region of the image, not a set of particles. The particles
of a filter lie within a few pixels of each other, so roughly the same samples fall on the
occluder for all of them, and those samples read the occluder's texture, not a bar, whatever each
particle's exact pose. Their contribution is therefore about the same for every particle: a
common offset that cancels when the weights are normalised. The mean shrinks the differences
between particles by the visible fraction but keeps their order, so the bars that stay visible
still decide. Giving -inf to particles that see too little would instead kill every particle on a
heavily occluded frame and collapse the filter.

Log-likelihood (generalised Bayes)
----------------------------------
Eq. 29 is a contrast score, not a normalised density. Its scale is arbitrary, and squared image
differences are far from independent Gaussian errors: neighbouring pixels are correlated through
the bar, and the model has calibration and geometry errors. We therefore use a tempered
pseudo-likelihood (a Gibbs posterior, i.e. generalised Bayesian updating):

    log g(I | x) = score(x) / T + const.

The temperature T is in grey levels^2. A score difference of T between two particles changes
their weight ratio by a factor e, so T sets how sharply one frame concentrates the cloud. (The
paper uses g = score itself as the weight. That is linear in the score, so a half-height ghost
keeps half the weight of the truth.)

The product's T = 100 (`ObservationConfig.temperature`), chosen with the blur below on rendered
frames. The resolution of the measurement is about one pixel: the model agrees with the rendered
bars to <= 0.5 px (tests/test_simulated_world.py), the score is flat while every sample stays on
the core of its bar, and beyond that it falls steeply. With the product's settings, on the
cv2-drawn images of tests/test_observation.py, the median change in log-weight is +0.05 / -3.4 /
-34 / -54 at 0.5 / 1 / 3 / 5 px RMS off, while image noise (sigma_n = 2 grey levels) moves a
weight by < 0.03 e-fold. Treating the ~1000 pixel reads per particle as independent Gaussian
measurements of sigma_n would instead make the weights differ by thousands of e-folds per pixel,
and the filter would collapse onto one particle inside a plateau the score cannot resolve. A
smaller T over-concentrates in the same way; a larger one lets the half-height ghosts at
+-lambda keep weight (at T = 100 a model lying entirely on ghosts sits ~cap / (2 T) ~ 110
e-folds below the truth).

Frames. When no camera delivered an image, every n_visible is 0 and `log_likelihood` returns
zeros: the frame carries no information and the filter just propagates. A particle that sees
fewer than `min_visible_fraction` of the samples seen by the best-placed particle of the same
frame (its model has left the image) has its score scaled down in proportion: the missing samples
count as zero contrast. This stops a particle with three lucky samples on an edge from
outscoring one that is fully visible.

Blur. Without it, the score's maximum inside the plateau is set by image noise and by the few
samples whose p +- lambda n fall on a neighbouring bar (the cross-bar samples next to the hooks,
the hooks' own samples near their roots): on the test scenes about 1 px (RMS over the model) off
the truth. A box blur of each frame (`blur_px`, 3 in the product; cv2.blur, ~0.4 ms for both
frames) gives the bars a peaked profile and the score sub-pixel resolution: on the test scenes
the maximum is then within 0.7 px of the truth (0.5 deg off in yaw, the weakly seen axis) and
the truth's margin over poses >= 1.5 px away grows from ~5 to ~10 e-folds; T = 100 was chosen
with it.

Implementation
--------------
`ObservationModel` is the entry point for a filter. It precomputes the sample points and the
camera matrices, and one call scores all the particles of a frame.
`contrast` is a numba kernel, float64 with fastmath off, compiled with cache=True so that later
processes load it from `__pycache__`. It works on blocks of 64 particles. For one (camera,
segment, sample) at a time, branch-free loops over the block project the point, compute the
normal offsets, bounds and bilinear cells (LLVM vectorises these), load the 2 x 2 cells (scalar:
two unaligned 16-bit loads, one per row, packed into one uint32) and interpolate. The cell
indices stay float64 until the scalar load loop (AVX2 cannot convert float64 vectors to int64),
and the per-particle scratch rows share one array (one base pointer, fewer register spills):
together ~20 % less time than byte loads, int64 indices and separate arrays, with the same
operations in the same order on every float, so the same bits (tests/test_observation.py
compares them with a plain computation). Images are passed without copying, as a
tuple of flat read-only views: numba types read-only arrays separately, and the views make every
tuple homogeneous. `parallel=True` runs the blocks with prange on numba's thread pool, which
halves the time when the second core is free (benchmarks/bench_observation.py: 0.73 vs 1.31 ms at
N = 1000). The default, `parallel=None`, takes the prange kernel when numba has more than one
thread (`numba.set_num_threads`) and the call scores at least `PARALLEL_MIN_PARTICLES`
particles (drake_swing.estimation.kernels.use_parallel, the rule the pendulum kernels follow); the
main job runs its two experiments in two processes with one numba thread each, so there both are
serial and the cores are not oversubscribed. drake_swing.testing.observation_reference is a
plain numpy implementation of the same maths, for the tests.
"""


from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from llvmlite import ir
from numba import float64, int64, njit, prange, uint64
from numba.core import types
from numba.extending import intrinsic

from drake_swing.estimation.kernels import use_parallel
from drake_swing.math.pinhole import PinholeCamera

# The prange kernel from this many particles on: a few blocks (the estimator's per-camera
# health check scores 129 poses) cost more in waking numba's threads than they save, by 20x
# on a busy machine.
PARALLEL_MIN_PARTICLES = 256


@dataclass
class ObservationConfig:
    """Parameters of the observation model (module docstring); the defaults are the product's.

    The scenario holds this type as `estimator.observation`, so these defaults are the one
    source of each value.
    """

    lambda_px: float = 5.0  # eq. 29: offset along the image normal, pixels
    samples_per_segment: int = 8  # S points inside each segment (the paper: the endpoint only)
    sides: int = 2  # 1 = eq. 29's one-sided difference, 2 = symmetric (half-height ghosts)
    contrast_cap_grey: float = 150.0  # robust cap on each image difference, grey levels (inf: none)
    temperature: float = 100.0  # log g = score / T, grey levels^2 (chosen on rendered frames)
    min_visible_fraction: float = 0.25  # below this share of the best particle's samples, shrink
    # Box blur (pixels, odd; 0 or 1 = none) applied once per frame by `ObservationModel.prepare`:
    # a rendered 8 mm bar is a flat-bottomed ~4 px dip, whose centre sample does not change for
    # +-1.5 px; the blur makes the profile peaked, so the score has sub-pixel resolution.
    blur_px: int = 3
    # prange over particle blocks on numba's thread pool; None: when numba has > 1 thread.
    parallel: bool | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def contrast_cap(self) -> float:
        """The cap on each squared difference, grey levels^2."""
        return self.contrast_cap_grey ** 2

    def validate(self) -> None:
        """Raises ValueError starting with the name of the first bad field."""
        if not (np.isfinite(self.lambda_px) and 0 < self.lambda_px <= 50):
            raise ValueError(f"lambda_px = {self.lambda_px!r}: must be in (0, 50] px")
        if isinstance(self.samples_per_segment, bool) or \
                int(self.samples_per_segment) != self.samples_per_segment or \
                not 1 <= self.samples_per_segment <= 64:
            raise ValueError(f"samples_per_segment = {self.samples_per_segment!r}: must be an "
                             "integer in [1, 64]")
        if self.sides not in (1, 2):
            raise ValueError(f"sides = {self.sides!r}: must be 1 or 2")
        if not self.contrast_cap_grey > 0:
            raise ValueError(f"contrast_cap_grey = {self.contrast_cap_grey!r}: must be > 0 grey "
                             "levels (inf: no cap)")
        if not (np.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"temperature = {self.temperature!r}: must be a positive number "
                             "(grey levels^2)")
        if int(self.blur_px) != self.blur_px or not 0 <= self.blur_px <= 15 or (
                self.blur_px > 1 and self.blur_px % 2 == 0):
            raise ValueError(f"blur_px = {self.blur_px!r}: must be 0 (none) or an odd number of "
                             "pixels up to 15")
        if not 0.0 <= self.min_visible_fraction <= 1.0:
            raise ValueError(f"min_visible_fraction = {self.min_visible_fraction!r}: must be in "
                             "[0, 1]")


def sample_points(segments_B: np.ndarray, samples_per_segment: int) -> np.ndarray:
    """(G, S, 3) points at fractions (s + 0.5) / S strictly inside each segment (G, 2, 3)."""
    segments_B = _array(segments_B, "segments_B", (None, 2, 3))
    S = int(samples_per_segment)
    if S != samples_per_segment or S < 1:
        raise ValueError(f"samples_per_segment must be an integer >= 1, "
                         f"got {samples_per_segment!r}")
    f = (np.arange(S) + 0.5) / S
    p, q = segments_B[:, None, 0], segments_B[:, None, 1]
    return p + f[None, :, None] * (q - p)


# ---------------------------------------------------------------------------------------------
# Kernel


# Particles are processed in blocks of _BLOCK, one (camera, segment, sample) at a time for the
# whole block: the loops over a block's particles have no branches, so LLVM vectorises them
# (projection, index and weight computation, interpolation), and only the loads stay
# scalar. At N = 1000 this took 1.2 ms; a loop over the samples of each particle took 4.7 ms.
_BLOCK = 64
# Rows of the block's float scratch array: one array, so the loops address every row from one
# base pointer (separate arrays ran out of registers: spills and pointer reloads in the loops).
_NU, _NV = 0, 1  # lambda n per particle of the current segment
_ULO, _UHI, _VLO, _VHI = 2, 3, 4, 5  # offsets from (u, v) to the extreme evaluation points
_K, _FX, _FY = 6, 9, 12  # cell index and weights of p, p + lambda n, p - lambda n (3 rows each)
_TOTAL = 15  # the sum of the terms
_CAMERA = 16  # the sum of the current camera's terms alone
_ROWS = 17


@njit(cache=True, fastmath=False, inline="always")
def _cell(u, v, good, umax, vmax, W):
    """Flat index of the top-left pixel of the bilinear cell of (u, v), and the weights fx, fy.

    Integer pixel coordinates are pixel centres; u = W - 1 uses the last cell with fx = 1. The
    index stays in float64 (exact below 2^53, no integer multiply) and is 0 when the sample is
    not used, so every load is in bounds whatever (u, v) is. `_load` converts it: AVX2 has no
    vector float64 -> int64 conversion, so converting here, in the vectorised loop, took four
    scalar conversions and shuffles per vector; the load loop is scalar anyway.
    """
    x = min(np.floor(u), umax - 1.0)
    y = min(np.floor(v), vmax - 1.0)
    return (y * W + x if good else 0.0), u - x, v - y


@njit(cache=True, fastmath=False, inline="always")
def _interpolate(cell, fx, fy):
    """Bilinear interpolation of a 2 x 2 cell packed as 4 bytes (see the load loop)."""
    a = float64(cell & np.uint32(255))
    b = float64((cell >> np.uint32(8)) & np.uint32(255))
    c = float64((cell >> np.uint32(16)) & np.uint32(255))
    d = float64(cell >> np.uint32(24))
    top = (1.0 - fx) * a + fx * b
    return top + fy * ((1.0 - fx) * c + fx * d - top)


@intrinsic
def _pair(typingctx, image, j):
    """image[j] | image[j + 1] << 8: one unaligned 16-bit load (numba's targets are all
    little-endian), no bounds check. LLVM merges only the first pair of an or-chain of byte
    loads, so written as bytes the cell took three loads instead of two.
    """
    if not (isinstance(image, types.Array) and image.dtype == types.uint8 and image.ndim == 1
            and j == types.uint64):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        pointer = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(16).as_pointer())
        return builder.zext(builder.load(pointer, align=1), ir.IntType(32))

    return types.uint32(image, j), codegen


@njit(cache=True, fastmath=False, inline="always")
def _load(image, k, W):
    """The 2 x 2 cell at flat index k (float64, see `_cell`) packed into one uint32: the top
    row in the low 16 bits (uint64 indices: no wraparound)."""
    j = uint64(int64(k))
    return _pair(image, j) | (_pair(image, j + uint64(W)) << np.uint32(16))


@njit(cache=True, fastmath=False, nogil=True)
def _block(phi, i0, points_B, segments_B, M, b, images, sizes, lam, sides, cap, score, visible,
           camera_score, camera_visible):
    """Scores particles i0 .. i0 + _BLOCK - 1 (fewer at the end) into score and visible, and
    with each camera's image alone into camera_score and camera_visible (C, N): a sum of its
    own from zero, the same terms in the same order as a call with only that image."""
    n = min(_BLOCK, phi.shape[0] - i0)
    m = min(_BLOCK, (n + 7) // 8 * 8)  # lanes computed: whole vectors, beyond n they are masked
    G, S = points_B.shape[0], points_B.shape[1]
    R = np.zeros((9, _BLOCK))  # R_WB row-major; unused lanes stay 0 (finite, masked later)
    A = np.zeros((9, _BLOCK))
    F = np.zeros((_ROWS, _BLOCK))  # the per-particle scratch rows _NU .. _TOTAL
    cells = np.zeros((3, _BLOCK), np.uint32)  # the packed cells of p, p + lambda n, p - lambda n
    # Whether the current sample is used, as int64: a bool array costs packing to bytes in the
    # first loop and unpacking in the last.
    ok = np.zeros(_BLOCK, np.int64)
    count = np.zeros(_BLOCK, np.int64)
    before = np.zeros(_BLOCK, np.int64)  # count at the current camera's start
    symmetric = sides == 2  # with sides = 1, p - lambda n is neither checked nor loaded
    two = 1.0 if symmetric else 0.0
    for i in range(n):  # R_WB = Rx Ry Rz (drake_swing.math.euler)
        cx, sx = np.cos(phi[i0 + i, 0]), np.sin(phi[i0 + i, 0])
        cy, sy = np.cos(phi[i0 + i, 1]), np.sin(phi[i0 + i, 1])
        cz, sz = np.cos(phi[i0 + i, 2]), np.sin(phi[i0 + i, 2])
        R[0, i], R[1, i], R[2, i] = cy * cz, -cy * sz, sy
        R[3, i], R[4, i], R[5, i] = cx * sz + sx * sy * cz, cx * cz - sx * sy * sz, -sx * cy
        R[6, i], R[7, i], R[8, i] = sx * sz - cx * sy * cz, sx * cz + cx * sy * sz, cx * cy
    for c in range(len(images)):
        image = images[c]
        W = sizes[c, 1]
        umax, vmax = W - 1.0, sizes[c, 0] - 1.0
        b0, b1, b2 = b[c, 0], b[c, 1], b[c, 2]
        for i in range(m):
            F[_CAMERA, i] = 0.0
            before[i] = count[i]
        for r in range(3):  # A = (K R_CW) R_WB
            m0, m1, m2 = M[c, r, 0], M[c, r, 1], M[c, r, 2]
            for k in range(3):
                for i in range(m):
                    A[3 * r + k, i] = m0 * R[k, i] + m1 * R[3 + k, i] + m2 * R[6 + k, i]
        for g in range(G):
            p0, p1, p2 = segments_B[g, 0, 0], segments_B[g, 0, 1], segments_B[g, 0, 2]
            q0, q1, q2 = segments_B[g, 1, 0], segments_B[g, 1, 1], segments_B[g, 1, 2]
            for i in range(m):  # eq. 26-28: l = q~ x p~, n = lambda (a, b) / |(a, b)|
                hp0 = A[0, i] * p0 + A[1, i] * p1 + A[2, i] * p2 + b0
                hp1 = A[3, i] * p0 + A[4, i] * p1 + A[5, i] * p2 + b1
                hp2 = A[6, i] * p0 + A[7, i] * p1 + A[8, i] * p2 + b2
                hq0 = A[0, i] * q0 + A[1, i] * q1 + A[2, i] * q2 + b0
                hq1 = A[3, i] * q0 + A[4, i] * q1 + A[5, i] * q2 + b1
                hq2 = A[6, i] * q0 + A[7, i] * q1 + A[8, i] * q2 + b2
                la = hq1 * hp2 - hq2 * hp1
                lb = hq2 * hp0 - hq0 * hp2
                norm2 = la * la + lb * lb
                scale = lam / np.sqrt(norm2) if norm2 > 0.0 else 0.0
                nu, nv = la * scale, lb * scale
                F[_NU, i], F[_NV, i] = nu, nv
                # All evaluation points are inside iff both extremes are. sides = 2: p -+
                # |lambda n|; sides = 1: p and p + lambda n. A degenerate line (the segment seen
                # end-on) gets uhi = inf: never inside.
                F[_ULO, i] = min(nu, 0.0) - two * max(nu, 0.0)
                F[_UHI, i] = max(nu, 0.0) - two * min(nu, 0.0) if norm2 > 0.0 else np.inf
                F[_VLO, i] = min(nv, 0.0) - two * max(nv, 0.0)
                F[_VHI, i] = max(nv, 0.0) - two * min(nv, 0.0)
            for s in range(S):
                x0, x1, x2 = points_B[g, s, 0], points_B[g, s, 1], points_B[g, s, 2]
                for i in range(m):
                    h2 = A[6, i] * x0 + A[7, i] * x1 + A[8, i] * x2 + b2
                    front = h2 > 0.0
                    w = 1.0 / h2 if front else 0.0  # one division for u and v
                    u = (A[0, i] * x0 + A[1, i] * x1 + A[2, i] * x2 + b0) * w
                    v = (A[3, i] * x0 + A[4, i] * x1 + A[5, i] * x2 + b1) * w
                    good = (front & (u + F[_ULO, i] >= 0.0) & (u + F[_UHI, i] <= umax)
                            & (v + F[_VLO, i] >= 0.0) & (v + F[_VHI, i] <= vmax))
                    ok[i] = good
                    count[i] += good
                    nu, nv = F[_NU, i], F[_NV, i]
                    F[_K, i], F[_FX, i], F[_FY, i] = _cell(u, v, good, umax, vmax, W)
                    F[_K + 1, i], F[_FX + 1, i], F[_FY + 1, i] = _cell(u + nu, v + nv, good,
                                                                       umax, vmax, W)
                    F[_K + 2, i], F[_FX + 2, i], F[_FY + 2, i] = _cell(u - nu, v - nv,
                                                                       good & symmetric, umax,
                                                                       vmax, W)
                for i in range(m):  # the scalar part: the loads
                    for j in range(3):
                        cells[j, i] = _load(image, F[_K + j, i], W)
                for i in range(m):
                    centre = _interpolate(cells[0, i], F[_FX, i], F[_FY, i])
                    d1 = centre - _interpolate(cells[1, i], F[_FX + 1, i], F[_FY + 1, i])
                    d2 = centre - _interpolate(cells[2, i], F[_FX + 2, i], F[_FY + 2, i])
                    term = min(d1 * d1, cap) + two * min(d2 * d2, cap)
                    term = term if ok[i] != 0 else 0.0  # masked lanes may hold NaN
                    F[_TOTAL, i] += term
                    F[_CAMERA, i] += term
        for i in range(n):
            seen = count[i] - before[i]
            camera_score[c, i0 + i] = F[_CAMERA, i] / (sides * seen) if seen > 0 else 0.0
            camera_visible[c, i0 + i] = seen
    for i in range(n):
        score[i0 + i] = F[_TOTAL, i] / (sides * count[i]) if count[i] > 0 else 0.0
        visible[i0 + i] = count[i]


@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def _contrast_parallel(phi, points_B, segments_B, M, b, images, sizes, lam, sides, cap, score,
                       visible, camera_score, camera_visible):
    for blk in prange((phi.shape[0] + _BLOCK - 1) // _BLOCK):
        _block(phi, blk * _BLOCK, points_B, segments_B, M, b, images, sizes, lam, sides, cap,
               score, visible, camera_score, camera_visible)


@njit(cache=True, fastmath=False, nogil=True)
def _contrast_serial(phi, points_B, segments_B, M, b, images, sizes, lam, sides, cap, score,
                     visible, camera_score, camera_visible):
    for blk in range((phi.shape[0] + _BLOCK - 1) // _BLOCK):
        _block(phi, blk * _BLOCK, points_B, segments_B, M, b, images, sizes, lam, sides, cap,
               score, visible, camera_score, camera_visible)


# ---------------------------------------------------------------------------------------------
# Public API


def _array(x: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """float64 C-contiguous array of the given shape (None = any size); copies only if needed."""
    try:
        a = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a float array of shape {_shape(shape)}: {e}") from e
    if a.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, a.shape,
                                                                             strict=True)):
        raise ValueError(f"{name} must have shape {_shape(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _shape(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("n" if n is None else str(n) for n in shape) + ")"


def _camera_matrices(cameras: Sequence[PinholeCamera], p_WP: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """M_c = K R_CW (C, 3, 3) and b_c = K (R_CW p_WP + t_CW) (C, 3): p~ = M_c R_WB p_B + b_c."""
    M = np.empty((len(cameras), 3, 3))
    b = np.empty((len(cameras), 3))
    for c, camera in enumerate(cameras):
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"cameras[{c}] must be a PinholeCamera, got {type(camera).__name__}")
        K = _array(camera.K, f"cameras[{c}].K", (3, 3))
        R_CW = _array(camera.R_CW, f"cameras[{c}].R_CW", (3, 3))
        t_CW = _array(camera.t_CW, f"cameras[{c}].t_CW", (3,))
        M[c] = K @ R_CW
        b[c] = K @ (R_CW @ p_WP + t_CW)
    return M, b


def _check_images(cameras: Sequence[PinholeCamera], images: Sequence[np.ndarray | None]
                  ) -> tuple[list[int], list[np.ndarray]]:
    """Indices of the cameras with a frame and their images, validated."""
    if len(images) != len(cameras):
        raise ValueError(f"images must have one entry per camera ({len(cameras)}), "
                         f"got {len(images)}")
    present, views = [], []
    for c, (camera, image) in enumerate(zip(cameras, images, strict=True)):
        if image is None:
            continue
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            what = (f"{image.dtype} array of shape {image.shape}" if isinstance(image, np.ndarray)
                    else type(image).__name__)
            raise ValueError(f"images[{c}] must be a grey uint8 H x W array or None, got {what}")
        if image.shape != (camera.height, camera.width):
            raise ValueError(f"images[{c}] has shape {image.shape}, but cameras[{c}] is "
                             f"{camera.width} x {camera.height} (expected "
                             f"{(camera.height, camera.width)})")
        if image.shape[0] < 2 or image.shape[1] < 2:
            raise ValueError(f"images[{c}] must be at least 2 x 2 pixels")
        present.append(c)
        views.append(image)
    return present, views


def contrast(phi: np.ndarray, p_WP: np.ndarray, points_B: np.ndarray, segments_B: np.ndarray,
             cameras: Sequence[PinholeCamera], images: Sequence[np.ndarray | None],
             config: ObservationConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean capped eq.-29 contrast per used sample pair (N,) and used samples (N,) int64.

    phi (N, 3): geometry angles of the particles; p_WP (3,): pivot in W; points_B (G, S, 3):
    sample points (`sample_points`); segments_B (G, 2, 3): the segments they lie on; cameras and
    images: one image (grey uint8, camera.height x camera.width) or None per camera.
    """
    config = ObservationConfig() if config is None else config
    phi = _array(phi, "phi", (None, 3))
    p_WP = _array(p_WP, "p_WP", (3,))
    segments_B = _array(segments_B, "segments_B", (None, 2, 3))
    points_B = _array(points_B, "points_B", (segments_B.shape[0], None, 3))
    M, b = _camera_matrices(cameras, p_WP)
    present, views = _check_images(cameras, images)
    return _run(phi, points_B, segments_B, M[present], b[present], views, config)[:2]


def _run(phi: np.ndarray, points_B: np.ndarray, segments_B: np.ndarray, M: np.ndarray,
         b: np.ndarray, images: list[np.ndarray], config: ObservationConfig
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(score, visible) of `contrast` and each given image's alone, (len(images), N) each."""
    N = phi.shape[0]
    score = np.zeros(N)
    visible = np.zeros(N, np.int64)
    camera_score = np.zeros((len(images), N))
    camera_visible = np.zeros((len(images), N), np.int64)
    if not images or N == 0:  # numba cannot type an empty tuple; nothing to score anyway
        return score, visible, camera_score, camera_visible
    sizes = np.array([image.shape for image in images], np.int64)
    views = []
    for image in images:
        # Flat read-only views: no copy (unless strided), and one numba type for every tuple.
        view = np.ascontiguousarray(image).reshape(-1)
        view.flags.writeable = False
        views.append(view)
    parallel = (use_parallel(N, PARALLEL_MIN_PARTICLES) if config.parallel is None
                else config.parallel)
    kernel = _contrast_parallel if parallel else _contrast_serial
    kernel(phi, points_B, segments_B, M, b, tuple(views), sizes, float(config.lambda_px),
           int(config.sides), float(config.contrast_cap), score, visible, camera_score,
           camera_visible)
    return score, visible, camera_score, camera_visible


def log_likelihood(score: np.ndarray, n_visible: np.ndarray,
                   config: ObservationConfig | None = None) -> np.ndarray:
    """Particle log-weights log g(I | x) = score_eff / T, up to a constant (module docstring).

    All zeros when no particle saw anything (every camera dropped its frame). Particles seeing
    fewer than min_visible_fraction x (the most samples any particle sees) have their score
    scaled by n_visible / that threshold (missing samples count as zero contrast).
    """
    config = ObservationConfig() if config is None else config
    score = np.asarray(score, float)
    n_visible = np.asarray(n_visible)
    if score.ndim != 1:
        raise ValueError(f"score must have shape (N,), got {score.shape}")
    if n_visible.shape != score.shape:
        raise ValueError(f"n_visible must have the shape of score {score.shape}, "
                         f"got {n_visible.shape}")
    best = n_visible.max(initial=0)
    if best == 0:
        return np.zeros(score.shape)
    threshold = config.min_visible_fraction * best
    if threshold > 0:
        score = score * np.minimum(n_visible / threshold, 1.0)
    return score / config.temperature


class ObservationModel:
    """The observation model of one station: fixed trolley model, pivot and cameras.

    Precomputes the sample points and camera matrices, so a filter step costs one kernel call.
    """

    def __init__(self, segments_B: np.ndarray, p_WP: np.ndarray,
                 cameras: Sequence[PinholeCamera],
                 config: ObservationConfig | None = None) -> None:
        config = ObservationConfig() if config is None else config
        config.validate()  # a config loaded from YAML was filled in after __post_init__
        self.config = config
        self.cameras = tuple(cameras)
        self.segments_B = _array(segments_B, "segments_B", (None, 2, 3))
        self.p_WP = _array(p_WP, "p_WP", (3,))
        self.points_B = sample_points(self.segments_B, config.samples_per_segment)
        self._M, self._b = _camera_matrices(self.cameras, self.p_WP)

    def contrast(self, phi: np.ndarray, images: Sequence[np.ndarray | None]
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(score, n_visible) of particles phi (N, 3); see `contrast`."""
        return self.contrast_by_camera(phi, images)[:2]

    def contrast_by_camera(self, phi: np.ndarray, images: Sequence[np.ndarray | None]
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`contrast` and, in one pass, each camera's: (score, n_visible, camera_score (C, N),
        camera_visible (C, N)), row c to the bit `contrast` with camera c's image alone (zeros
        for a camera without one)."""
        present, views = _check_images(self.cameras, images)
        score, visible, own, seen = _run(_array(phi, "phi", (None, 3)), self.points_B,
                                         self.segments_B, self._M[present], self._b[present],
                                         views, self.config)
        if len(present) == len(self.cameras):
            return score, visible, own, seen
        camera_score = np.zeros((len(self.cameras), score.shape[0]))
        camera_visible = np.zeros(camera_score.shape, np.int64)
        camera_score[present], camera_visible[present] = own, seen
        return score, visible, camera_score, camera_visible

    def prepare(self, images: Sequence[np.ndarray | None]) -> tuple[np.ndarray | None, ...]:
        """The frame's images as the model scores them (blurred by `blur_px`); once per frame."""
        k = self.config.blur_px
        if k <= 1:
            return tuple(images)
        return tuple(None if image is None else cv2.blur(image, (k, k)) for image in images)

    def log_likelihood(self, phi: np.ndarray, images: Sequence[np.ndarray | None]
                       ) -> np.ndarray:
        """Log-weights (N,) of particles phi (N, 3); see `log_likelihood`."""
        return log_likelihood(*self.contrast(phi, images), self.config)

    def warm_up(self) -> None:
        """Compiles (or loads from the cache) the kernel for every number of delivered images.

        Numba specialises on the number of images in the tuple; call this at start-up so that
        the first frame with a dropped image does not pay the compilation (seconds).
        """
        phi = np.zeros((2, 3))
        variants = (False, True) if self.config.parallel is None else (self.config.parallel,)
        for k in range(1, len(self.cameras) + 1):
            images = [np.zeros((c.height, c.width), np.uint8) if i < k else None
                      for i, c in enumerate(self.cameras)]
            present, views = _check_images(self.cameras, images)
            for parallel in variants:  # either may run later: see ObservationConfig.parallel
                _run(phi, self.points_B, self.segments_B, self._M[present], self._b[present],
                     views, replace(self.config, parallel=parallel))
