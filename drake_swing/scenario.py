"""The typed scenario: every physical and scene constant of a run, loaded from YAML.

The numbers live in `examples/station.yaml`, which must set every field (it is loaded with
`allow_schema_with_no_yaml=False`); the dataclasses below only declare names, types and units, so
there is one place for each constant. A run overlays, in order, an optional `--scenario FILE` and
an optional `--scenario_text YAML` on top of that base, as Drake's `hardware_sim` does. Unknown
keys and wrong types are rejected by `pydrake.common.yaml`; `validate` rejects out-of-range
values. Every error names the offending key.

Placeholders: a float field not set anywhere stays NaN and a list stays empty, and `validate`
reports it as unset rather than running with an invented value.
"""


import math
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from drake_swing import resources

BASE_SCENARIO = resources.scenario_file("station.yaml")

NAN = math.nan


@dataclass
class SimulationConfig:
    time_step_s: float = NAN  # MultibodyPlant discrete step; also the camera trigger resolution
    duration_s: float = NAN
    realtime_rate: float = NAN  # 0 = as fast as possible


@dataclass
class LoadConfig:
    """An extra load hung on the trolley (paper Fig. 7a): a solid steel sphere at p_BL."""

    mass_kg: float = NAN
    p_BL: list[float] = field(default_factory=list)


@dataclass
class TrolleyConfig:
    p_WP: list[float] = field(default_factory=list)  # conveyor pivot in W
    joint_damping_N_m_s: float = NAN  # viscous friction of the hook, each of the three axes
    load: LoadConfig | None = None
    initial_angles_deg: list[float] = field(default_factory=list)  # phi_x, phi_y, phi_z
    initial_rates_deg_s: list[float] = field(default_factory=list)


@dataclass
class ServoConfig:
    """The UR controller under servoJ, seen from the command stream (drake_swing.systems.servo)."""

    period_s: float = NAN  # command period (UR5 CB3: 0.008 s)
    delay_s: float = NAN  # transport delay, a whole number of periods
    time_constant_s: float = NAN  # first-order lag of the joint response
    kp: list[float] = field(default_factory=list)  # joint PD gains of the simulated drives
    kd: list[float] = field(default_factory=list)


@dataclass
class RobotConfig:
    p_WR: list[float] = field(default_factory=list)  # UR5 base position in W
    yaw_WR_deg: float = NAN  # UR5 base rotation about W z
    home_q_deg: list[float] = field(default_factory=list)
    servo: ServoConfig = field(default_factory=ServoConfig)


@dataclass
class CameraConfig:
    name: str = ""
    p_WC: list[float] = field(default_factory=list)  # optical centre in W
    p_WT: list[float] = field(default_factory=list)  # point the optical axis goes through
    width: int = 0
    height: int = 0
    focal_px: list[float] = field(default_factory=list)  # fx, fy
    principal_point_px: list[float] = field(default_factory=list)  # cx, cy


@dataclass
class CameraTimingConfig:
    """The dynamics of visual sensing (paper section 1), shared by the synchronised cameras."""

    rate_hz: float = NAN
    jitter_std_s: float = NAN  # std of each frame interval around 1 / rate_hz
    latency_mean_s: float = NAN  # acquisition to delivery (exposure readout + transfer)
    latency_std_s: float = NAN
    drop_probability: float = NAN  # per camera and frame
    noise_std: float = NAN  # additive Gaussian image noise, grey levels (0-255)


@dataclass
class CameraErrorConfig:
    """A calibration error: the estimator's model of camera `camera` moved off the true camera.

    The model's optical centre is shifted by p_error_m (in W) and its frame turned by
    rpy_error_deg (roll, pitch, yaw about the camera's own axes: R_WC' = R_WC R(rpy)).
    """

    camera: str = ""
    p_error_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_error_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class EstimatorConfig:
    """The particle-filter state and parameter estimator (drake_swing.systems.estimator)."""

    num_particles: int = 0
    score: str = ""  # "marginal": the O(N^2) score of eq. 10; "path": the O(N) one
    resample_threshold: float = NAN  # resample when ESS < threshold * N
    rk4_substeps: int = 0  # per frame, for F_d and its sensitivity
    rate_noise_deg_s: list[float] = field(default_factory=list)  # sigma_a over 1/35 s, eq. 16
    prior_angles_std_deg: list[float] = field(default_factory=list)  # first-frame search
    prior_rates_std_deg_s: list[float] = field(default_factory=list)
    init_rounds: int = -1  # annealed search rounds on the first frame
    theta_initial: list[float] = field(default_factory=list)  # theta1 deg, theta2 deg, theta3 m
    gain: list[float] = field(default_factory=list)  # diag of Gamma (eq. 7, 8): rad^2, rad^2, m^2
    gain_decay: float = NAN  # Gamma_k = Gamma k^-decay (0: the paper's constant gain)
    theta_min: list[float] = field(default_factory=list)  # deg, deg, m
    theta_max: list[float] = field(default_factory=list)
    cutoff_s: float = NAN  # theta is frozen for frames acquired after this time (eq. 7)
    lambda_px: float = NAN  # eq. 29
    samples_per_segment: int = 0
    sides: int = 0  # 1: eq. 29 as printed, 2: symmetric (drake_swing.estimation.observation)
    temperature: float = NAN  # grey levels^2: log g = contrast score / temperature
    contrast_cap_grey: float = NAN  # robust cap on each image difference
    blur_px: int = -1  # box blur of each image before scoring (0: none; odd pixels)
    camera_file: str = "-"  # calibration from `drake-swing calibrate` ("": the ideal cameras)
    # Errors applied to the estimator's camera models (the ideal ones or camera_file's), e.g.
    # to test robustness to a calibration 1 mm / 0.05 deg off; empty: none.
    camera_errors: list[CameraErrorConfig] = field(default_factory=list)


@dataclass
class ControlConfig:
    """The robot-rate blocks of Figure 3 (predictor, Cartesian filter, differential IK)."""

    predictor_lookahead_s: float = NAN  # predict ahead by the robot's response delay
    filter_max_velocity: list[float] = field(default_factory=list)  # m/s, rad/s
    filter_max_acceleration: list[float] = field(default_factory=list)  # m/s^2, rad/s^2
    filter_max_jerk: list[float] = field(default_factory=list)  # m/s^3, rad/s^3
    filter_position_gain: float = NAN  # 1/s
    ik_joint_velocity_limit_rad_s: float = NAN  # |q_dot| bound of differential IK
    ik_joint_centering_gain: float = NAN  # pull towards the home posture in the null space


@dataclass
class ProgramConfig:
    """The robot program of Figure 6 (drake_swing.systems.trajectory_source)."""

    start_s: float = NAN  # step 2: tracking starts (t = 0 of eq. 36)
    hook: str = ""  # which loading hook of models/trolley/trolley.yaml
    standoff_m: float = NAN  # T1: bore mouth this far in front of the hook tip
    insertion_m: float = NAN  # T2: hook this deep in the bore
    t_approach_s: float = NAN  # step 3 (paper: 15 s)
    t_move_s: float = NAN  # eq. 36 (paper: 5 s)
    t_hold_s: float = NAN  # eq. 36 (paper: 5 s)
    steepness: float = NAN  # k of the logistic beta (eq. 34)


@dataclass
class Scenario:
    random_seed: int = 0
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    trolley: TrolleyConfig = field(default_factory=TrolleyConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    cameras: list[CameraConfig] = field(default_factory=list)
    camera_timing: CameraTimingConfig = field(default_factory=CameraTimingConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    program: ProgramConfig = field(default_factory=ProgramConfig)


class ScenarioError(ValueError):
    """A scenario value is missing, of the wrong type or out of range; the message names it."""


def _check_yaml(node: object, schema: object, key: str) -> None:
    """Names the full key of an unknown field or a value of the wrong type, before Drake loads."""
    where = key or "the scenario root"
    origin, args = typing.get_origin(schema), typing.get_args(schema)
    if origin in (typing.Union, types.UnionType):
        if node is None and type(None) in args:
            return
        schema = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(schema), typing.get_args(schema)
    if is_dataclass(schema):
        if not isinstance(node, dict):
            raise ScenarioError(f"scenario key {where} must be a mapping, got {node!r}")
        known = {f.name: f.type for f in fields(schema)}
        for name, value in node.items():
            if name not in known:
                raise ScenarioError(f"scenario key {key + '.' if key else ''}{name} is unknown; "
                                    f"{where} takes: {', '.join(known)}")
            _check_yaml(value, known[name], f"{key}.{name}" if key else name)
    elif origin is list:
        if not isinstance(node, list):
            raise ScenarioError(f"scenario key {where} must be a list, got {node!r}")
        for i, item in enumerate(node):
            _check_yaml(item, args[0], f"{key}[{i}]")
    elif schema is float:
        if isinstance(node, bool) or not isinstance(node, int | float):
            raise ScenarioError(f"scenario key {where} must be a number, got {node!r}")
    elif schema is int:
        if isinstance(node, bool) or not isinstance(node, int):
            raise ScenarioError(f"scenario key {where} must be an integer, got {node!r}")
    elif schema is str and not isinstance(node, str):
        raise ScenarioError(f"scenario key {where} must be a string, got {node!r}")


def _load_layer(label: str, text: str, defaults: Scenario | None) -> Scenario:
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{label}: not valid YAML: {e}") from e
    _check_yaml({} if raw is None else raw, Scenario, "")
    try:
        if defaults is None:
            return yaml_load_typed(schema=Scenario, data=text, allow_schema_with_no_yaml=False)
        return yaml_load_typed(schema=Scenario, data=text or "{}", defaults=defaults)
    except (RuntimeError, ValueError) as e:
        raise ScenarioError(f"{label}: {e}") from e


def load_scenario(
    scenario_file: str | Path | list[str | Path] | None = None,
    scenario_text: str | None = None,
    base: str | Path = BASE_SCENARIO,
) -> Scenario:
    """Loads `base`, overlays the file(s) then `scenario_text`, validates, and returns it."""
    scenario = _load_layer(f"base scenario {Path(base).name}", Path(base).read_text(), None)
    files = [] if scenario_file is None else (
        list(scenario_file) if isinstance(scenario_file, list) else [scenario_file])
    for file in files:
        path = Path(file)
        if not path.is_file():
            raise ScenarioError(f"--scenario {path}: no such file")
        scenario = _load_layer(f"--scenario {path}", path.read_text(), scenario)
    if scenario_text:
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


def _unset(obj: object, prefix: str) -> None:
    """Rejects NaN floats (fields nobody set), walking nested configs."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}.{f.name}" if prefix else f.name
        if isinstance(value, float) and math.isnan(value):
            raise ScenarioError(f"scenario key {key} is not set: give it a value in the scenario")
        if is_dataclass(value):
            _unset(value, key)


def validate(s: Scenario) -> None:
    """Raises ScenarioError naming the first missing or out-of-range key."""
    _unset(s, "")
    _check(isinstance(s.random_seed, int) and s.random_seed >= 0, "random_seed", s.random_seed,
           "must be an integer >= 0")
    sim = s.simulation
    _check(0 < sim.time_step_s <= 0.002, "simulation.time_step_s", sim.time_step_s,
           "must be in (0, 0.002] s: contact with the 8 mm bars needs a small step")
    _check(sim.duration_s > 0, "simulation.duration_s", sim.duration_s, "must be > 0 s")
    _check(sim.realtime_rate >= 0, "simulation.realtime_rate", sim.realtime_rate,
           "must be >= 0 (0 runs as fast as possible)")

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
    _validate_estimator(s.estimator)
    unknown = [err.camera for err in s.estimator.camera_errors if err.camera not in names]
    _check(not unknown, "estimator.camera_errors[].camera", unknown,
           f"must name scenario cameras ({', '.join(names)})")
    _validate_control(s.control)
    _validate_program(s.program)


def _validate_control(c: ControlConfig) -> None:
    k = "control."
    _check(0 <= c.predictor_lookahead_s <= 0.5, k + "predictor_lookahead_s",
           c.predictor_lookahead_s, "must be in [0, 0.5] s")
    for name in ("filter_max_velocity", "filter_max_acceleration", "filter_max_jerk"):
        values = getattr(c, name)
        _check(len(values) == 2 and all(_finite(v) and v > 0 for v in values), k + name, values,
               "needs two values > 0: [translation, rotation]")
    _check(c.filter_position_gain > 0, k + "filter_position_gain", c.filter_position_gain,
           "must be > 0 1/s")
    _check(0 < c.ik_joint_velocity_limit_rad_s <= 3.15, k + "ik_joint_velocity_limit_rad_s",
           c.ik_joint_velocity_limit_rad_s, "must be in (0, 3.15] rad/s (the UR5 limit)")
    _check(c.ik_joint_centering_gain >= 0, k + "ik_joint_centering_gain",
           c.ik_joint_centering_gain, "must be >= 0")


def _validate_program(p: ProgramConfig) -> None:
    k = "program."
    _check(p.start_s >= 0, k + "start_s", p.start_s, "must be >= 0 s")
    _check(bool(p.hook), k + "hook", p.hook, "must name a hook of models/trolley/trolley.yaml")
    _check(p.standoff_m > 0, k + "standoff_m", p.standoff_m, "must be > 0 m")
    _check(p.insertion_m >= 0, k + "insertion_m", p.insertion_m, "must be >= 0 m")
    for name in ("t_approach_s", "t_move_s", "t_hold_s"):
        _check(getattr(p, name) > 0, k + name, getattr(p, name), "must be > 0 s")
    _check(p.steepness > 0, k + "steepness", p.steepness, "must be > 0")


def _validate_estimator(e: EstimatorConfig) -> None:
    k = "estimator."
    _check(10 <= e.num_particles <= 100000, k + "num_particles", e.num_particles,
           "must be in [10, 100000]")
    _check(e.score in ("marginal", "path"), k + "score", e.score, "must be 'marginal' or 'path'")
    _check(0 <= e.resample_threshold <= 1, k + "resample_threshold", e.resample_threshold,
           "must be in [0, 1]")
    _check(1 <= e.rk4_substeps <= 100, k + "rk4_substeps", e.rk4_substeps, "must be in [1, 100]")
    for name in ("rate_noise_deg_s", "prior_angles_std_deg", "prior_rates_std_deg_s",
                 "theta_initial", "gain", "theta_min", "theta_max"):
        _vector(getattr(e, name), k + name, 3)
    for name in ("rate_noise_deg_s", "prior_angles_std_deg", "prior_rates_std_deg_s"):
        _check(all(v > 0 for v in getattr(e, name)), k + name, getattr(e, name),
               "every value must be > 0")
    _check(all(g >= 0 for g in e.gain), k + "gain", e.gain, "must be >= 0 (0 fixes a parameter)")
    _check(0 <= e.gain_decay <= 1, k + "gain_decay", e.gain_decay,
           "must be in [0, 1] (0: constant gain, eq. 7)")
    _check(all(lo < hi for lo, hi in zip(e.theta_min, e.theta_max, strict=True))
           and e.theta_min[2] > 0, k + "theta_min/theta_max", [e.theta_min, e.theta_max],
           "need theta_min < theta_max and a positive minimum length theta_min[2]")
    _check(all(lo <= v <= hi for lo, v, hi in zip(e.theta_min, e.theta_initial, e.theta_max,
                                                   strict=True)),
           k + "theta_initial", e.theta_initial, "must lie within [theta_min, theta_max]")
    _check(0 <= e.init_rounds <= 20, k + "init_rounds", e.init_rounds, "must be in [0, 20]")
    _check(e.cutoff_s >= 0, k + "cutoff_s", e.cutoff_s, "must be >= 0 s")
    _check(0 < e.lambda_px <= 50, k + "lambda_px", e.lambda_px, "must be in (0, 50] px")
    _check(1 <= e.samples_per_segment <= 64, k + "samples_per_segment", e.samples_per_segment,
           "must be in [1, 64]")
    _check(e.sides in (1, 2), k + "sides", e.sides, "must be 1 or 2")
    _check(e.temperature > 0, k + "temperature", e.temperature, "must be > 0 grey levels^2")
    _check(0 < e.contrast_cap_grey <= 255, k + "contrast_cap_grey", e.contrast_cap_grey,
           "must be in (0, 255] grey levels")
    _check(e.camera_file == "" or Path(e.camera_file).is_file(), k + "camera_file",
           e.camera_file, "must be \"\" (ideal cameras) or the file `drake-swing calibrate` wrote")
    names = [err.camera for err in e.camera_errors]
    for i, err in enumerate(e.camera_errors):
        _vector(err.p_error_m, f"{k}camera_errors[{i}].p_error_m", 3)
        _vector(err.rpy_error_deg, f"{k}camera_errors[{i}].rpy_error_deg", 3)
    _check(len(set(names)) == len(names), k + "camera_errors", names,
           "name each camera at most once")
    _check(e.blur_px in (0, 1) or (1 < e.blur_px <= 15 and e.blur_px % 2 == 1), k + "blur_px",
           e.blur_px, "must be 0 (none) or an odd number of pixels up to 15")
