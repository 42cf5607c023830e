r"""Bootstrap SIR particle filter with the Poyiadjis-Doucet-Singh particle score (paper Sec. 2).

Model-agnostic and pure: the filter state is an immutable `FilterState` and one observation is
processed by `filter_step(state, observation, model, rng) -> (new_state, StepInfo)`, so a Drake
system can keep the state in its Context. Everything is vectorised numpy in float64.

Notation (paper Sec. 2): state x_k in R^n, parameters theta in R^p, transition density
f_theta(x_k | x_{k-1}) (eq. 2, e.g. the Euler-discretised pendulum plus Gaussian noise, eq. 1),
observation density g(y_k | x_k) (eq. 29; the paper's y_k is the image I_k), weighted particles
{w_k^i, x_k^i}_{i=1..N} approximating the filter p(x_k | y_{1:k}) (eq. 5).

Particle filter (Sec. 2.1, eqs. 3-6)
------------------------------------
Sequential importance sampling with resampling and the bootstrap proposal, as in the paper. One
step k, given {w_{k-1}^j, x_{k-1}^j, alpha_{k-1}^j} and theta_k:

1. Resample *before* propagating, only when ESS(w_{k-1}) < resample_threshold * N: systematic
   resampling gives ancestors a_i and pre-propagation weights wt^i = 1/N; otherwise a_i = i and
   wt^i = w_{k-1}^i.
2. Propagate (prediction, eq. 3): x_k^i ~ f_theta_k(. | x_{k-1}^{a_i}).
3. Weight (update, eq. 4): w_k^i proportional to wt^i g(y_k | x_k^i). This is the ordinary
   bootstrap SIR weight; it is what the paper uses, and the O(N^2) score below does not need the
   marginal-filter weights g_i sum_j w_{k-1}^j f(x_k^i | x_{k-1}^j) / q(x_k^i) of Poyiadjis et
   al., because alpha_k is a *function* of x_k that only has to be integrated against any
   consistent approximation of p(x_k | y_{1:k}).
   The one-step evidence estimate is log p(y_k | y_{1:k-1}) ~ log sum_i wt^i g(y_k | x_k^i); if g
   is an unnormalised score (eq. 29) this is only defined up to a constant.
4. State estimate: mean sum_i w_k^i x_k^i (eqs. 6 and 31) and the weighted covariance.

Particle score (Sec. 2.2, eqs. 9-10), derivation
------------------------------------------------
Eqs. 3-4 give the recursion for the joint density of state and data,
    p(x_k, y_{1:k}) = g(y_k | x_k) * integral f(x_k | x_{k-1}) p(x_{k-1}, y_{1:k-1}) dx_{k-1}.
Let alpha_k(x_k) = grad_theta log p(x_k, y_{1:k}). Differentiating under the integral and
dividing by p(x_k, y_{1:k}) (the normaliser p(y_{1:k-1}) cancels between the two integrals):
    alpha_k(x_k) = grad log g(y_k | x_k)
        + E[alpha_{k-1}(x_{k-1}) + grad log f(x_k | x_{k-1})],
where E is over the backward kernel, proportional to f(x_k | x_{k-1}) p(x_{k-1} | y_{1:k-1}).
Since p(y_{1:k}) = integral p(x_k, y_{1:k}) dx_k,
    grad log p(y_{1:k}) = integral alpha_k(x_k) p(x_k | y_{1:k}) dx_k.
Replacing p(x_{k-1} | y_{1:k-1}) by the weighted particles gives eq. 10:
    alpha_k^i = sum_j w_{k-1}^j f(x_k^i | x_{k-1}^j) (alpha_{k-1}^j + grad log f(x_k^i | x_{k-1}^j))
                / sum_j w_{k-1}^j f(x_k^i | x_{k-1}^j)  +  grad log g(y_k | x_k^i).
(The denominator printed in eq. 10 sums over "k"; it is the sum over the ancestor index j. The
grad log g term does not depend on j, so it leaves the normalised sum, as written here.)
Replacing p(x_k | y_{1:k}) by the particles gives the full score S_k = sum_i w_k^i alpha_k^i
~ grad log p(y_{1:k}), and, since log p(y_k | y_{1:k-1}) = log p(y_{1:k}) - log p(y_{1:k-1}),
eq. 9 is the increment S_k - S_{k-1}. Here S_{k-1} is the previous state's full score, so the
increments telescope exactly to S_k. The prior p(x_0) is taken theta-independent (alpha_0 = 0).

The mixture {w_{k-1}^j, x_{k-1}^j, alpha_{k-1}^j} in eq. 10 is by default the weighted set
*before* resampling (``mixture="weighted"``), exactly as eq. 10 is written and as in Poyiadjis
et al. (2011), where resampling only chooses which component proposes x_k^i. Its numerator and
denominator are the resampling averages of those of the alternative ``mixture="resampled"``, in
which the ancestor set is the equally weighted resampled particles {1/N, x_{k-1}^{a_j},
alpha_{k-1}^{a_j}} (alphas carried along; mixing resampled particles with the old weights would
count the weights twice). Both are consistent; "weighted" adds no resampling noise to alpha and
has no duplicated columns. Like any particle smoother (it equals forward filtering backward
smoothing on the same particles) the estimate has an O(k/N) bias besides its variance.

Rows are evaluated in log space with a per-row log-sum-exp, because the transition density of
a low-noise physical model is extremely peaked, and in row blocks so the (rows, N, p) gradient
block stays under `FilterConfig.max_block_bytes` (N = 16000 does not allocate N*N*p doubles).
Cost O(N^2) per step; a model may provide the optional `ExpectedTransitionGradient` contraction
to avoid forming the (rows, N, p) gradient at all. A model with an additive-Gaussian transition
(`AdditiveGaussianTransition`) takes the compiled kernel of drake_swing.estimation.score_kernels
instead: it
evaluates the same sum over each row's terms within e^-`FilterConfig.score_cutoff` of its
largest (at 40 the full sum to rounding; the default's bound in the kernel's docstring), found
exactly in a sorted window, so its cost grows far slower than N^2 for a peaked transition (the
filter passes each row's ancestor to it as the starting bound).

``score="path"`` selects the O(N) path-space estimate alpha_k^i = alpha_{k-1}^{a_i}
+ grad log f(x_k^i | x_{k-1}^{a_i}) + grad log g(y_k | x_k^i), i.e. the score of the
ancestral-path mixture. It is far cheaper but, because resampling makes the paths coalesce,
its variance grows with k (roughly quadratically; Poyiadjis et al. 2011), whereas the O(N^2)
estimate's variance grows linearly.

Online gradient ascent (eq. 7)
------------------------------
theta_{k+1} = theta_k + Gamma_k (S_k - S_{k-1}), Gamma_k = Gamma * k**(-decay) (decay = 0 is the
paper's constant gain, eq. 8). After step `stop_after` theta is frozen. Optional bounds are a
modelling constraint (e.g. a positive pendulum length): a step that would leave [low, high] is
projected back and `StepInfo.theta_clipped` reports it, so nothing is clamped silently. As in
recursive maximum likelihood (LeGland and Mevel 1997; Poyiadjis et al. 2011, Sec. 4), the
particles and alphas are not recomputed for the new theta: step k uses theta_k, and the
recursion stays valid because theta changes slowly. The gain must be small against the
per-step Fisher information F; for correlated parameters a full Gamma, e.g. gamma * F^-1, is
far better conditioned than a diagonal one (with a too large diagonal gain even the exact
recursion drifts along the ridge of the likelihood). `OnlineGradient.preconditioned` builds such
a Gamma online from the score increments themselves, and `OnlineGradient.project` keeps theta in
a constraint set beyond the box bounds.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from drake_swing.estimation.score_kernels import (
    DEFAULT_CUTOFF,
    marginal_alpha_gaussian,
    path_grad_gaussian,
)

__all__ = [
    "AdditiveGaussianTransition",
    "DifferentiableLikelihood",
    "ExpectedTransitionGradient",
    "FilterConfig",
    "FilterState",
    "OnlineGradient",
    "PairwiseTransitionGradient",
    "StateSpaceModel",
    "StepInfo",
    "effective_sample_size",
    "filter_step",
    "initial_state",
    "logsumexp",
    "marginal_alpha",
    "score_estimate",
    "systematic_resample",
]


class StateSpaceModel(Protocol):
    """Transition f_theta (eq. 2) and observation density g (eq. 29) of the model (eq. 1)."""

    def propagate(self, x_prev: np.ndarray, theta: np.ndarray, rng: np.random.Generator
                  ) -> np.ndarray:
        """Samples x^i ~ f_theta(. | x_prev^i); x_prev (N, n) -> (N, n)."""
        ...

    def log_transition(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """log f_theta(x_i | x_prev_j) for x (N, n), x_prev (M, n) -> (N, M).

        Only differences over j matter, so any additive constant independent of theta, i and j
        may be dropped.
        """
        ...

    def grad_log_transition(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray
                            ) -> np.ndarray:
        """grad_theta log f_theta(x_i | x_prev_j) (eq. 19), x (N, n), x_prev (M, n) -> (N, M, p)."""
        ...

    def log_likelihood(self, x: np.ndarray, observation: Any) -> np.ndarray:
        """log g(y | x_i) for x (N, n) -> (N,); may be an unnormalised log-score, -inf allowed."""
        ...


@runtime_checkable
class DifferentiableLikelihood(Protocol):
    """Optional: a theta-dependent observation density g_theta. Absent means eq. 30 (zero).

    A model that has `grad_log_likelihood` is treated as parametric: the filter then calls
    ``log_likelihood(x, observation, theta)`` with the step's theta, so g and its gradient are
    evaluated at the same parameter.
    """

    def log_likelihood(self, x: np.ndarray, observation: Any, theta: np.ndarray) -> np.ndarray:
        """log g_theta(y | x_i), (N, n) -> (N,)."""
        ...

    def grad_log_likelihood(self, x: np.ndarray, observation: Any, theta: np.ndarray
                            ) -> np.ndarray | None:
        """grad_theta log g_theta(y | x_i), (N, n) -> (N, p), or None for zero."""
        ...


@runtime_checkable
class PairwiseTransitionGradient(Protocol):
    """Optional speed-up for ``score="path"``: the gradient for matched rows only."""

    def grad_log_transition_pairwise(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray
                                     ) -> np.ndarray:
        """grad_theta log f_theta(x_i | x_prev_i) for x, x_prev (N, n) -> (N, p)."""
        ...


@runtime_checkable
class ExpectedTransitionGradient(Protocol):
    """Optional speed-up for the O(N^2) kernel: the j-contraction of grad log f without (B, M, p).

    For a Gaussian transition (eq. 19) sum_j P_ij (x_i - F_j)^T Xi S_j is two matrix products,
    x_i^T Xi (P S)_i - (P c)_i with c_j = F_j^T Xi S_j, much cheaper than the full gradient.
    """

    def expected_grad_log_transition(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray,
                                     prob: np.ndarray) -> np.ndarray:
        """sum_j prob_ij grad_theta log f_theta(x_i | x_prev_j); prob (B, M) -> (B, p)."""
        ...


@runtime_checkable
class AdditiveGaussianTransition(Protocol):
    """Optional fast path: x_k = m_theta(x_{k-1}) + v_k, v_k ~ N(0, Q), Q = L L^T full rank.

    With it `filter_step` computes the transition mean and its theta-Jacobian once per step for
    every previous particle, propagates with them, and evaluates eq. 10 with the compiled
    whitened kernel of drake_swing.estimation.score_kernels instead of
    `log_transition`/`grad_log_transition`
    (which the model must still provide; both paths give the same alpha to rounding at
    `FilterConfig.score_cutoff` 40, within the kernel's bound at the default).
    """

    def transition_mean(self, x_prev: np.ndarray, theta: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """m_theta(x_prev) (M, n) and dm_theta/dtheta (M, n, p) (eq. 20)."""
        ...

    def noise_cholesky(self) -> np.ndarray:
        """Lower-triangular L (n, n) with Q = L L^T."""
        ...


@dataclasses.dataclass(frozen=True, slots=True)
class FilterState:
    """Weighted particle set at step k (eq. 5) with the score vectors alpha_k^i (eq. 10).

    Fields: particles (N, n); log_weights (N,), normalised so that logsumexp == 0; alpha (N, p);
    theta (p,), the parameter the *next* step will use; k, the number of observations processed;
    information (p, p) or None (zero): the running information of a preconditioned ascent
    (`OnlineGradient.preconditioned`). Build it with `initial_state`; `filter_step` returns a
    new one and never mutates its input.
    """

    particles: np.ndarray
    log_weights: np.ndarray
    alpha: np.ndarray
    theta: np.ndarray
    k: int
    information: np.ndarray | None = None


@dataclasses.dataclass(frozen=True, slots=True)
class FilterConfig:
    """Filter options.

    resample_threshold: resample before propagation when ESS < threshold * N; 0 never
        resamples, >= 1 resamples every step.
    score: "marginal" is the O(N^2) estimate of eq. 10, "path" the O(N) path-space one (the
        `SCORES` collectors), or any `ScoreCollector`.
    mixture: ancestor set used by eq. 10 after a resampling, "weighted" (pre-resampling, default)
        or "resampled" (equally weighted resampled particles with their alphas).
    max_block_bytes: memory bound of one (rows, N, p) gradient block in the O(N^2) kernel.
    score_cutoff: the additive-Gaussian eq. 10 kernel leaves out the terms below
        e^-score_cutoff of a row's largest (drake_swing.estimation.score_kernels: the default's
        bound; 40 is the dense sum to rounding).
    """

    resample_threshold: float = 0.5
    score: Literal['marginal', 'path'] | ScoreCollector = "marginal"
    mixture: Literal["weighted", "resampled"] = "weighted"
    max_block_bytes: int = 64 * 2**20
    score_cutoff: float = DEFAULT_CUTOFF

    def __post_init__(self) -> None:
        if not np.isfinite(self.resample_threshold) or self.resample_threshold < 0:
            raise ValueError(f"FilterConfig.resample_threshold must be finite and >= 0, got "
                             f"{self.resample_threshold}")
        if isinstance(self.score, str) and self.score not in SCORES:
            raise ValueError(f"FilterConfig.score must be 'marginal' or 'path' or a "
                             f"ScoreCollector, got {self.score!r}")
        if self.mixture not in ("weighted", "resampled"):
            raise ValueError(f"FilterConfig.mixture must be 'weighted' or 'resampled', got "
                             f"{self.mixture!r}")
        if self.max_block_bytes <= 0:
            raise ValueError("FilterConfig.max_block_bytes must be positive")
        if not (np.isfinite(self.score_cutoff) and self.score_cutoff >= 0):
            raise ValueError(f"FilterConfig.score_cutoff must be finite and >= 0, got "
                             f"{self.score_cutoff}")


@dataclasses.dataclass(frozen=True, slots=True)
class OnlineGradient:
    """Online gradient ascent of eq. 7: theta_{k+1} = theta_k + gain * k**(-decay) * dS_k.

    gain: Gamma, (p, p) (eq. 8 has p = 3). stop_after: last step k that updates theta (None:
    never stop). lower / upper: optional (p,) bounds (use +-inf for unbounded components); an
    update leaving them is projected back and reported in `StepInfo.theta_clipped`.

    preconditioned: Gamma_k = (gain^-1 + F_k)^-1 instead, with F_k = forgetting F_{k-1}
    + dS_k dS_k^T the running outer product of the score increments (the empirical Fisher
    information of the recent frames, `FilterState.information`). With no information yet this
    is the plain eq. 7 with Gamma = gain (gain^-1 acts as a prior information); as information
    accumulates the step becomes a Fisher-scoring (natural-gradient) step, which conditions
    correlated parameters (a diagonal gain cannot: its step runs along the steep directions of
    the likelihood and crawls along the flat ones). forgetting in (0, 1]: 1 keeps every frame
    (a recursive Gauss-Newton with ~1/k steps), below 1 a window of ~1 / (1 - forgetting)
    frames.

    project: optional map of theta onto a constraint set beyond the box bounds (applied after
    them, e.g. a bound of one parameter that depends on the others); a step it changes is
    reported in `StepInfo.theta_clipped` too.

    free: optional (p,) booleans, the components the step moves (None: all); the others stay.
    The step is eq. 7 restricted to them: Gamma_ff dS_f, preconditioned (Gamma^-1 + F_k)_ff^-1
    dS_f, the natural gradient with the fixed components held (the information block of the
    free ones, not the free rows of the full inverse). F_k still takes every component.
    """

    gain: np.ndarray
    stop_after: int | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    decay: float = 0.0
    preconditioned: bool = False
    forgetting: float = 1.0
    project: Any = None  # Callable[[np.ndarray], np.ndarray] | None
    free: np.ndarray | None = None
    # Made once here, not at every step: the free components as booleans and their block, and
    # (a constant preconditioned gain) gain^-1.
    _free: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    _block: tuple[np.ndarray, np.ndarray] = dataclasses.field(init=False, repr=False,
                                                              compare=False)
    _gain_inverse: np.ndarray | None = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        gain = np.asarray(self.gain, dtype=np.float64)
        if gain.ndim != 2 or gain.shape[0] != gain.shape[1] or not np.all(np.isfinite(gain)):
            raise ValueError(f"OnlineGradient.gain (Gamma, eq. 7) must be a finite square (p, p) "
                             f"matrix, got shape {gain.shape}")
        object.__setattr__(self, "gain", gain)
        p = gain.shape[0]
        for name in ("lower", "upper"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float64)
                if value.shape != (p,) or np.any(np.isnan(value)):
                    raise ValueError(f"OnlineGradient.{name} must have shape ({p},) and no NaN, "
                                     f"got shape {value.shape}")
                object.__setattr__(self, name, value)
        if self.free is not None:
            free = np.asarray(self.free)
            if free.shape != (p,) or free.dtype != np.bool_:
                raise ValueError(f"OnlineGradient.free must be ({p},) booleans, got "
                                 f"{free.dtype} of shape {free.shape}")
            object.__setattr__(self, "free", free)
        if self.lower is not None and self.upper is not None and np.any(self.lower > self.upper):
            raise ValueError("OnlineGradient.lower must be <= OnlineGradient.upper")
        if self.stop_after is not None and self.stop_after < 0:
            raise ValueError(f"OnlineGradient.stop_after must be >= 0, got {self.stop_after}")
        if not np.isfinite(self.decay) or self.decay < 0:
            raise ValueError(f"OnlineGradient.decay must be finite and >= 0, got {self.decay}")
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"OnlineGradient.forgetting must be in (0, 1], got "
                             f"{self.forgetting}")
        if self.preconditioned and not np.all(np.linalg.eigvalsh(0.5 * (gain + gain.T)) > 0):
            raise ValueError("OnlineGradient.gain must be positive definite when preconditioned "
                             "(its inverse is the prior information)")
        free = np.ones(p, bool) if self.free is None else self.free
        object.__setattr__(self, "_free", free)
        object.__setattr__(self, "_block", np.ix_(free, free))
        object.__setattr__(self, "_gain_inverse", np.linalg.inv(gain)
                           if self.preconditioned and not self.decay else None)


@dataclasses.dataclass(frozen=True, slots=True)
class StepInfo:
    """Diagnostics of one `filter_step` for observation k.

    ess: ESS of w_{k-1}, before the resampling decision; resampled: whether it resampled;
    ancestors: (N,) indices a_i of the parents x_{k-1}^{a_i} (arange(N) without resampling);
    ess_updated: ESS of the new weights w_k; log_marginal_increment: log sum_i wt^i g(y_k|x_k^i),
    the estimate of log p(y_k | y_{1:k-1}) (up to g's constant); score_increment: eq. 9;
    score: S_k = sum_i w_k^i alpha_k^i ~ grad log p(y_{1:k}); mean: eqs. 6 / 31; covariance:
    weighted (n, n) covariance; theta_used: theta_k of this step; theta_updated: eq. 7 applied;
    theta_clipped: the eq. 7 step was projected onto the bounds.
    """

    k: int
    ess: float
    resampled: bool
    ancestors: np.ndarray
    ess_updated: float
    log_marginal_increment: float
    score_increment: np.ndarray
    score: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    theta_used: np.ndarray
    theta_updated: bool
    theta_clipped: bool


def logsumexp(a: np.ndarray, axis: int | None = None, keepdims: bool = False) -> np.ndarray:
    """log sum exp(a) along `axis`, stable; rows that are all -inf give -inf."""
    a = np.asarray(a, dtype=np.float64)
    if axis is None and not keepdims and a.ndim == 1 and a.size:
        top = a.max()
        if np.isfinite(top):  # the filter's case, its operations without the all -inf guard
            return np.log(np.sum(np.exp(a - top))) + top
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)  # all -inf rows: avoid -inf - -inf
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis)


def effective_sample_size(log_weights: np.ndarray) -> float:
    """ESS = (sum w)^2 / sum w^2 from (possibly unnormalised) log-weights; N for uniform."""
    lw = np.asarray(log_weights, dtype=np.float64)
    top = np.max(lw) if lw.ndim == 1 and lw.size else np.nan
    if not (np.isfinite(top) and not np.any(np.isnan(lw))):
        raise ValueError("log_weights must be a non-empty 1-D array, no NaN, not all -inf")
    w = np.exp(lw - top)  # the largest is 1: no overflow, and sum w >= 1
    return float(np.sum(w) ** 2 / np.dot(w, w))


@functools.cache
def _implements_type(cls: type, protocol: type) -> bool:
    return issubclass(cls, protocol)


def _implements(model: object, protocol: type) -> bool:
    """isinstance(model, protocol), once per model class (a Protocol check costs ~30 us)."""
    return _implements_type(type(model), protocol)


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: N sorted ancestor indices, index i drawn floor or ceil(N w_i) times.

    One uniform U gives the points (U + m) / N, m = 0..N-1; each falls in the cumulative-weight
    interval of its ancestor. Weights need not be normalised; zero weights are never drawn.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be a non-empty 1-D array of finite non-negative values")
    cdf = np.cumsum(w)
    if cdf[-1] <= 0:
        raise ValueError("weights must not all be zero")
    cdf /= cdf[-1]  # cdf[-1] == 1.0 exactly, so every point (< 1) finds an ancestor
    n = w.size
    points = (rng.random() + np.arange(n)) / n
    return np.searchsorted(cdf, points, side="right")


def initial_state(particles: np.ndarray, theta: np.ndarray, log_weights: np.ndarray | None = None,
                  alpha: np.ndarray | None = None) -> FilterState:
    """FilterState at k = 0 from prior samples x_0^i (N, n) and theta_0 (p,).

    Default weights are uniform and default alphas zero (a theta-independent prior p(x_0)).
    """
    x = np.array(particles, dtype=np.float64, ndmin=2)
    th = np.array(theta, dtype=np.float64, ndmin=1)
    if x.ndim != 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"particles must be a finite (N, n) array, got shape {x.shape}")
    if th.ndim != 1 or not np.all(np.isfinite(th)):
        raise ValueError(f"theta must be a finite (p,) array, got shape {th.shape}")
    n_part, p = x.shape[0], th.size
    if log_weights is None:
        lw = np.full(n_part, -np.log(n_part))
    else:
        lw = np.array(log_weights, dtype=np.float64)
        if lw.shape != (n_part,):
            raise ValueError(f"log_weights must have shape ({n_part},), got {lw.shape}")
        lw = _normalise_log_weights(lw, "log_weights")
    if alpha is None:
        a = np.zeros((n_part, p))
    else:
        a = np.array(alpha, dtype=np.float64)
        if a.shape != (n_part, p) or not np.all(np.isfinite(a)):
            raise ValueError(f"alpha must be a finite ({n_part}, {p}) array, got {a.shape}")
    return FilterState(particles=x, log_weights=lw, alpha=a, theta=th, k=0)


def score_estimate(state: FilterState) -> np.ndarray:
    """S_k = sum_i w_k^i alpha_k^i, the estimate of grad_theta log p(y_{1:k}) (Sec. 2.2)."""
    return np.exp(state.log_weights) @ state.alpha


@dataclasses.dataclass(frozen=True, slots=True)
class Proposal:
    """Step k's resampling and bootstrap proposal (eq. 3), what the weights and scores use.

    ancestors (N,) a_i; logw_pre (N,): the weights the particles carry into eq. 4 (uniform after
    a resampling); x (N, n): x_k^i ~ f(. | x_{k-1}^{a_i}). For an additive-Gaussian model also the
    transition means of every x_{k-1}^j, their theta-derivatives and the noise factor L.
    """

    ess: float
    resampled: bool
    ancestors: np.ndarray
    logw_pre: np.ndarray
    x: np.ndarray
    mean_prev: np.ndarray | None = None
    dmean_prev: np.ndarray | None = None
    chol: np.ndarray | None = None

    @property
    def gaussian(self) -> bool:
        return self.chol is not None


class ScoreCollector(Protocol):
    """Computes the new score vectors alpha_k^i (eq. 10 or a cheaper estimate), without the
    likelihood term grad log g that `filter_step` adds."""

    def alpha(self, state: FilterState, proposal: Proposal, model: StateSpaceModel,
              config: FilterConfig) -> np.ndarray:
        ...


class MarginalScore:
    """The O(N^2) marginal score of Poyiadjis et al., eq. 10 (for an additive-Gaussian
    transition the pruned kernel of drake_swing.estimation.score_kernels, its terms within
    e^-`FilterConfig.score_cutoff` of each row's largest)."""

    def alpha(self, state: FilterState, proposal: Proposal, model: StateSpaceModel,
              config: FilterConfig) -> np.ndarray:
        resampled_mixture = proposal.resampled and config.mixture == "resampled"
        mix = proposal.ancestors if resampled_mixture else slice(None)
        mix_logw = proposal.logw_pre if resampled_mixture else state.log_weights
        if proposal.gaussian:
            # Row i's own ancestor, as an index into the mixture: a large term of its row.
            hint = np.arange(proposal.x.shape[0]) if resampled_mixture else proposal.ancestors
            return marginal_alpha_gaussian(proposal.x, proposal.mean_prev[mix],
                                           proposal.dmean_prev[mix], proposal.chol, mix_logw,
                                           state.alpha[mix], cutoff=config.score_cutoff,
                                           hint=hint)
        return marginal_alpha(proposal.x, state.particles[mix], mix_logw, state.alpha[mix],
                              state.theta, model, config.max_block_bytes)


class PathScore:
    """The O(N) path-space score: alpha_k^i = alpha_{k-1}^{a_i} + grad log f(x_k^i | x^{a_i})."""

    def alpha(self, state: FilterState, proposal: Proposal, model: StateSpaceModel,
              config: FilterConfig) -> np.ndarray:
        a = proposal.ancestors
        if proposal.gaussian:
            step = path_grad_gaussian(proposal.x, proposal.mean_prev[a], proposal.dmean_prev[a],
                                      proposal.chol)
        else:
            step = _pairwise_grad(model, proposal.x, state.particles[a], state.theta,
                                  config.max_block_bytes)
        return state.alpha[a] + step


SCORES: dict[str, ScoreCollector] = {"marginal": MarginalScore(), "path": PathScore()}


def filter_step(state: FilterState, observation: Any, model: StateSpaceModel,
                rng: np.random.Generator, config: FilterConfig | None = None,
                ascent: OnlineGradient | None = None) -> tuple[FilterState, StepInfo]:
    """Processes observation k = state.k + 1: resample, propagate, weight, score, eq. 7.

    `ascent` None keeps theta fixed. Raises ValueError naming the model method or field when a
    model output has the wrong shape or leaves no usable weight (e.g. every log g = -inf).
    """
    cfg = FilterConfig() if config is None else config
    _check_state(state, ascent)
    k = state.k + 1
    proposal = _propagate(state, model, rng, *_resample(state, cfg, rng))
    logw, log_marginal, grad_g = _weight(proposal, observation, model, state.theta, k)
    alpha = _score_vectors(state, proposal, model, cfg, grad_g)
    w = np.exp(logw)
    score = w @ alpha
    score_increment = score - np.exp(state.log_weights) @ state.alpha  # eq. 9, telescopes
    new_theta, updated, clipped, information = _ascend(state.theta, score_increment, ascent, k,
                                                       state.information)
    mean = w @ proposal.x  # eqs. 6 and 31
    dx = proposal.x - mean
    info = StepInfo(k=k, ess=proposal.ess, resampled=proposal.resampled,
                    ancestors=proposal.ancestors, ess_updated=effective_sample_size(logw),
                    log_marginal_increment=log_marginal, score_increment=score_increment,
                    score=score, mean=mean, covariance=(dx * w[:, None]).T @ dx,
                    theta_used=state.theta, theta_updated=updated, theta_clipped=clipped)
    return FilterState(proposal.x, logw, alpha, new_theta, k, information), info


def _check_state(state: FilterState, ascent: OnlineGradient | None) -> None:
    n_part, p = state.particles.shape[0], state.theta.size
    if state.log_weights.shape != (n_part,) or state.alpha.shape != (n_part, p):
        raise ValueError(f"FilterState shapes inconsistent: particles {state.particles.shape}, "
                         f"log_weights {state.log_weights.shape}, alpha {state.alpha.shape}, "
                         f"theta ({p},)")
    if ascent is not None:
        _check_ascent(ascent, state.theta)


def _resample(state: FilterState, cfg: FilterConfig, rng: np.random.Generator
              ) -> tuple[float, bool, np.ndarray, np.ndarray]:
    """Step 1: systematic resampling before propagation when the ESS of w_{k-1} is low."""
    n_part = state.log_weights.shape[0]
    ess = effective_sample_size(state.log_weights)
    if cfg.resample_threshold >= 1.0 or ess < cfg.resample_threshold * n_part:
        return (ess, True, systematic_resample(np.exp(state.log_weights), rng),
                np.full(n_part, -np.log(n_part)))
    return ess, False, np.arange(n_part), state.log_weights


def _propagate(state: FilterState, model: StateSpaceModel, rng: np.random.Generator, ess: float,
               resampled: bool, ancestors: np.ndarray, logw_pre: np.ndarray) -> Proposal:
    """Step 2: the bootstrap proposal of eq. 3, x_k^i ~ f(. | x_{k-1}^{a_i})."""
    x_prev, theta = state.particles, state.theta
    n_part, n = x_prev.shape
    p = theta.size
    extra = {}
    if _implements(model, AdditiveGaussianTransition):
        mean_prev, dmean_prev = model.transition_mean(x_prev, theta)
        chol = np.asarray(model.noise_cholesky(), dtype=np.float64)
        if mean_prev.shape != (n_part, n) or dmean_prev.shape != (n_part, n, p):
            raise ValueError(f"model.transition_mean must return shapes {(n_part, n)} and "
                             f"{(n_part, n, p)}, got {mean_prev.shape}, {dmean_prev.shape}")
        x = mean_prev[ancestors] + rng.standard_normal((n_part, n)) @ chol.T
        extra = dict(mean_prev=mean_prev, dmean_prev=dmean_prev, chol=chol)
    else:
        x = np.asarray(model.propagate(x_prev[ancestors], theta, rng), dtype=np.float64)
    if x.shape != (n_part, n) or not np.all(np.isfinite(x)):
        raise ValueError(f"model.propagate must return finite values of shape {(n_part, n)}, "
                         f"got shape {x.shape}")
    return Proposal(ess, resampled, ancestors, logw_pre, x, **extra)


def _weight(proposal: Proposal, observation: Any, model: StateSpaceModel, theta: np.ndarray,
            k: int) -> tuple[np.ndarray, float, np.ndarray | None]:
    """Step 3, eq. 4: normalised log-weights, log p(y_k | y_1:k-1) and grad log g (or None)."""
    x = proposal.x
    n_part, p = x.shape[0], theta.size
    parametric = _implements(model, DifferentiableLikelihood)
    loglik = np.asarray(model.log_likelihood(x, observation, theta) if parametric
                        else model.log_likelihood(x, observation), dtype=np.float64)
    if loglik.shape != (n_part,):
        raise ValueError(f"model.log_likelihood must return shape ({n_part},), got {loglik.shape}")
    if np.any(np.isnan(loglik)) or np.any(loglik == np.inf):
        raise ValueError("model.log_likelihood returned NaN or +inf")
    logw_un = proposal.logw_pre + loglik
    log_marginal = float(logsumexp(logw_un))
    if not np.isfinite(log_marginal):
        raise ValueError(f"model.log_likelihood is -inf for every particle with nonzero weight at "
                         f"step k={k}: the observation is incompatible with all particles")
    grad_g = model.grad_log_likelihood(x, observation, theta) if parametric else None
    if grad_g is not None:
        grad_g = np.asarray(grad_g, dtype=np.float64)
        if grad_g.shape != (n_part, p):
            raise ValueError(f"model.grad_log_likelihood must return shape {(n_part, p)}, "
                             f"got {grad_g.shape}")
    return logw_un - log_marginal, log_marginal, grad_g


def _score_vectors(state: FilterState, proposal: Proposal, model: StateSpaceModel,
                   cfg: FilterConfig, grad_g: np.ndarray | None) -> np.ndarray:
    """Step 4: alpha_k^i from the configured collector, plus grad log g."""
    collector = SCORES[cfg.score] if isinstance(cfg.score, str) else cfg.score
    alpha = collector.alpha(state, proposal, model, cfg)
    if grad_g is not None:
        alpha = alpha + grad_g
    if not np.all(np.isfinite(alpha)):
        raise ValueError("non-finite alpha: model.grad_log_transition (or grad_log_likelihood) "
                         "returned NaN/inf")
    return alpha


def _ascend(theta: np.ndarray, score_increment: np.ndarray, ascent: OnlineGradient | None,
            k: int, information: np.ndarray | None = None
            ) -> tuple[np.ndarray, bool, bool, np.ndarray | None]:
    """Step 5, eq. 7: theta + Gamma_k dS_k projected onto the bounds; (theta, updated, clipped,
    information)."""
    if ascent is None or (ascent.stop_after is not None and k > ascent.stop_after):
        return theta, False, False, information
    gain = ascent.gain * float(k) ** (-ascent.decay) if ascent.decay else ascent.gain
    free, block = ascent._free, ascent._block
    step = np.zeros(theta.size)
    if ascent.preconditioned:
        previous = 0.0 if information is None else ascent.forgetting * information
        information = previous + np.outer(score_increment, score_increment)
        prior = np.linalg.inv(gain) if ascent._gain_inverse is None else ascent._gain_inverse
        step[free] = np.linalg.solve((prior + information)[block], score_increment[free])
    else:
        step[free] = gain[block] @ score_increment[free]
    proposed = theta + step
    new_theta = proposed
    if ascent.lower is not None:
        new_theta = np.maximum(new_theta, ascent.lower)
    if ascent.upper is not None:
        new_theta = np.minimum(new_theta, ascent.upper)
    if ascent.project is not None:
        new_theta = np.asarray(ascent.project(new_theta), dtype=np.float64)
    return new_theta, True, bool(np.any(new_theta != proposed)), information


def marginal_alpha(x: np.ndarray, x_prev: np.ndarray, log_w_prev: np.ndarray,
                   alpha_prev: np.ndarray, theta: np.ndarray, model: StateSpaceModel,
                   max_block_bytes: int = 64 * 2**20) -> np.ndarray:
    """The O(N^2) kernel of eq. 10 without the grad log g term; x (N, n), x_prev (M, n) -> (N, p).

    alpha^i = sum_j P_ij (alpha_prev^j + grad log f(x^i | x_prev^j)), P_ij proportional to
    w_prev^j f(x^i | x_prev^j) normalised over j, evaluated in row blocks of at most
    `max_block_bytes` per (rows, M, p) gradient block. Uses the model's
    `expected_grad_log_transition` instead of `grad_log_transition` when it has one.
    """
    keep = np.isfinite(log_w_prev)
    if not np.all(keep):  # zero-weight ancestors contribute nothing: drop their columns
        x_prev, log_w_prev, alpha_prev = x_prev[keep], log_w_prev[keep], alpha_prev[keep]
    n_part, m = x.shape[0], x_prev.shape[0]
    p = alpha_prev.shape[1]
    contracted = _implements(model, ExpectedTransitionGradient)
    rows = int(max(1, min(n_part, max_block_bytes // (8 * m * max(p, 1)))))
    out = np.empty((n_part, p))
    for start in range(0, n_part, rows):
        xb = x[start:start + rows]
        b = xb.shape[0]
        log_f = np.asarray(model.log_transition(xb, x_prev, theta), dtype=np.float64)
        if log_f.shape != (b, m):
            raise ValueError(f"model.log_transition must return shape {(b, m)}, got "
                             f"{log_f.shape}")
        logits = log_f + log_w_prev
        row_max = np.max(logits, axis=1, keepdims=True)
        if not np.all(np.isfinite(row_max)):
            raise ValueError("model.log_transition is NaN/+inf, or -inf for every ancestor of a "
                             "particle")
        # Per-row log-sum-exp, so very peaked transition densities stay finite; in place.
        logits -= row_max
        prob = np.exp(logits, out=logits)
        prob /= prob.sum(axis=1, keepdims=True)
        if contracted:
            expected = np.asarray(model.expected_grad_log_transition(xb, x_prev, theta, prob),
                                  dtype=np.float64)
            if expected.shape != (b, p):
                raise ValueError(f"model.expected_grad_log_transition must return shape "
                                 f"{(b, p)}, got {expected.shape}")
        else:
            grad_f = np.asarray(model.grad_log_transition(xb, x_prev, theta), dtype=np.float64)
            if grad_f.shape != (b, m, p):
                raise ValueError(f"model.grad_log_transition must return shape {(b, m, p)}, got "
                                 f"{grad_f.shape}")
            expected = np.matmul(prob[:, None, :], grad_f)[:, 0, :]
        out[start:start + b] = prob @ alpha_prev + expected
    return out


def _pairwise_grad(model: StateSpaceModel, x: np.ndarray, x_anc: np.ndarray, theta: np.ndarray,
                   max_block_bytes: int) -> np.ndarray:
    """grad log f(x^i | x_anc^i), (N, p), via the model's pairwise method or diagonal blocks."""
    n_part, p = x.shape[0], theta.size
    if _implements(model, PairwiseTransitionGradient):
        grad = np.asarray(model.grad_log_transition_pairwise(x, x_anc, theta), dtype=np.float64)
        if grad.shape != (n_part, p):
            raise ValueError(f"model.grad_log_transition_pairwise must return shape "
                             f"{(n_part, p)}, got {grad.shape}")
        return grad
    # Fallback: the diagonals of small (b, b, p) blocks, O(N b p) instead of O(N^2 p).
    rows = int(max(1, min(64, n_part, int(np.sqrt(max_block_bytes / (8 * max(p, 1)))))))
    out = np.empty((n_part, p))
    for start in range(0, n_part, rows):
        stop = min(start + rows, n_part)
        block = np.asarray(model.grad_log_transition(x[start:stop], x_anc[start:stop], theta),
                           dtype=np.float64)
        b = stop - start
        if block.shape != (b, b, p):
            raise ValueError(f"model.grad_log_transition must return shape {(b, b, p)}, got "
                             f"{block.shape}")
        out[start:stop] = block[np.arange(b), np.arange(b)]
    return out


def _normalise_log_weights(log_w: np.ndarray, field: str) -> np.ndarray:
    """log_w - logsumexp(log_w); ValueError naming `field` if no finite weight is left."""
    if np.any(np.isnan(log_w)) or np.any(log_w == np.inf):
        raise ValueError(f"{field} contains NaN or +inf")
    total = logsumexp(log_w)
    if not np.isfinite(total):
        raise ValueError(f"{field}: every weight is zero (all log-weights are -inf)")
    return log_w - total


def _check_ascent(ascent: OnlineGradient, theta: np.ndarray) -> None:
    p = theta.size
    if ascent.gain.shape != (p, p):
        raise ValueError(f"OnlineGradient.gain (Gamma, eq. 7) must have shape ({p}, {p}) for "
                         f"theta of size {p}, got {ascent.gain.shape}")
    for name in ("lower", "upper"):
        bound = getattr(ascent, name)
        if bound is not None and bound.shape != (p,):
            raise ValueError(f"OnlineGradient.{name} must have shape ({p},), got {bound.shape}")
    if (ascent.lower is not None and np.any(theta < ascent.lower)) or (
            ascent.upper is not None and np.any(theta > ascent.upper)):
        raise ValueError(f"theta {theta} is outside OnlineGradient bounds [{ascent.lower}, "
                         f"{ascent.upper}]")
