"""One validation dialect for every file a user writes: study, settings, tuning config, gain file.

Each check takes the value and ``where``, the file and key path it came from (``"study.yaml:
tuning.objective.effort_weight"``), and returns the value converted or raises
:class:`~mrba_tune.errors.ConfigError` with one line that names the file and key, says what was
expected and what was found, and suggests the closest match for a misspelt key or choice::

    study.yaml: tuning.objective: unknown key 'efort_weight' (did you mean 'effort_weight'?); ...
    gains.yaml.lqr.Q[0]: must be > 0, found 0
    gains.yaml.sample_rate_hz: expected a number, found a boolean
    settings.yaml: robot.delay_samples: expected an integer, found str 'one'; give a whole number
    study.yaml: tuning.objective.aggregation 'median' is unknown; expected one of [...]

The rules are the same everywhere: a number is an ``int`` or ``float`` and never a boolean or a
string (``True`` and ``"3"`` are refused), finite, inside its range; an integer is an ``int``
(``2.0`` and ``2.5`` are refused); a boolean is ``true`` or ``false`` only; mapping keys are
strings, and unknown keys are errors.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from typing import Any

from mrba_tune.errors import ConfigError, closest_match, reject_unknown_keys

__all__ = [
    "boolean",
    "check_keys",
    "choice",
    "exact_keys",
    "integer",
    "like_default",
    "mapping",
    "number",
    "number_list",
    "plain",
    "require_keys",
    "shown",
    "text",
    "type_name",
]


#: Integers longer than this many decimal digits are named by their length in messages (Python
#: refuses to print integers of more than 4300 digits; no value in these files needs 30).
_SHOWN_DIGITS = 30


def shown(value: Any) -> str:
    """``repr(value)``, except an integer of more than 30 digits, named by its length."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**_SHOWN_DIGITS:
        digits = int(abs(value).bit_length() * math.log10(2)) + 1
        return f"an integer of about {digits} digits"
    return repr(value)


def type_name(value: Any) -> str:
    """How a message names a found value: ``a boolean``, ``str '3'``, ``float 2.5``."""
    if isinstance(value, bool):
        return "a boolean"
    if value is None:
        return "nothing (null)"
    if isinstance(value, int) and abs(value) >= 10**_SHOWN_DIGITS:
        return shown(value)
    return f"{type(value).__name__} {value!r}"


def mapping(value: Any, where: str, *, none_is_empty: bool = False) -> dict[str, Any]:
    """``value`` if it is a mapping with string keys (``None`` -> ``{}`` if ``none_is_empty``)."""
    if value is None and none_is_empty:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a mapping, found {type_name(value)}")
    for key in value:
        if not isinstance(key, str):
            raise ConfigError(f"{where}: keys must be strings, found {type_name(key)}")
    return value


def check_keys(
    data: Mapping[str, Any],
    allowed: Iterable[str],
    where: str,
    *,
    required: Sequence[str] = (),
) -> None:
    """Unknown keys (with the closest allowed one) and missing ``required`` keys are errors."""
    reject_unknown_keys(data, allowed, where)
    require_keys(data, required, where)


def exact_keys(data: Mapping[str, Any], names: Sequence[str], where: str) -> None:
    """Exactly ``names``: unknown keys (with the closest match) and missing keys are errors."""
    check_keys(data, names, where, required=names)


def require_keys(data: Mapping[str, Any], names: Sequence[str], where: str) -> None:
    """Every key of ``names`` is present (other keys are checked by the caller)."""
    for name in names:
        if name not in data:
            raise ConfigError(f"{where}: required key '{name}' missing")


def _bound_error(where: str, relation: str, bound: float, found: float) -> ConfigError:
    return ConfigError(f"{where}: must be {relation} {bound:g}, found {found:g}")


def number(
    value: Any,
    where: str,
    *,
    minimum: float | None = None,
    above: float | None = None,
    maximum: float | None = None,
    below: float | None = None,
) -> float:
    """A finite real number (``int`` or ``float``, never a boolean or text) as a float.

    ``minimum``/``maximum`` are inclusive bounds, ``above``/``below`` exclusive ones.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, found {type_name(value)}")
    try:
        found = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ConfigError(f"{where}: must be finite, found {shown(value)}") from None
    if not math.isfinite(found):
        raise ConfigError(f"{where}: must be finite, found {found}")
    if minimum is not None and found < minimum:
        raise _bound_error(where, ">=", minimum, found)
    if above is not None and found <= above:
        raise _bound_error(where, ">", above, found)
    if maximum is not None and found > maximum:
        raise _bound_error(where, "<=", maximum, found)
    if below is not None and found >= below:
        raise _bound_error(where, "<", below, found)
    return found


def integer(
    value: Any, where: str, *, minimum: int | None = None, maximum: int | None = None
) -> int:
    """An ``int`` (never a boolean, a float such as ``2.0`` or text), inside its bounds."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(
            f"{where}: expected an integer, found {type_name(value)}; give a whole number"
        )
    if minimum is not None and value < minimum:
        raise ConfigError(f"{where}: must be >= {minimum}, found {shown(value)}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{where}: must be <= {maximum}, found {shown(value)}")
    return int(value)


def boolean(value: Any, where: str) -> bool:
    """``true`` or ``false`` (never 0/1 or text such as ``"yes"``)."""
    if not isinstance(value, bool):
        raise ConfigError(f"{where}: expected true or false, found {type_name(value)}")
    return value


def text(value: Any, where: str, *, empty: bool = False) -> str:
    """A string (non-empty unless ``empty``)."""
    if not isinstance(value, str) or (not empty and not value.strip()):
        raise ConfigError(f"{where}: expected text, found {type_name(value)}")
    return value


def choice(value: Any, allowed: Collection[str], where: str) -> str:
    """``value`` if it is one of ``allowed``; otherwise name the closest one."""
    if not isinstance(value, str) or value not in allowed:
        raise ConfigError(
            f"{where} {value!r} is unknown{closest_match(str(value), allowed)}; expected one of "
            f"{list(allowed)}"
        )
    return value


def number_list(
    value: Any,
    length: int | None,
    where: str,
    **bounds: float | None,
) -> list[float]:
    """A list of ``length`` numbers (any non-empty length when None), each checked by
    :func:`number` with ``bounds`` and named by its index (``lqr.Q[1]``)."""
    if (
        not isinstance(value, list)
        or (length is not None and len(value) != length)
        or (length is None and not value)
    ):
        count = f"{length} numbers" if length is not None else "numbers"
        raise ConfigError(f"{where}: expected a list of {count}, found {type_name(value)}")
    return [number(item, f"{where}[{i}]", **bounds) for i, item in enumerate(value)]


def plain(value: Any, where: str) -> Any:
    """A deep copy of ``value`` as plain data (mappings with string keys, lists, text, numbers,
    booleans, null); a non-finite float or anything else is an error."""
    if value is None or isinstance(value, (bool, str, int)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, found {value}")
        return value
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ConfigError(f"{where}: keys must be strings, found {type_name(key)}")
            out[key] = plain(item, f"{where}.{key}")
        return out
    if isinstance(value, (list, tuple)):
        return [plain(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise ConfigError(
        f"{where}: expected plain data (text, numbers, true/false, lists, mappings), found "
        f"{type_name(value)}"
    )


def like_default(value: Any, default: Any, where: str) -> Any:
    """``value`` checked to be of the kind of a field's ``default``: a number for a float, an
    integer for an int, ``true``/``false`` for a bool, text for a string, and text or null for a
    field whose default is null. Other defaults (nested settings) are the caller's to check."""
    if isinstance(default, bool):
        return boolean(value, where)
    if isinstance(default, int):
        return integer(value, where)
    if isinstance(default, float):
        return number(value, where)
    if isinstance(default, str):
        return text(value, where, empty=True)
    if default is None:
        return None if value is None else text(value, where, empty=True)
    return value
