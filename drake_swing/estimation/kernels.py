"""What the compiled (numba) kernels of the estimator share: argument layout and threading.

- `kernel_array`: every kernel takes C-contiguous, aligned, writeable float64 arrays, so it has
  one numba signature (a read-only, strided or float32 input would compile, and cache, another
  specialisation); other inputs are copied.
- `use_parallel`: the one rule for taking a kernel's prange variant: numba has more than one
  thread (`numba.set_num_threads`) and, where a kernel's work per particle is small, the cloud
  has at least `min_particles`. Processes that share the cores with others should run with one
  numba thread (a parallel call can wait for a descheduled worker,
  benchmarks/bench_pendulum.py --busy-core); the main job does, one per experiment process.
"""

import numba
import numpy as np


def kernel_array(a: np.ndarray) -> np.ndarray:
    """`a` as the kernels take it (module docstring): a view if it already is, else a copy."""
    return np.require(a, np.float64, "CAW")


def use_parallel(n_particles: int = 0, min_particles: int = 0) -> bool:
    """True when the prange variant of a kernel should run (module docstring)."""
    return numba.get_num_threads() > 1 and n_particles >= min_particles
