"""Value checks shared by the constructors and the recipes: one place, one message format.

Every check raises ``ConfigError("<name> must be <what is allowed>, got <value>")`` (a ``ValueError``) and
returns the value in its canonical type. Nothing is coerced silently: a bool is not a number, a string is not a
list of seeds, a float is not an int (``1.7`` seeds nothing), NaN and infinity are refused unless allowed.

    >>> check_int("frames_per_batch", 0, low=1)
    Traceback (most recent call last):
    ...
    tr_forest.validation.ConfigError: frames_per_batch must be an int >= 1, got 0

Where a config block builds its part (``ActionBlend(**cfg.blend)``), :func:`config_block` makes the error name the
dotted key the user typed (``blend.mode must be ...``, not ``mode must be ...``); :func:`exit_on_config_error`
turns a ``ConfigError`` that reaches a recipe's ``main`` into one line on stderr (``error: <message>``) and exit
status 2, instead of a traceback. ``TR_FOREST_TRACEBACK=1`` in the environment shows the traceback as well.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import numbers
import os
import re
import sys
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence

# The no-trail behaviours of the trail controllers (``tr_forest.modules.pure_pursuit.fallback_command``), here so
# that ``check_fallback`` checks them without the validation layer importing the control layer.
INVALID_BEHAVIORS = ("stop", "creep", "creep_to_goal", "rotate_to_goal")
CONFIG_ERROR_EXIT_CODE = 2  # what a recipe exits with on a refused config value (argparse's code for bad usage)
TRACEBACK_ENV = "TR_FOREST_TRACEBACK"  # set to 1: exit_on_config_error shows the traceback too


class ConfigError(ValueError):
    """A value refused by a check of this module, or by a part built from a config block (``config_block``).
    A ``ValueError``, so code that catches ``ValueError`` keeps working."""


def _fail(name: str, allowed: str, value) -> ConfigError:
    return ConfigError(f"{name} must be {allowed}, got {value!r}")


_LEADING_NAME = re.compile(r"^([A-Za-z_]\w*(?:\.\w+)*) (must|is|are|needs)\b")
_UNKNOWN_KEYWORD = re.compile(r"got an unexpected keyword argument '(\w+)'")


def _paths_to(cfg, name: str, path: tuple = ()) -> list[tuple]:
    """The key paths of ``cfg`` (nested mappings) that end in ``name``."""
    if not isinstance(cfg, Mapping):
        return []
    found = [(*path, name)] if name in cfg else []
    for key, value in cfg.items():
        if key != name:
            found += _paths_to(value, name, (*path, key))
    return found


def qualify_message(message: str, prefix: str, cfg: Mapping | None = None) -> str:
    """``message`` of an error raised by a part built from the config block at ``prefix`` (a dotted key, "" for
    the root), with the parameter it names replaced by its dotted key: ``mode must be ...`` under ``blend``
    becomes ``blend.mode must be ...``. When ``cfg`` (the block) is given and the name sits in one of its
    sub-blocks, the sub-block is named too (``perception.centerline.max_range_m``). A name that already has a dot
    is left as it is; a message that names no parameter gets ``<prefix>: `` in front."""
    def key_of(name: str) -> str:
        paths = _paths_to(cfg, name) if cfg is not None else []
        parts = paths[0] if len(paths) == 1 else (name,)
        return ".".join(filter(None, (prefix, *parts)))

    m = _LEADING_NAME.match(message)
    if m:
        name = m.group(1)
        return message if "." in name else key_of(name) + message[len(name):]
    m = _UNKNOWN_KEYWORD.search(message)
    if m:
        return f"{key_of(m.group(1))} is not an option there ({message})"
    return f"{prefix}: {message}" if prefix else message


@contextlib.contextmanager
def config_block(prefix: str, cfg: Mapping | None = None) -> Iterator[None]:
    """Inside it, a ``ValueError`` (any: the part's own checks too) or an unknown keyword's ``TypeError`` comes out
    as a ``ConfigError`` naming the dotted key (:func:`qualify_message`). Other ``TypeError``s pass unchanged:
    they are bugs, not config values.

        with config_block("blend", blend_cfg):
            blend = ActionBlend(**blend_cfg)
    """
    try:
        yield
    except ValueError as err:
        raise ConfigError(qualify_message(str(err), prefix, cfg)) from err
    except TypeError as err:
        if not _UNKNOWN_KEYWORD.search(str(err)):
            raise
        raise ConfigError(qualify_message(str(err), prefix, cfg)) from err


def exit_on_config_error(main: Callable) -> Callable:
    """Decorator for a recipe's ``main`` (beneath ``@hydra.main``, which would print the traceback itself): a
    ``ConfigError`` prints ``error: <message>`` on stderr and exits with status ``CONFIG_ERROR_EXIT_CODE`` (2).
    Other exceptions keep their traceback. ``TR_FOREST_TRACEBACK=1`` re-raises the ``ConfigError`` too.

        @hydra.main(config_path="../configs", config_name="evaluate", version_base=None)
        @exit_on_config_error
        def main(cfg): ...
    """
    @functools.wraps(main)
    def wrapper(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except ConfigError as err:
            if os.environ.get(TRACEBACK_ENV, "") not in ("", "0"):
                raise
            print(f"error: {err}", file=sys.stderr)
            sys.exit(CONFIG_ERROR_EXIT_CODE)

    return wrapper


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


def check_lidar_angles(value, ascending: bool = False):
    """The LiDAR's ray angles (rad) as a float64 numpy array: required (``env.lidar_angles_rad``), at least 4,
    finite, and with ``ascending`` strictly ascending."""
    import numpy as np

    if value is None:
        raise ValueError("lidar_angles_rad is required (pass env.lidar_angles_rad)")
    angles = np.asarray(value, dtype=np.float64).reshape(-1)
    if angles.size < 4 or not np.all(np.isfinite(angles)) or (ascending and np.any(np.diff(angles) <= 0)):
        what = "finite, strictly ascending angles" if ascending else "finite angles"
        raise ValueError(f"lidar_angles_rad must be >= 4 {what}, got {angles.tolist()}")
    return angles


def check_int_list(name: str, value, low: int | None = None) -> list[int]:
    """A non-empty sequence of ints, each >= low (bools and floats refused)."""
    allowed = " ".join(filter(None, ["a non-empty list of ints", _range_text(low, None)]))
    if isinstance(value, (str, bytes)) or not _is_sequence(value) or len(value) == 0:
        raise _fail(name, allowed, value)
    try:
        return [check_int(name, v, low) for v in value]
    except ValueError:
        raise _fail(name, allowed, value) from None


def check_positive(**values) -> None:
    """Refuse the first keyword that is not a finite number > 0 (ints welcome): ``lookahead_m must be a finite
    number > 0, got 0.0``."""
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise _fail(name, "a finite number > 0", value)


def check_fallback(invalid_behavior: str, creep_speed_mps: float, max_linear_speed_mps: float) -> None:
    """The no-trail behaviour shared by the trail controllers: ``invalid_behavior`` one of
    ``INVALID_BEHAVIORS``, ``creep_speed_mps`` in [0, ``max_linear_speed_mps``]."""
    if not 0.0 <= creep_speed_mps <= max_linear_speed_mps:
        raise ConfigError(f"creep_speed_mps must be in [0, max_linear_speed_mps], got {creep_speed_mps}")
    if invalid_behavior not in INVALID_BEHAVIORS:
        raise ConfigError(f"invalid_behavior must be one of {INVALID_BEHAVIORS}, got {invalid_behavior!r}")


def with_overrides(params_cls: type, params, overrides: Mapping, owner: str):
    """The parameters a constructor runs with: ``params`` (an instance of the frozen dataclass ``params_cls``, or
    None for its defaults) with the fields named in ``overrides`` replaced (``dataclasses.replace``, so the
    dataclass's ``__post_init__`` checks the result). A name that is not a field is refused, naming it and the
    fields allowed: ``lookahed_m is not a parameter of PurePursuit (allowed: lookahead_m, ...)``.

        self.params = V.with_overrides(PurePursuitParams, params, overrides, "PurePursuit")
    """
    allowed = [f.name for f in dataclasses.fields(params_cls)]
    unknown = [name for name in overrides if name not in allowed]
    if unknown:
        raise ConfigError(f"{unknown[0]} is not a parameter of {owner} (allowed: {', '.join(allowed)})")
    if params is None:
        return params_cls(**overrides)
    if not isinstance(params, params_cls):
        raise _fail("params", f"a {params_cls.__name__} or None", params)
    return dataclasses.replace(params, **overrides) if overrides else params


_FIELD_TYPES = {"float": float, "int": int, "bool": bool}


def _scalar_type(annotation) -> type | None:
    """float, int or bool for a field annotated with it (or with it ``| None``), as a string or a type; else None."""
    if isinstance(annotation, str):
        return _FIELD_TYPES.get(annotation.removesuffix(" | None"))
    args = [a for a in typing.get_args(annotation) if a is not type(None)] or [annotation]
    return args[0] if len(args) == 1 and args[0] in (float, int, bool) else None


def canonical_fields(params) -> None:
    """For a frozen dataclass's ``__post_init__``, after its checks: every field annotated ``float``, ``int`` or
    ``bool`` (``float | None`` too, None kept) is converted to that type: a YAML ``1`` reads as ``1.0``, the
    code computes with the declared types, and equal parameters compare equal."""
    for f in dataclasses.fields(params):
        convert = _scalar_type(f.type)
        value = getattr(params, f.name)
        if convert is not None and value is not None:
            object.__setattr__(params, f.name, convert(value))
