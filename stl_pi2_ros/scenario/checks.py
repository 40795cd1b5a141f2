"""Checks of single values, shared by the scenario loader and the recording's scene.

Each rule lives here once, so that a value the scenario accepts is never refused later (a
disc of radius 0 used to load and then fail inside the recorder).
"""

from __future__ import annotations

import math
from numbers import Real

from ..errors import ConfigError


def number(v, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
    """``v`` as a float if it is a finite real number (not a bool), else ``ConfigError``.

    ``positive`` requires ``v > 0``, ``nonneg`` requires ``v >= 0``.
    """
    if isinstance(v, bool) or not isinstance(v, Real):
        raise ConfigError(f"{where} = {v!r}: expected a finite number")
    try:
        f = float(v)
    except OverflowError:                   # an int too large for a float
        f = math.inf
    if not math.isfinite(f):
        raise ConfigError(f"{where} = {v!r}: expected a finite number")
    if positive and not f > 0:
        raise ConfigError(f"{where} = {v!r}: expected a number > 0")
    if nonneg and not f >= 0:
        raise ConfigError(f"{where} = {v!r}: expected a number >= 0")
    return f


def radius(v, where: str) -> float:
    """A disc's radius in metres: a finite number > 0 (a goal or obstacle of radius 0 is a
    point, which no robustness margin can be kept inside, and which cannot be drawn).
    """
    return number(v, where, positive=True)
