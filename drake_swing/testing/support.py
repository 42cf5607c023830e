"""Helpers shared by the tests: small cameras, the emulator's address, a hard timeout."""

import faulthandler
import importlib.util
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import numpy as np
import yaml

from drake_swing.scenario import load_scenario


def small_cameras(width: int, height: int, count: int = 2) -> str:
    """YAML setting the first `count` scenario cameras to width x height, same field of view.

    Focal lengths scale with the width and the principal point stays on the optical axis, so
    the small cameras see exactly what the full-size ones see, with fewer pixels.
    """
    cameras = []
    for c in load_scenario().cameras[:count]:
        scale = width / c.width
        cameras.append({"name": c.name, "p_WC": c.p_WC, "p_WT": c.p_WT, "width": width,
                        "height": height, "focal_px": [f * scale for f in c.focal_px],
                        "principal_point_px": [(width - 1) / 2, (height - 1) / 2]})
    # Block style at the top, so other YAML can be appended to the text.
    return yaml.safe_dump({"cameras": cameras}, default_flow_style=None, width=10**6)


HOST = "127.0.0.1"
HOME = np.radians(load_scenario().robot.home_q_deg)


class HardTimeout(BaseException):
    """`hard_timeout`'s alarm. Not a TimeoutError (an OSError) nor any Exception: the code under
    test catches those (a socket's timeout, `except OSError` around a pipe) and would swallow
    the alarm or re-raise it as an error of its own that a `pytest.raises` could accept."""


@contextmanager
def hard_timeout(seconds: float) -> Iterator[None]:
    """HardTimeout after `seconds`; if even that cannot interrupt, kill pytest with a trace."""
    fired = []

    def on_alarm(signum: int, frame: object) -> None:
        fired.append(signum)
        raise HardTimeout(f"no result within {seconds} s: the driver or run hangs")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(seconds + 20.0, exit=True)
    try:
        yield
    except BaseException as e:
        if fired and not isinstance(e, HardTimeout):  # caught and turned into another error
            raise HardTimeout(f"no result within {seconds} s (the alarm became {e!r})") from e
        raise
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
        faulthandler.cancel_dump_traceback_later()
    if fired:  # the body ended normally, so something caught even a BaseException
        raise HardTimeout(f"no result within {seconds} s (the alarm was caught and ignored)")


def child_pids(pid: int) -> list[int]:
    """The processes whose parent is `pid` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def is_running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def load_script(path: Path) -> ModuleType:
    """A script outside the package (e.g. one of benchmarks/), imported from its file."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
