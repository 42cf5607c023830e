"""The state-space model of the tracked trolley: pendulum transition plus image observation.

Transition (eq. 1, 2, 16, 17). x_k = F_d(x_{k-1}, theta) + v_k, with F_d the pendulum model
integrated over the frame interval dt_k = t_k - t_{k-1} (RK4, drake_swing.estimation.pendulum),
which
varies with the camera jitter.

The noise. The paper puts Gaussian noise on the three rates only (eq. 16), which makes the
transition density f(x_k | x_{k-1}) degenerate: singular in the angles. The O(N^2) score of
eq. 10 needs f(x_k^i | x_{k-1}^j) for every pair, and under a degenerate f all pairs but the
particle's own ancestor have density zero, so eq. 10 collapses to the path-space estimate; and
eq. 18-19 drop the angle residuals without justification. We keep the paper's physics -- the
disturbance is a random torque, i.e. acceleration noise on the rates -- but model it as
continuous white noise of spectral density q_a on each angular acceleration. Integrated over
dt it drives angle and rate jointly; to first order around the deterministic flow,

    v_k ~ N(0, Q),   Q_a = q_a [[dt^3 / 3, dt^2 / 2], [dt^2 / 2, dt]]   for each axis a,

(the discretised continuous white-noise acceleration model) which is full rank: the rate std
per frame is sqrt(q_a dt) as in eq. 16, and the angles get the small std sqrt(q_a dt^3 / 3)
with correlation sqrt(3)/2 to the rate. f is then a proper Gaussian density and eq. 19 holds
with Xi = Q^{-1} over all six components:

    grad_theta log f(x_k | x_{k-1}) = (x_k - F_d(x_{k-1}, theta))^T Q^{-1} dF_d/dtheta.

The scenario gives the rate noise as sigma_a, the rate std over one nominal frame T0 = 1/35 s,
so q_a = sigma_a^2 / T0.

F_d is the paper's point mass by default, or any model of drake_swing.estimation.dynamics
(`dynamics`, e.g. the rigid body); the noise model is the same for both, with p = the model's
number of parameters in eq. 19.
"""

from dataclasses import dataclass

import numpy as np

from drake_swing.estimation import pendulum
from drake_swing.estimation.dynamics import TrolleyDynamics


def cwna_covariance(q: np.ndarray, dt: float) -> np.ndarray:
    """Q (6, 6) of white acceleration noise of spectral densities q (3,) over dt (module doc)."""
    q = np.asarray(q, dtype=float)
    if q.shape != (3,) or np.any(q <= 0) or not dt > 0:
        raise ValueError(f"cwna_covariance: q must be 3 values > 0 (got {q}) and dt > 0 "
                         f"(got {dt})")
    Q = np.zeros((6, 6))
    for a in range(3):
        Q[a, a] = q[a] * dt**3 / 3
        Q[a, a + 3] = Q[a + 3, a] = q[a] * dt**2 / 2
        Q[a + 3, a + 3] = q[a] * dt
    return Q


@dataclass(frozen=True)
class PendulumTransition:
    """f_theta(x_k | x_{k-1}) over one frame interval dt (module docstring)."""

    dt: float
    q: np.ndarray  # (3,) rad^2 / s^3
    substeps: int = 4
    dynamics: TrolleyDynamics | None = None  # None: the paper's point mass (pendulum)

    def noise_cholesky(self) -> np.ndarray:
        return np.linalg.cholesky(cwna_covariance(self.q, self.dt))

    def transition_mean(self, x_prev: np.ndarray, theta: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """F_d(x_prev, theta) (M, 6) and dF_d/dtheta (M, 6, p)."""
        x_prev = np.asarray(x_prev, dtype=float)
        S0 = np.zeros(x_prev.shape + (np.size(theta),))
        if self.dynamics is None:
            return pendulum.step_with_sensitivity(x_prev, S0, theta, self.dt, self.substeps)
        return self.dynamics.step_with_sensitivity(x_prev, S0, theta, self.dt, self.substeps)

    def propagate(self, x_prev: np.ndarray, theta: np.ndarray, rng: np.random.Generator
                  ) -> np.ndarray:
        mean = (pendulum.step(x_prev, theta, self.dt, self.substeps) if self.dynamics is None
                else self.dynamics.step(x_prev, theta, self.dt, self.substeps))
        return mean + rng.standard_normal(mean.shape) @ self.noise_cholesky().T

    def _residuals(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray):
        mean, dmean = self.transition_mean(x_prev, theta)
        return np.asarray(x)[:, None, :] - mean[None, :, :], dmean

    def log_transition(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray
                       ) -> np.ndarray:
        """log f(x_i | x_prev_j) (N, M), up to a constant."""
        r, _ = self._residuals(x, x_prev, theta)
        Q_inv = np.linalg.inv(cwna_covariance(self.q, self.dt))
        return -0.5 * np.einsum("nma,ab,nmb->nm", r, Q_inv, r)

    def grad_log_transition(self, x: np.ndarray, x_prev: np.ndarray, theta: np.ndarray
                            ) -> np.ndarray:
        """eq. 19 for every pair, (N, M, p)."""
        r, dmean = self._residuals(x, x_prev, theta)
        Q_inv = np.linalg.inv(cwna_covariance(self.q, self.dt))
        return np.einsum("nma,ab,mbp->nmp", r, Q_inv, dmean)


@dataclass(frozen=True)
class TrolleyModel:
    """The full model for drake_swing.estimation.smc: transition plus an observation log-likelihood.

    `observe(x (N, 6), observation) -> (N,)` is the image model
    (drake_swing.estimation.observation).
    """

    transition: PendulumTransition
    observe: object

    def transition_mean(self, x_prev, theta):
        return self.transition.transition_mean(x_prev, theta)

    def noise_cholesky(self):
        return self.transition.noise_cholesky()

    def propagate(self, x_prev, theta, rng):
        return self.transition.propagate(x_prev, theta, rng)

    def log_transition(self, x, x_prev, theta):
        return self.transition.log_transition(x, x_prev, theta)

    def grad_log_transition(self, x, x_prev, theta):
        return self.transition.grad_log_transition(x, x_prev, theta)

    def log_likelihood(self, x, observation):
        return self.observe(x, observation)
