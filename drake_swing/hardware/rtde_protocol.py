"""RTDE wire format (Universal Robots Real-Time Data Exchange, protocol version 2).

Every packet is ``uint16 size`` (whole packet, header included) + ``uint8 type`` + payload, all
big-endian. The variable table below gives each recipe variable its RTDE type and the first
controller version (CB3 3.x line, e-Series 5.x line) that serves it; a variable the emulated
version does not serve is answered ``NOT_FOUND`` like a real controller does.
"""

import re
import struct
from collections.abc import Sequence

HEADER = struct.Struct(">HB")

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

NOT_FOUND = "NOT_FOUND"
IN_USE = "IN_USE"

# RTDE type name -> struct format of one value (BOOL travels as one byte).
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}
VECTOR_LENGTHS = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}

Version = tuple[int, int]
_ALWAYS: Version = (0, 0)
_NEVER: Version = (99, 0)

# name -> (type, first CB3 version, first e-Series version).
_OUTPUTS: dict[str, tuple[str, Version, Version]] = {
    "timestamp": ("DOUBLE", _ALWAYS, _ALWAYS),
    "target_q": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "target_qd": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "target_qdd": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "target_current": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "target_moment": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_q": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_qd": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_qdd": ("VECTOR6D", _NEVER, (5, 0)),
    "actual_current": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_current_as_torque": ("VECTOR6D", _NEVER, (5, 23)),
    "actual_current_window": ("VECTOR6D", _NEVER, (5, 0)),
    "actual_moment": ("VECTOR6D", _NEVER, (5, 0)),
    "joint_control_output": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_TCP_pose": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_TCP_speed": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_TCP_force": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "target_TCP_pose": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "target_TCP_speed": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_digital_input_bits": ("UINT64", _ALWAYS, _ALWAYS),
    "joint_temperatures": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_execution_time": ("DOUBLE", _ALWAYS, _ALWAYS),
    "robot_mode": ("INT32", _ALWAYS, _ALWAYS),
    "joint_mode": ("VECTOR6INT32", _ALWAYS, _ALWAYS),
    "safety_mode": ("INT32", _ALWAYS, _ALWAYS),
    "safety_status": ("INT32", (3, 10), (5, 4)),
    "actual_tool_accelerometer": ("VECTOR3D", _ALWAYS, _ALWAYS),
    "speed_scaling": ("DOUBLE", _ALWAYS, _ALWAYS),
    "target_speed_fraction": ("DOUBLE", _ALWAYS, _ALWAYS),
    "actual_momentum": ("DOUBLE", _ALWAYS, _ALWAYS),
    "actual_main_voltage": ("DOUBLE", _ALWAYS, _ALWAYS),
    "actual_robot_voltage": ("DOUBLE", _ALWAYS, _ALWAYS),
    "actual_robot_current": ("DOUBLE", _ALWAYS, _ALWAYS),
    "actual_joint_voltage": ("VECTOR6D", _ALWAYS, _ALWAYS),
    "actual_digital_output_bits": ("UINT64", _ALWAYS, _ALWAYS),
    "runtime_state": ("UINT32", _ALWAYS, _ALWAYS),
    "elbow_position": ("VECTOR3D", (3, 5), _ALWAYS),
    "elbow_velocity": ("VECTOR3D", (3, 5), _ALWAYS),
    "robot_status_bits": ("UINT32", (3, 4), _ALWAYS),
    "safety_status_bits": ("UINT32", (3, 4), _ALWAYS),
    "analog_io_types": ("UINT32", (3, 4), _ALWAYS),
    "standard_analog_input0": ("DOUBLE", (3, 4), _ALWAYS),
    "standard_analog_input1": ("DOUBLE", (3, 4), _ALWAYS),
    "standard_analog_output0": ("DOUBLE", (3, 4), _ALWAYS),
    "standard_analog_output1": ("DOUBLE", (3, 4), _ALWAYS),
    "io_current": ("DOUBLE", (3, 4), _ALWAYS),
    "euromap67_input_bits": ("UINT32", (3, 4), _ALWAYS),
    "euromap67_output_bits": ("UINT32", (3, 4), _ALWAYS),
    "euromap67_24V_voltage": ("DOUBLE", (3, 4), _ALWAYS),
    "euromap67_24V_current": ("DOUBLE", (3, 4), _ALWAYS),
    "tool_mode": ("UINT32", (3, 4), _ALWAYS),
    "tool_analog_input_types": ("UINT32", (3, 4), _ALWAYS),
    "tool_analog_input0": ("DOUBLE", (3, 4), _ALWAYS),
    "tool_analog_input1": ("DOUBLE", (3, 4), _ALWAYS),
    "tool_output_voltage": ("INT32", (3, 4), _ALWAYS),
    "tool_output_current": ("DOUBLE", (3, 4), _ALWAYS),
    "tool_temperature": ("DOUBLE", (3, 4), _ALWAYS),
    "tcp_force_scalar": ("DOUBLE", (3, 4), _ALWAYS),
    "output_bit_registers0_to_31": ("UINT32", (3, 4), _ALWAYS),
    "output_bit_registers32_to_63": ("UINT32", (3, 4), _ALWAYS),
    "input_bit_registers0_to_31": ("UINT32", (3, 4), _ALWAYS),
    "input_bit_registers32_to_63": ("UINT32", (3, 4), _ALWAYS),
    "tool_output_mode": ("UINT8", _NEVER, (5, 2)),
    "tool_digital_output0_mode": ("UINT8", _NEVER, (5, 2)),
    "tool_digital_output1_mode": ("UINT8", _NEVER, (5, 2)),
    "payload": ("DOUBLE", (3, 11), (5, 5)),
    "payload_cog": ("VECTOR3D", (3, 11), (5, 5)),
    "payload_inertia": ("VECTOR6D", (3, 15), (5, 10)),
    "script_control_line": ("UINT32", (3, 14), (5, 8)),
    "ft_raw_wrench": ("VECTOR6D", _NEVER, (5, 9)),
    "joint_position_deviation_ratio": ("DOUBLE", _NEVER, (5, 10)),
    "collision_detection_ratio": ("DOUBLE", _NEVER, (5, 10)),
    "time_scale_source": ("UINT32", _NEVER, (5, 10)),
}

_INPUTS: dict[str, tuple[str, Version, Version]] = {
    "speed_slider_mask": ("UINT32", _ALWAYS, _ALWAYS),
    "speed_slider_fraction": ("DOUBLE", _ALWAYS, _ALWAYS),
    "standard_digital_output_mask": ("UINT8", _ALWAYS, _ALWAYS),
    "standard_digital_output": ("UINT8", _ALWAYS, _ALWAYS),
    "configurable_digital_output_mask": ("UINT8", _ALWAYS, _ALWAYS),
    "configurable_digital_output": ("UINT8", _ALWAYS, _ALWAYS),
    "tool_digital_output_mask": ("UINT8", _ALWAYS, _ALWAYS),
    "tool_digital_output": ("UINT8", _ALWAYS, _ALWAYS),
    "standard_analog_output_mask": ("UINT8", _ALWAYS, _ALWAYS),
    "standard_analog_output_type": ("UINT8", _ALWAYS, _ALWAYS),
    "standard_analog_output_0": ("DOUBLE", _ALWAYS, _ALWAYS),
    "standard_analog_output_1": ("DOUBLE", _ALWAYS, _ALWAYS),
    "input_bit_registers0_to_31": ("UINT32", (3, 4), _ALWAYS),
    "input_bit_registers32_to_63": ("UINT32", (3, 4), _ALWAYS),
    "external_force_torque": ("VECTOR6D", (3, 3), _ALWAYS),
}

# General purpose registers: 0..23 since 3.4, 24..47 since 3.9 / 5.3; bit registers 64..127.
_REGISTER_RE = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def _available(version: Version, cb3_min: Version, eseries_min: Version) -> bool:
    return version >= (eseries_min if version[0] >= 5 else cb3_min)


def _register_type(name: str, version: Version) -> str | None:
    match = _REGISTER_RE.match(name)
    if match is None:
        return None
    kind, index = match.group(2), int(match.group(3))
    if kind == "bit":
        return "BOOL" if 64 <= index <= 127 else None
    if index > 47:
        return None
    if index >= 24 and not _available(version, (3, 9), (5, 3)):
        return None
    if not _available(version, (3, 4), _ALWAYS):
        return None
    return _REGISTER_TYPES[kind]


def output_type(name: str, version: Version) -> str | None:
    """RTDE type of output variable `name` on controller `version`, None if not served."""
    entry = _OUTPUTS.get(name)
    if entry is not None:
        return entry[0] if _available(version, entry[1], entry[2]) else None
    return _register_type(name, version)


def input_type(name: str, version: Version) -> str | None:
    """RTDE type of writable input variable `name`, None if the controller does not take it."""
    entry = _INPUTS.get(name)
    if entry is not None:
        return entry[0] if _available(version, entry[1], entry[2]) else None
    if name.startswith("input_"):
        return _register_type(name, version)
    return None


def zero_value(rtde_type: str) -> object:
    """The value a variable of `rtde_type` holds before anything wrote it."""
    if rtde_type in VECTOR_LENGTHS:
        return (0,) * VECTOR_LENGTHS[rtde_type]
    return False if rtde_type == "BOOL" else 0


def recipe_struct(types: Sequence[str]) -> struct.Struct:
    """Struct packing the values of a recipe's variables (recipe id byte excluded)."""
    return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in types))


def flatten(types: Sequence[str], values: Sequence[object]) -> list[object]:
    """Flattens vector values so that `recipe_struct(types).pack(*flat)` works."""
    flat: list[object] = []
    for rtde_type, value in zip(types, values, strict=True):
        if rtde_type in VECTOR_LENGTHS:
            flat.extend(value)  # type: ignore[arg-type]
        else:
            flat.append(value)
    return flat


def unflatten(types: Sequence[str], flat: Sequence[object]) -> list[object]:
    """Inverse of `flatten`: groups unpacked scalars back into per-variable values."""
    values: list[object] = []
    pos = 0
    for rtde_type in types:
        n = VECTOR_LENGTHS.get(rtde_type, 1)
        values.append(tuple(flat[pos : pos + n]) if n > 1 else flat[pos])
        pos += n
    return values


def packet(packet_type: int, payload: bytes = b"") -> bytes:
    """A complete RTDE packet of `packet_type` around `payload`."""
    return HEADER.pack(HEADER.size + len(payload), packet_type) + payload
