"""The estimator alone on a sweep's trials: what limits theta at the cut-off, and the angles.

Run: `.venv/bin/python benchmarks/estimator_alone.py [--space F] [--trials 30 | --trial K ...]
[--seed 0] [--duration-s 20] [--window-s 2.5] [--jobs N]` (N: default the cores). Each
trial's world (its trolley, load, release, cameras and noise, sampled as the sweep samples
them) is simulated with the robot holding home and the estimator as the only consumer of the
frames (drake_swing.testing.estimator_run), twice:

- as the sweep runs it (`estimator.cutoff_s` as sampled, 10 s): the iterates before the
  cut-off, which are the sweep's (the same seed and images: the robot holds home until the
  go; the sweep's `theta_hat` theta1, theta2 are their mean over the last
  `estimator.theta_average_s`, the mean column below when `--window-s` is the same, or the
  last iterate when it is 0; its theta3, theta4 learn on after the cut-off), and the
  angle RMSE after the cut-off with the robot still at home, against the sweep's with the arm
  moving in front of the cameras;
- learning on (`cutoff_s` = the duration): theta at the end, so that a theta still converging
  at the cut-off (error falling with more data) is told from one held off by a bias.

Prints one row per trial: theta1, theta2 errors (deg) at the cut-off and at the end, each as
the last iterate (what the paper's filter freezes), the mean of the learning iterates (after
the acquisition) over the last `--window-s` and their std (iterates that scatter about a mean
within 0.1 deg are noise an average removes; a mean off by more is a bias); the angle RMSE
(deg, x / y / yaw) after the cut-off (theta1, theta2 frozen, theta3, theta4 learning on for
`estimator.dynamics_learning_s`); theta3's relative error (%) at the
cut-off and at the end (theta3 and theta4 keep converging after it). About a core-minute a
trial at 1024 x 768 (the raster renderer, as the sweeps).
"""

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

# One numba thread per process: the trials run in parallel processes instead.
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _errors(space_file: str, seed: int, k: int, duration_s: float, window_s: float) -> tuple:
    from drake_swing.apps.simulate import theta_true
    from drake_swing.scenario import load_scenario
    from drake_swing.sweeps.sampling import sample_trial
    from drake_swing.sweeps.space import load_space, scenario_path
    from drake_swing.testing.estimator_run import run_estimator

    space = load_space(space_file)
    overlays = [scenario_path(name, Path(space_file).parent) for name in space.scenarios]
    base = load_scenario(overlays, space.scenario_text or None)
    scenario = sample_trial(space, base, seed, k).scenario
    cutoff = scenario.estimator.cutoff_s
    runs = {}
    for name, cutoff_s in (("sweep", cutoff), ("learning", duration_s)):
        s = replace(scenario, estimator=replace(scenario.estimator, cutoff_s=cutoff_s))
        runs[name] = run_estimator(s, duration_s, as_station=True)
        truth = theta_true(runs[name].world, s)

    def theta_errors(run, until: float) -> np.ndarray:
        """theta1, theta2 errors (deg): the last iterate at `until`, the mean and the std of
        the iterates over the window before it."""
        t = run.t
        theta = np.degrees(np.array([state.filter.theta[:2] for state in run.states])
                           - truth[:2])
        # The learning iterates: a frame ending the acquisition sets theta, it does not learn.
        learned = np.r_[False, [not state.acquiring for state in run.states[:-1]]]
        window = (t > until - window_s) & (t <= until) & learned
        return np.array([theta[np.flatnonzero(t <= until)[-1]], theta[window].mean(0),
                         theta[window].std(0)])

    def theta3_error(run, until: float) -> float:
        """theta3's relative error at `until` (its iterate then)."""
        last = run.states[np.flatnonzero(run.t <= until)[-1]].filter.theta[2]
        return float(last / truth[2] - 1.0)

    sweep = runs["sweep"]
    after = sweep.t > cutoff
    phi_error = (np.array([state.x_hat[:3] for state in sweep.states])
                 - sweep.truth_at_frames()[:, :3])
    rmse = np.degrees(np.sqrt(np.mean(phi_error[after] ** 2, axis=0)))
    learning = runs["learning"]
    return (k, theta_errors(sweep, cutoff), theta_errors(learning, duration_s), rmse,
            (theta3_error(sweep, cutoff), theta3_error(learning, duration_s)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--space", default="drake_swing/scenarios/sweeps/envelope.yaml")
    parser.add_argument("--trials", type=int, default=30, help="trials 0 .. N-1")
    parser.add_argument("--trial", type=int, nargs="+", default=None, help="these trials only")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--window-s", type=float, default=2.5, help="the window of the "
                        "iterates' mean and std (default 2.5 s: a swing period or more)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count())
    args = parser.parse_args()
    if not args.window_s > 0:
        parser.error(f"--window-s {args.window_s}: must be > 0 s")
    trials = args.trial if args.trial is not None else list(range(args.trials))
    print(f"theta1, theta2 errors (deg): the last iterate / the mean of the iterates over the "
          f"last {args.window_s:g} s / their std; at the cut-off as the sweep runs, and at "
          f"{args.duration_s:g} s with learning on; then the angle RMSE (deg) after the cut-off "
          f"with the robot at home, x / y / yaw; theta3's error (%) at the cut-off and at "
          f"{args.duration_s:g} s with learning on")
    print("trial | theta1 at cut-off     | theta2 at cut-off     | theta1 learning on    | "
          "theta2 learning on    | RMSE x / y / yaw  | theta3 %")
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(_errors, args.space, args.seed, k, args.duration_s,
                               args.window_s) for k in trials]
        for future in futures:
            k, at_cutoff, at_end, rmse, theta3 = future.result()
            cells = [f"{e[0, i]:+.3f} {e[1, i]:+.3f} {e[2, i]:.3f}"
                     for e in (at_cutoff, at_end) for i in (0, 1)]
            print(f"{k:5d} | " + " | ".join(cells)
                  + f" | {rmse[0]:.3f} {rmse[1]:.3f} {rmse[2]:.3f}"
                  + f" | {100 * theta3[0]:+5.1f} {100 * theta3[1]:+5.1f}", flush=True)


if __name__ == "__main__":
    main()
