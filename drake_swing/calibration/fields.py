"""Checked reading of the calibration's JSON and YAML inputs: each error names the field and fix.

Shared by the manifest reader (drake_swing.calibration.chessboard) and the camera file
(drake_swing.calibration.camera_file).
"""

import math

import numpy as np


def fail(where: str, problem: str, fix: str) -> ValueError:
    return ValueError(f"{where}: {problem}; {fix}")


def mapping(node: object, where: str, required: set[str], optional: set[str]) -> dict:
    takes = ", ".join(sorted(required | optional))
    if not isinstance(node, dict):
        raise fail(where, f"must be a mapping, got {node!r}", f"give a mapping of {takes}")
    missing = sorted(required - node.keys())
    if missing:
        raise fail(where, f"is missing {', '.join(missing)}", f"it takes {takes}")
    unknown = sorted(node.keys() - required - optional)
    if unknown:
        raise fail(f"{where}.{unknown[0]}", "is unknown", f"{where} takes {takes}")
    return node


def numbers(node: object, where: str, n: int) -> np.ndarray:
    if not (isinstance(node, list) and len(node) == n and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in node)):
        raise fail(where, f"must be a list of {n} finite numbers, got {node!r}",
                    "fix the value")
    return np.array(node, float)


def integer(node: object, where: str, lo: int) -> int:
    if isinstance(node, bool) or not isinstance(node, int) or node < lo:
        raise fail(where, f"must be an integer >= {lo}, got {node!r}", "fix the value")
    return node


def positive(node: object, where: str) -> float:
    if isinstance(node, bool) or not isinstance(node, int | float) or not node > 0:
        raise fail(where, f"must be a number > 0, got {node!r}", "fix the value")
    return float(node)


def flag(node: object, where: str) -> bool:
    if not isinstance(node, bool):
        raise fail(where, f"must be true or false, got {node!r}", "fix the value")
    return node


def unique_name(node: object, where: str, taken: set[str]) -> str:
    if not isinstance(node, str) or not node or node in taken:
        raise fail(where, f"{node!r} is empty, not a string or repeated",
                    "give every camera a unique name (the scenario's camera name)")
    taken.add(node)
    return node
