"""Fixtures shared by the hardware-path tests (the project's UR controller emulator)."""

from collections.abc import Iterator

import pytest

from drake_swing.testing.support import HOME, HOST
from drake_swing.testing.ur_emulator import DEFAULT_VERSION
from drake_swing.testing.ur_emulator_process import UrEmulatorProcess


@pytest.fixture(scope="module")
def emulator() -> Iterator[UrEmulatorProcess]:
    """One emulator per test module on the default ports (modules never run concurrently)."""
    with UrEmulatorProcess(host=HOST, q_initial=tuple(HOME)) as emu:
        yield emu


@pytest.fixture
def emu(emulator: UrEmulatorProcess) -> Iterator[UrEmulatorProcess]:
    """The module's emulator, reset to a healthy controller at the home pose."""
    emulator.resume_listening()
    emulator.clear_protective_stop()
    emulator.freeze_clock(False)
    emulator.set_controller_version(*DEFAULT_VERSION)
    emulator.call("set_q", tuple(HOME))
    yield emulator
