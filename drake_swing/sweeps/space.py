"""The sweep's space file: which scenario keys vary, and how.

A space file is YAML read with `pydrake.common.yaml.yaml_load_typed` into `SweepSpace`. Each
varying value is a Drake stochastic schema type (`pydrake.common.schema`), written with its YAML
tag, or a plain number for a fixed value:

    !Uniform {min: 0.0, max: 10.0}      !Gaussian {mean: 0.0, stddev: 1.0}
    !UniformDiscrete {values: [1, 2]}   !Deterministic {value: 3.0}    2.5

Using Drake's own types means the file reads like Drake's stochastic configs and sampling uses
Drake's RandomGenerator. Drake reports an unknown field without its path, so `check_yaml`
walks the raw YAML first and names the full key (e.g. `swing.amplitude_deg`) and the fix, as
drake_swing.scenario does; `validate` then checks the values. Every error is a `SpaceError`
(a ScenarioError, so the command line prints it as one line).
"""

import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydrake.common.schema import Deterministic, Gaussian, Uniform, UniformDiscrete
from pydrake.common.yaml import yaml_load_typed

from drake_swing import resources
from drake_swing.scenario import ScenarioError
from drake_swing.systems.camera_source import FAULT_KINDS
from drake_swing.yaml_schema import check_yaml

# A scalar distribution, as Drake's DistributionVariant: a float is deterministic.
Distribution = float | Deterministic | Gaussian | Uniform | UniformDiscrete
DISTRIBUTIONS = {"Deterministic": Deterministic, "Gaussian": Gaussian, "Uniform": Uniform,
                 "UniformDiscrete": UniformDiscrete}
_FORMS = ("a number, !Uniform {min, max}, !Gaussian {mean, stddev}, "
          "!UniformDiscrete {values: [...]} or !Deterministic {value}")


class SpaceError(ScenarioError):
    """The space file is malformed or out of range; the message names the key and the fix."""


@dataclass
class SwingSpace:
    """The initial swing about the trolley's rest tilt (which depends on the sampled load).

    The tilt is moved by `amplitude_deg` in the direction `direction_deg` of the (phi_x, phi_y)
    plane (0: about x, 90: about y), so the amplitude bounds the swing in any direction; the yaw
    twist phi_z and the three initial rates are sampled on their own.
    """

    amplitude_deg: Distribution = 0.0
    direction_deg: Distribution = field(default_factory=lambda: Uniform(0.0, 360.0))
    yaw_deg: Distribution = 0.0
    rates_deg_s: list[Distribution] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class LoadSpace:
    """A part hung on the trolley: on a hook or on a bar (drake_swing.math.trolley geometry).

    The load's centre is a point of the structure: with probability `hook_probability` a point
    on a loading hook other than the program's, otherwise a point uniformly distributed over the
    total length of the frame's bars, never within `keep_clear_m` of the root of the program's
    hook (the robot loads there). A sampled mass <= 0 means no load.
    """

    mass_kg: Distribution = 0.0
    hook_probability: float = 0.0
    keep_clear_m: float = 0.1


@dataclass
class CameraTimingSpace:
    """camera_timing keys; a key left out keeps the scenario's value."""

    latency_mean_s: Distribution | None = None
    latency_std_s: Distribution | None = None
    jitter_std_s: Distribution | None = None
    drop_probability: Distribution | None = None
    noise_std: Distribution | None = None


@dataclass
class CalibrationSpace:
    """estimator.camera_errors: each camera's model moved off the true camera.

    Per camera, a position error of sampled magnitude in a uniformly random direction and a
    rotation error of sampled angle about a uniformly random axis (as roll-pitch-yaw).
    """

    position_error_m: Distribution = 0.0
    rotation_error_deg: Distribution = 0.0
    cameras: list[str] = field(default_factory=list)  # empty: every scenario camera


@dataclass
class CameraFaultSpace:
    """One camera fault per trial (drake_swing.systems.camera_source.CameraFaultConfig).

    The camera and the kind are chosen uniformly from their lists ("all": every camera); the
    start, duration and extra delay (kind "delay") are drawn. Appended to the scenario's own
    camera_faults.
    """

    cameras: list[str] = field(default_factory=lambda: ["all"])
    kinds: list[str] = field(default_factory=lambda: ["blackout"])
    start_s: Distribution = 0.0
    duration_s: Distribution = 2.0
    delay_s: Distribution = 0.0


@dataclass
class SweepSpace:
    # Another space file this one starts from (relative to this file, or shipped, as
    # `scenarios`); the keys given here replace its values.
    extends: str = ""
    # Overlays on the base scenario, in order: a scenario shipped with the package
    # ("moving.yaml") or a path relative to the space file; then scenario_text.
    scenarios: list[str] = field(default_factory=list)
    scenario_text: str = ""
    swing: SwingSpace | None = None  # None: the scenario's initial angles and rates
    load: LoadSpace | None = None  # None: the scenario's load
    joint_damping_N_m_s: Distribution | None = None
    camera_timing: CameraTimingSpace = field(default_factory=CameraTimingSpace)
    calibration: CalibrationSpace | None = None
    camera_fault: CameraFaultSpace | None = None
    trial_timeout_s: float = 3600.0  # wall clock per trial; past it the trial is an `error`


class _Tagged:
    """A YAML node with a `!Tag`, kept for `check_yaml` (yaml.safe_load rejects tags)."""

    def __init__(self, tag: str, value: object) -> None:
        self.tag, self.value = tag, value


class _Loader(yaml.SafeLoader):
    pass


def _tagged(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> _Tagged:
    if isinstance(node, yaml.MappingNode):
        return _Tagged(suffix, loader.construct_mapping(node, deep=True))
    if isinstance(node, yaml.SequenceNode):
        return _Tagged(suffix, loader.construct_sequence(node, deep=True))
    return _Tagged(suffix, loader.construct_scalar(node))


_Loader.add_multi_constructor("!", _tagged)


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _check_distribution(node: object, key: str) -> None:
    if _is_number(node):
        return
    if not isinstance(node, _Tagged) or node.tag not in DISTRIBUTIONS:
        got = f"!{node.tag}" if isinstance(node, _Tagged) else repr(node)
        raise SpaceError(f"space key {key} = {got}: must be {_FORMS}")
    names = [f.name for f in DISTRIBUTIONS[node.tag].__fields__]
    if not isinstance(node.value, dict) or set(node.value) != set(names):
        raise SpaceError(f"space key {key}: !{node.tag} takes exactly {{{', '.join(names)}}}, "
                         f"got {node.value!r}")
    for name, value in node.value.items():
        ok = (all(_is_number(v) for v in value) and value) if name == "values" and isinstance(
            value, list) else _is_number(value)
        if not ok:
            raise SpaceError(f"space key {key}.{name} = {value!r}: must be "
                             f"{'a non-empty list of numbers' if name == 'values' else 'a number'}")


def _distribution_union(node: object, members: tuple, key: str) -> bool:
    """check_yaml's hook: a Distribution is read by `_check_distribution`."""
    if set(members) != set(typing.get_args(Distribution)):
        return False
    _check_distribution(node, key)
    return True


def _check(ok: bool, key: str, value: object, rule: str) -> None:
    if not ok:
        raise SpaceError(f"space key {key} = {value!r}: {rule}")


def bounds(d: Distribution) -> tuple[float, float]:
    """The range a distribution samples from (a Gaussian: +-inf unless its stddev is 0)."""
    if isinstance(d, int | float):
        return float(d), float(d)
    if isinstance(d, Deterministic):
        return d.value, d.value
    if isinstance(d, Uniform):
        return d.min, d.max
    if isinstance(d, UniformDiscrete):
        return min(d.values), max(d.values)
    spread = math.inf if d.stddev > 0 else 0.0
    return d.mean - spread, d.mean + spread


def _check_distribution_values(d: Distribution | None, key: str, lo: float = -math.inf,
                               hi: float = math.inf, rule: str = "") -> None:
    if d is None:
        return
    if isinstance(d, Uniform):
        _check(d.min <= d.max, key, f"!Uniform {{min: {d.min}, max: {d.max}}}",
               "needs min <= max")
    if isinstance(d, Gaussian):
        _check(d.stddev >= 0, key + ".stddev", d.stddev, "must be >= 0")
    low, high = bounds(d)
    _check(lo <= low and high <= hi, key, (low, high),
           rule or f"samples must lie in [{lo}, {hi}]: narrow the distribution")


def validate(space: SweepSpace, directory: Path) -> None:
    """Rejects values that could only fail later, naming the key."""
    for i, name in enumerate(space.scenarios):
        _check(scenario_path(name, directory).is_file(), f"scenarios[{i}]", name,
               "no such file: name a scenario shipped with drake-swing (e.g. moving.yaml) or a "
               "path relative to the space file")
    _check(space.trial_timeout_s > 0, "trial_timeout_s", space.trial_timeout_s, "must be > 0 s")
    if space.swing is not None:
        s = space.swing
        _check_distribution_values(s.amplitude_deg, "swing.amplitude_deg", 0.0, 30.0,
                                   "must sample in [0, 30] deg (a bounded Uniform, not a Gaussian)")
        _check_distribution_values(s.direction_deg, "swing.direction_deg")
        _check_distribution_values(s.yaw_deg, "swing.yaw_deg", -30.0, 30.0)
        _check(len(s.rates_deg_s) == 3, "swing.rates_deg_s", s.rates_deg_s,
               "needs three distributions (about x, y, z)")
        for i, d in enumerate(s.rates_deg_s):
            _check_distribution_values(d, f"swing.rates_deg_s[{i}]")
    if space.load is not None:
        ld = space.load
        _check_distribution_values(ld.mass_kg, "load.mass_kg", -math.inf, 50.0,
                                   "must sample at most 50 kg (<= 0: no load)")
        _check(0 <= ld.hook_probability <= 1, "load.hook_probability", ld.hook_probability,
               "must be in [0, 1]")
        _check(ld.keep_clear_m >= 0, "load.keep_clear_m", ld.keep_clear_m, "must be >= 0 m")
    _check_distribution_values(space.joint_damping_N_m_s, "joint_damping_N_m_s", 0.0)
    ct = space.camera_timing
    for name in ("latency_mean_s", "latency_std_s", "jitter_std_s", "noise_std"):
        _check_distribution_values(getattr(ct, name), f"camera_timing.{name}", 0.0, math.inf,
                                   "must sample values >= 0 (a bounded Uniform, not a Gaussian)")
    _check_distribution_values(ct.drop_probability, "camera_timing.drop_probability", 0.0,
                               0.999, "must sample in [0, 1)")
    if space.calibration is not None:
        c = space.calibration
        _check_distribution_values(c.position_error_m, "calibration.position_error_m", 0.0)
        _check_distribution_values(c.rotation_error_deg, "calibration.rotation_error_deg", 0.0)
    if space.camera_fault is not None:
        _validate_camera_fault(space.camera_fault)


def _validate_camera_fault(f: CameraFaultSpace) -> None:
    k = "camera_fault."
    _check(bool(f.cameras), k + "cameras", f.cameras, "needs at least one camera name or 'all'")
    _check(bool(f.kinds) and all(kind in FAULT_KINDS for kind in f.kinds), k + "kinds", f.kinds,
           f"needs one or more of {', '.join(FAULT_KINDS)}")
    _check_distribution_values(f.start_s, k + "start_s", 0.0, math.inf,
                               "must sample values >= 0 s (a bounded Uniform, not a Gaussian)")
    _check_distribution_values(f.duration_s, k + "duration_s", 1e-9, math.inf,
                               "must sample values > 0 s (a bounded Uniform, not a Gaussian)")
    _check_distribution_values(f.delay_s, k + "delay_s", 0.0, math.inf,
                               "must sample values >= 0 s (a bounded Uniform, not a Gaussian)")


def scenario_path(name: str, directory: Path, shipped=None) -> Path:
    """A `scenarios` entry: relative to the space file if it exists there, else shipped."""
    local = directory / name
    return local if local.is_file() else (shipped or resources.scenario_file)(name)


def load_space(path: str | Path, _chain: tuple[Path, ...] = ()) -> SweepSpace:
    """Reads, checks and returns the space file at `path` (SpaceError naming the key).

    A file that `extends` another starts from that file's space (read the same way, its
    `scenarios` resolved against its own directory); the keys it gives replace those values.
    """
    path = Path(path)
    if not path.is_file():
        where = f"extends in {_chain[-1]}" if _chain else "--space"
        raise SpaceError(f"{where} {path}: no such file")
    text = path.read_text()
    try:
        raw = yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader with tags kept)
    except yaml.YAMLError as e:
        raise SpaceError(f"--space {path}: not valid YAML: {' '.join(str(e).split())}") from e
    raw = {} if raw is None else raw
    check_yaml(raw, SweepSpace, "", "space key", "the space file root", SpaceError,
               _distribution_union)
    base = _extended(raw.get("extends", ""), path, _chain)
    try:
        space = yaml_load_typed(schema=SweepSpace, data=text or "{}",
                                **({"defaults": base} if base is not None else {}))
    except (RuntimeError, ValueError) as e:
        raise SpaceError(f"--space {path}: {' '.join(str(e).split())}") from e
    if base is not None and "scenarios" not in raw:
        space.scenarios = base.scenarios
    space.extends = ""  # resolved: the space holds every value now
    validate(space, path.parent)
    return space


def _extended(name: str, path: Path, chain: tuple[Path, ...]) -> SweepSpace | None:
    """The space `path` extends (None: none), its scenarios made independent of its folder."""
    if not name:
        return None
    base_path = scenario_path(name, path.parent, resources.sweep_space_file)
    if base_path.resolve() in {p.resolve() for p in (*chain, path)}:
        raise SpaceError(f"space key extends = {name!r} in {path}: the files extend each other")
    base = load_space(base_path, (*chain, path))
    base.scenarios = [str(scenario_path(n, base_path.parent)) for n in base.scenarios]
    return base
