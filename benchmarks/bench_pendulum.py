"""Per-frame propagation cost of the pendulum model (drake_swing.estimation.pendulum), numpy vs
numba.

Run: python benchmarks/bench_pendulum.py [--repeats 15] [--no-compile] [--busy-core] [--rigid]

Prints the median over repeats of the time per call (ms), for one camera frame (dt = 1/35 s):

* RK4 with 4 substeps, state + sensitivity (`step_with_sensitivity`): numpy path vs the
  compiled kernel (serial), and the state alone (`step`, serial kernel);
* the paper's explicit Euler at 0.2 ms (`step_euler_with_sensitivity`, numpy), N <= 1000 only;
* serial vs parallel (prange) kernels at N = 1000, 8000 and 12000, optionally with another process
  keeping one core busy (--busy-core), as other jobs do on the target machine;
* the kernel called directly on preallocated outputs (what the public wrapper's validation
  and allocations cost);
* compile time of all kernels in a fresh process: cold (empty numba cache) and cached;
* with --rigid, the rigid-body model (drake_swing.estimation.rigid_pendulum): state +
  sensitivity per frame for 1, 2 and 4 RK4 substeps, serial and parallel kernels, its accuracy
  against 200 substeps, and the point mass at its 4 substeps for comparison.
"""

import argparse
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from drake_swing.estimation import pendulum, rigid_pendulum
from drake_swing.estimation.dynamics import default_trolley

FRAME_DT = 1.0 / 35.0
SUBSTEPS = 4
THETA = np.array([0.03, -0.02, 0.6])
SIZES = (250, 1000, 4000, 16000)
PARALLEL_SIZES = (1000, 8000, 12000)


def particles(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """States within the paper's swing range and non-zero sensitivities, as mid-filter."""
    rng = np.random.default_rng(seed)
    x = np.column_stack(
        [
            rng.uniform(-0.2, 0.2, (n, 2)),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-1.0, 1.0, (n, 3)),
        ]
    )
    return x, rng.normal(0.0, 0.1, (n, 6, 3))


def median_ms(fns, repeats: int, target_s: float = 0.02) -> list[float]:
    """Median over `repeats` of the mean time per call (ms) of each function.

    Each repeat lasts about target_s per function; the functions take turns within a repeat so
    that load from other jobs, which drifts, affects them alike.
    """
    calls = []
    for fn in fns:
        fn()  # compile / load / warm caches
        t0 = time.perf_counter()
        fn()
        calls.append(max(1, round(target_s / max(time.perf_counter() - t0, 1e-7))))
    samples = [[] for _ in fns]
    for _ in range(repeats):
        for fn, n, out in zip(fns, calls, samples, strict=True):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            out.append((time.perf_counter() - t0) / n)
    return [1e3 * statistics.median(s) for s in samples]


def load_average() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def with_parallel(min_particles: int | None, fn):
    def run():
        saved = pendulum.PARALLEL_MIN_PARTICLES
        pendulum.PARALLEL_MIN_PARTICLES = min_particles
        try:
            return fn()
        finally:
            pendulum.PARALLEL_MIN_PARTICLES = saved

    return run


def propagation_calls(x: np.ndarray, S: np.ndarray) -> dict:
    return {
        "sens numpy": lambda: pendulum._step_with_sensitivity_numpy(
            x, S, THETA, FRAME_DT, SUBSTEPS
        ),
        "sens numba": lambda: pendulum.step_with_sensitivity(x, S, THETA, FRAME_DT, SUBSTEPS),
        "step numba": lambda: pendulum.step(x, THETA, FRAME_DT, SUBSTEPS),
        "Euler 0.2ms numpy": lambda: pendulum.step_euler_with_sensitivity(x, S, THETA, FRAME_DT),
    }


def propagation_table(repeats: int) -> None:
    print(f"ms per call, median of {repeats}; one frame dt = 1/35 s, RK4 x{SUBSTEPS} substeps")
    print(f"({os.cpu_count()} CPUs, serial kernels, {load_average()})")
    header = ("N", "sens numpy", "sens numba", "speed-up", "step numba", "Euler 0.2ms numpy")
    print("{:>6} {:>11} {:>11} {:>9} {:>11} {:>18}".format(*header))
    for n in SIZES:
        calls = propagation_calls(*particles(n))
        sens_np, sens_nb, step_nb = median_ms(
            [calls["sens numpy"], calls["sens numba"], calls["step numba"]], repeats
        )
        euler = "-"
        if n <= 1000:
            # 143 substeps per frame: slow, fewer repeats.
            (euler_ms,) = median_ms([calls["Euler 0.2ms numpy"]], max(3, repeats // 3))
            euler = f"{euler_ms:.3f}"
        print(
            f"{n:>6} {sens_np:>11.3f} {sens_nb:>11.3f} {sens_np / sens_nb:>8.1f}x "
            f"{step_nb:>11.3f} {euler:>18}"
        )


def _spin() -> None:
    while True:
        pass


def parallel_table(repeats: int, busy_core: bool) -> None:
    spinner = None
    if busy_core:
        spinner = multiprocessing.Process(target=_spin, daemon=True)
        spinner.start()
        time.sleep(0.2)
    try:
        added = "one core kept busy by a spinning process" if busy_core else "no load added"
        print(f"\nserial vs parallel kernels, ms per call ({added}; {load_average()})")
        header = ("N", "sens serial", "sens parallel", "step serial", "step parallel")
        print("{:>6} {:>14} {:>14} {:>14} {:>14}".format(*header))
        for n in PARALLEL_SIZES:
            x, S = particles(n)

            def sens(x=x, S=S):
                return pendulum.step_with_sensitivity(x, S, THETA, FRAME_DT, SUBSTEPS)

            def step(x=x):
                return pendulum.step(x, THETA, FRAME_DT, SUBSTEPS)

            times = median_ms(
                [
                    with_parallel(None, sens),
                    with_parallel(1, sens),
                    with_parallel(None, step),
                    with_parallel(1, step),
                ],
                repeats,
            )
            print(f"{n:>6} " + " ".join(f"{t:>14.3f}" for t in times))
    finally:
        if spinner is not None:
            spinner.terminate()
            spinner.join()


def preallocated_row(repeats: int, n: int = 1000) -> None:
    x, S = particles(n)
    x_out, S_out = np.empty_like(x), np.empty_like(S)
    flagged = np.empty(n, dtype=np.bool_)
    S_rows, S_out_rows = S.reshape(n, 18), S_out.reshape(n, 18)
    h = FRAME_DT / SUBSTEPS

    def kernel_only():
        pendulum._sensitivity_kernel(
            x, S_rows, THETA, h, SUBSTEPS, pendulum.GRAVITY, x_out, S_out_rows, flagged
        )

    public, direct = median_ms(
        [lambda: pendulum.step_with_sensitivity(x, S, THETA, FRAME_DT, SUBSTEPS), kernel_only],
        3 * repeats,
    )
    print(
        f"\nN = {n}: step_with_sensitivity {public:.3f} ms, kernel on preallocated outputs "
        f"{direct:.3f} ms (validation, dispatch, allocation: {1e3 * (public - direct):.1f} us)"
    )


_STARTUP = """
import time
t0 = time.perf_counter()
from drake_swing.estimation import pendulum, rigid_pendulum
from drake_swing.estimation.dynamics import default_trolley
t1 = time.perf_counter()
pendulum.warm_up()
t2 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f}")
"""


def compile_times() -> None:
    print("\nfresh process: import drake_swing.estimation.pendulum, then warm_up() "
          "(all four kernels)")
    with tempfile.TemporaryDirectory() as cache_dir:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)  # empty cache, repo cache untouched
        for label in ("cold (empty cache)", "cached"):
            out = subprocess.run(
                [sys.executable, "-c", _STARTUP],
                env=env,
                check=True,
                capture_output=True,
                text=True,
            ).stdout.split()
            print(f"  {label:<20} import {float(out[0]):.2f} s, warm_up {float(out[1]):.2f} s")


RIGID_THETA = np.array([0.002, -0.17, 0.617, 0.52])  # 3 kg on the upper right (Figure 7a)


def rigid_table(repeats: int) -> None:
    t = default_trolley()
    P = rigid_pendulum.parameter_duals(RIGID_THETA, t.mass, t.p_BCm, t.I_BP)
    x, _ = particles(200, seed=1)
    x_ref, S_ref = rigid_pendulum.step_with_sensitivity(x, 0.0, P, FRAME_DT, 200)
    print(f"\nrigid body: one frame, state + sensitivity (6 x 4), ms per call, median of "
          f"{repeats} ({load_average()})")
    print(f"{'N':>6} {'substeps':>8} {'serial':>8} {'parallel':>9} {'point mass x4':>14}   "
          f"max error vs 200 substeps (state rad, sensitivity)")
    for n in SIZES:
        xs, S3 = particles(n)
        S = np.zeros((n, 6, 4))
        for substeps in (1, 2, 4):
            def run(xs=xs, S=S, substeps=substeps):
                return rigid_pendulum.step_with_sensitivity(xs, S, P, FRAME_DT, substeps)

            def serial(run=run):
                saved = rigid_pendulum.PARALLEL_MIN_PARTICLES
                rigid_pendulum.PARALLEL_MIN_PARTICLES = None
                try:
                    return run()
                finally:
                    rigid_pendulum.PARALLEL_MIN_PARTICLES = saved

            def parallel(run=run):
                saved = rigid_pendulum.PARALLEL_MIN_PARTICLES
                rigid_pendulum.PARALLEL_MIN_PARTICLES = 0
                try:
                    return run()
                finally:
                    rigid_pendulum.PARALLEL_MIN_PARTICLES = saved

            def point(xs=xs, S3=S3):
                return pendulum.step_with_sensitivity(xs, S3, THETA, FRAME_DT, SUBSTEPS)

            ser, par, pm = median_ms([serial, parallel, point], repeats)
            xe, Se = rigid_pendulum.step_with_sensitivity(x, 0.0, P, FRAME_DT, substeps)
            print(f"{n:>6} {substeps:>8} {ser:>8.3f} {par:>9.3f} {pm:>14.3f}   "
                  f"{np.abs(xe - x_ref).max():.1e}, {np.abs(Se - S_ref).max():.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--no-compile", action="store_true", help="skip the compile timings")
    parser.add_argument(
        "--busy-core", action="store_true", help="also time serial vs parallel under load"
    )
    parser.add_argument("--rigid", action="store_true", help="also time the rigid-body model")
    args = parser.parse_args()
    pendulum.warm_up()
    rigid_pendulum.warm_up()
    if args.rigid:
        rigid_table(args.repeats)
    propagation_table(args.repeats)
    parallel_table(args.repeats, busy_core=False)
    if args.busy_core:
        parallel_table(args.repeats, busy_core=True)
    preallocated_row(args.repeats)
    if not args.no_compile:
        compile_times()


if __name__ == "__main__":
    main()
