"""The checks every joint command passes, on the real UR5 and in simulation alike.

`check_command` is the one implementation: the live driver (drake_swing.hardware.ur_driver)
refuses a command that breaks it and stops the robot; the simulated robot
(drake_swing.systems.servo.UrServo) does what the controller would, a protective stop, so a
simulated run reveals every command the live one would refuse.

Limits: joint positions within [q_min, q_max]; velocity |q_cmd - q_prev| / period <= v_max;
acceleration |v_cmd - v_prev| / period <= a_max, with v_cmd the commands' finite difference. The
first command must be within `start_tolerance_rad` of the measured q and then counts as the
previous command (the controller absorbs that offset; it is no commanded motion).
"""

import math
from dataclasses import dataclass

import numpy as np

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
UR5_JOINT_SPEED_RAD_S = 3.15  # 180 deg/s, every joint of a UR5


@dataclass(frozen=True)
class CommandLimits:
    """Limits of the joint command stream; the defaults are a UR5's."""

    period_s: float = 0.008
    q_min: tuple[float, ...] = (-2 * math.pi,) * 6  # UR5: +-360 deg on every joint
    q_max: tuple[float, ...] = (2 * math.pi,) * 6
    velocity_limit_rad_s: tuple[float, ...] = (UR5_JOINT_SPEED_RAD_S,) * 6
    acceleration_limit_rad_s2: tuple[float, ...] = (30.0,) * 6
    start_tolerance_rad: float = 0.005


def _joint(i: int) -> str:
    return f"joint {i} ({JOINT_NAMES[i]})"


def check_command(q_cmd: np.ndarray, q_prev: np.ndarray | None, v_prev: np.ndarray,
                  q_measured: np.ndarray, limits: CommandLimits) -> str | None:
    """The first limit `q_cmd` violates, as a message naming joint and limit, or None."""
    if not np.all(np.isfinite(q_cmd)):
        i = int(np.flatnonzero(~np.isfinite(q_cmd))[0])
        return f"non-finite command: {_joint(i)} q_desired = {q_cmd[i]}"
    q_min, q_max = np.asarray(limits.q_min), np.asarray(limits.q_max)
    outside = np.flatnonzero((q_cmd < q_min) | (q_cmd > q_max))
    if outside.size:
        i = int(outside[0])
        return (f"position limit: {_joint(i)} commanded {q_cmd[i]:.4f} rad outside "
                f"[{q_min[i]:.4f}, {q_max[i]:.4f}] rad")
    if q_prev is None:
        offset = np.abs(q_cmd - q_measured)
        i = int(np.argmax(offset))
        if offset[i] > limits.start_tolerance_rad:
            return (f"start pose: {_joint(i)} q_desired {q_cmd[i]:.4f} rad is "
                    f"{offset[i]:.4f} rad from the measured {q_measured[i]:.4f} rad (start "
                    f"tolerance {limits.start_tolerance_rad} rad); move the robot to the start "
                    f"pose first (drake-swing run --move-home)")
        return None
    T = limits.period_s
    v = (q_cmd - q_prev) / T
    v_max = np.asarray(limits.velocity_limit_rad_s)
    over = np.flatnonzero(np.abs(v) > v_max)
    if over.size:
        i = int(over[0])
        return (f"velocity limit: {_joint(i)} commanded {v[i]:.3f} rad/s "
                f"(|dq| {abs(q_cmd[i] - q_prev[i]):.5f} rad in {T} s), limit {v_max[i]:.3f} rad/s")
    a = (v - v_prev) / T
    a_max = np.asarray(limits.acceleration_limit_rad_s2)
    over = np.flatnonzero(np.abs(a) > a_max)
    if over.size:
        i = int(over[0])
        return (f"acceleration limit: {_joint(i)} commanded {a[i]:.2f} rad/s^2, "
                f"limit {a_max[i]:.2f} rad/s^2")
    return None
