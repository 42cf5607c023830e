"""Fixtures shared by the hardware-path tests (the project's UR controller emulator).

DRAKE_SWING_BUSY_CORES=N keeps N cores busy with a plain spin loop in other processes for the
whole session (each bounded to an hour, so it stops by itself), to test that the live path
keeps real time on a loaded machine (README "Failing safe"):

    DRAKE_SWING_BUSY_CORES=1 .venv/bin/python -m pytest tests/test_run.py tests/test_ur_driver.py

`make test` runs the tests on two pytest-xdist workers (`--dist loadgroup`), a module's tests
on one worker so that its module fixtures (closed-loop runs, rendered experiments) run once;
a module fixture's parameters split it (each fault of tests/test_safety.py is a run). The
modules that talk to the emulator all need 127.0.0.1:30004 (ur_rtde 1.6.5 connects to no
other port), and some assert that nothing listens there, so they are one group. Before the
workers start, the estimator's kernels are compiled once (`pytest_configure`).
"""

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

from drake_swing.estimation.warm_up import all_kernels
from drake_swing.stations import scene_renderer
from drake_swing.testing.support import HOME, HOST
from drake_swing.testing.ur_emulator import DEFAULT_VERSION
from drake_swing.testing.ur_emulator_process import EMULATOR_RT_PRIORITY, UrEmulatorProcess

_LOOPBACK_MODULES = ("test_fault_matrix", "test_run", "test_ur_driver", "test_ur_emulator")

_SPIN = "import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"


def pytest_configure(config: pytest.Config) -> None:
    """Compile the estimator's and the renderer's kernels before any xdist worker starts; the
    workers load them from numba's cache (drake_swing.estimation.warm_up)."""
    if not hasattr(config, "workerinput"):
        all_kernels()
        scene_renderer.warm_up()


def _xdist_group(item: pytest.Item) -> str:
    """The worker group of a test: its module, or its module and the parameters of the
    module fixtures it uses; the emulator's modules share one."""
    module = item.module.__name__.rsplit(".", 1)[-1]
    if module in _LOOPBACK_MODULES:
        return "loopback_ur_ports"
    callspec = getattr(item, "callspec", None)
    fixtures = item._fixtureinfo.name2fixturedefs
    shared = sorted(f"{name}={value}" for name, value in (callspec.params if callspec else {}
                                                           ).items()
                    if name in fixtures and fixtures[name][-1].scope != "function")
    # No "]" in a group: xdist takes a node id's "@group" suffix only after its last "]".
    return ":".join([module, *shared]).replace("[", "(").replace("]", ")")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Each test's xdist group (see the module docstring)."""
    for item in items:
        if getattr(item, "module", None) is not None:
            item.add_marker(pytest.mark.xdist_group(_xdist_group(item)))


@pytest.fixture(scope="session", autouse=True)
def busy_cores() -> Iterator[int]:
    """N spinning processes (DRAKE_SWING_BUSY_CORES, default 0) for the whole session."""
    n = int(os.environ.get("DRAKE_SWING_BUSY_CORES", "0") or 0)
    spinners = [subprocess.Popen([sys.executable, "-c", _SPIN.format(seconds=3600)])
                for _ in range(n)]
    try:
        yield n
    finally:
        for p in spinners:
            p.kill()
            p.wait()


@pytest.fixture(scope="module")
def emulator() -> Iterator[UrEmulatorProcess]:
    """One emulator per test module on the default ports (modules never run concurrently)."""
    with UrEmulatorProcess(host=HOST, q_initial=tuple(HOME), rt_priority=EMULATOR_RT_PRIORITY
                           ) as emu:
        yield emu


@pytest.fixture
def emu(emulator: UrEmulatorProcess) -> Iterator[UrEmulatorProcess]:
    """The module's emulator, reset to a healthy controller at the home pose."""
    emulator.resume_listening()
    emulator.clear_protective_stop()
    emulator.clear_emergency_stop()
    emulator.freeze_clock(False)
    emulator.set_controller_version(*DEFAULT_VERSION)
    emulator.call("set_q", tuple(HOME))
    yield emulator
