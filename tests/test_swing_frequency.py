"""benchmarks/swing_frequency.py: the linearised swing frequencies against a simulated swing."""

from pathlib import Path

import numpy as np

from drake_swing.estimation.dynamics import TrolleyDynamics, default_trolley
from drake_swing.testing.support import load_script

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "swing_frequency.py"


def test_the_frequencies_are_those_of_a_small_swing_of_the_model():
    """A load off to the side tilts the rest pose; a small swing about x from there, integrated
    by the model's RK4, crosses its rest angle at one of the two linearised frequencies."""
    bench = load_script(_PATH)
    dynamics = TrolleyDynamics("rigid_body", default_trolley())
    theta = np.array([0.0, -0.2, 0.6, 0.3])
    rest = bench._rest(dynamics, theta)
    assert np.abs(dynamics.derivatives(rest[None], theta)[0][3:5]).max() < 1e-9
    omega = bench.swing_frequencies(dynamics, theta)
    assert omega.shape == (2,) and (omega > 1.0).all()

    x, dt, crossings, t = rest.copy(), 1e-3, [], 0.0
    x[0] += np.radians(0.3)
    previous = x[0] - rest[0]
    for _ in range(8000):
        x = dynamics.step(x[None], theta, dt, 1)[0]  # the model's own RK4
        t += dt
        now = x[0] - rest[0]
        if previous * now < 0:
            crossings.append(t - dt * now / (now - previous))
        previous = now
    measured = np.pi / np.mean(np.diff(crossings))  # half a period between crossings
    assert np.min(np.abs(omega / measured - 1.0)) < 0.01, (omega, measured)
