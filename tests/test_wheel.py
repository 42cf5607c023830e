"""The package installs as a wheel and runs from anywhere: models and scenarios are package data.

The wheel is built from the repository, installed without dependencies into a fresh virtual
environment whose dependencies are this environment's (a path entry after its own
site-packages, so the wheel's drake_swing is the one imported), and run from a directory
outside the repository.
"""

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def _run(args: list[str], cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess:
    # Without PYTHONPATH: a checkout on it would shadow the installed wheel.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                            env=env)
    assert result.returncode == 0, f"{' '.join(args)}:\n{result.stdout}\n{result.stderr}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """bin/ of a fresh environment with the wheel of this repository installed."""
    root = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation",
          "-w", str(root / "dist"), "-q"], cwd=root)
    (wheel,) = (root / "dist").glob("drake_swing-*.whl")
    env = root / "env"
    venv.create(env, with_pip=False)
    site = next((env / "lib").glob("python3*/site-packages"))
    # Dependencies from this environment, after the fresh site-packages.
    (site / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(env / "bin" / "python"), "install",
          "--no-deps", "--no-index", "-q", str(wheel)], cwd=root)
    return env / "bin"


def test_the_wheel_is_the_package_imported(installed, tmp_path):
    out = _run([str(installed / "python"), "-c",
                "import drake_swing.resources as r; print(r.__file__); print(r.MODELS_DIR)"],
               cwd=tmp_path).stdout.split()
    env = installed.parent
    assert all(Path(p).is_relative_to(env) for p in out), out


def test_world_runs_from_outside_the_repository(installed, tmp_path):
    _run([str(installed / "drake-swing"), "world", "--duration", "0.2", "--no-progress",
          "--output", str(tmp_path / "out")], cwd=tmp_path)
    summary = json.loads((tmp_path / "out" / "world_summary.json").read_text())
    assert summary["frames_captured"] >= 7  # 35 Hz over 0.2 s
    assert abs(summary["trolley_mass_kg"] - 2.793) < 1e-3


def test_diagram_runs_from_outside_the_repository(installed, tmp_path):
    _run([str(installed / "drake-swing"), "diagram", "--output", str(tmp_path / "d")],
         cwd=tmp_path)
    written = sorted(p.name for p in (tmp_path / "d").glob("*.dot"))
    assert written == sorted(p.name for p in (REPO / "diagrams").glob("*.dot"))
    for name in written:
        assert (tmp_path / "d" / name).read_text() == (REPO / "diagrams" / name).read_text()
