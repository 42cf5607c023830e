"""Immutable values for a Context's abstract state.

Drake deep-copies abstract state and output values on every event and Context clone. The
systems of this package keep their state in frozen dataclasses that are never mutated, so a copy
can be the value itself: a frozen dataclass that derives from `ContextValue` is shared, not
copied (its arrays are read-only or never written).
"""


class ContextValue:
    """Base of a frozen value held in a Context (module docstring)."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict) -> "ContextValue":
        return self
