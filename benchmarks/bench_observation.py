"""Timing of the observation kernel `drake_swing.estimation.observation.contrast` (eq. 29).

Two 1024 x 768 camera images of the trolley (drawn with cv2 from the segment model, as in
tests/test_observation.py), the real visual model (12 segments x 8 samples = 96 samples per
camera), particles spread ~1 deg around the true pose. For each N it reports the median and the
minimum wall time of `contrast` over several calls, after a warm-up call so that JIT compilation
is excluded, for the serial kernel (the default) and the prange one. Other processes on the
machine inflate the medians; the load average is printed first.

It also measures, in fresh processes with an empty numba cache, the first call (JIT compilation)
and then the first call of a second process that loads the compiled kernel from that cache
(cache=True).

    .venv/bin/python benchmarks/bench_observation.py [--repeats 30]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

from drake_swing.estimation.observation import ObservationConfig, contrast, sample_points
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.pinhole import segments_in_world
from drake_swing.math.trolley import load_geometry
from drake_swing.scenario import load_scenario
from drake_swing.stations.cameras import camera_model

SIZES = (250, 1000, 4000, 16000)
PHI_TRUE = np.radians([3.0, -2.0, 4.0])

# Runs in a fresh interpreter: time to import the module and to make the first call.
_COLD = """
import json, time
t0 = time.perf_counter()
import numpy as np
from drake_swing.estimation.observation import ObservationConfig, contrast, sample_points
from drake_swing.scenario import load_scenario
from drake_swing.stations.cameras import camera_model
from drake_swing.math.trolley import load_geometry
scenario = load_scenario()
cameras = [camera_model(c) for c in scenario.cameras]
segments = load_geometry().segments_B
images = [np.full((c.height, c.width), 200, np.uint8) for c in cameras]
t1 = time.perf_counter()
contrast(np.zeros((100, 3)), scenario.trolley.p_WP, sample_points(segments, 8), segments,
         cameras, images, ObservationConfig(parallel={parallel}))
t2 = time.perf_counter()
print(json.dumps({{"import": t1 - t0, "first_call": t2 - t1}}))
"""


def _scene():
    scenario = load_scenario()
    cameras = [camera_model(c) for c in scenario.cameras]
    segments_B = load_geometry().segments_B
    p_WP = np.array(scenario.trolley.p_WP)
    rng = np.random.default_rng(0)
    images = []
    for camera in cameras:
        image = np.full((camera.height, camera.width), 213, np.uint8)
        for p, q in camera.project(segments_in_world(rotation_xyz(PHI_TRUE), p_WP, segments_B)):
            cv2.line(image, tuple(np.round(16 * p).astype(int)),
                     tuple(np.round(16 * q).astype(int)), 25, 4, cv2.LINE_AA, shift=4)
        noisy = np.clip(image + rng.normal(0.0, 2.0, image.shape), 0, 255).astype(np.uint8)
        noisy.flags.writeable = False  # as CameraFrame delivers them
        images.append(noisy)
    return cameras, segments_B, p_WP, images


def _time(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up: compiles, or loads the cached kernel
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(np.min(times))


def _cold_start(parallel: bool) -> list[dict]:
    """First-call times of two fresh processes sharing a new, empty numba cache directory."""
    results = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", _COLD.format(parallel=parallel)],
                                 env=env, capture_output=True, text=True, check=True)
            results.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per N (>= 3)")
    parser.add_argument("--no-cold", action="store_true", help="skip the JIT/cache measurement")
    args = parser.parse_args()

    import numba

    cameras, segments_B, p_WP, images = _scene()
    points_B = sample_points(segments_B, 8)
    samples = 2 * points_B.shape[0] * points_B.shape[1]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; numba "
          f"{numba.__version__}, {numba.config.NUMBA_NUM_THREADS} threads")
    print(f"2 images {images[0].shape[1]} x {images[0].shape[0]}, {points_B.shape[0]} segments "
          f"x {points_B.shape[1]} samples, sides = 2: {samples} samples, {3 * samples} bilinear "
          f"reads per particle")
    rng = np.random.default_rng(1)
    print(f"\n{'N':>6} {'kernel':>9} {'median ms':>10} {'min ms':>8} {'ns/sample':>10}")
    for parallel in (False, True):
        config = ObservationConfig(parallel=parallel)
        for N in SIZES:
            phi = PHI_TRUE + rng.normal(0.0, np.radians(1.0), (N, 3))
            repeats = max(3, args.repeats if N <= 4000 else args.repeats // 3)
            median, best = _time(lambda phi=phi, config=config: contrast(
                phi, p_WP, points_B, segments_B, cameras, images, config), repeats)
            name = f"prange/{numba.get_num_threads()}" if parallel else "serial"
            print(f"{N:>6} {name:>9} {1e3 * median:>10.3f} {1e3 * best:>8.3f} "
                  f"{1e9 * median / (N * samples):>10.2f}")
    one = _time(lambda: contrast(PHI_TRUE[None], p_WP, points_B, segments_B, cameras, images),
                args.repeats)[0]
    stack = _time(lambda: np.stack(images), args.repeats)[0]
    print(f"\ncall overhead (N = 1): {1e3 * one:.3f} ms; np.stack of the two images, which the "
          f"kernel avoids by taking flat views: {1e3 * stack:.3f} ms")
    if not args.no_cold:
        for parallel in (False, True):
            (cold, warm) = _cold_start(parallel)
            print(f"{'prange' if parallel else 'serial'} kernel, fresh process: first call "
                  f"{cold['first_call']:.2f} s with an empty cache (JIT), "
                  f"{warm['first_call']:.2f} s in a second process (cache=True); "
                  f"imports {warm['import']:.2f} s")


if __name__ == "__main__":
    main()
