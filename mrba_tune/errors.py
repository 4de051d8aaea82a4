"""The exception tree and the CLI exit code each exception maps to.

Exit codes (the public contract): 0 success; 2 usage error; 3 bad input (missing, malformed or
inconsistent file or config); 4 numerical failure (no convergence, unstable or unsafe gains
refused); 1 anything else.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping

EXIT_OK = 0
EXIT_OTHER = 1
EXIT_USAGE = 2
EXIT_BAD_INPUT = 3
EXIT_NUMERICAL = 4


class MrbaTuneError(Exception):
    """Base class of every error the toolkit raises on purpose."""

    exit_code = EXIT_OTHER


class BadInputError(MrbaTuneError, ValueError):
    """A missing, malformed or inconsistent input file or setting (exit code 3)."""

    exit_code = EXIT_BAD_INPUT


class LogFormatError(BadInputError):
    """A drive log that cannot be read or fails its checks."""


class TrajectoryFormatError(BadInputError):
    """A human trajectory file that cannot be read or fails its checks."""


class ConfigError(BadInputError):
    """A study file, model file, gain file or flag value that is invalid."""


class NumericalError(MrbaTuneError, RuntimeError):
    """No convergence, an unstable loop, or gains refused as unsafe (exit code 4)."""

    exit_code = EXIT_NUMERICAL


class UnsafeGainsError(NumericalError):
    """A gain set that fails the stability or margin checks."""


class ToolkitWarning(UserWarning):
    """A warning meant for the user (a forced or legacy gain file, ...); the CLI prints each
    as one line on stderr."""


def closest_match(name: str, candidates: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest candidate, or ``""`` if none is close."""
    matches = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean '{matches[0]}'?)" if matches else ""


def reject_unknown_keys(mapping: Mapping[str, object], allowed: Iterable[str], where: str) -> None:
    """Raise :class:`ConfigError` naming the first unknown key and the closest allowed one.

    ``where`` names the file and section, e.g. ``"studies/paper.yaml: tuning"``.
    """
    allowed = list(allowed)
    for key in mapping:
        if key not in allowed:
            raise ConfigError(
                f"{where}: unknown key '{key}'{closest_match(str(key), allowed)}; "
                f"allowed keys are {sorted(allowed)}"
            )
