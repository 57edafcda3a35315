"""Dataclass fields whose value is computed when first read: :func:`deferred` and :class:`Deferred`.

A recommendation reports figures that decide nothing (each family's
monotone limit, the ‖T‖₂ of its fastest law): a factorisation or a
Lanczos run each, which a run never reads and ``masilc check --predict``
prints.  A field declared ``name: float = deferred()`` takes either its
value or a :class:`Deferred` (a zero-argument function); the function is
called the first time the attribute is read, and its result kept, so a
reader sees the same value as if it had been computed at construction.
The field has no default (it follows the dataclass rules of a field
without one); :func:`dataclasses.replace` and the generated ``__eq__`` and
``__repr__`` read it, and so compute it (:func:`stored` gives what is held, to pass it on
uncomputed).
"""

from __future__ import annotations

__all__ = ["Deferred", "deferred", "stored"]


class Deferred:
    """A value to compute when first read: ``Deferred(function)``, ``function()`` gives it (called once,
    also when the same Deferred is handed to several objects)."""

    __slots__ = ("function", "_value", "_done")

    def __init__(self, function):
        if not callable(function):
            raise TypeError(f"Deferred: expected a function, got {type(function).__name__}")
        self.function = function
        self._done = False

    def value(self):
        """``function()``, computed on the first call and kept."""
        if not self._done:
            self._value = self.function()
            self._done = True
            self.function = None      # what it held (a scorer, a model) is released
        return self._value


class deferred:
    """A data descriptor for a (frozen) dataclass field that may hold a :class:`Deferred`."""

    def __set_name__(self, owner, name):
        self.name = name
        self.slot = f"_deferred_{name}"

    def __get__(self, obj, objtype=None):
        if obj is None:              # read from the class: the field has no default
            raise AttributeError(self.name)
        value = obj.__dict__[self.slot]
        if isinstance(value, Deferred):
            value = value.value()
            obj.__dict__[self.slot] = value
        return value

    def __set__(self, obj, value):
        obj.__dict__[self.slot] = value


def stored(obj, name: str):
    """What the deferred field ``name`` of ``obj`` holds: its value, or the :class:`Deferred` not yet computed."""
    return obj.__dict__[f"_deferred_{name}"]
