"""Where trials run: one interface, a local process pool and Ray tasks.

`Executor.run(tasks)` yields a `TrialResult` for every task as it finishes, in any order; the
driver writes each result as it arrives, so nothing here touches the output directory (a Ray
worker on another machine does not share it). Both run the same `run_trial`, which turns any
exception or the per-trial timeout into an `error` result with its message; a trial whose
worker process dies (killed, out of memory, a crash in C++) is retried once, then recorded as
`error`:

- `LocalExecutor`: a `spawn` process pool (fresh interpreters: Drake, VTK and numba state are
  not fork-safe) with one numba thread per worker, since the pool already fills the cores. At
  most `jobs` trials are in flight, so when a worker dies and the pool breaks, the trials to
  retry are exactly those submitted and not finished (the pool cannot say which one died, so
  each in-flight trial gets its retry). Workers exit if the driver disappears.
- `RayExecutor`: each trial a Ray task with num_cpus=1 and Ray's own retry of a task whose
  worker died (max_retries=1); `ray.wait` streams results back as they finish.
"""

import os
import signal
import sys
import threading
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from contextlib import nullcontext
from dataclasses import dataclass, field

from drake_swing.alarm import Alarm, alarm

MAX_ATTEMPTS = 2  # a trial whose worker dies is retried once


@dataclass
class TrialTask:
    index: int
    scenario_yaml: str  # the full scenario (yaml_dump_typed), loaded and validated by the worker
    timeout_s: float


@dataclass
class TrialResult:
    index: int
    outcome: str
    message: str = ""
    metrics: dict | None = None
    wall_time_s: float = 0.0
    attempts: int = 1
    # Which process ran it (node:pid), to trace a trial on a cluster.
    worker: str = field(default_factory=lambda: f"{os.uname().nodename}:{os.getpid()}")


ALARM_REPEAT_S = 1.0  # the timeout fires again this often until the trial has stopped


def run_trial(task: TrialTask) -> TrialResult:
    """Runs one trial's closed loop in this process; never raises for a failed trial."""
    import numba

    numba.set_num_threads(1)  # one core per trial: parallelism comes from the executor
    start = time.perf_counter()
    # The timeout interrupts the Python loop that steps the simulator (only the main thread
    # may take signals; Ray and the pool run tasks there). drake_swing.alarm: whatever the
    # trial's libraries catch, a trial past it is an error, even one that came to its end.
    timeout = (alarm(task.timeout_s, "trial exceeded its timeout", ALARM_REPEAT_S)
               if threading.current_thread() is threading.main_thread() else nullcontext())
    try:
        with timeout:
            result = _trial(task)
    except Alarm:
        result = TrialResult(task.index, "error", f"timeout: the trial ran past {task.timeout_s} s")
    result.wall_time_s = time.perf_counter() - start
    return result


def _trial(task: TrialTask) -> TrialResult:
    """The trial's result; any Exception is an `error` result naming where it was raised."""
    try:
        from dataclasses import asdict

        from drake_swing.apps.simulate import run_experiment
        from drake_swing.scenario import load_scenario
        from drake_swing.sweeps.outcomes import outcome

        scenario = load_scenario(scenario_text=task.scenario_yaml)
        metrics, _ = run_experiment(f"trial_{task.index}", scenario, None, progress=False,
                                    record_meshcat=False)
        m = asdict(metrics)
        return TrialResult(task.index, outcome(m), metrics=m)
    except Exception as e:  # a failed trial is a result, not a crash of the sweep
        where = traceback.extract_tb(e.__traceback__)[-1]
        message = (f"{type(e).__name__}: {' '.join(str(e).split())} "
                   f"(at {os.path.basename(where.filename)}:{where.lineno})")
        return TrialResult(task.index, "error", message)


def _died(task: TrialTask, attempts: int, why: str) -> TrialResult:
    return TrialResult(task.index, "error", f"worker died: {why} ({attempts} attempts)",
                       attempts=attempts)


class Executor(ABC):
    """Runs trials somewhere; `run` yields each result as it finishes."""

    @abstractmethod
    def run(self, tasks: Iterable[TrialTask]) -> Iterator[TrialResult]: ...

    @abstractmethod
    def close(self) -> None:
        """Stops whatever is still running (after Ctrl-C: the trials in flight are lost)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _orphan_watch(parent: int) -> None:
    while True:
        time.sleep(2.0)
        if os.getppid() != parent:  # the driver was killed: stop burning its cores
            os._exit(3)


def _init_worker(parent: int) -> None:
    # Ctrl-C is the driver's to handle; it then stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if "numba" not in sys.modules:  # the pool then starts one thread, not one per core
        os.environ["NUMBA_NUM_THREADS"] = "1"
    # Else numba has read it (spawn imports the parent's main module, e.g. the CLI): a new value
    # now would make its next compile raise once its threads run. run_trial's
    # numba.set_num_threads(1) keeps the trial on one core either way.
    threading.Thread(target=_orphan_watch, args=(parent,), daemon=True).start()


class LocalExecutor(Executor):
    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self._pool = None

    def _new_pool(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(os.getpid(),))

    def run(self, tasks: Iterable[TrialTask]) -> Iterator[TrialResult]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        queue = [(t, 1) for t in tasks]
        queue.reverse()  # pop() from the end: trials start in index order
        running: dict = {}
        self._pool = self._new_pool()
        while queue or running:
            while queue and len(running) < self.jobs:
                task, attempt = queue.pop()
                running[self._pool.submit(run_trial, task)] = (task, attempt)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            broken = False
            for future in done:
                task, attempt = running.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken = True
                    if attempt < MAX_ATTEMPTS:
                        queue.append((task, attempt + 1))
                    else:
                        yield _died(task, attempt, "its process ended abruptly")
                    continue
                result.attempts = attempt
                yield result
            if broken:
                # Every other in-flight trial died with the pool: each gets its retry.
                for future, (task, attempt) in running.items():
                    future.cancel()
                    if attempt < MAX_ATTEMPTS:
                        queue.append((task, attempt + 1))
                    else:
                        yield _died(task, attempt, "its pool broke")
                running.clear()
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
        self._pool.shutdown()
        self._pool = None

    def close(self) -> None:
        if self._pool is None:
            return
        # The pool has no public way to stop a running task; its processes are ours to end.
        processes = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.terminate()
        for p in processes:
            p.join(timeout=10)
        self._pool = None


class RayExecutor(Executor):
    """Trials as Ray tasks on the cluster at `address` ("auto", "HOST:PORT"), or "local":
    a Ray runtime started here with `jobs` CPUs. Every node needs drake-swing installed."""

    def __init__(self, address: str, jobs: int) -> None:
        import ray

        self._ray = ray
        if not ray.is_initialized():
            # No runtime_env: setting one up costs seconds per worker; run_trial itself sets
            # one numba thread, and the nodes run the drake-swing installed on them.
            if address == "local":
                # Ray starts its workers at niceness 15: on a machine shared with other work
                # the trials would crawl (10x slower here). They are this runtime's only job.
                os.environ.setdefault("RAY_worker_niceness", "0")
                ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        self._remote = ray.remote(num_cpus=1, max_retries=MAX_ATTEMPTS - 1,
                                  retry_exceptions=False)(run_trial)
        self._pending: dict = {}

    def run(self, tasks: Iterable[TrialTask]) -> Iterator[TrialResult]:
        ray = self._ray
        self._pending = {self._remote.remote(t): t for t in tasks}
        while self._pending:
            done, _ = ray.wait(list(self._pending), num_returns=1)
            for ref in done:
                task = self._pending.pop(ref)
                try:
                    yield ray.get(ref)
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.RayTaskError, ray.exceptions.RaySystemError) as e:
                    yield _died(task, MAX_ATTEMPTS, " ".join(str(e).split())[:300])

    def close(self) -> None:
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending = {}
        self._ray.shutdown()
