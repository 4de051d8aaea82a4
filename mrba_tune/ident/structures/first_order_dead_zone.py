"""The first-order structure with a symmetric voltage dead-zone.

The drive passes no voltage below ``dead_zone`` [V] and ``sgn(V) (|V| - dead_zone)`` above it;
the rest is the first-order structure (:mod:`mrba_tune.ident.structures.first_order`) and the
step stays exact.
"""

from __future__ import annotations

from typing import ClassVar

from mrba_tune.ident.structures.first_order import FirstOrder


class FirstOrderDeadZone(FirstOrder):
    """First-order channels whose drive ignores voltages below ``dead_zone``."""

    name: ClassVar[str] = "first-order-dead-zone"
    description: ClassVar[str] = "first-order with a symmetric voltage dead-zone [V]"
    extra_channel_parameters: ClassVar[dict[str, str]] = {"dead_zone": "V"}
