"""Wheel-motor model structures, registered in one place.

Each structure is one module implementing :class:`~mrba_tune.ident.structures.base.
ModelStructure` (parameters with units, exact and symbolic step, fixable groups); the fit, the
model file, validation and simulation look the structure up here by its name. To add one: write
``mrba_tune/ident/structures/<name>.py`` with a subclass, add it to ``_REGISTERED`` below, and
give it a test (``tests/test_structures.py`` checks every registered structure's contract).
"""

from __future__ import annotations

from mrba_tune.errors import ConfigError, closest_match
from mrba_tune.ident.structures.base import ModelStructure
from mrba_tune.ident.structures.coupled import Coupled
from mrba_tune.ident.structures.first_order import FirstOrder
from mrba_tune.ident.structures.first_order_dead_zone import FirstOrderDeadZone

__all__ = ["STRUCTURES", "ModelStructure", "get_structure", "structure_names"]

_REGISTERED: tuple[ModelStructure, ...] = (FirstOrder(), FirstOrderDeadZone(), Coupled())

#: Every registered structure by name, in the order ``--help`` lists them (default first).
STRUCTURES: dict[str, ModelStructure] = {s.name: s for s in _REGISTERED}


def structure_names() -> tuple[str, ...]:
    """Names of the registered structures, the default (``first-order``) first."""
    return tuple(STRUCTURES)


def get_structure(name: str) -> ModelStructure:
    """The structure called ``name``; :class:`ConfigError` with the closest match otherwise."""
    try:
        return STRUCTURES[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown model structure '{name}'{closest_match(str(name), STRUCTURES)}; "
            f"known structures are {list(STRUCTURES)}"
        ) from None
