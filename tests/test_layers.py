"""The folders are the architecture: every import of the package points down its layers.

Layers, bottom up (README "Layout"): maths; estimation and control maths; LeafSystems and the
hardware drivers; the scenario, the camera file and the stations; the calibration solver; the
apps; the test tooling. The product never imports drake_swing.testing, and the maths layers
never import pydrake.systems.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "drake_swing"

LAYERS = [
    ("drake_swing.alarm", "drake_swing.resources", "drake_swing.yaml_schema", "drake_swing.math"),
    ("drake_swing.estimation", "drake_swing.control"),
    ("drake_swing.systems", "drake_swing.hardware"),
    ("drake_swing.scenario", "drake_swing.calibration.fields",
     "drake_swing.calibration.camera_file", "drake_swing.stations"),
    ("drake_swing.calibration",),
    ("drake_swing.apps", "drake_swing.sweeps"),
    ("drake_swing.testing",),
]
PURE = ("drake_swing.math", "drake_swing.estimation", "drake_swing.control")


def _layer(module: str) -> int:
    """The layer of `module`: its longest matching prefix decides."""
    best, rank = -1, None
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), i
    if rank is None:
        raise AssertionError(f"{module} is in no layer: add it to tests/test_layers.py LAYERS")
    return rank


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        found[name] = path
    return found


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


MODULES = _modules()


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "drake_swing"))
def test_imports_point_down(module):
    own = _layer(module)
    for name in _imports(MODULES[module]):
        if name == "drake_swing" or not name.startswith("drake_swing.") or name not in MODULES:
            continue  # `from package import module` also lists the module itself: checked too
        assert _layer(name) <= own, f"{module} (layer {own}) imports {name} ({_layer(name)})"
        if not module.startswith("drake_swing.testing"):
            assert not name.startswith("drake_swing.testing"), f"{module} imports {name}"
        if module.startswith(PURE):
            assert not name.startswith("pydrake.systems"), f"{module} imports {name}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m.startswith(PURE)))
def test_maths_never_import_the_systems_framework(module):
    assert not any(n.startswith("pydrake.systems") for n in _imports(MODULES[module]))


def test_the_hardware_world_does_not_import_the_control_diagram():
    assert "drake_swing.stations.loading_station" not in _imports(
        MODULES["drake_swing.stations.hardware_world"])


def test_a_violation_is_caught():
    # The check itself: an app imported from a system would be upward.
    assert _layer("drake_swing.apps.simulate") > _layer("drake_swing.systems.estimator")
    assert _layer("drake_swing.calibration.camera_file") < _layer("drake_swing.calibration")
