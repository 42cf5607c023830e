"""The pendulum transition density: CWNA noise, eq. 19, and the compiled eq. 10 kernel."""

import numpy as np
import pytest

from drake_swing.estimation import pendulum
from drake_swing.estimation.score_kernels import (
    EXACT_CUTOFF,
    marginal_alpha_gaussian,
    path_grad_gaussian,
)
from drake_swing.estimation.smc import marginal_alpha
from drake_swing.estimation.transition import PendulumTransition, cwna_covariance

THETA = np.array([0.01, -0.02, 0.75])
DT = 1 / 35


def _cloud(rng, n):
    x = np.zeros((n, 6))
    x[:, :3] = rng.normal(0.0, 0.01, (n, 3))
    x[:, 3:] = rng.normal(0.0, 0.05, (n, 3))
    return x


def test_cwna_covariance_is_full_rank_with_the_stated_blocks():
    q = np.array([0.2, 0.3, 0.1])
    Q = cwna_covariance(q, DT)
    assert np.all(np.linalg.eigvalsh(Q) > 0)
    np.testing.assert_allclose(np.diag(Q)[3:], q * DT)  # rate variance per frame, eq. 16
    np.testing.assert_allclose(Q[0, 3] / np.sqrt(Q[0, 0] * Q[3, 3]), np.sqrt(3) / 2)
    with pytest.raises(ValueError, match="q must be"):
        cwna_covariance([0.2, 0.0, 0.1], DT)


def test_cwna_is_the_integral_of_white_acceleration_noise():
    # Monte Carlo: integrate white acceleration noise on a double integrator over dt.
    rng = np.random.default_rng(0)
    q, steps, runs = 0.5, 400, 20000
    h = DT / steps
    a = rng.normal(0.0, np.sqrt(q / h), (runs, steps))
    v = np.cumsum(a * h, axis=1)
    p = np.sum(v * h, axis=1)
    sample = np.cov(np.stack([p, v[:, -1]]))
    Q = cwna_covariance(np.full(3, q), DT)[np.ix_([0, 3], [0, 3])]
    np.testing.assert_allclose(sample, Q, rtol=0.05)


def test_propagate_has_the_model_mean_and_covariance():
    rng = np.random.default_rng(1)
    model = PendulumTransition(DT, np.array([0.2, 0.3, 0.1]))
    x0 = np.tile([0.02, -0.01, 0.0, 0.1, 0.0, 0.05], (40000, 1))
    x1 = model.propagate(x0, THETA, rng)
    standard_error = np.sqrt(np.diag(cwna_covariance(model.q, DT)) / len(x1))
    assert np.all(np.abs(x1.mean(0) - pendulum.step(x0[0], THETA, DT)) < 4 * standard_error)
    Q, sample = cwna_covariance(model.q, DT), np.cov(x1.T)
    np.testing.assert_allclose(np.diag(sample), np.diag(Q), rtol=0.05)
    d, d_sample = np.sqrt(np.diag(Q)), np.sqrt(np.diag(sample))
    np.testing.assert_allclose(sample / np.outer(d_sample, d_sample), Q / np.outer(d, d),
                               atol=0.03)


def test_grad_log_transition_matches_finite_differences():
    rng = np.random.default_rng(2)
    model = PendulumTransition(DT, np.array([0.2, 0.3, 0.1]))
    x_prev = _cloud(rng, 4)
    x = model.propagate(x_prev, THETA, rng)
    grad = model.grad_log_transition(x, x_prev, THETA)
    for p in range(3):
        d = np.zeros(3)
        d[p] = 1e-6
        fd = (model.log_transition(x, x_prev, THETA + d)
              - model.log_transition(x, x_prev, THETA - d)) / 2e-6
        np.testing.assert_allclose(grad[:, :, p], fd, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("n", [50, 300])
def test_compiled_kernel_equals_the_generic_eq10(n):
    rng = np.random.default_rng(3)
    model = PendulumTransition(DT, np.array([0.5, 0.5, 0.2]))
    x_prev = _cloud(rng, n)
    # Duplicates, as after a resampling, and unequal weights.
    x_prev[n // 2:] = x_prev[: n - n // 2]
    log_w = rng.normal(0.0, 1.0, n)
    log_w -= np.log(np.sum(np.exp(log_w)))
    alpha_prev = rng.normal(0.0, 1.0, (n, 3))
    x = model.propagate(x_prev[rng.integers(0, n, n)], THETA, rng)
    generic = marginal_alpha(x, x_prev, log_w, alpha_prev, THETA, model)
    mean, dmean = model.transition_mean(x_prev, THETA)
    # At EXACT_CUTOFF the kernel is the dense sum to rounding (the default's bound:
    # test_score_kernels).
    fast = marginal_alpha_gaussian(x, mean, dmean, model.noise_cholesky(), log_w, alpha_prev,
                                   cutoff=EXACT_CUTOFF)
    np.testing.assert_allclose(fast, generic, rtol=1e-8, atol=1e-8)
    # And a zero-weight ancestor is ignored by both.
    log_w[0] = -np.inf
    np.testing.assert_allclose(
        marginal_alpha_gaussian(x, mean, dmean, model.noise_cholesky(), log_w, alpha_prev,
                                cutoff=EXACT_CUTOFF),
        marginal_alpha(x, x_prev, log_w, alpha_prev, THETA, model), rtol=1e-8, atol=1e-8)


def test_path_gradient_is_the_diagonal():
    rng = np.random.default_rng(4)
    model = PendulumTransition(DT, np.array([0.5, 0.5, 0.2]))
    x_prev = _cloud(rng, 20)
    x = model.propagate(x_prev, THETA, rng)
    mean, dmean = model.transition_mean(x_prev, THETA)
    diag = model.grad_log_transition(x, x_prev, THETA)[np.arange(20), np.arange(20)]
    np.testing.assert_allclose(path_grad_gaussian(x, mean, dmean, model.noise_cholesky()),
                               diag, rtol=1e-9, atol=1e-9)
