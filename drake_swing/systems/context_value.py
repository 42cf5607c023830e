"""Immutable values for a Context's abstract state.

Drake deep-copies abstract state and output values on every event and Context clone. The
systems of this package keep their state in frozen dataclasses that are never mutated, so a copy
can be the value itself: a frozen dataclass that derives from `ContextValue` is shared, not
copied (its arrays are read-only or never written).

An update event whose new value is the old one itself returns `EventStatus.DidNothing()`
(`write_if_changed`). Drake leaves the state unwritten, and the outputs and caches that depend on
it valid, only when every unrestricted update of that time did nothing: in the simulated station
MultibodyPlant's own step is one, and succeeds every step, so there the caches are recomputed
anyway (README "Rendering", session 17). The status still says what the poll did.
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
