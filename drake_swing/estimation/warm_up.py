"""Compile every numba kernel of the estimator into numba's on-disk cache, in one process.

A fresh checkout compiles them once (97 s of CPU on this project's 2-core machine, README);
every later process loads them from the cache next to their modules. `make test` calls it
before its workers start (tests/conftest.py), so that no test, and no sweep trial a test runs,
pays the compilation against its own timeout.
"""

import numpy as np

from drake_swing.estimation import pendulum, rigid_pendulum, score_kernels
from drake_swing.estimation.observation import ObservationModel
from drake_swing.math.pinhole import PinholeCamera

_K = np.array([[8.0, 0.0, 4.0], [0.0, 8.0, 3.0], [0.0, 0.0, 1.0]])


def all_kernels(num_cameras: int = 2) -> None:
    """Compile (or load) the kernels of both models, the score and the observation model for
    frames of 1 to `num_cameras` images (numba specialises on the number of images)."""
    pendulum.warm_up()
    rigid_pendulum.warm_up()
    score_kernels.warm_up()
    camera = PinholeCamera.from_pose(_K, np.eye(3), np.array([0.0, 0.0, -2.0]), 8, 6)
    segment_B = np.array([[[0.0, 0.0, -0.5], [0.1, 0.0, -0.5]]])
    ObservationModel(segment_B, np.zeros(3), [camera] * num_cameras).warm_up()


if __name__ == "__main__":
    all_kernels()
