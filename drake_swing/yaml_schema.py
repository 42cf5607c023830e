"""Raw YAML checked against a dataclass schema, before Drake's `yaml_load_typed` reads it.

Drake reports an unknown field or a wrong type without the path to it. The scenario
(drake_swing.scenario) and the sweep's space file (drake_swing.sweeps.space) walk the raw YAML
first with `check_yaml`, which names the full key (`estimator.num_particles`,
`swing.amplitude_deg`) and what it takes, in one line.
"""

import math
import types
import typing
from collections.abc import Callable
from dataclasses import fields, is_dataclass

# A hook for union types a caller reads its own way (the space's distributions): given the
# node, the union's non-None members and the key, it checks the node and returns True, or
# returns False to let `check_yaml` take the first member as the schema.
UnionCheck = Callable[[object, tuple, str], bool]


def check_yaml(node: object, schema: object, key: str, label: str, root: str,
               error: type[Exception], union: UnionCheck | None = None) -> None:
    """Raises `error` naming `label` and the full key of the first node that breaks `schema`.

    `label` starts every message ("scenario key"); `root` names the empty `key`.
    """
    def fail(text: str) -> Exception:
        return error(f"{label} {text}")

    where = key or root
    origin, args = typing.get_origin(schema), typing.get_args(schema)
    if origin in (typing.Union, types.UnionType):
        if node is None and type(None) in args:
            return
        rest = tuple(a for a in args if a is not type(None))
        if union is not None and union(node, rest, key):
            return
        schema = rest[0]
        origin, args = typing.get_origin(schema), typing.get_args(schema)
    if is_dataclass(schema):
        if not isinstance(node, dict):
            raise fail(f"{where} must be a mapping, got {node!r}")
        known = {f.name: f for f in fields(schema)}
        hints = typing.get_type_hints(schema)
        for name, value in node.items():
            if name not in known:
                raise fail(f"{key + '.' if key else ''}{name} is unknown; {where} takes: "
                           f"{', '.join(known)}")
            check_yaml(value, hints[name], f"{key}.{name}" if key else name, label, root,
                       error, union)
    elif origin is list:
        if not isinstance(node, list):
            raise fail(f"{where} must be a list, got {node!r}")
        for i, item in enumerate(node):
            check_yaml(item, args[0], f"{key}[{i}]", label, root, error, union)
    elif schema is float:
        if isinstance(node, bool) or not isinstance(node, int | float):
            raise fail(f"{where} must be a number, got {node!r}")
        if not math.isfinite(node):
            raise fail(f"{where} = {node!r}: must be a finite number (YAML .inf and .nan are "
                       "not values a station can use)")
    elif schema is int:
        if isinstance(node, bool) or not isinstance(node, int):
            raise fail(f"{where} must be an integer, got {node!r}")
    elif schema is bool:
        if not isinstance(node, bool):
            raise fail(f"{where} must be true or false, got {node!r}")
    elif schema is str and not isinstance(node, str):
        raise fail(f"{where} must be a string, got {node!r}")
