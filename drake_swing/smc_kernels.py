"""Compiled kernels of the particle score for additive-Gaussian transitions (drake_swing.smc).

For x_k = m_theta(x_{k-1}) + v_k with v_k ~ N(0, Q), Q = L L^T, whiten with L^{-1}:

    u_i = L^{-1} x_k^i,  w_j = L^{-1} m_theta(x_{k-1}^j),  G_j = L^{-1} dm_theta(x_{k-1}^j)/dtheta,

so that log f(x_k^i | x_{k-1}^j) = -|u_i - w_j|^2 / 2 + const and, by eq. 19,
grad_theta log f = (u_i - w_j)^T G_j. The O(N^2) recursion of eq. 10 becomes

    alpha_i = sum_j P_ij (alpha_j - w_j^T G_j) + u_i^T sum_j P_ij G_j,
    P_ij proportional to w_{k-1}^j exp(-|u_i - w_j|^2 / 2), normalised over j.

Each row is evaluated with its own maximum logit; terms more than `cutoff` below it (default
40: a relative weight below 4e-18, under float64 resolution of the row sum) are skipped, which
makes the expensive part, the p + n p accumulation, touch only the few ancestors that matter
for a peaked physical transition, while the result equals the full sum to rounding.
"""

import numpy as np
from numba import njit, prange

DEFAULT_CUTOFF = 40.0


@njit(parallel=True, cache=True, fastmath=False)
def marginal_alpha_whitened(u: np.ndarray, wT: np.ndarray, G: np.ndarray, beta: np.ndarray,
                            log_w: np.ndarray, cutoff: float) -> np.ndarray:
    """alpha (N, p) of eq. 10 from u (N, n), wT (n, M) (transposed for vector loads),
    G (M, n, p), beta_j = alpha_j - w_j^T G_j (M, p) and log-weights (M,) of the mixture."""
    n_rows, n = u.shape
    m = wT.shape[1]
    p = beta.shape[1]
    out = np.empty((n_rows, p))
    for i in prange(n_rows):
        logits = log_w.copy()
        for k in range(n):
            uk = u[i, k]
            for j in range(m):
                d = uk - wT[k, j]
                logits[j] -= 0.5 * d * d
        top = logits.max()
        total = 0.0
        acc_b = np.zeros(p)
        acc_g = np.zeros((n, p))
        for j in range(m):
            e = logits[j] - top
            if e < -cutoff:
                continue
            weight = np.exp(e)
            total += weight
            for q in range(p):
                acc_b[q] += weight * beta[j, q]
            for k in range(n):
                for q in range(p):
                    acc_g[k, q] += weight * G[j, k, q]
        for q in range(p):
            s = acc_b[q]
            for k in range(n):
                s += u[i, k] * acc_g[k, q]
            out[i, q] = s / total
    return out


def marginal_alpha_gaussian(x: np.ndarray, mean_prev: np.ndarray, dmean_prev: np.ndarray,
                            L: np.ndarray, log_w_prev: np.ndarray, alpha_prev: np.ndarray,
                            cutoff: float = DEFAULT_CUTOFF) -> np.ndarray:
    """eq. 10 (without grad log g) for an additive-Gaussian transition; see module docstring.

    x (N, n) new particles, mean_prev (M, n) = m_theta(x_{k-1}^j), dmean_prev (M, n, p), L (n, n)
    lower Cholesky factor of Q, log_w_prev (M,), alpha_prev (M, p). Returns (N, p).
    """
    L_inv = np.linalg.inv(L)
    u = x @ L_inv.T
    w = mean_prev @ L_inv.T
    G = np.einsum("ab,mbp->map", L_inv, dmean_prev)
    beta = alpha_prev - np.einsum("ma,map->mp", w, G)
    keep = np.isfinite(log_w_prev)
    return marginal_alpha_whitened(np.ascontiguousarray(u), np.ascontiguousarray(w[keep].T),
                                   np.ascontiguousarray(G[keep]),
                                   np.ascontiguousarray(beta[keep]),
                                   np.ascontiguousarray(log_w_prev[keep]), float(cutoff))


def path_grad_gaussian(x: np.ndarray, mean_anc: np.ndarray, dmean_anc: np.ndarray,
                       L: np.ndarray) -> np.ndarray:
    """grad_theta log f(x_i | x_{k-1}^{a_i}) = (x_i - m_i)^T Q^{-1} dm_i (eq. 19), (N, p)."""
    Q_inv = np.linalg.inv(L @ L.T)
    return np.einsum("na,ab,nbp->np", x - mean_anc, Q_inv, dmean_anc)
