"""Tests of drake_swing.estimation.smc against exact Kalman-filter answers on a linear-Gaussian
model.

Model: x_k = a x_{k-1} + b + v_k, v_k ~ N(0, q); y_k = x_k + d + e_k, e_k ~ N(0, r); x_0 ~
N(m0, P0) independent of theta. theta = (a, b) (theta-independent g, as the paper's eq. 30) or
(a, b, d) (theta-dependent g, exercising grad_log_likelihood). The exact score is the central
finite difference of the exact Kalman log-likelihood; the exact online gradient ascent (eq. 7)
is the Kalman filter with its tangent (sensitivity) recursion.
"""

import dataclasses

import numpy as np
import pytest

from drake_swing.estimation import smc
from drake_swing.estimation.score_kernels import EXACT_CUTOFF

Q, R_OBS, M0, P0 = 0.2, 0.1, 0.0, 1.0


class LinearGaussian:
    """The test model implementing `smc.StateSpaceModel` (n = 1, theta = (a, b))."""

    def __init__(self, q: float = Q, r: float = R_OBS) -> None:
        self.q, self.r = q, r

    def propagate(self, x_prev, theta, rng):
        a, b = theta[0], theta[1]
        return a * x_prev + b + np.sqrt(self.q) * rng.standard_normal(x_prev.shape)

    def log_transition(self, x, x_prev, theta):
        a, b = theta[0], theta[1]
        res = x[:, None, 0] - (a * x_prev[None, :, 0] + b)
        return -0.5 / self.q * res * res

    def grad_log_transition(self, x, x_prev, theta):
        # Eq. 19 for F_d = a x + b: residual / q times dF_d/dtheta = (x_prev, 1, 0...).
        a, b = theta[0], theta[1]
        x_prev_row = x_prev[None, :, 0]
        out = np.zeros((x.shape[0], x_prev.shape[0], theta.size))
        res = out[..., 1]
        np.subtract(x[:, None, 0], a * x_prev_row + b, out=res)
        res /= self.q
        np.multiply(res, x_prev_row, out=out[..., 0])
        return out

    def log_likelihood(self, x, y):
        return -0.5 / self.r * (y - x[:, 0]) ** 2


class LinearGaussianPairwise(LinearGaussian):
    """Adds the optional matched-row gradient used by the O(N) path-space score."""

    def grad_log_transition_pairwise(self, x, x_prev, theta):
        res = (x[:, 0] - theta[0] * x_prev[:, 0] - theta[1]) / self.q
        return np.stack([res * x_prev[:, 0], res], axis=-1)


class LinearGaussianContracted(LinearGaussian):
    """Adds the optional O(N^2) fast path: sum_j P_ij grad log f(x_i | x_prev_j) by products."""

    def expected_grad_log_transition(self, x, x_prev, theta, prob):
        mean = theta[0] * x_prev[:, 0] + theta[1]
        sens = np.stack([x_prev[:, 0], np.ones_like(mean)], axis=-1)  # dF_d / dtheta
        return (x[:, :1] * (prob @ sens) - prob @ (mean[:, None] * sens)) / self.q


class LinearGaussianObservationOffset(LinearGaussian):
    """theta = (a, b, d), y_k = x_k + d + e_k: a theta-dependent g (DifferentiableLikelihood)."""

    def log_likelihood(self, x, y, theta):
        return -0.5 / self.r * (y - theta[2] - x[:, 0]) ** 2

    def grad_log_likelihood(self, x, y, theta):
        grad = np.zeros((x.shape[0], 3))
        grad[:, 2] = (y - theta[2] - x[:, 0]) / self.r
        return grad


def simulate(theta, T, seed, q=Q, r=R_OBS):
    rng = np.random.default_rng(seed)
    a, b = theta[0], theta[1]
    d = theta[2] if len(theta) > 2 else 0.0
    x = M0 + np.sqrt(P0) * rng.standard_normal()
    ys = np.empty(T)
    for k in range(T):
        x = a * x + b + np.sqrt(q) * rng.standard_normal()
        ys[k] = x + d + np.sqrt(r) * rng.standard_normal()
    return ys


def kalman(theta, ys, q=Q, r=R_OBS):
    """Exact log p(y_{1:T}), filter means and variances."""
    a, b = theta[0], theta[1]
    d = theta[2] if len(theta) > 2 else 0.0
    m, P, loglik = M0, P0, 0.0
    means, variances = np.empty(len(ys)), np.empty(len(ys))
    for k, y in enumerate(ys):
        m_pred, P_pred = a * m + b, a * a * P + q
        S, innovation = P_pred + r, y - d - (a * m + b)
        loglik += -0.5 * (np.log(2 * np.pi * S) + innovation**2 / S)
        gain = P_pred / S
        m, P = m_pred + gain * innovation, (1 - gain) * P_pred
        means[k], variances[k] = m, P
    return loglik, means, variances


def kalman_score(theta, ys, h=1e-5):
    theta = np.asarray(theta, dtype=float)
    score = np.empty(theta.size)
    for i in range(theta.size):
        e = np.zeros(theta.size)
        e[i] = h
        score[i] = (kalman(theta + e, ys)[0] - kalman(theta - e, ys)[0]) / (2 * h)
    return score


def kalman_online_ascent(ys, theta0, gain):
    """Exact eq. 7 for (a, b): Kalman filter plus tangent filter, theta updated every step."""
    theta = np.array(theta0, dtype=float)
    m, P, dm, dP = M0, P0, np.zeros(2), np.zeros(2)
    trajectory = np.empty((len(ys), 2))
    for k, y in enumerate(ys):
        a, b = theta
        m_pred, dm_pred = a * m + b, np.array([m, 1.0]) + a * dm
        P_pred, dP_pred = a * a * P + Q, np.array([2 * a * P, 0.0]) + a * a * dP
        S, e = P_pred + R_OBS, y - m_pred
        score_increment = -0.5 * (dP_pred / S - 2 * e * dm_pred / S - e * e * dP_pred / S**2)
        K, dK = P_pred / S, dP_pred / S - P_pred * dP_pred / S**2
        m, dm = m_pred + K * e, dm_pred + dK * e - K * dm_pred
        P, dP = (1 - K) * P_pred, -dK * P_pred + (1 - K) * dP_pred
        theta = theta + gain @ score_increment
        trajectory[k] = theta
    return trajectory


def run_filter(model, ys, theta, n_particles, seed, config=None, ascent=None):
    rng = np.random.default_rng(seed)
    state = smc.initial_state(M0 + np.sqrt(P0) * rng.standard_normal((n_particles, 1)), theta)
    infos = []
    for y in ys:
        state, info = smc.filter_step(state, y, model, rng, config, ascent)
        infos.append(info)
    return state, infos


# Score agreement setting (test 2): data from THETA_TRUE, score evaluated away from it so that
# |exact| is large. The O(N^2) estimate has an O(T/N) bias (ratio estimator, about -160/N here),
# well below 4 standard errors of the mean of RUNS runs at this N.
THETA_TRUE = np.array([0.8, 0.5])
THETA_EVAL = np.array([0.7, 0.3])
T_SCORE, N_SCORE, RUNS = 50, 400, 16


@pytest.fixture(scope="module")
def score_data():
    ys = simulate(THETA_TRUE, T_SCORE, seed=1)
    _, kf_means, kf_vars = kalman(THETA_EVAL, ys)
    return ys, kalman_score(THETA_EVAL, ys), kf_means, kf_vars


@pytest.fixture(scope="module")
def marginal_runs(score_data):
    ys = score_data[0]
    return [run_filter(LinearGaussian(), ys, THETA_EVAL, N_SCORE, seed) for seed in range(RUNS)]


def _scores(runs):
    return np.array([smc.score_estimate(state) for state, _ in runs])


# 1. Resampling and ESS.


@pytest.mark.parametrize("seed", range(5))
def test_systematic_resample_counts_within_floor_ceil(seed):
    rng = np.random.default_rng(seed)
    n = 1000
    w = rng.dirichlet(np.full(n, 0.3))
    w[rng.choice(n, 50, replace=False)] = 0.0
    idx = smc.systematic_resample(w / w.sum() * 7.0, rng)  # unnormalised input is fine
    w /= w.sum()
    counts = np.bincount(idx, minlength=n)
    assert idx.shape == (n,) and idx.dtype.kind == "i"
    assert np.all(np.diff(idx) >= 0)
    assert np.all(counts >= np.floor(n * w - 1e-9)) and np.all(counts <= np.ceil(n * w + 1e-9))
    assert np.all(counts[w == 0] == 0)


def test_systematic_resample_rejects_bad_weights():
    rng = np.random.default_rng(0)
    for bad in ([0.5, -0.1, 0.6], [0.0, 0.0], [np.nan, 1.0], []):
        with pytest.raises(ValueError, match="weights"):
            smc.systematic_resample(np.array(bad), rng)


def test_effective_sample_size():
    assert smc.effective_sample_size(np.full(250, -3.0)) == pytest.approx(250.0, rel=1e-12)
    one_hot = np.full(250, -np.inf)
    one_hot[17] = 0.0
    assert smc.effective_sample_size(one_hot) == pytest.approx(1.0, rel=1e-12)
    two = np.r_[np.log([0.5, 0.5]), np.full(8, -np.inf)]
    assert smc.effective_sample_size(two) == pytest.approx(2.0, rel=1e-12)


# 2. O(N^2) score vs the exact Kalman score; filter mean vs the Kalman mean.


def test_marginal_score_matches_kalman(score_data, marginal_runs):
    exact = score_data[1]
    scores = _scores(marginal_runs)
    mean, std = scores.mean(axis=0), scores.std(axis=0, ddof=1)
    assert np.all(np.abs(mean - exact) < 4 * std / np.sqrt(RUNS)), (mean, std, exact)
    assert np.all(std < 0.03 * np.abs(exact)), (std, exact)  # a single run is informative


def test_filter_mean_matches_kalman(score_data, marginal_runs):
    _, _, kf_means, kf_vars = score_data
    for _, infos in marginal_runs:
        pf_means = np.array([info.mean[0] for info in infos])
        pf_vars = np.array([info.covariance[0, 0] for info in infos])
        assert np.sqrt(np.mean((pf_means - kf_means) ** 2 / kf_vars)) < 0.2
        ratio = pf_vars / kf_vars
        assert abs(np.mean(ratio) - 1) < 0.1 and np.sqrt(np.mean(np.log(ratio) ** 2)) < 0.25


def test_score_increments_telescope(marginal_runs):
    # Eq. 9 increments sum exactly to the full score (alpha_0 = 0), also across resamplings.
    for state, infos in marginal_runs[:3]:
        total = np.sum([info.score_increment for info in infos], axis=0)
        np.testing.assert_allclose(total, smc.score_estimate(state), rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(infos[-1].score, smc.score_estimate(state), rtol=1e-12)
    assert any(info.resampled for info in infos) and not all(info.resampled for info in infos)


def test_resampled_mixture_variant_matches_kalman():
    ys = simulate(THETA_TRUE, 20, seed=2)
    exact = kalman_score(THETA_EVAL, ys)
    cfg = smc.FilterConfig(mixture="resampled", resample_threshold=1.0)
    scores = _scores([run_filter(LinearGaussian(), ys, THETA_EVAL, 300, 50 + s, cfg)
                      for s in range(12)])
    mean, std = scores.mean(axis=0), scores.std(axis=0, ddof=1)
    assert np.all(np.abs(mean - exact) < 4 * std / np.sqrt(len(scores))), (mean, std, exact)


def test_marginal_score_equals_forward_filtering_backward_smoothing():
    # Eq. 10 is forward-only smoothing: on the same particle system S_T must equal, to rounding,
    # the FFBS expectation of sum_k grad log f(x_k | x_{k-1}) + grad log g(y_k | x_k) computed
    # backwards with the kernel w_{k-1}^j f(x_k^i | x_{k-1}^j), normalised over j.
    # The theta-dependent g also checks the grad_log_likelihood wiring.
    model, theta = LinearGaussianObservationOffset(), np.array([0.7, 0.3, 0.0])
    ys = simulate(np.array([0.8, 0.5, 0.3]), 10, seed=3)
    for threshold in (0.0, 0.5, 1.0):
        rng = np.random.default_rng(0)
        states = [smc.initial_state(rng.standard_normal((100, 1)), theta)]
        for y in ys:
            cfg = smc.FilterConfig(resample_threshold=threshold)
            states.append(smc.filter_step(states[-1], y, model, rng, cfg)[0])
        omega = np.exp(states[-1].log_weights)  # smoothing weights at time k
        total = omega @ model.grad_log_likelihood(states[-1].particles, ys[-1], theta)
        for k in range(len(ys) - 1, -1, -1):
            x_k, x_next = states[k].particles, states[k + 1].particles
            joint = np.exp(model.log_transition(x_next, x_k, theta) + states[k].log_weights)
            backward = joint / joint.sum(axis=1, keepdims=True)
            grad_f = model.grad_log_transition(x_next, x_k, theta)
            total += np.einsum("i,ij,ijp->p", omega, backward, grad_f)
            omega = omega @ backward
            if k >= 1:
                total += omega @ model.grad_log_likelihood(x_k, ys[k - 1], theta)
        np.testing.assert_allclose(smc.score_estimate(states[-1]), total, rtol=1e-10)


@pytest.mark.parametrize("mixture", ["weighted", "resampled"])
def test_mixture_choice_after_resampling(mixture):
    # One resampling step from a non-uniform weighted set with nonzero alphas: eq. 10 must use
    # {w_{k-1}, x_{k-1}, alpha_{k-1}} ("weighted") or {1/N, x_{k-1}^{a_j}, alpha_{k-1}^{a_j}}.
    rng = np.random.default_rng(11)
    n, model = 60, LinearGaussian()
    state = smc.initial_state(rng.standard_normal((n, 1)), THETA_EVAL,
                              log_weights=np.log(rng.dirichlet(np.ones(n))),
                              alpha=rng.standard_normal((n, 2)))
    cfg = smc.FilterConfig(resample_threshold=1.0, mixture=mixture)
    new, info = smc.filter_step(state, 0.4, model, rng, cfg)
    assert info.resampled and info.ancestors.shape == (n,)
    if mixture == "weighted":
        mix = state.particles, state.log_weights, state.alpha
    else:
        a = info.ancestors
        mix = state.particles[a], np.full(n, -np.log(n)), state.alpha[a]
    expected = smc.marginal_alpha(new.particles, *mix, THETA_EVAL, model)
    np.testing.assert_allclose(new.alpha, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.exp(new.log_weights),  # bootstrap weights after resampling
                               np.exp(model.log_likelihood(new.particles, 0.4)
                                      - smc.logsumexp(model.log_likelihood(new.particles, 0.4))))


class LinearGaussianAdditive(LinearGaussian):
    """Adds the additive-Gaussian fast path: the compiled eq. 10 kernel with ancestor hints."""

    def transition_mean(self, x_prev, theta):
        dmean = np.zeros(x_prev.shape + (theta.size,))
        dmean[:, 0, 0], dmean[:, 0, 1] = x_prev[:, 0], 1.0
        return theta[0] * x_prev + theta[1], dmean

    def noise_cholesky(self):
        return np.array([[np.sqrt(self.q)]])


@pytest.mark.parametrize("mixture", ["weighted", "resampled"])
@pytest.mark.parametrize("threshold", [0.0, 1.0])  # never / always resample
def test_additive_gaussian_path_equals_the_generic_eq10(mixture, threshold):
    # A peaked transition (q small against the cloud), zero weights among the ancestors, and
    # the hints filter_step derives from the ancestors for either mixture.
    rng = np.random.default_rng(12)
    n, model = 300, LinearGaussianAdditive(q=1e-4)
    log_w = np.log(rng.dirichlet(np.ones(n)))
    log_w[rng.choice(n, 30, replace=False)] = -np.inf
    state = smc.initial_state(rng.standard_normal((n, 1)), THETA_EVAL,
                              log_weights=log_w - smc.logsumexp(log_w),
                              alpha=rng.standard_normal((n, 2)))
    # At EXACT_CUTOFF (the default leaves out terms within its bound: test_score_kernels), the
    # fast path is the generic sum to rounding.
    cfg = smc.FilterConfig(resample_threshold=threshold, mixture=mixture,
                           score_cutoff=EXACT_CUTOFF)
    for _ in range(3):
        new, info = smc.filter_step(state, 0.3, model, rng, cfg)
        assert info.resampled == (threshold == 1.0)
        if info.resampled and mixture == "resampled":
            a = info.ancestors
            mix = state.particles[a], np.full(n, -np.log(n)), state.alpha[a]
        else:
            mix = state.particles, state.log_weights, state.alpha
        expected = smc.marginal_alpha(new.particles, *mix, THETA_EVAL, LinearGaussian(q=1e-4))
        np.testing.assert_allclose(new.alpha, expected, rtol=1e-9,
                                   atol=1e-9 * np.abs(expected).max())
        state = new


def test_theta_dependent_likelihood_score_matches_kalman():
    # Checked with the path-space estimate: with g theta-dependent and a misfit d the O(N^2)
    # estimate's O(1/N) bias in the d component is a sizeable fraction of the score at N = 300.
    theta_eval = np.array([0.7, 0.3, 0.0])
    ys = simulate(np.array([0.8, 0.5, 0.3]), 20, seed=3)
    exact = kalman_score(theta_eval, ys)
    cfg = smc.FilterConfig(score="path")
    scores = _scores([run_filter(LinearGaussianObservationOffset(), ys, theta_eval, 1000, 70 + s,
                                 cfg) for s in range(12)])
    mean, std = scores.mean(axis=0), scores.std(axis=0, ddof=1)
    assert np.all(np.abs(mean - exact) < 4 * std / np.sqrt(len(scores))), (mean, std, exact)
    assert abs(exact[2]) > 2 * std[2]


# 3. O(N) path-space variant.


def test_path_score_unbiased_short_horizon_and_noisier_long_horizon(score_data, marginal_runs):
    ys_long, exact_long = score_data[0], score_data[1]
    cfg = smc.FilterConfig(score="path")
    model = LinearGaussianPairwise()
    ys_short = ys_long[:5]
    exact_short = kalman_score(THETA_EVAL, ys_short)
    short = _scores([run_filter(model, ys_short, THETA_EVAL, N_SCORE, s, cfg)
                     for s in range(RUNS)])
    err = np.abs(short.mean(axis=0) - exact_short)
    assert np.all(err < 4 * short.std(axis=0, ddof=1) / np.sqrt(RUNS)), (short.mean(0), exact_short)

    # Path degeneracy: at T = 50 the path-space estimate is much noisier than the O(N^2) one.
    long = _scores([run_filter(model, ys_long, THETA_EVAL, N_SCORE, s, cfg) for s in range(RUNS)])
    std_path, std_marginal = long.std(axis=0, ddof=1), _scores(marginal_runs).std(axis=0, ddof=1)
    assert np.all(std_path > 2.0 * std_marginal), (std_path, std_marginal, exact_long)


def test_path_score_fallback_equals_pairwise_method():
    ys = simulate(THETA_TRUE, 10, seed=4)
    cfg = smc.FilterConfig(score="path", max_block_bytes=8 * 2 * 7 * 7)  # 7-row blocks
    fallback, _ = run_filter(LinearGaussian(), ys, THETA_EVAL, 100, 5, cfg)
    pairwise, _ = run_filter(LinearGaussianPairwise(), ys, THETA_EVAL, 100, 5, cfg)
    np.testing.assert_allclose(fallback.alpha, pairwise.alpha, rtol=1e-12, atol=1e-12)


def test_a_score_collector_plugs_in():
    """FilterConfig.score takes any ScoreCollector; the built-in ones are in smc.SCORES."""
    calls = []

    class Recording(smc.PathScore):
        def alpha(self, state, proposal, model, config):
            calls.append((state.k, proposal.x.shape))
            return super().alpha(state, proposal, model, config)

    ys = simulate(THETA_TRUE, 6, seed=4)
    plugged, _ = run_filter(LinearGaussian(), ys, THETA_EVAL, 100, 5,
                            smc.FilterConfig(score=Recording()))
    builtin, _ = run_filter(LinearGaussian(), ys, THETA_EVAL, 100, 5,
                            smc.FilterConfig(score="path"))
    assert [k for k, _ in calls] == list(range(6)) and calls[0][1] == (100, 1)
    np.testing.assert_array_equal(plugged.alpha, builtin.alpha)
    with pytest.raises(ValueError, match="ScoreCollector"):
        smc.FilterConfig(score="fast")
    for bad in (-1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="FilterConfig.score_cutoff must be finite and >= 0"):
            smc.FilterConfig(score_cutoff=bad)


# O(N^2) kernel: blocking and numerical safety.


def test_marginal_alpha_blocking_is_exact():
    rng = np.random.default_rng(6)
    x, x_prev = rng.standard_normal((37, 1)), rng.standard_normal((23, 1))
    log_w = np.log(rng.dirichlet(np.ones(23)))
    alpha_prev = rng.standard_normal((23, 2))
    model, theta = LinearGaussian(), np.array([0.7, 0.3])
    # Reference: the literal eq. 10 sum, one particle at a time.
    f = np.exp(model.log_transition(x, x_prev, theta)) * np.exp(log_w)
    grad = model.grad_log_transition(x, x_prev, theta)
    reference = np.einsum("ij,ijp->ip", f, alpha_prev[None] + grad) / f.sum(axis=1)[:, None]
    for block_bytes in (1, 8 * 23 * 2 * 5, 2**30):  # 1-row, 5-row and single blocks
        for m in (model, LinearGaussianContracted()):
            got = smc.marginal_alpha(x, x_prev, log_w, alpha_prev, theta, m, block_bytes)
            np.testing.assert_allclose(got, reference, rtol=1e-11, atol=1e-12)


def test_marginal_alpha_peaked_transition_is_finite():
    # q = 1e-12: log f ~ -1e10 for every non-ancestor; naive exp() would give 0/0.
    rng = np.random.default_rng(7)
    model, theta = LinearGaussian(q=1e-12), np.array([0.9, 0.1])
    x_prev = rng.standard_normal((200, 1))
    ancestors = rng.integers(0, 200, 300)
    x = model.propagate(x_prev[ancestors], theta, rng) + 5.0  # far from every mean
    alpha_prev = rng.standard_normal((200, 2))
    got = smc.marginal_alpha(x, x_prev, np.full(200, -np.log(200)), alpha_prev, theta, model)
    assert np.all(np.isfinite(got))
    nearest = np.argmin(np.abs(x - (theta[0] * x_prev[:, 0] + theta[1])), axis=1)
    expected = alpha_prev[nearest] + model.grad_log_transition(x, x_prev, theta)[
        np.arange(300), nearest]
    np.testing.assert_allclose(got, expected, rtol=1e-9)


# 4. Online gradient ascent (eq. 7).

THETA_ONLINE = np.array([0.8, 0.2])
THETA_START = np.array([0.4, 0.7])
# Gamma = 0.005 F^-1, F the per-step Fisher information at THETA_ONLINE (from a long Kalman run):
# a full matrix as in eq. 8, so both directions of the strongly correlated (a, b) ridge converge.
GAMMA = np.array([[0.0021, -0.0020], [-0.0020, 0.0030]])


def test_online_gradient_ascent_converges_and_matches_exact_recursion():
    ys = simulate(THETA_ONLINE, 1500, seed=0)
    exact = kalman_online_ascent(ys, THETA_START, GAMMA)
    _, infos = run_filter(LinearGaussian(), ys, THETA_START, 150, 0,
                          ascent=smc.OnlineGradient(gain=GAMMA))
    thetas = np.array([info.theta_used for info in infos[1:]])  # theta_k = theta after step k-1
    assert np.max(np.abs(thetas - exact[:-1])) < 0.03
    final = infos[-1].theta_used
    assert np.all(np.abs(final - THETA_ONLINE) < 0.06), final
    assert np.all(np.abs(THETA_START - THETA_ONLINE) > 0.3)  # it really had to move


def test_online_gradient_ascent_cutoff_freezes_theta():
    ys = simulate(THETA_ONLINE, 120, seed=8)
    state, infos = run_filter(LinearGaussian(), ys, THETA_START, 100, 1,
                              ascent=smc.OnlineGradient(gain=GAMMA, stop_after=60))
    thetas = np.array([info.theta_used for info in infos] + [state.theta])
    assert [info.theta_updated for info in infos] == [k <= 60 for k in range(1, 121)]
    assert np.all(np.any(np.diff(thetas[:61], axis=0) != 0, axis=1))
    assert np.all(thetas[61:] == thetas[60])


def test_online_gradient_ascent_bounds_are_reported():
    ys = simulate(THETA_ONLINE, 200, seed=9)
    ascent = smc.OnlineGradient(gain=GAMMA, lower=np.array([-np.inf, 0.45]),
                                upper=np.array([0.7, np.inf]))
    _, infos = run_filter(LinearGaussian(), ys, np.array([0.5, 0.6]), 100, 2, ascent=ascent)
    thetas = np.array([info.theta_used for info in infos[1:]])
    assert np.all(thetas[:, 1] >= 0.45) and np.all(thetas[:, 0] <= 0.7)
    clipped = [info.theta_clipped for info in infos]
    assert any(clipped) and not all(clipped)
    for prev, nxt in zip(infos[:-1], infos[1:], strict=True):
        unclipped = prev.theta_used + GAMMA @ prev.score_increment
        if prev.theta_clipped:
            assert np.any(nxt.theta_used != unclipped)
            assert np.any((nxt.theta_used == 0.45) | (nxt.theta_used == 0.7))
        else:
            np.testing.assert_array_equal(nxt.theta_used, unclipped)


# 5. Bad input gives clear errors.


def _one_step_state(n=50):
    rng = np.random.default_rng(0)
    return smc.initial_state(rng.standard_normal((n, 1)), THETA_EVAL), rng


def test_gain_of_wrong_shape_is_rejected():
    state, rng = _one_step_state()
    with pytest.raises(ValueError, match="gain"):
        smc.filter_step(state, 0.0, LinearGaussian(), rng, ascent=smc.OnlineGradient(np.eye(3)))
    with pytest.raises(ValueError, match="gain"):
        smc.OnlineGradient(gain=np.ones((2, 3)))
    with pytest.raises(ValueError, match="lower"):
        smc.OnlineGradient(gain=np.eye(2), lower=np.zeros(3))


class _NoSupport(LinearGaussian):
    def log_likelihood(self, x, y):
        return np.full(x.shape[0], -np.inf)


class _NanLikelihood(LinearGaussian):
    def log_likelihood(self, x, y):
        out = super().log_likelihood(x, y)
        out[3] = np.nan
        return out


def test_observation_incompatible_with_every_particle_raises():
    state, rng = _one_step_state()
    with pytest.raises(ValueError, match="log_likelihood"):
        smc.filter_step(state, 0.0, _NoSupport(), rng)
    with pytest.raises(ValueError, match="log_likelihood"):
        smc.filter_step(state, 0.0, _NanLikelihood(), rng)


def test_other_bad_inputs_raise():
    state, rng = _one_step_state()
    with pytest.raises(ValueError, match="outside"):
        smc.filter_step(state, 0.0, LinearGaussian(), rng,
                        ascent=smc.OnlineGradient(np.eye(2), lower=np.array([0.9, -1.0])))
    with pytest.raises(ValueError, match="resample_threshold"):
        smc.FilterConfig(resample_threshold=-1.0)
    with pytest.raises(ValueError, match="particles"):
        smc.initial_state(np.array([[np.nan]]), THETA_EVAL)
    with pytest.raises(ValueError, match="log_weights"):
        smc.initial_state(np.zeros((3, 1)), THETA_EVAL, log_weights=np.full(3, -np.inf))


def test_filter_step_is_pure():
    state, rng = _one_step_state()
    before = [a.copy() for a in (state.particles, state.log_weights, state.alpha, state.theta)]
    new_state, info = smc.filter_step(state, 0.3, LinearGaussian(), rng,
                                      ascent=smc.OnlineGradient(GAMMA))
    after = (state.particles, state.log_weights, state.alpha, state.theta)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    assert new_state.k == 1 and state.k == 0 and info.k == 1
    assert np.isclose(np.exp(new_state.log_weights).sum(), 1.0)


def test_preconditioned_ascent_starts_as_eq7_and_becomes_fisher_scoring():
    gain = np.diag([0.5, 2.0])
    ascent = smc.OnlineGradient(gain, preconditioned=True, forgetting=1.0)
    plain = smc.OnlineGradient(gain)
    theta, dS = np.zeros(2), np.array([1e-6, -2e-6])
    # Negligible information: the plain eq. 7 step.
    t1, _, _, info = smc._ascend(theta, dS, ascent, 1)
    np.testing.assert_allclose(t1, smc._ascend(theta, dS, plain, 1)[0], rtol=1e-9)
    np.testing.assert_allclose(info, np.outer(dS, dS))
    # Large accumulated information: the step is (Gamma^-1 + F)^-1 dS, not Gamma dS.
    F = np.array([[1e4, 3e3], [3e3, 2e3]])
    dS = np.array([1.0, 0.5])
    t2, _, _, info2 = smc._ascend(theta, dS, ascent, 2, F)
    expected = np.linalg.solve(np.linalg.inv(gain) + F + np.outer(dS, dS), dS)
    np.testing.assert_allclose(t2, expected, rtol=1e-12)
    with pytest.raises(ValueError, match="forgetting"):
        smc.OnlineGradient(gain, preconditioned=True, forgetting=0.0)


def test_ascent_projection_is_applied_and_reported():
    ascent = smc.OnlineGradient(np.eye(2), project=lambda th: np.r_[th[0], max(th[1], th[0])])
    theta, updated, clipped, _ = smc._ascend(np.zeros(2), np.array([1.0, -1.0]), ascent, 1)
    np.testing.assert_array_equal(theta, [1.0, 1.0])
    assert updated and clipped


def test_ascent_on_free_components_holds_the_others_and_uses_their_information_block():
    gain = np.diag([0.5, 2.0, 1.0])
    F = np.array([[1e4, 3e3, 1e2], [3e3, 2e3, 5e2], [1e2, 5e2, 3e3]])
    dS = np.array([1.0, 0.5, -0.3])
    free = np.array([False, True, True])
    theta = np.array([0.1, 0.2, 0.3])
    held = smc.OnlineGradient(gain, preconditioned=True, forgetting=1.0, free=free)
    new, updated, _, info = smc._ascend(theta, dS, held, 2, F)
    assert updated and new[0] == theta[0]
    # The natural gradient with theta1 held: the free block of the information, inverted.
    A = np.linalg.inv(gain) + F + np.outer(dS, dS)
    np.testing.assert_allclose(new[1:], theta[1:] + np.linalg.solve(A[1:, 1:], dS[1:]),
                               rtol=1e-12)
    assert not np.allclose(new[1:] - theta[1:], np.linalg.solve(A, dS)[1:], rtol=0.05)
    np.testing.assert_allclose(info, F + np.outer(dS, dS))  # every component's information
    plain = smc.OnlineGradient(gain, free=free)
    np.testing.assert_allclose(smc._ascend(theta, dS, plain, 1)[0], [0.1, 0.2 + 2.0 * 0.5, 0.0])
    with pytest.raises(ValueError, match="free"):
        smc.OnlineGradient(gain, free=np.array([1, 0, 1]))
    with pytest.raises(ValueError, match="free"):
        smc.OnlineGradient(gain, free=np.array([True, False]))


def test_the_ascents_made_once_parts_follow_its_fields():
    """OnlineGradient keeps gain^-1 and the free block (not remade at every step): a copy with
    other free components, or a decaying gain, steps as the computation spelled out."""
    gain = np.array([[0.5, 0.1, 0.0], [0.1, 2.0, 0.2], [0.0, 0.2, 1.0]])
    F = np.array([[1e4, 3e3, 1e2], [3e3, 2e3, 5e2], [1e2, 5e2, 3e3]])
    dS, theta = np.array([1.0, 0.5, -0.3]), np.array([0.1, 0.2, 0.3])
    free = np.array([True, False, True])
    block = np.ix_(free, free)
    ascent = smc.OnlineGradient(gain, preconditioned=True, forgetting=0.9)
    for held, k, decay in ((ascent, 3, 0.0), (dataclasses.replace(ascent, free=free), 3, 0.0),
                           (dataclasses.replace(ascent, free=free, decay=0.5), 4, 0.5)):
        step = np.zeros(3)
        mask = free if held.free is not None else np.ones(3, bool)
        A = np.linalg.inv(gain * float(k) ** -decay) + (0.9 * F + np.outer(dS, dS))
        step[mask] = np.linalg.solve(A[block] if held.free is not None else A, dS[mask])
        assert np.array_equal(smc._ascend(theta, dS, held, k, F)[0], theta + step)
