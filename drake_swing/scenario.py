"""The typed scenario: every physical and scene constant of a run, in one typed tree.

Drake's `hardware_sim` style: the scenario is made of the blocks' own config types
(`ServoConfig` of drake_swing.systems.servo, `CameraTimingConfig` of .camera_source,
`EstimatorConfig` and its `ObservationConfig` of .estimator and drake_swing.estimation.observation,
`CartesianFilterConfig` of .cartesian_filter, `ProgramConfig` of .trajectory_source) and the
station's own below, and their defaults are the product's values: `Scenario()` is the simulated
loading station of paper 5.1 / 5.3, and each default is the one source of its value.
`drake-swing scenario` prints the whole tree as YAML.

A run overlays, in order, optional `--scenario FILE`s and an optional `--scenario_text YAML` on
top of the defaults. Unknown keys and wrong types are rejected before Drake's loader sees them
(`drake_swing.yaml_schema.check_yaml`); `validate` rejects out-of-range values. Every error
names the offending key.
Frames in Drake monogram notation: W world (z up, floor at z = 0), P conveyor pivot, B trolley,
L load, R robot base, C camera (z forward, x right, y down), T the camera's look-at point.
"""


import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from drake_swing.estimation.dynamics import MODELS
from drake_swing.systems.camera_source import FAULT_KINDS, CameraFaultConfig, CameraTimingConfig
from drake_swing.systems.cartesian_filter import CartesianFilterConfig
from drake_swing.systems.damped_ik import DampingConfig
from drake_swing.systems.estimate_monitor import SafetyConfig
from drake_swing.systems.estimator import EstimatorConfig, with_model_defaults
from drake_swing.systems.joint_limiter import JointLimiterConfig
from drake_swing.systems.servo import ServoConfig
from drake_swing.systems.trajectory_source import ProgramConfig
from drake_swing.yaml_schema import check_yaml

RENDERERS = ("vtk", "raster")  # simulation.renderer
IK_METHODS = ("damped", "drake")  # control.differential_ik.method


@dataclass
class SimulationConfig:
    # MultibodyPlant's discrete step; also the camera trigger and poll resolution. 2 ms about
    # halves the plant's and the polls' cost against 1 ms (issue 14; README "Rendering"), with the
    # paper's experiments and the sweeps measured at both.
    time_step_s: float = 0.002
    duration_s: float = 10.0  # of `drake-swing world`
    realtime_rate: float = 0.0  # 0 = as fast as possible
    # The cameras' render engine (drake_swing.stations.scene_renderer): raster, the
    # projection-and-fill engine made for the scene, 16-35x cheaper an image, is the default: the
    # only one that keeps a dry run's two 1024 x 768 cameras in real time on 2 cores, and the
    # one the experiments and sweeps are measured with; vtk, Drake's RenderEngineVtk, is the
    # reference tests/test_scene_renderer.py holds it to (README "Rendering").
    renderer: str = "raster"


@dataclass
class LoadConfig:
    """An extra load hung on the trolley (paper Fig. 7a): a solid steel sphere at p_BL.

    No defaults: a load is given whole, e.g. `{mass_kg: 3.0, p_BL: [0.20, 0.0, -0.55]}`.
    """

    mass_kg: float = math.nan
    p_BL: list[float] = field(default_factory=list)


@dataclass
class TrolleyConfig:
    p_WP: list[float] = field(default_factory=lambda: [0.0, 0.55, 1.65])  # conveyor pivot in W
    joint_damping_N_m_s: float = 0.0  # viscous friction of the hook, each of the three axes
    load: LoadConfig | None = None
    initial_angles_deg: list[float] = field(default_factory=lambda: [4.0, -3.0, 0.0])  # phi
    initial_rates_deg_s: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class RobotConfig:
    p_WR: list[float] = field(default_factory=lambda: [0.0, -0.10, 0.50])  # on a 0.5 m pedestal
    yaw_WR_deg: float = 0.0  # UR5 base rotation about W z
    # Bore mouth at about (0.50, 0.10, 1.20), bore axis horizontal, turned 50 deg from +y
    # towards +x: outside the cylinder the trolley sweeps turning on its hook (the robot here
    # clears it at any yaw, tilted up to 10 deg about x and 30 deg about y), and with the wrist
    # away from the base's axis (the shoulder singularity) and wrist 2 at 101 deg, so following
    # the trolley's swing from here needs little joint speed (README "Safety").
    home_q_deg: list[float] = field(
        default_factory=lambda: [28.6, -80.1, -85.5, -14.4, 101.2, 0.0])
    servo: ServoConfig = field(default_factory=ServoConfig)


@dataclass
class StationCameraConfig:
    """A camera of the station: its pose (by a look-at point) and pinhole intrinsics, in
    OpenCV's pixel convention (integers at pixel centres)."""

    name: str = ""
    p_WC: list[float] = field(default_factory=list)  # optical centre in W
    p_WT: list[float] = field(default_factory=list)  # point the optical axis goes through
    width: int = 1024
    height: int = 768
    focal_px: list[float] = field(default_factory=lambda: [1100.0, 1100.0])  # fx, fy
    principal_point_px: list[float] = field(default_factory=lambda: [511.5, 383.5])  # cx, cy


def _paper_cameras() -> list[StationCameraConfig]:
    """Two cameras ~2.2 m from the trolley centre (0, 0.55, 0.95) m, 55 deg either side of the
    trolley plane's normal and 10 deg above it, so swings about x and y both move the bars."""
    return [StationCameraConfig("camera_left", [-1.774, -0.692, 1.34], [0.0, 0.55, 0.95]),
            StationCameraConfig("camera_right", [1.774, -0.692, 1.34], [0.0, 0.55, 0.95])]


@dataclass
class DifferentialIkConfig:
    """The differential IK as the loading station sets it up: "damped"
    (drake_swing.systems.damped_ik, damped least squares near singularities) or "drake"
    (Drake's DifferentialInverseKinematicsIntegrator, the exact inverse in a QP)."""

    method: str = "damped"
    joint_velocity_limit_rad_s: float = 2.0  # |q_dot| bound
    joint_centering_gain: float = 0.0  # drake: pull towards the home posture in the null space
    # damped: sigma_min of the tool's Jacobian below which the damping starts, and its most;
    # the joints' acceleration (half the UR5's 30 rad/s^2: the joint limiter passes 24)
    singular_value_threshold: float = DampingConfig.singular_value_threshold
    max_damping: float = DampingConfig.max_damping
    joint_acceleration_limit_rad_s2: float = 15.0
    # damped: the tube's roll about its bore left free (wrist 3 holds; off: damped_ik docstring)
    free_roll: bool = DampingConfig.free_roll


@dataclass
class ControlConfig:
    """The robot-rate blocks of Figure 3 (predictor, Cartesian filter, differential IK)."""

    # Predict ahead by the robot's response delay: servo delay 8 ms + lag 20 ms + one period
    # each for the filter and the IK integrator.
    predictor_lookahead_s: float = 0.044
    cartesian_filter: CartesianFilterConfig = field(default_factory=CartesianFilterConfig)
    differential_ik: DifferentialIkConfig = field(default_factory=DifferentialIkConfig)
    joint_limiter: JointLimiterConfig = field(default_factory=JointLimiterConfig)


@dataclass
class Scenario:
    random_seed: int = 0  # feeds every random source (frame timing, drops, noise, the filter)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    trolley: TrolleyConfig = field(default_factory=TrolleyConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    cameras: list[StationCameraConfig] = field(default_factory=_paper_cameras)
    camera_timing: CameraTimingConfig = field(default_factory=CameraTimingConfig)
    # Injected camera faults (drake_swing.systems.camera_source), for tests and sweeps.
    camera_faults: list[CameraFaultConfig] = field(default_factory=list)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    program: ProgramConfig = field(default_factory=ProgramConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)  # health, go / no-go, abort


def dump_scenario(scenario: Scenario) -> str:
    """The whole scenario as YAML that `load_scenario` reads back to the same scenario."""
    return yaml_dump_typed(scenario, schema=Scenario)


class ScenarioError(ValueError):
    """A scenario value is missing, of the wrong type or out of range; the message names it."""


def _load_layer(label: str, text: str, defaults: Scenario) -> Scenario:
    try:
        raw = yaml.safe_load(text)
        check_yaml({} if raw is None else raw, Scenario, "", "scenario key",
                   "the scenario root", ScenarioError)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{label}: not valid YAML: {' '.join(str(e).split())}") from e
    except RecursionError as e:
        raise ScenarioError(f"{label}: nested too deeply to be a scenario (`drake-swing "
                            f"scenario` prints the expected tree)") from e
    try:
        return yaml_load_typed(schema=Scenario, data=text or "{}", defaults=defaults)
    except (RuntimeError, ValueError) as e:
        raise ScenarioError(f"{label}: {e}") from e


def load_scenario(scenario_file: str | Path | list[str | Path] | None = None,
                  scenario_text: str | None = None) -> Scenario:
    """`Scenario()` with the file(s) then `scenario_text` overlaid, validated."""
    scenario = Scenario()
    files = [] if scenario_file is None else (
        list(scenario_file) if isinstance(scenario_file, list) else [scenario_file])
    for file in files:
        path = Path(file)
        if path.is_dir():
            raise ScenarioError(f"--scenario {path} is a directory: give a YAML scenario file")
        if not path.is_file():
            raise ScenarioError(f"--scenario {path}: no such file")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise ScenarioError(f"--scenario {path} is not UTF-8 text (byte {e.start}): give a "
                                f"YAML scenario file") from e
        except OSError as e:
            raise ScenarioError(f"--scenario {path} cannot be read ({e.strerror})") from e
        scenario = _load_layer(f"--scenario {path}", text, scenario)
    if scenario_text is not None:
        if not scenario_text.strip():
            raise ScenarioError("--scenario_text is empty: give YAML such as "
                                "\"{random_seed: 3}\", or leave the option out")
        scenario = _load_layer("--scenario_text", scenario_text, scenario)
    validate(scenario)
    return scenario


def _check(ok: bool, key: str, value: object, rule: str) -> None:
    if not ok:
        raise ScenarioError(f"scenario key {key} = {value!r}: {rule}")


def _finite(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def _vector(values: list[float], key: str, n: int) -> None:
    _check(len(values) == n and all(_finite(v) for v in values), key, values,
           f"must be a list of {n} finite numbers")


def validate(s: Scenario) -> None:
    """Raises ScenarioError naming the first missing or out-of-range key."""
    _check(isinstance(s.random_seed, int) and s.random_seed >= 0, "random_seed", s.random_seed,
           "must be an integer >= 0")
    sim = s.simulation
    _check(0 < sim.time_step_s <= 0.002, "simulation.time_step_s", sim.time_step_s,
           "must be in (0, 0.002] s: contact with the 8 mm bars needs a small step")
    _check(sim.duration_s > 0, "simulation.duration_s", sim.duration_s, "must be > 0 s")
    _check(sim.realtime_rate >= 0, "simulation.realtime_rate", sim.realtime_rate,
           "must be >= 0 (0 runs as fast as possible)")
    _check(sim.renderer in RENDERERS, "simulation.renderer", sim.renderer,
           f"must be one of {', '.join(RENDERERS)}")

    t = s.trolley
    _vector(t.p_WP, "trolley.p_WP", 3)
    _check(t.joint_damping_N_m_s >= 0, "trolley.joint_damping_N_m_s", t.joint_damping_N_m_s,
           "must be >= 0")
    _vector(t.initial_angles_deg, "trolley.initial_angles_deg", 3)
    _check(all(abs(a) <= 30 for a in t.initial_angles_deg), "trolley.initial_angles_deg",
           t.initial_angles_deg, "each angle must be within +-30 deg (the trolley is a pendulum "
           "hanging near its rest pose; the Euler convention is singular at 90 deg)")
    _vector(t.initial_rates_deg_s, "trolley.initial_rates_deg_s", 3)
    if t.load is not None:
        _check(0 < t.load.mass_kg <= 50, "trolley.load.mass_kg", t.load.mass_kg,
               "must be in (0, 50] kg, or set `load: null` for no load")
        _vector(t.load.p_BL, "trolley.load.p_BL", 3)
        _check(t.load.p_BL[2] < 0, "trolley.load.p_BL", t.load.p_BL,
               "the load must hang below the pivot (z < 0 in the trolley frame B)")

    r = s.robot
    _vector(r.p_WR, "robot.p_WR", 3)
    _check(_finite(r.yaw_WR_deg), "robot.yaw_WR_deg", r.yaw_WR_deg, "must be finite")
    _vector(r.home_q_deg, "robot.home_q_deg", 6)
    _check(all(abs(q) <= 360 for q in r.home_q_deg), "robot.home_q_deg", r.home_q_deg,
           "UR5 joints are limited to +-360 deg")
    sv = r.servo
    _check(sv.period_s > 0, "robot.servo.period_s", sv.period_s, "must be > 0 s")
    cycles = sv.delay_s / sv.period_s
    _check(sv.delay_s >= 0 and abs(cycles - round(cycles)) < 1e-9, "robot.servo.delay_s",
           sv.delay_s, f"must be >= 0 and a whole number of periods ({sv.period_s} s)")
    _check(sv.time_constant_s > 0, "robot.servo.time_constant_s", sv.time_constant_s,
           "must be > 0 s")
    _vector(sv.kp, "robot.servo.kp", 6)
    _vector(sv.kd, "robot.servo.kd", 6)
    _check(all(k > 0 for k in sv.kp + sv.kd), "robot.servo.kp/kd", sv.kp + sv.kd,
           "gains must be > 0")
    _check(sim.time_step_s <= sv.period_s, "simulation.time_step_s", sim.time_step_s,
           f"must not exceed robot.servo.period_s ({sv.period_s} s)")

    _check(len(s.cameras) >= 1, "cameras", s.cameras, "needs at least one camera")
    names = [c.name for c in s.cameras]
    _check(len(set(names)) == len(names) and all(names), "cameras[].name", names,
           "each camera needs a unique, non-empty name")
    for i, c in enumerate(s.cameras):
        key = f"cameras[{i}]"
        _vector(c.p_WC, f"{key}.p_WC", 3)
        _vector(c.p_WT, f"{key}.p_WT", 3)
        _check(math.dist(c.p_WC, c.p_WT) > 0.1, f"{key}.p_WT", c.p_WT,
               "the look-at point must be > 0.1 m from the camera p_WC")
        _check(16 <= c.width <= 8192, f"{key}.width", c.width, "must be in [16, 8192] px")
        _check(16 <= c.height <= 8192, f"{key}.height", c.height, "must be in [16, 8192] px")
        _vector(c.focal_px, f"{key}.focal_px", 2)
        _check(all(f > 0 for f in c.focal_px), f"{key}.focal_px", c.focal_px, "must be > 0 px")
        _vector(c.principal_point_px, f"{key}.principal_point_px", 2)
        cx, cy = c.principal_point_px
        _check(0 <= cx < c.width and 0 <= cy < c.height, f"{key}.principal_point_px",
               c.principal_point_px, "must lie inside the image")

    ct = s.camera_timing
    _check(0 < ct.rate_hz <= 500, "camera_timing.rate_hz", ct.rate_hz, "must be in (0, 500] Hz")
    period = 1.0 / ct.rate_hz
    _check(0 <= ct.jitter_std_s <= 0.25 * period, "camera_timing.jitter_std_s", ct.jitter_std_s,
           f"must be in [0, {0.25 * period:.4g}] s (a quarter of the frame period)")
    _check(ct.latency_mean_s >= 0, "camera_timing.latency_mean_s", ct.latency_mean_s,
           "must be >= 0 s")
    _check(ct.latency_std_s >= 0, "camera_timing.latency_std_s", ct.latency_std_s,
           "must be >= 0 s")
    _check(0 <= ct.drop_probability < 1, "camera_timing.drop_probability", ct.drop_probability,
           "must be in [0, 1)")
    _check(ct.noise_std >= 0, "camera_timing.noise_std", ct.noise_std, "must be >= 0 grey levels")
    _validate_camera_faults(s.camera_faults, names)
    _validate_estimator(s.estimator)
    unknown = [err.camera for err in s.estimator.camera_errors if err.camera not in names]
    _check(not unknown, "estimator.camera_errors[].camera", unknown,
           f"must name scenario cameras ({', '.join(names)})")
    _validate_control(s.control)
    _validate_program(s.program)
    _check_block(s.safety.validate, "safety")
    _validate_geometry(s)


def _check_block(validate: typing.Callable[[], None], key: str) -> None:
    """Runs a block's own `validate()`, naming its error under the scenario key `key`."""
    try:
        validate()
    except ValueError as e:
        raise ScenarioError(f"scenario key {key}.{e}") from e


def _validate_control(c: ControlConfig) -> None:
    k = "control."
    _check(0 <= c.predictor_lookahead_s <= 0.5, k + "predictor_lookahead_s",
           c.predictor_lookahead_s, "must be in [0, 0.5] s")
    _check_block(c.cartesian_filter.validate, k + "cartesian_filter")
    _check_block(c.joint_limiter.validate, k + "joint_limiter")
    ik = c.differential_ik
    _check(0 < ik.joint_velocity_limit_rad_s <= 3.15,
           k + "differential_ik.joint_velocity_limit_rad_s", ik.joint_velocity_limit_rad_s,
           "must be in (0, 3.15] rad/s (the UR5 limit)")
    _check(ik.joint_centering_gain >= 0, k + "differential_ik.joint_centering_gain",
           ik.joint_centering_gain, "must be >= 0")
    _check(ik.method in IK_METHODS, k + "differential_ik.method", ik.method,
           f"must be one of {', '.join(IK_METHODS)}")
    for name in ("singular_value_threshold", "max_damping"):
        value = getattr(ik, name)
        _check(_finite(value) and value >= 0, k + "differential_ik." + name, value,
               "must be >= 0")
    _check(_finite(ik.joint_acceleration_limit_rad_s2) and ik.joint_acceleration_limit_rad_s2 > 0,
           k + "differential_ik.joint_acceleration_limit_rad_s2",
           ik.joint_acceleration_limit_rad_s2, "must be > 0")


def _validate_camera_faults(faults: list[CameraFaultConfig], names: list[str]) -> None:
    for i, f in enumerate(faults):
        k = f"camera_faults[{i}]."
        _check(f.kind in FAULT_KINDS, k + "kind", f.kind,
               f"must be one of {', '.join(FAULT_KINDS)}")
        _check(f.camera == "all" or f.camera in names, k + "camera", f.camera,
               f"must be 'all' or a scenario camera ({', '.join(names)})")
        _check(_finite(f.start_s) and f.start_s >= 0, k + "start_s", f.start_s, "must be >= 0 s")
        _check(_finite(f.duration_s) and f.duration_s > 0, k + "duration_s", f.duration_s,
               "must be > 0 s")
        _check(_finite(f.delay_s) and f.delay_s >= 0, k + "delay_s", f.delay_s, "must be >= 0 s")
        _check(f.kind != "delay" or (f.camera == "all" and f.delay_s > 0), k + "delay_s",
               f.delay_s, "a delay needs camera 'all' (the cameras share one link) and "
               "delay_s > 0")


def _validate_program(p: ProgramConfig) -> None:
    k = "program."
    _check(p.start_s >= 0, k + "start_s", p.start_s, "must be >= 0 s")
    _check(bool(p.hook), k + "hook", p.hook, "must name a hook of models/trolley/trolley.yaml")
    _check(p.standoff_m > 0, k + "standoff_m", p.standoff_m, "must be > 0 m")
    _check(p.insertion_m >= 0, k + "insertion_m", p.insertion_m, "must be >= 0 m")
    for name in ("t_approach_s", "t_move_s", "t_hold_s"):
        _check(getattr(p, name) > 0, k + name, getattr(p, name), "must be > 0 s")
    _check(p.steepness > 0, k + "steepness", p.steepness, "must be > 0")
    _check(_finite(p.blend_s) and 0 <= p.blend_s <= p.t_approach_s, k + "blend_s", p.blend_s,
           "must be in [0, program.t_approach_s] s")


def _validate_estimator(e: EstimatorConfig) -> None:
    k = "estimator."
    _check(10 <= e.num_particles <= 100000, k + "num_particles", e.num_particles,
           "must be in [10, 100000]")
    _check(e.score in ("marginal", "path"), k + "score", e.score, "must be 'marginal' or 'path'")
    _check(e.model in MODELS, k + "model", e.model, f"must be one of {', '.join(MODELS)}")
    _check(all(_finite(v) for v in (e.load_fraction_min, e.load_fraction_initial,
                                    e.load_fraction_max))
           and 0 < e.load_fraction_min <= e.load_fraction_initial <= e.load_fraction_max < 1,
           k + "load_fraction_min/initial/max",
           [e.load_fraction_min, e.load_fraction_initial, e.load_fraction_max],
           "need 0 < load_fraction_min <= load_fraction_initial <= load_fraction_max < 1")
    _check(0 < e.information_forgetting <= 1, k + "information_forgetting",
           e.information_forgetting, "must be in (0, 1] (1: keep every frame)")
    resolved = with_model_defaults(e) if e.model in MODELS else e
    _check(not resolved.preconditioned or all(g > 0 for g in resolved.gain)
           and resolved.load_fraction_gain > 0, k + "gain", [resolved.gain,
                                                             resolved.load_fraction_gain],
           "must be > 0 with estimator.preconditioned (its inverse is the prior information)")
    _check(_finite(e.load_fraction_gain) and e.load_fraction_gain >= 0,
           k + "load_fraction_gain", e.load_fraction_gain, "must be >= 0 (0 fixes it)")
    _check(0 <= e.resample_threshold <= 1, k + "resample_threshold", e.resample_threshold,
           "must be in [0, 1]")
    _check(e.rk4_substeps is None or 1 <= e.rk4_substeps <= 100, k + "rk4_substeps",
           e.rk4_substeps, "must be in [1, 100] (or null: the model's own)")
    for name in ("rate_noise_deg_s", "prior_angles_std_deg", "prior_rates_std_deg_s",
                 "theta_initial", "gain", "theta_min", "theta_max"):
        if getattr(e, name) is not None:  # None: the model's own value
            _vector(getattr(e, name), k + name, 3)
    for name in ("rate_noise_deg_s", "prior_angles_std_deg", "prior_rates_std_deg_s"):
        _check(getattr(e, name) is None or all(v > 0 for v in getattr(e, name)), k + name,
               getattr(e, name), "every value must be > 0")
    _check(e.gain is None or all(g >= 0 for g in e.gain), k + "gain", e.gain,
           "must be >= 0 (0 fixes a parameter)")
    _check(0 <= e.gain_decay <= 1, k + "gain_decay", e.gain_decay,
           "must be in [0, 1] (0: constant gain, eq. 7)")
    _check(all(lo < hi for lo, hi in zip(e.theta_min, e.theta_max, strict=True))
           and e.theta_min[2] > 0, k + "theta_min/theta_max", [e.theta_min, e.theta_max],
           "need theta_min < theta_max and a positive minimum length theta_min[2]")
    _check(all(lo <= v <= hi for lo, v, hi in zip(e.theta_min, e.theta_initial, e.theta_max,
                                                   strict=True)),
           k + "theta_initial", e.theta_initial, "must lie within [theta_min, theta_max]")
    _check(_finite(e.acquisition_s) and 0 <= e.acquisition_s <= e.cutoff_s, k + "acquisition_s",
           e.acquisition_s, "must be in [0, estimator.cutoff_s] s (0: no acquisition)")
    _vector(e.acquisition_rate_noise_deg_s, k + "acquisition_rate_noise_deg_s", 3)
    _check(all(v > 0 for v in e.acquisition_rate_noise_deg_s),
           k + "acquisition_rate_noise_deg_s", e.acquisition_rate_noise_deg_s,
           "every value must be > 0")
    _check(0 <= e.init_rounds <= 20, k + "init_rounds", e.init_rounds, "must be in [0, 20]")
    _check(e.cutoff_s >= 0, k + "cutoff_s", e.cutoff_s, "must be >= 0 s")
    _check(_finite(e.theta_average_s) and e.theta_average_s >= 0, k + "theta_average_s",
           e.theta_average_s, "must be >= 0 s (0: the last iterate, the paper)")
    _check(_finite(e.dynamics_learning_s) and e.dynamics_learning_s >= 0,
           k + "dynamics_learning_s", e.dynamics_learning_s,
           "must be >= 0 s (0: theta3, theta4 frozen at the cut-off, the paper)")
    _check_block(e.observation.validate, k + "observation")
    _check(e.camera_file == "" or Path(e.camera_file).is_file(), k + "camera_file",
           e.camera_file, "must be \"\" (ideal cameras) or the file `drake-swing calibrate` wrote")
    names = [err.camera for err in e.camera_errors]
    for i, err in enumerate(e.camera_errors):
        _vector(err.p_error_m, f"{k}camera_errors[{i}].p_error_m", 3)
        _vector(err.rpy_error_deg, f"{k}camera_errors[{i}].rpy_error_deg", 3)
    _check(len(set(names)) == len(names), k + "camera_errors", names,
           "name each camera at most once")


def _validate_geometry(s: Scenario) -> None:
    """Keys that must fit the trolley model (models/trolley/trolley.yaml): the hook to load
    and the load's position, within the bars' extent plus a margin."""
    import numpy as np

    from drake_swing.math.trolley import load_geometry

    margin = 0.3  # m: a load hangs on the frame, not metres beside or below it
    geometry = load_geometry()
    hooks = [b.name for b in geometry.hooks]
    _check(s.program.hook in hooks, "program.hook", s.program.hook,
           f"must be one of the trolley's hooks: {', '.join(hooks)}")
    if s.trolley.load is not None:
        points = np.concatenate([[b.p_B, b.q_B] for b in geometry.bars])
        low, high = points.min(0) - margin, points.max(0) + margin
        p = np.asarray(s.trolley.load.p_BL, float)
        box = ", ".join(f"{'xyz'[i]} in [{low[i]:.2f}, {high[i]:.2f}]" for i in range(3))
        _check(bool(np.all((low <= p) & (p <= high))), "trolley.load.p_BL",
               s.trolley.load.p_BL, f"must be on the trolley: {box} m in B (its bars plus "
               f"{margin} m)")
