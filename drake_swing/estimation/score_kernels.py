r"""Compiled kernels of the particle score for additive-Gaussian transitions
(drake_swing.estimation.smc).

Whitening
---------
For x_k = m_theta(x_{k-1}) + v_k with v_k ~ N(0, Q), Q = L L^T, whiten with L^{-1}:

    u_i = L^{-1} x_k^i,  w_j = L^{-1} m_theta(x_{k-1}^j),  G_j = L^{-1} dm_theta(x_{k-1}^j)/dtheta,

(the kernel shifts both by the mixture's mean, which changes no difference u_i - w_j), so
that log f(x_k^i | x_{k-1}^j) = -|u_i - w_j|^2 / 2 + const and, by eq. 19,
grad_theta log f = (u_i - w_j)^T G_j. The O(N^2) recursion of eq. 10 becomes

    alpha_i = sum_j P_ij (beta_j + G_j^T u_i),   beta_j = alpha_j - G_j^T w_j,
    P_ij = exp(l_ij) / sum_j' exp(l_ij'),        l_ij = log w_{k-1}^j - |u_i - w_j|^2 / 2.

Each row is evaluated with its own maximum logit top_i = max_j l_ij, and the terms with
l_ij < top_i - cutoff are left out. The default cutoff, 20, leaves out terms below e^-20 = 2.1e-9
of the row's largest, so together a share d below N 2.1e-9 of its sum (2e-6 at N = 1000), and
alpha_i moves from the full sum by at most d / (1 - d) times the farthest of the row's values
beta_j + G_j^T u_i from it (`tests/test_score_kernels.py`; in practice far
less: on the paper's experiments the closed loop's angles moved by at most 1.2e-10 rad and
every metric stayed the same, README "Rendering", session 18). Until session 18 it was 40
(4e-18: under the float64 resolution of the row sum, so the full sum to rounding), which on
the rigid body's frames evaluated 69 % of the ancestors in a row's window against 55 % at 20,
and took 4.4-4.7 against 2.7-2.9 ms a step at N = 1000 (`benchmarks/bench_estimator.py
--parts --model rigid_body`): few terms fall below e^-40 when the transition is as wide as the
rigid body's.

Exact pruning by a sorted projection
------------------------------------
A physical transition is peaked: on the benchmark frames a row has about 30 terms within the
cutoff out of N = 6000. To find them without evaluating all N logits, append one coordinate,
z_j = sqrt(2 (c - log w_{k-1}^j)) with c = max_j log w_{k-1}^j, to the means (w'_j = (w_j, z_j))
and a zero to the rows (u'_i = (u_i, 0)). Then l_ij = c - |u'_i - w'_j|^2 / 2 is a distance in
n + 1 dimensions, and for any unit vector e, with t_i = e.u'_i and s_j = e.w'_j,

    l_ij <= c - (t_i - s_j)^2 / 2.

Any j gives a lower bound b_i = l_ij <= top_i; the filter passes each row's ancestor as the hint
(its logit is typically n/2 below the top); without a hint the kernel takes the best of the 16
ancestors nearest in s. A term can be needed only if l_ij >= top_i - cutoff >= b_i - cutoff,
hence only if

    (t_i - s_j)^2 <= 2 (c - b_i + cutoff).

With the ancestors sorted by s that is one contiguous window, found by two binary searches. The
kernel evaluates every logit in the window, takes its maximum (which is top_i, because the
window contains every j that could reach it) and sums the terms within the cutoff: the same
terms as the full O(N^2) sum. e is the principal axis of {w'_j} (estimated from a subsample),
along which the window is narrowest relative to N: on the benchmark frames it held 8-10 % of
the ancestors on average from N = 1000 on for the point mass at cutoff 40 (`benchmarks/
bench_estimator.py --parts`), the rigid body's 55 % at 20 (above). The bound
holds for any e, so a poor axis only costs time. A small margin on the window radius covers the
rounding of s, t and z.

The window loop is written for n = 6 (the pendulum state) in one fused pass and for any other n
in one pass per coordinate; both index views starting at zero, which lets LLVM vectorise them.
The terms within the cutoff (about a fifth of a window on the filter's frames) are then listed
by a pass without a branch: whether a term passes is unpredictable, and a branch per term cost
about as much as the exponentials and the weighted sum together. The list is in window order,
so the terms are added in the order of s, as a loop over the window would add them.
"""

import numpy as np
from numba import njit, prange

from drake_swing.estimation.kernels import kernel_array

DEFAULT_CUTOFF = 20.0  # module docstring
EXACT_CUTOFF = 40.0  # e^-40 = 4e-18, under a row sum's float64 resolution: the dense sum
_ROW_BLOCK = 64  # rows per parallel task; the rows are processed in the order of t
_NEIGHBOURS = 8  # without a hint, the bound is the best of 2 x 8 neighbours in s
_AXIS_SAMPLES = 512  # the principal axis is estimated from about this many ancestors
_MAX_LOG_SPREAD = 1e300  # z_j = sqrt(2 (c - log w_j)) must not overflow


@njit(cache=True, inline="always")
def _first_not_below(s: np.ndarray, x: float) -> int:
    """Smallest index with s[index] >= x (s ascending); len(s) if none."""
    lo, hi = 0, s.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if s[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, inline="always")
def _first_above(s: np.ndarray, x: float) -> int:
    """Smallest index with s[index] > x (s ascending); len(s) if none."""
    lo, hi = 0, s.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if s[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, inline="always")
def _logit(u: np.ndarray, i: int, wS: np.ndarray, lwS: np.ndarray, j: int) -> float:
    """l_ij = log w_j - |u_i - w_j|^2 / 2."""
    d2 = 0.0
    for k in range(u.shape[1]):
        d = u[i, k] - wS[k, j]
        d2 += d * d
    return lwS[j] - 0.5 * d2


@njit(cache=True, inline="always")
def _window_max(buf: np.ndarray, length: int, start: float) -> float:
    """max(start, buf[:length]) with eight independent accumulators (no serial dependency)."""
    t0 = t1 = t2 = t3 = t4 = t5 = t6 = t7 = start
    end8 = length - length % 8
    for j in range(0, end8, 8):
        t0 = buf[j] if buf[j] > t0 else t0
        t1 = buf[j + 1] if buf[j + 1] > t1 else t1
        t2 = buf[j + 2] if buf[j + 2] > t2 else t2
        t3 = buf[j + 3] if buf[j + 3] > t3 else t3
        t4 = buf[j + 4] if buf[j + 4] > t4 else t4
        t5 = buf[j + 5] if buf[j + 5] > t5 else t5
        t6 = buf[j + 6] if buf[j + 6] > t6 else t6
        t7 = buf[j + 7] if buf[j + 7] > t7 else t7
    top = max(max(max(t0, t1), max(t2, t3)), max(max(t4, t5), max(t6, t7)))
    for j in range(end8, length):
        top = buf[j] if buf[j] > top else top
    return top


@njit(parallel=True, cache=True, nogil=True)
def _sorted_inputs(order: np.ndarray, w: np.ndarray, dmean: np.ndarray, L_inv: np.ndarray,
                   alpha: np.ndarray, log_w: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The mixture in the order of s: w^T (n, M), log w (M,), [beta_j, G_j] (M, p + n p), and
    the position in that order of each mixture index (M,). The inputs are read in their own
    order and the outputs written at the positions: scattered reads cost more."""
    m, n = w.shape
    p = alpha.shape[1]
    wS = np.empty((n, m))
    lwS = np.empty(m)
    GB = np.empty((m, p + n * p))
    position = np.empty(m, np.int64)
    for r in range(m):
        position[order[r]] = r
    for j in prange(m):
        r = position[j]
        lwS[r] = log_w[j]
        for k in range(n):
            wS[k, r] = w[j, k]
        for q in range(p):
            beta = alpha[j, q]
            for k in range(n):
                g = 0.0
                for a in range(n):
                    g += L_inv[k, a] * dmean[j, a, q]
                GB[r, p + k * p + q] = g
                beta -= g * w[j, k]
            GB[r, q] = beta
    return wS, lwS, GB, position


@njit(parallel=True, cache=True, fastmath=False, nogil=True)
def _windowed_alpha(u: np.ndarray, t: np.ndarray, row_order: np.ndarray, hint: np.ndarray,
                    position: np.ndarray, wS: np.ndarray, lwS: np.ndarray, s: np.ndarray,
                    GB: np.ndarray, lw_max: float, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """alpha (N, p) and the window length of each row (N,); see the module docstring. hint holds
    mixture indices (or -1), position[j] is the place of mixture index j in the order of s."""
    n_rows, n = u.shape
    m = wS.shape[1]
    width = GB.shape[1]
    p = width // (n + 1)
    out = np.empty((n_rows, p))
    window = np.empty(n_rows, np.int64)
    for blk in prange((n_rows + _ROW_BLOCK - 1) // _ROW_BLOCK):
        buf = np.empty(m)
        kept = np.empty(m, np.int64)
        acc = np.empty(width)
        for r in range(blk * _ROW_BLOCK, min(n_rows, (blk + 1) * _ROW_BLOCK)):
            i = row_order[r]
            ti = t[i]
            h = hint[i]
            if h >= 0:
                bound = _logit(u, i, wS, lwS, position[h])
            else:  # the best of the neighbours in s
                c = _first_not_below(s, ti)
                bound = -np.inf
                for j in range(max(0, c - _NEIGHBOURS), min(m, c + _NEIGHBOURS)):
                    bound = max(bound, _logit(u, i, wS, lwS, j))
            radius2 = 2.0 * (lw_max - bound + cutoff)
            radius = np.sqrt(radius2 * (1.0 + 1e-9) + 1e-9)
            j0 = _first_not_below(s, ti - radius)
            j1 = _first_above(s, ti + radius)
            length = j1 - j0
            window[i] = length
            lw = lwS[j0:j1]
            if n == 6:
                w0, w1, w2 = wS[0, j0:j1], wS[1, j0:j1], wS[2, j0:j1]
                w3, w4, w5 = wS[3, j0:j1], wS[4, j0:j1], wS[5, j0:j1]
                u0, u1, u2, u3, u4, u5 = u[i, 0], u[i, 1], u[i, 2], u[i, 3], u[i, 4], u[i, 5]
                for j in range(length):
                    d0, d1, d2_ = u0 - w0[j], u1 - w1[j], u2 - w2[j]
                    d3, d4, d5 = u3 - w3[j], u4 - w4[j], u5 - w5[j]
                    buf[j] = lw[j] - 0.5 * ((d0 * d0 + d1 * d1) + (d2_ * d2_ + d3 * d3)
                                            + (d4 * d4 + d5 * d5))
            else:
                for j in range(length):
                    buf[j] = lw[j]
                for k in range(n):
                    uk = u[i, k]
                    wk = wS[k, j0:j1]
                    for j in range(length):
                        d = uk - wk[j]
                        buf[j] -= 0.5 * d * d
            # Not seeded with `bound`: its sum runs in another order, and one ulp above the
            # window's copy of the same term would leave no term for cutoff = 0.
            top = _window_max(buf, length, -np.inf)
            threshold = top - cutoff
            # The window indices of the terms within the cutoff, listed without a branch.
            count = 0
            for j in range(length):
                kept[count] = j
                count += not (buf[j] < threshold)
            acc[:] = 0.0
            total = 0.0
            for c in range(count):
                j = kept[c]
                weight = np.exp(buf[j] - top)
                total += weight
                row = GB[j0 + j]
                for q in range(width):
                    acc[q] += weight * row[q]
            for q in range(p):
                value = acc[q]
                for k in range(n):
                    value += u[i, k] * acc[p + k * p + q]
                out[i, q] = value / total
    return out, window


@njit(cache=True, nogil=True)
def _scatter(w: np.ndarray, z: np.ndarray, every: int) -> np.ndarray:
    """Scatter matrix (n + 1, n + 1) of the points (w_j, z_j), j = 0, every, 2 every, ..., about
    their mean."""
    m, n = w.shape
    mean = np.zeros(n + 1)
    for j in range(0, m, every):
        for k in range(n):
            mean[k] += w[j, k]
        mean[n] += z[j]
    mean /= len(range(0, m, every))
    out = np.zeros((n + 1, n + 1))
    d = np.empty(n + 1)
    for j in range(0, m, every):
        for k in range(n):
            d[k] = w[j, k] - mean[k]
        d[n] = z[j] - mean[n]
        for a in range(n + 1):
            for b in range(a + 1):
                out[a, b] += d[a] * d[b]
    for a in range(n + 1):
        for b in range(a):
            out[b, a] = out[a, b]
    return out


def marginal_alpha_gaussian(x: np.ndarray, mean_prev: np.ndarray, dmean_prev: np.ndarray,
                            L: np.ndarray, log_w_prev: np.ndarray, alpha_prev: np.ndarray,
                            cutoff: float = DEFAULT_CUTOFF, hint: np.ndarray | None = None,
                            return_window: bool = False):
    """eq. 10 (without grad log g) for an additive-Gaussian transition; see module docstring.

    x (N, n) new particles, mean_prev (M, n) = m_theta(x_{k-1}^j), dmean_prev (M, n, p), L (n, n)
    lower Cholesky factor of Q, log_w_prev (M,) (-inf = not in the mixture), alpha_prev (M, p).
    hint (N,) optional: for each row a mixture index (or -1) whose term is likely large (the
    row's ancestor); it only affects speed. Returns alpha (N, p), and with return_window also the
    number of logits evaluated per row (N,). Raises ValueError naming the argument for a negative
    cutoff, an out-of-range hint, an empty mixture or log-weights spanning more than 1e300.
    """
    if not (np.isfinite(cutoff) and cutoff >= 0):
        raise ValueError(f"cutoff must be a finite number >= 0, got {cutoff!r}")
    L_inv = np.linalg.inv(np.asarray(L, dtype=np.float64))
    log_w_prev = np.asarray(log_w_prev, dtype=np.float64)
    n_rows, m_all = x.shape[0], log_w_prev.shape[0]
    keep = np.isfinite(log_w_prev)
    n_keep = np.count_nonzero(keep)
    if n_keep == 0:
        raise ValueError("log_w_prev has no finite entry: the mixture is empty")
    finite = log_w_prev if n_keep == m_all else log_w_prev[keep]
    lw_max = float(finite.max())
    if lw_max - finite.min() > _MAX_LOG_SPREAD:
        raise ValueError(f"log_w_prev spans more than {_MAX_LOG_SPREAD:g}: give zero weights as "
                         f"-inf, not as a huge negative number")
    hint_j = (np.full(n_rows, -1, np.int64) if hint is None
              else np.asarray(hint, dtype=np.int64))
    if hint_j.shape != (n_rows,):
        raise ValueError(f"hint must have shape ({n_rows},), got {hint_j.shape}")
    if np.any((hint_j < -1) | (hint_j >= m_all)):
        raise ValueError(f"hint entries must be mixture indices in [0, {m_all}) or -1 (none)")
    if n_keep < m_all:
        index = np.where(keep, np.cumsum(keep) - 1, -1)
        hint_j = np.where(hint_j >= 0, index[np.maximum(hint_j, 0)], -1)
        mean_prev, dmean_prev = mean_prev[keep], dmean_prev[keep]
        log_w_prev, alpha_prev = log_w_prev[keep], alpha_prev[keep]
    # Centred on the mixture's mean: eq. 10 depends only on u_i - w_j, and beta_j = alpha_j -
    # G_j^T w_j then cancels less when the cloud is far from the origin in whitened units.
    w = mean_prev @ L_inv.T
    centre = w.mean(axis=0)
    u = kernel_array(x @ L_inv.T - centre)
    w = kernel_array(w - centre)
    z = np.sqrt(2.0 * (lw_max - log_w_prev))
    # The principal axis of {w'_j}; any axis keeps the result exact, so a subsample will do.
    every = max(1, w.shape[0] // _AXIS_SAMPLES)
    axis = np.linalg.eigh(_scatter(w, z, every))[1][:, -1]
    s = w @ axis[:-1] + z * axis[-1]
    t = u @ axis[:-1]
    order = np.argsort(s)
    wS, lwS, GB, position = _sorted_inputs(order, w, kernel_array(dmean_prev), kernel_array(L_inv),
                                           kernel_array(alpha_prev), kernel_array(log_w_prev))
    alpha, window = _windowed_alpha(u, kernel_array(t), np.argsort(t), hint_j, position, wS, lwS,
                                    kernel_array(s[order]), GB, lw_max, float(cutoff))
    return (alpha, window) if return_window else alpha


def warm_up() -> None:
    """Compile the kernels, or load them from numba's on-disk cache, on a tiny problem.

    Call at estimator construction so that the first filter step does not stall (compiling
    takes seconds in a fresh checkout; loading the cache well under a second).
    """
    x = np.arange(24.0).reshape(4, 6)
    marginal_alpha_gaussian(x, x, np.ones((4, 6, 3)), np.eye(6), np.full(4, -np.log(4.0)),
                            np.zeros((4, 3)), hint=np.arange(4))


def path_grad_gaussian(x: np.ndarray, mean_anc: np.ndarray, dmean_anc: np.ndarray,
                       L: np.ndarray) -> np.ndarray:
    """grad_theta log f(x_i | x_{k-1}^{a_i}) = (x_i - m_i)^T Q^{-1} dm_i (eq. 19), (N, p)."""
    Q_inv = np.linalg.inv(L @ L.T)
    return np.einsum("na,ab,nbp->np", x - mean_anc, Q_inv, dmean_anc)
