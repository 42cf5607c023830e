"""The files shipped inside the package: models (with their package.xml) and scenarios.

They are package data, found with `importlib.resources`, so an installed wheel finds its UR5,
trolley and scenarios wherever it is installed. A wheel installs unzipped, so the resources are
plain files and Drake's parsers can read them by path.
"""

from importlib.resources import files
from pathlib import Path

from pydrake.multibody.parsing import PackageMap

PACKAGE_NAME = "drake_swing"


def _directory(name: str) -> Path:
    path = Path(str(files(PACKAGE_NAME) / name))
    if not path.is_dir():
        raise FileNotFoundError(f"drake_swing resource folder {name}/ is missing from the "
                                f"installed package ({path}): reinstall drake-swing")
    return path


MODELS_DIR = _directory("models")
SCENARIOS_DIR = _directory("scenarios")


def add_package(package_map: PackageMap) -> None:
    """Registers `package://drake_swing/...` (models/package.xml) with `package_map`."""
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(MODELS_DIR / "package.xml"))


def resolve(url: str) -> Path:
    """Returns the file behind a `package://drake_swing/...` URL."""
    prefix = f"package://{PACKAGE_NAME}/"
    if not url.startswith(prefix):
        raise ValueError(f"model URL {url!r} must start with {prefix!r}")
    return MODELS_DIR / url[len(prefix) :]


def scenario_file(name: str) -> Path:
    """A scenario shipped with the package, e.g. `scenario_file("moving.yaml")`."""
    return SCENARIOS_DIR / name


def sweep_space_file(name: str) -> Path:
    """A sweep space shipped with the package, e.g. `sweep_space_file("envelope.yaml")`."""
    return SCENARIOS_DIR / "sweeps" / name
