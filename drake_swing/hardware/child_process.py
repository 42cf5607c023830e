"""Child processes of the package: a module started with ``python -m``, and how one ended.

The ur_rtde client (drake_swing.hardware.ur_client_process) and the simulated camera rig
(drake_swing.stations.camera_rig) run as ``python -m MODULE ARGS`` children with the file
descriptors they are given. They start in a session of their own, so no terminal signal
reaches them (the parent decides when they end), and with this package on their PYTHONPATH, so
they import the same code as the parent from a checkout or a wheel.
"""

import os
import subprocess
import sys
from pathlib import Path
from typing import IO

_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def start_module(module: str, args: list[str], pass_fds: tuple[int, ...],
                 stderr: IO | None = None) -> subprocess.Popen:
    """``python -m module args`` with `pass_fds` inherited, in a session of its own."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [_PACKAGE_ROOT] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return subprocess.Popen([sys.executable, "-m", module, *args], pass_fds=pass_fds,
                            stdin=subprocess.DEVNULL, env=env, stderr=stderr,
                            start_new_session=True)


def how_it_ended(process: subprocess.Popen, timeout_s: float) -> str:
    """"exit code N", "killed by signal N", or "still running" after `timeout_s`."""
    try:
        code = process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return "still running"
    return f"killed by signal {-code}" if code < 0 else f"exit code {code}"
