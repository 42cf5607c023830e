"""The pruned eq.-10 kernel (drake_swing.estimation.score_kernels) against a dense numpy
evaluation."""

import math

import numpy as np
import pytest

from drake_swing.estimation import score_kernels
from drake_swing.estimation.score_kernels import (
    EXACT_CUTOFF,
    marginal_alpha_gaussian,
    path_grad_gaussian,
)


def dense_terms(x, mean, dmean, L, log_w, alpha_prev):
    """Each row's logits below its largest, l_ij - top_i (N, M), and values alpha_j + grad_ij
    (N, M, p), over the ancestors with a finite log-weight."""
    Q_inv = np.linalg.inv(L @ L.T)
    keep = np.isfinite(log_w)
    mean, dmean, log_w, alpha_prev = mean[keep], dmean[keep], log_w[keep], alpha_prev[keep]
    r = x[:, None, :] - mean[None, :, :]  # (N, M, n)
    logits = log_w[None, :] - 0.5 * np.einsum("ija,ab,ijb->ij", r, Q_inv, r)
    grad = np.einsum("ija,ab,jbp->ijp", r, Q_inv, dmean)  # eq. 19
    return logits - logits.max(axis=1, keepdims=True), alpha_prev[None, :, :] + grad


def dense_alpha(x, mean, dmean, L, log_w, alpha_prev, cutoff=np.inf):
    """eq. 10 without grad log g in plain numpy: every term (the definition), or exactly the
    terms within `cutoff` of each row's largest."""
    below, value = dense_terms(x, mean, dmean, L, log_w, alpha_prev)
    weight = np.where(below >= -cutoff, np.exp(below), 0.0)
    return np.einsum("ij,ijp->ip", weight / weight.sum(axis=1, keepdims=True), value)


def peaked_problem(rng, n, N, spread=30.0, p=3):
    """A cloud `spread` noise standard deviations wide (as on real frames) with duplicates."""
    A = rng.normal(size=(n, n))
    L = np.linalg.cholesky(A @ A.T + n * np.eye(n)) * 1e-2
    mean = (rng.normal(size=(N, n)) * spread) @ L.T
    mean[N // 2:] = mean[: N - N // 2]  # duplicated ancestors, as after a resampling
    dmean = rng.normal(size=(N, n, p))
    log_w = rng.normal(0.0, 2.0, N)
    log_w -= np.log(np.sum(np.exp(log_w)))
    alpha_prev = rng.normal(size=(N, p))
    ancestors = rng.choice(N, N, p=np.exp(log_w))
    x = mean[ancestors] + rng.normal(size=(N, n)) @ L.T
    return x, mean, dmean, L, log_w, alpha_prev, ancestors


# At EXACT_CUTOFF the pruned kernel is the dense sum to rounding, which tests the pruning
# itself (the default's bound: below).
@pytest.mark.parametrize("n", [6, 2, 3])  # 6 takes the fused pass, others the generic one
def test_pruned_kernel_equals_the_dense_sum(n):
    rng = np.random.default_rng(n)
    x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, n, 600)
    expected = dense_alpha(x, mean, dmean, L, log_w, alpha_prev)
    for hint in (ancestors, None, rng.integers(0, 600, 600)):  # good, none, useless hints
        alpha, window = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=hint,
                                                return_window=True, cutoff=EXACT_CUTOFF)
        np.testing.assert_allclose(alpha, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
        assert window.shape == (600,) and np.all(window >= 1)
    if n == 6:  # the pruning is effective on a peaked 6-D cloud with the ancestor hint
        _, window = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=ancestors,
                                            return_window=True, cutoff=EXACT_CUTOFF)
        assert window.mean() < 0.5 * 600


@pytest.mark.parametrize("spread, leaves_out", [(30.0, False), (3.0, True)])
def test_the_default_cutoff_stays_within_its_bound(spread, leaves_out):
    """The default sums exactly the terms within e^-cutoff of a row's largest, so alpha_i is
    off the full sum by at most d / (1 - d) times the farthest value from it, d the share of
    the row's weight left out (module docstring); on a cloud about as wide as the transition
    (spread 3) by more than rounding, on a peaked one (30) not."""
    rng = np.random.default_rng(21)
    x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, 6, 600, spread)
    expected = dense_alpha(x, mean, dmean, L, log_w, alpha_prev)
    scale = np.abs(expected).max()
    cutoff = score_kernels.DEFAULT_CUTOFF
    alpha = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=ancestors)
    np.testing.assert_allclose(alpha, dense_alpha(x, mean, dmean, L, log_w, alpha_prev,
                                                      cutoff), rtol=1e-9, atol=1e-9 * scale)
    below, value = dense_terms(x, mean, dmean, L, log_w, alpha_prev)
    weight = np.exp(below)
    left_out = np.where(below < -cutoff, weight, 0.0).sum(axis=1) / weight.sum(axis=1)
    farthest = np.abs(value - expected[:, None, :]).max(axis=1)
    bound = (left_out / (1 - left_out))[:, None] * farthest + 1e-9 * scale
    assert np.all(np.abs(alpha - expected) <= bound)
    exact = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=ancestors,
                                    cutoff=EXACT_CUTOFF)
    assert (np.abs(alpha - exact).max() > 1e-9 * scale) == leaves_out


@pytest.mark.parametrize("n, spread, log_w_std", [(1, 30.0, 0.0), (2, 30.0, 0.0),
                                                  (1, 3.0, 10.0), (6, 3.0, 10.0),
                                                  (6, 30.0, 2.0)])
@pytest.mark.parametrize("cutoff", [0.0, 3.0, 8.0])
def test_small_cutoffs_keep_exactly_the_terms_of_the_dense_sum(n, spread, log_w_std, cutoff):
    """With a small cutoff a term wrongly left out of a window changes alpha visibly; n = 1 with
    equal weights makes the projection bound tight, widely spread weights tilt the axis to z."""
    rng = np.random.default_rng(100 * n + int(log_w_std))
    x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, n, 500, spread=spread)
    log_w = rng.normal(0.0, log_w_std, 500) if log_w_std else np.zeros(500)
    log_w -= np.log(np.sum(np.exp(log_w)))
    expected = dense_alpha(x, mean, dmean, L, log_w, alpha_prev, cutoff)
    for hint in (ancestors, None):
        alpha = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, cutoff=cutoff,
                                        hint=hint)
        np.testing.assert_allclose(alpha, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def full_scan_alpha(u, wS, lwS, GB, cutoff):
    """The windowed kernel's arithmetic with no window: per row every logit summed as the kernel
    sums it, the terms within `cutoff` of the largest added one by one in the order of s (the
    order of wS), math.exp being the C library's exp as in the kernel."""
    n, m = wS.shape
    p = GB.shape[1] // (n + 1)
    out = np.empty((u.shape[0], p))
    for i in range(u.shape[0]):
        d = u[i][:, None] - wS
        if n == 6:
            logit = lwS - 0.5 * ((d[0] * d[0] + d[1] * d[1]) + (d[2] * d[2] + d[3] * d[3])
                                 + (d[4] * d[4] + d[5] * d[5]))
        else:
            logit = lwS.copy()
            for k in range(n):
                logit -= 0.5 * d[k] * d[k]
        top = logit.max()
        acc, total = np.zeros(GB.shape[1]), 0.0
        for j in np.flatnonzero(logit >= top - cutoff):
            weight = math.exp(logit[j] - top)
            total += weight
            acc += weight * GB[j]
        for q in range(p):
            value = acc[q]
            for k in range(n):
                value += u[i, k] * acc[p + k * p + q]
            out[i, q] = value / total
    return out


@pytest.mark.parametrize("n", [6, 2])
def test_the_window_changes_no_bit_of_a_full_scan(n):
    """Bitwise, not to rounding: the window and the listing of the terms within the cutoff
    neither drop a term nor add one, and the terms are added in the order of s."""
    rng = np.random.default_rng(20 + n)
    m, n_rows, p = 400, 300, 3
    w = rng.normal(size=(m, n)) * np.array([16.0, 10.0, 8.0, 1.0, 1.0, 1.0])[:n]  # as on frames
    log_w = rng.normal(0.0, 2.0, m)
    w[m // 2:], log_w[m // 2:] = w[: m - m // 2], log_w[: m - m // 2]  # duplicates: ties in s
    ancestors = rng.integers(0, m, n_rows)
    u = w[ancestors] + rng.normal(size=(n_rows, n))
    lw_max = log_w.max()
    z = np.sqrt(2.0 * (lw_max - log_w))
    axis = np.linalg.eigh(np.cov(np.column_stack([w, z]).T))[1][:, -1]
    s = w @ axis[:-1] + z * axis[-1]
    order = np.argsort(s)
    position = np.argsort(order)
    wS, lwS = np.ascontiguousarray(w[order].T), log_w[order]
    GB = rng.normal(size=(m, p + n * p))
    t = u @ axis[:-1]
    for cutoff in (0.0, 3.0, EXACT_CUTOFF):
        expected = full_scan_alpha(u, wS, lwS, GB, cutoff)
        for hint in (ancestors, np.full(n_rows, -1)):
            alpha, window = score_kernels._windowed_alpha(
                u, t, np.argsort(t), hint, position, wS, lwS, s[order], GB, lw_max, cutoff)
            np.testing.assert_array_equal(alpha, expected)
            assert window.mean() < 0.5 * m  # the window does prune


def test_zero_weights_are_not_in_the_mixture_and_hints_to_them_are_ignored():
    rng = np.random.default_rng(7)
    x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, 6, 300)
    log_w[ancestors[:40]] = -np.inf  # the best hints of 40+ rows now point nowhere
    expected = dense_alpha(x, mean, dmean, L, log_w, alpha_prev)
    alpha = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=ancestors)
    np.testing.assert_allclose(alpha, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def test_a_cloud_far_from_the_origin_loses_no_accuracy():
    """10^7 noise standard deviations from the origin (the whitened coordinates of slow angles
    over short frames are large): the kernel works relative to the cloud, not the origin."""
    rng = np.random.default_rng(12)
    x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, 6, 300)
    offset = L @ np.full(6, 1e7)
    expected = dense_alpha(x, mean, dmean, L, log_w, alpha_prev)  # r = x - m: no offset in it
    alpha = marginal_alpha_gaussian(x + offset, mean + offset, dmean, L, log_w, alpha_prev,
                                    hint=ancestors, cutoff=EXACT_CUTOFF)
    # x + offset itself is rounded to 1e7 * eps ~ 2e-9 of a noise std, so 1e-9 of the tests
    # above is below what the input carries (5.8e-9 seen on one element on some CPUs); a kernel
    # working from the origin would lose every digit (exp of 1e14).
    np.testing.assert_allclose(alpha, expected, rtol=2e-8, atol=2e-8 * np.abs(expected).max())


def test_a_flat_transition_uses_every_ancestor():
    """With noise much wider than the cloud nothing can be pruned: window = M for every row."""
    rng = np.random.default_rng(8)
    x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, 6, 200, spread=0.3)
    alpha, window = marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev,
                                            hint=ancestors, return_window=True, cutoff=EXACT_CUTOFF)
    np.testing.assert_array_equal(window, 200)
    np.testing.assert_allclose(alpha, dense_alpha(x, mean, dmean, L, log_w, alpha_prev),
                               rtol=1e-9, atol=1e-12)


def test_bad_arguments_are_rejected_by_name():
    rng = np.random.default_rng(9)
    x, mean, dmean, L, log_w, alpha_prev, _ = peaked_problem(rng, 6, 50)
    with pytest.raises(ValueError, match=r"hint must have shape \(50,\)"):
        marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=np.arange(49))
    with pytest.raises(ValueError, match=r"hint entries must be mixture indices in \[0, 50\)"):
        marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=np.arange(50) + 1)
    with pytest.raises(ValueError, match="cutoff must be a finite number >= 0"):
        marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, cutoff=-1.0)
    huge = log_w.copy()
    huge[0] = -1e308  # a "zero" weight written as a number: z_j would overflow
    with pytest.raises(ValueError, match="log_w_prev spans more than 1e"):
        marginal_alpha_gaussian(x, mean, dmean, L, huge, alpha_prev)
    with pytest.raises(ValueError, match="log_w_prev has no finite entry"):
        marginal_alpha_gaussian(x, mean, dmean, L, np.full(50, -np.inf), alpha_prev)


def test_path_gradient_is_eq19_at_the_ancestor():
    rng = np.random.default_rng(10)
    x, mean, dmean, L, _, _, _ = peaked_problem(rng, 6, 40)
    Q_inv = np.linalg.inv(L @ L.T)
    expected = np.stack([(x[i] - mean[i]) @ Q_inv @ dmean[i] for i in range(40)])
    np.testing.assert_allclose(path_grad_gaussian(x, mean, dmean, L), expected, rtol=1e-10)


def test_warm_up_compiles_every_kernel_a_filter_step_needs():
    """After warm_up, calls of other sizes, with and without hint or zero weights, compile
    nothing new (a new specialisation would stall a live frame for seconds)."""
    score_kernels.warm_up()
    kernels = (score_kernels._windowed_alpha, score_kernels._sorted_inputs, score_kernels._scatter)
    compiled = [len(kernel.signatures) for kernel in kernels]
    assert all(compiled)
    rng = np.random.default_rng(11)
    for N in (50, 3000):  # 3000 also subsamples the cloud for the principal axis
        x, mean, dmean, L, log_w, alpha_prev, ancestors = peaked_problem(rng, 6, N)
        log_w[0] = -np.inf
        for hint in (ancestors, None):
            marginal_alpha_gaussian(x, mean, dmean, L, log_w, alpha_prev, hint=hint)
        for a in (dmean, alpha_prev, log_w):  # read-only inputs, and float32 weights
            a.flags.writeable = False
        marginal_alpha_gaussian(x, mean, dmean, L, log_w.astype(np.float32), alpha_prev)
    assert [len(kernel.signatures) for kernel in kernels] == compiled
