"""Where the project's models live, and the package map that resolves their package:// URLs."""

from pathlib import Path

from pydrake.multibody.parsing import PackageMap

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
PACKAGE_NAME = "drake_swing"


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
