"""Helpers shared by the tests: small cameras, the emulator's address, a hard timeout."""

import faulthandler
import importlib.util
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import numpy as np
import yaml

from drake_swing.alarm import alarm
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


@contextmanager
def hard_timeout(seconds: float) -> Iterator[None]:
    """drake_swing.alarm.Alarm after `seconds`, which nothing the code under test catches hides;
    if even that cannot interrupt, kill pytest with a trace."""
    faulthandler.dump_traceback_later(seconds + 20.0, exit=True)
    try:
        with alarm(seconds, f"no result within {seconds} s: the driver or run hangs"):
            yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def wait_catching(catch: type[BaseException], seconds: float, times: int | None = None) -> None:
    """Sleeps `seconds` in short steps, catching `catch` (the code under an alarm that swallows
    it: a socket's `except TimeoutError`, tqdm's `except Exception`), at most `times` times
    (None: always)."""
    caught = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            time.sleep(0.01)
        except catch:
            caught += 1
            if times is not None and caught > times:
                raise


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
