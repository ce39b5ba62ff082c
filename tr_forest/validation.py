"""Value checks shared by the constructors and the recipes: one place, one message format.

Every check raises ``ValueError("<name> must be <what is allowed>, got <value>")`` and returns the value in its
canonical type. Nothing is coerced silently: a bool is not a number, a string is not a list of seeds, a float is
not an int (``1.7`` seeds nothing), NaN and infinity are refused unless allowed.

    >>> check_int("frames_per_batch", 0, low=1)
    Traceback (most recent call last):
    ...
    ValueError: frames_per_batch must be an int >= 1, got 0
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence


def _fail(name: str, allowed: str, value) -> ValueError:
    return ValueError(f"{name} must be {allowed}, got {value!r}")


def _range_text(low, high, low_open: bool = False, high_open: bool = False) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low}"
    if high is not None:
        return f"{'<' if high_open else '<='} {high}"
    return ""


def is_int(value) -> bool:
    """True for ints (Python, numpy), False for bools and everything else."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_int(name: str, value, low: int | None = None, high: int | None = None) -> int:
    """An int within [low, high]; refuses bools, floats (even 3.0) and strings."""
    allowed = f"an int {_range_text(low, high)}".rstrip()
    if not is_int(value):
        raise _fail(name, allowed, value)
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        raise _fail(name, allowed, value)
    return value


def check_float(name: str, value, low: float | None = None, high: float | None = None, *, low_open: bool = False,
                high_open: bool = False, finite: bool = True) -> float:
    """A real number (ints welcome, bools and strings not) within the range; NaN is always refused, infinity
    unless ``finite=False``."""
    allowed = " ".join(filter(None, ["a finite number" if finite else "a number",
                                     _range_text(low, high, low_open, high_open)]))
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise _fail(name, allowed, value)
    value = float(value)
    if math.isnan(value) or (finite and math.isinf(value)):
        raise _fail(name, allowed, value)
    if low is not None and (value < low or (low_open and value == low)):
        raise _fail(name, allowed, value)
    if high is not None and (value > high or (high_open and value == high)):
        raise _fail(name, allowed, value)
    return value


def check_probability(name: str, value) -> float:
    return check_float(name, value, 0.0, 1.0)


def check_bool(name: str, value) -> bool:
    """A real bool (numpy's included); 0/1 and "true" are refused so a typo cannot flip a switch."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise _fail(name, "a bool (true or false)", value)


def check_choice(name: str, value, choices: Sequence) -> object:
    if isinstance(value, bool) or value not in choices:
        raise _fail(name, "one of " + ", ".join(repr(c) for c in choices), value)
    return value


def check_seeds(name: str, value, allow_none: bool = True) -> list[int] | None:
    """None (when allowed), one non-negative int, or a non-empty sequence of them (a list, tuple, range, numpy
    array); a string is not a sequence of seeds ("12" is not [1, 2]) and neither is a bool."""
    allowed = "a non-negative int or a non-empty list of non-negative ints" + (" (or null)" if allow_none else "")
    if value is None and allow_none:
        return None
    if is_int(value):
        seeds = [value]
    elif isinstance(value, (str, bytes)) or not _is_sequence(value):
        raise _fail(name, allowed, value)
    else:
        seeds = list(value)
        if not seeds:
            raise _fail(name, allowed, value)
    for s in seeds:
        if not is_int(s) or s < 0:
            raise _fail(name, allowed, value)
    return [int(s) for s in seeds]


def _is_sequence(value) -> bool:
    if isinstance(value, Sequence):
        return True
    # numpy arrays and OmegaConf ListConfig are not registered as Sequence but iterate like one
    return hasattr(value, "__len__") and hasattr(value, "__getitem__") and not hasattr(value, "keys")


def check_pair(name: str, value) -> tuple[float, float]:
    """Two finite numbers (a (low, high) pair)."""
    allowed = "a pair of finite numbers (low, high)"
    if isinstance(value, (str, bytes)) or not _is_sequence(value) or len(value) != 2:
        raise _fail(name, allowed, value)
    try:
        return check_float(name, value[0]), check_float(name, value[1])
    except ValueError:
        raise _fail(name, allowed, value) from None


def check_interval(name: str, value, low: float | None = None, high: float | None = None, *,
                   low_open: bool = False, allow_none: bool = False) -> tuple[float, float] | None:
    """A ``[lo, hi]`` pair of finite numbers with lo <= hi, both within the range (``low_open``: lo > low); None
    when allowed."""
    bounds = _range_text(low, high, low_open)
    allowed = (f"a pair [low, high] of finite numbers with low <= high{', both ' + bounds if bounds else ''}"
               + (" (or null)" if allow_none else ""))
    if value is None and allow_none:
        return None
    try:
        lo, hi = check_pair(name, value)
    except ValueError:
        raise _fail(name, allowed, value) from None
    if lo > hi or (low is not None and (lo < low or (low_open and lo == low))) or (high is not None and hi > high):
        raise _fail(name, allowed, value)
    return lo, hi


def check_float_list(name: str, value, low: float | None = None, high: float | None = None) -> list[float]:
    """A non-empty sequence of finite numbers, each within [low, high]."""
    allowed = " ".join(filter(None, ["a non-empty list of finite numbers", _range_text(low, high)]))
    if isinstance(value, (str, bytes)) or not _is_sequence(value) or len(value) == 0:
        raise _fail(name, allowed, value)
    try:
        return [check_float(name, v, low, high) for v in value]
    except ValueError:
        raise _fail(name, allowed, value) from None


def check_int_list(name: str, value, low: int | None = None) -> list[int]:
    """A non-empty sequence of ints, each >= low (bools and floats refused)."""
    allowed = " ".join(filter(None, ["a non-empty list of ints", _range_text(low, None)]))
    if isinstance(value, (str, bytes)) or not _is_sequence(value) or len(value) == 0:
        raise _fail(name, allowed, value)
    try:
        return [check_int(name, v, low) for v in value]
    except ValueError:
        raise _fail(name, allowed, value) from None
