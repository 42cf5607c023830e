"""The trolley model the estimator, predictor and trajectory source share: point mass or rigid body.

`estimator.model` selects it:

- ``point_mass``: the paper's spherical pendulum (drake_swing.estimation.pendulum, eq. 13),
  theta = (theta1, theta2, theta3) with theta3 the equivalent length;
- ``rigid_body``: the trolley as a rigid body with an unknown load
  (drake_swing.estimation.rigid_pendulum), theta = (theta1, theta2, theta3, theta4) with theta3
  the centre-of-mass distance and theta4 the load's mass fraction.

The estimator's ``theta`` port carries the same four numbers for both, ``PORT_SIZE`` = 4: the
point mass is the rigid body whose whole mass is at its centre of mass, theta4 = 1
(R2 of rigid_pendulum with theta4 = 1 is I_BBo / m = |p_BCm|^2 1 - p_BCm p_BCm^T). A theta4 of
exactly 1 on the port therefore selects the point-mass equations (with their free yaw, which
the rigid-body equations cannot take: that inertia is singular), anything in (0, 1) the
rigid-body ones. So the systems downstream of the estimator follow the estimator's model
without being told it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from drake_swing.estimation import pendulum, rigid_pendulum
from drake_swing.math.trolley import MassProperties

MODELS = ("point_mass", "rigid_body")
PORT_SIZE = 4
POINT_MASS_FRACTION = 1.0  # theta4 on the port of the point-mass model (module docstring)


@functools.lru_cache(maxsize=64)
def _duals(theta: tuple[float, ...], mass: float, p_BCm: tuple[float, ...],
           I_BBo: tuple[float, ...]) -> np.ndarray:
    P = rigid_pendulum.parameter_duals(np.array(theta), mass, np.array(p_BCm),
                                       np.array(I_BBo).reshape(3, 3))
    P.setflags(write=False)
    return P


@dataclass(frozen=True)
class TrolleyDynamics:
    """One of `MODELS` with the empty trolley's mass properties (used by rigid_body only)."""

    model: str
    trolley: MassProperties

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model {self.model!r} is unknown; choose one of {', '.join(MODELS)}")

    @property
    def default_substeps(self) -> int:
        """RK4 substeps per camera frame (1/35 s): the state within 1e-8 rad of the exact flow
        (point mass 5e-9 at 4, tests/test_pendulum.py; rigid body 1e-8 at 2,
        benchmarks/bench_pendulum.py --rigid)."""
        return 4 if self.model == "point_mass" else 2

    @property
    def num_parameters(self) -> int:
        return 3 if self.model == "point_mass" else rigid_pendulum.NUM_PARAMETERS

    def parameter_duals(self, theta: np.ndarray) -> np.ndarray:
        """rigid_pendulum's kernel parameters P (15, 5) at theta (cached per value)."""
        t = self.trolley
        return _duals(tuple(np.asarray(theta, float).tolist()), float(t.mass),
                      tuple(np.asarray(t.p_BCm, float).tolist()),
                      tuple(np.asarray(t.I_BP, float).ravel().tolist()))

    def step_with_sensitivity(self, x: np.ndarray, S: np.ndarray, theta: np.ndarray, dt: float,
                              substeps: int) -> tuple[np.ndarray, np.ndarray]:
        """F_d(x) and its sensitivity (eq. 20), S (N, 6, p)."""
        if self.model == "point_mass":
            return pendulum.step_with_sensitivity(x, S, theta, dt, substeps)
        return rigid_pendulum.step_with_sensitivity(x, S, self.parameter_duals(theta), dt,
                                                    substeps)

    def step(self, x: np.ndarray, theta: np.ndarray, dt: float, substeps: int) -> np.ndarray:
        if self.model == "point_mass":
            return pendulum.step(x, theta, dt, substeps)
        return rigid_pendulum.step(x, self.parameter_duals(theta), dt, substeps)

    def derivatives(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
        if self.model == "point_mass":
            return pendulum.derivatives(x, theta)
        return rigid_pendulum.derivatives(x, self.parameter_duals(theta))

    def port_theta(self, theta: np.ndarray) -> np.ndarray:
        """theta as the estimator's ``theta`` port carries it (module docstring)."""
        theta = np.asarray(theta, dtype=float)
        return theta if self.model == "rigid_body" else np.r_[theta, POINT_MASS_FRACTION]

    def warm_up(self) -> None:
        (pendulum if self.model == "point_mass" else rigid_pendulum).warm_up()


def from_port(theta_port: np.ndarray, trolley: MassProperties
              ) -> tuple[TrolleyDynamics, np.ndarray]:
    """The model and its own theta behind a ``theta`` port value (module docstring)."""
    theta_port = np.asarray(theta_port, dtype=float)
    if theta_port.shape != (PORT_SIZE,):
        raise ValueError(f"theta port value must have {PORT_SIZE} entries, got "
                         f"{theta_port.shape}")
    if theta_port[3] == POINT_MASS_FRACTION:
        return TrolleyDynamics("point_mass", trolley), theta_port[:3]
    return TrolleyDynamics("rigid_body", trolley), theta_port


@functools.lru_cache(maxsize=1)
def default_trolley() -> MassProperties:
    """The empty trolley of models/trolley/trolley.yaml (the simulated station's)."""
    from drake_swing.math.trolley import load_geometry

    return load_geometry().mass_properties()
