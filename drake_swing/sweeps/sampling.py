"""Trial K's scenario: a pure function of (seed, K), the space and the base scenario.

Each trial has its own Drake RandomGenerator, seeded from numpy's SeedSequence of
(seed, STREAM, K): trials are independent of each other and of how many there are, so trial 7
is the same whether the sweep has 10 trials or 1000, runs in any order, or is resumed. The
trial's scenario gets its own random_seed from the same sequence (camera noise, frame drops and
the particle filter's draws then differ between trials too).

Draws happen in a fixed order (load, swing, damping, camera timing, calibration, camera
fault), so changing one part of the space file does not reshuffle the others unless it adds
draws before them.
"""

import copy
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.schema import Gaussian, Uniform
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_swing.math.trolley import TrolleyGeometry, load_geometry, load_mass_properties
from drake_swing.scenario import LoadConfig, Scenario
from drake_swing.sweeps.space import (
    CameraFaultSpace,
    Distribution,
    LoadSpace,
    SpaceError,
    SweepSpace,
)
from drake_swing.systems.camera_source import CameraFaultConfig
from drake_swing.systems.estimator import CameraErrorConfig

STREAM = 0x5EEB  # keeps the sweep's stream apart from the scenario's own random_seed streams
_MAX_REJECTIONS = 10000


@dataclass
class Trial:
    index: int
    scenario: Scenario
    values: dict  # every sampled (or derived) value, flat, for trials.csv


def _draw(d: Distribution, g: RandomGenerator) -> float:
    return float(d) if isinstance(d, int | float) else float(d.Sample(g))


def _unit(g: RandomGenerator) -> float:
    return float(Uniform(0.0, 1.0).Sample(g))


def _direction(g: RandomGenerator) -> np.ndarray:
    """A direction uniformly distributed on the unit sphere (normalized Gaussian vector)."""
    v = np.array([Gaussian(0.0, 1.0).Sample(g) for _ in range(3)])
    return v / max(np.linalg.norm(v), 1e-12)


def load_point(space: LoadSpace, geometry: TrolleyGeometry, hook_name: str,
               g: RandomGenerator) -> tuple[str, np.ndarray]:
    """A point of the trolley structure where a part can hang: (bar or hook name, p_B)."""
    target = geometry.hook(hook_name)
    others = [h for h in geometry.hooks if h.name != target.name]
    if others and _unit(g) < space.hook_probability:
        hook = others[min(int(_unit(g) * len(others)), len(others) - 1)]
        return hook.name, hook.p_B + _unit(g) * (hook.q_B - hook.p_B)
    bars = [b for b in geometry.bars if not b.hook]
    lengths = np.array([b.length for b in bars])
    for _ in range(_MAX_REJECTIONS):
        s = _unit(g) * lengths.sum()
        i = min(int(np.searchsorted(np.cumsum(lengths), s, side="right")), len(bars) - 1)
        bar = bars[i]
        along = (s - (np.cumsum(lengths)[i] - lengths[i])) / lengths[i]
        p = bar.p_B + min(max(along, 0.0), 1.0) * (bar.q_B - bar.p_B)
        if np.linalg.norm(p - target.p_B) >= space.keep_clear_m:
            return bar.name, p
    raise SpaceError(f"space key load.keep_clear_m = {space.keep_clear_m}: leaves no room on the "
                     "trolley's bars; make it smaller")


def _xyz(prefix: str, v: np.ndarray | list[float], digits: int = 6) -> dict:
    return {f"{prefix}.{a}": round(float(x), digits) for a, x in zip("xyz", v, strict=False)}


def sample_trial(space: SweepSpace, base: Scenario, seed: int, index: int) -> Trial:
    """Trial `index` of the sweep with `seed`: `base` with the space's values drawn."""
    state = np.random.SeedSequence([seed, STREAM, index]).generate_state(2)
    g = RandomGenerator(int(state[0]))
    s = copy.deepcopy(base)
    s.random_seed = int(state[1])
    values: dict = {"trial": index, "random_seed": s.random_seed}
    geometry = load_geometry()

    if space.load is not None:
        mass = _draw(space.load.mass_kg, g)
        if mass > 0:
            where, p = load_point(space.load, geometry, s.program.hook, g)
            s.trolley.load = LoadConfig(mass_kg=round(mass, 6),
                                        p_BL=[round(float(x), 6) for x in p])
        else:
            s.trolley.load = None
    load = s.trolley.load
    values["load_mass_kg"] = load.mass_kg if load else 0.0
    values["load_on"] = where if space.load is not None and load else ("scenario" if load else "")
    values.update(_xyz("load_p_BL", load.p_BL) if load else
                  {f"load_p_BL.{a}": None for a in "xyz"})

    mp = geometry.mass_properties()
    if load is not None:
        mp = mp.combined(load_mass_properties(load.mass_kg, np.array(load.p_BL),
                                              geometry.density))
    rest = np.degrees(mp.equilibrium_angles())
    values.update(_xyz("rest_tilt_deg", rest))
    if space.swing is not None:
        sw = space.swing
        amplitude, direction = _draw(sw.amplitude_deg, g), _draw(sw.direction_deg, g)
        psi = math.radians(direction)
        angles = [rest[0] + amplitude * math.cos(psi), rest[1] + amplitude * math.sin(psi),
                  _draw(sw.yaw_deg, g)]
        s.trolley.initial_angles_deg = [round(a, 6) for a in angles]
        s.trolley.initial_rates_deg_s = [round(_draw(d, g), 6) for d in sw.rates_deg_s]
        values["swing_direction_deg"] = round(direction % 360.0, 4)
    deviation = np.array(s.trolley.initial_angles_deg[:2]) - rest
    values["swing_amplitude_deg"] = round(float(np.linalg.norm(deviation)), 6)
    values.update(_xyz("initial_angles_deg", s.trolley.initial_angles_deg))
    values.update(_xyz("initial_rates_deg_s", s.trolley.initial_rates_deg_s))

    if space.joint_damping_N_m_s is not None:
        s.trolley.joint_damping_N_m_s = round(_draw(space.joint_damping_N_m_s, g), 9)
    values["joint_damping_N_m_s"] = s.trolley.joint_damping_N_m_s

    for name in ("latency_mean_s", "latency_std_s", "jitter_std_s", "drop_probability",
                 "noise_std"):
        d = getattr(space.camera_timing, name)
        if d is not None:
            setattr(s.camera_timing, name, round(_draw(d, g), 9))
        values[f"camera_timing.{name}"] = getattr(s.camera_timing, name)

    if space.calibration is not None:
        c = space.calibration
        errors = []
        for name in c.cameras or [cam.name for cam in s.cameras]:
            p_error = _draw(c.position_error_m, g) * _direction(g)
            angle = math.radians(_draw(c.rotation_error_deg, g))
            R = RotationMatrix(AngleAxis(angle, _direction(g)))
            rpy = np.degrees(RollPitchYaw(R).vector())
            errors.append(CameraErrorConfig(camera=name,
                                            p_error_m=[round(float(x), 9) for x in p_error],
                                            rpy_error_deg=[round(float(x), 9) for x in rpy]))
            values[f"calibration.{name}.p_error_mm"] = round(float(np.linalg.norm(p_error)) * 1e3,
                                                             6)
            values[f"calibration.{name}.rotation_error_deg"] = round(math.degrees(angle), 6)
        s.estimator.camera_errors = errors

    if space.camera_fault is not None:
        fault = _camera_fault(space.camera_fault, [cam.name for cam in s.cameras], g)
        s.camera_faults = [*s.camera_faults, fault]
        values.update({f"fault.{k}": getattr(fault, k)
                       for k in ("camera", "kind", "start_s", "duration_s", "delay_s")})
    return Trial(index, s, values)


def _choice(options: list[str], g: RandomGenerator) -> str:
    return options[min(int(_unit(g) * len(options)), len(options) - 1)]


def _camera_fault(f: CameraFaultSpace, names: list[str], g: RandomGenerator
                  ) -> CameraFaultConfig:
    unknown = [c for c in f.cameras if c != "all" and c not in names]
    if unknown:
        raise SpaceError(f"space key camera_fault.cameras = {f.cameras}: {unknown[0]} is not a "
                         f"camera of the scenario; use 'all' or {', '.join(names)}")
    camera, kind = _choice(f.cameras, g), _choice(f.kinds, g)
    start, duration, delay = (round(_draw(d, g), 6) for d in (f.start_s, f.duration_s, f.delay_s))
    return CameraFaultConfig(camera=camera, start_s=start, duration_s=duration, kind=kind,
                             delay_s=delay if kind == "delay" else 0.0)
