"""The learned model's swing frequencies against the true ones, for a sweep's trials.

Run: `.venv/bin/python benchmarks/swing_frequency.py docs/sweeps/envelope-w13/trials.csv`.
For each trial, the rigid body's two swing frequencies (the imaginary parts of the eigenvalues
of F, eq. 17, linearised by central differences at the rest pose) with `theta_hat` and with
`theta_true` (the CSV's columns, rad and m). The rest pose solves F's accelerations = 0 for
phi_x, phi_y by Newton from phi = -theta (eq. 11), yaw 0, rates 0. Prints the relative error
of each frequency (the slower first) and their median and largest magnitude over the trials:
the prediction over a late frame drifts by about that share of the swing's phase.
"""

import argparse
import csv

import numpy as np

from drake_swing.estimation.dynamics import TrolleyDynamics, default_trolley

H = 1e-6


def _jacobian(dynamics: TrolleyDynamics, theta: np.ndarray, x: np.ndarray,
              columns: range) -> np.ndarray:
    """dF/dx at x by central differences, for x's entries `columns` (6 x len(columns))."""
    J = np.zeros((6, len(columns)))
    for j, i in enumerate(columns):
        dx = np.zeros(6)
        dx[i] = H
        J[:, j] = (dynamics.derivatives((x + dx)[None], theta)[0]
                   - dynamics.derivatives((x - dx)[None], theta)[0]) / (2 * H)
    return J


def _rest(dynamics: TrolleyDynamics, theta: np.ndarray) -> np.ndarray:
    """The state at rest: phi_x, phi_y with zero angular accelerations (Newton)."""
    x = np.r_[-theta[0], -theta[1], 0.0, 0.0, 0.0, 0.0]
    for _ in range(20):
        acc = dynamics.derivatives(x[None], theta)[0][3:5]
        if np.max(np.abs(acc)) < 1e-12:
            break
        x[:2] -= np.linalg.solve(_jacobian(dynamics, theta, x, range(2))[3:5], acc)
    return x


def swing_frequencies(dynamics: TrolleyDynamics, theta: np.ndarray) -> np.ndarray:
    """The two swing frequencies (rad/s, ascending) of F linearised at the rest pose."""
    J = _jacobian(dynamics, theta, _rest(dynamics, theta), range(6))
    omega = np.sort(np.abs(np.linalg.eigvals(J).imag))
    return omega[-4::2]  # each swing mode is a +-i omega pair; the yaw is free (omega ~ 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trials_csv", help="a sweep's trials.csv (rigid-body theta columns)")
    args = parser.parse_args()
    dynamics = TrolleyDynamics("rigid_body", default_trolley())
    errors = []
    with open(args.trials_csv, newline="") as f:
        for row in csv.DictReader(f):
            true = np.array([float(row[f"theta_true.{i}"]) for i in range(1, 5)])
            hat = np.array([float(row[f"theta_hat.{i}"]) for i in range(1, 5)])
            w_true = swing_frequencies(dynamics, true)
            error = 100.0 * (swing_frequencies(dynamics, hat) / w_true - 1.0)
            errors.append(error)
            print(f"trial {row['trial']:>3}  {row['outcome']:8} frequencies {w_true[0]:.3f} "
                  f"{w_true[1]:.3f} rad/s, learned {error[0]:+6.2f} % {error[1]:+6.2f} %")
    worst = np.max(np.abs(errors), axis=1)
    print(f"largest error per trial: median {np.median(worst):.2f} %, max {worst.max():.2f} % "
          f"({len(errors)} trials)")


if __name__ == "__main__":
    main()
