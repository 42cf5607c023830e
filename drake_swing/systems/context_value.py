"""Immutable values for a Context's abstract state.

Drake deep-copies abstract state and output values on every event and Context clone. The
systems of this package keep their state in frozen dataclasses that are never mutated, so a copy
can be the value itself: a frozen dataclass that derives from `ContextValue` is shared, not
copied (its arrays are read-only or never written).

An update event whose new value is the old one itself returns `EventStatus.DidNothing()`
(`write_if_changed`): Drake then leaves the state unwritten, so the outputs and caches that
depend on it stay valid. Most of the plant-rate polls change nothing (issue 14).
"""

from pydrake.systems.framework import AbstractStateIndex, EventStatus, State


class ContextValue:
    """Base of a frozen value held in a Context (module docstring)."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict) -> "ContextValue":
        return self


def write_if_changed(state: State, index: AbstractStateIndex, before: ContextValue,
                     after: ContextValue) -> EventStatus:
    """An unrestricted update's end: `after` into abstract state `index` unless it is `before`
    itself (module docstring)."""
    if after is before:
        return EventStatus.DidNothing()
    state.get_mutable_abstract_state(index).set_value(after)
    return EventStatus.Succeeded()
