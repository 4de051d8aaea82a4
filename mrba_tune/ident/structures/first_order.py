"""The first-order structure: independent wheels with viscous and Coulomb friction.

Per channel (the motor model file's first-order equation)::

    inertia * w' = input_gain * V - viscous_friction * w - coulomb_friction * sgn(w) - torque_offset

The voltage is held over a sample (zero-order hold) and the step is the exact solution of the
piecewise-linear ODE over that sample, including a zero crossing and sticking at zero speed when
the drive torque cannot overcome Coulomb friction; it is exact at any sample rate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from mrba_tune.ident.structures.base import ModelStructure


class FirstOrder(ModelStructure):
    """Independent first-order channels (rotary wheels or a linear axis)."""

    name: ClassVar[str] = "first-order"
    description: ClassVar[str] = (
        "J w' = k_u V - b w - tau_c sgn(w) - tau_0 per channel, exact zero-order-hold step"
    )

    def step(
        self,
        speed: NDArray[np.float64],
        voltage_V: NDArray[np.float64],
        dt_s: float,
        channels: Mapping[str, NDArray[np.float64]],
        shared: Mapping[str, float],
    ) -> NDArray[np.float64]:
        return first_order_step(
            speed,
            voltage_V,
            dt_s,
            channels["inertia"],
            channels["input_gain"],
            channels["viscous_friction"],
            channels["coulomb_friction"],
            channels["torque_offset"],
            dead_zone=channels.get("dead_zone", 0.0),
        )

    def step_symbolic(
        self,
        speed: Any,
        voltage_V: Any,
        dt_s: Any,
        channels: Sequence[Mapping[str, Any]],
        shared: Mapping[str, Any],
    ) -> Any:
        import casadi as ca

        return ca.vertcat(
            *[
                first_order_step_symbolic(speed[k], voltage_V[k], dt_s, dict(parameters))
                for k, parameters in enumerate(channels)
            ]
        )


def dead_zone_voltage(
    voltage: NDArray[np.float64] | float, dead_zone: NDArray[np.float64] | float
) -> NDArray[np.float64]:
    """Voltage after a symmetric dead-zone: 0 for |V| <= d, else sgn(V) (|V| - d)."""
    v = np.asarray(voltage, dtype=float)
    return np.sign(v) * np.maximum(np.abs(v) - np.asarray(dead_zone), 0.0)


def first_order_step(
    speed: NDArray[np.float64] | float,
    voltage: NDArray[np.float64] | float,
    dt: float,
    inertia: NDArray[np.float64] | float,
    input_gain: NDArray[np.float64] | float,
    viscous_friction: NDArray[np.float64] | float,
    coulomb_friction: NDArray[np.float64] | float,
    torque_offset: NDArray[np.float64] | float,
    dead_zone: NDArray[np.float64] | float = 0.0,
) -> NDArray[np.float64]:
    """Exact one-sample solution of the first-order wheel under a held voltage (broadcasts).

    Requires ``viscous_friction > 0``. The speed decays exponentially towards the equilibrium of
    its current direction of motion; if that equilibrium lies across zero, the speed reaches zero
    within the sample, then either sticks (|drive torque| <= Coulomb friction) or moves off in the
    other direction for the rest of the sample. ``dead_zone`` [V] (default 0) is applied to the
    voltage first (:func:`dead_zone_voltage`).
    """
    w = np.asarray(speed, dtype=float)
    voltage = dead_zone_voltage(voltage, dead_zone)
    drive = (np.asarray(input_gain) * np.asarray(voltage) - np.asarray(torque_offset)) / inertia
    coulomb = np.asarray(coulomb_friction) / inertia
    rate = np.asarray(viscous_friction) / inertia
    moving_sign = np.where(
        w != 0.0, np.sign(w), np.where(np.abs(drive) > coulomb, np.sign(drive), 0.0)
    )
    target = (drive - coulomb * moving_sign) / rate
    decay = np.exp(-rate * dt)
    free = target + (w - target) * decay
    # Reaches zero inside the sample if the target lies across zero from the current speed.
    crosses = (moving_sign != 0.0) & (moving_sign * target < 0.0) & (moving_sign * free < 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(crosses, (w - target) / np.where(crosses, -target, 1.0), 1.0)
        time_to_zero = np.log(np.maximum(ratio, 1.0)) / rate
    remaining = np.clip(dt - time_to_zero, 0.0, dt)
    restart_sign = np.where(np.abs(drive) > coulomb, np.sign(drive), 0.0)
    restart_target = (drive - coulomb * restart_sign) / rate
    restarted = restart_target * (1.0 - np.exp(-rate * remaining))
    result = np.where(crosses, np.where(restart_sign != 0.0, restarted, 0.0), free)
    return np.where(moving_sign == 0.0, 0.0, result).astype(float)


def first_order_step_symbolic(w: Any, voltage: Any, dt: Any, parameters: dict[str, Any]) -> Any:
    """The exact first-order step as a CasADi expression (same branches as the numpy version).

    ``parameters`` maps the names of :data:`FIRST_ORDER_PARAMETERS` (and optionally
    ``dead_zone``) to CasADi expressions; the result is differentiable almost everywhere and is
    used for the exact Jacobian of the identification.
    """
    import casadi as ca

    if_else = ca.if_else
    inertia = parameters["inertia"]
    if "dead_zone" in parameters:
        voltage = ca.sign(voltage) * ca.fmax(ca.fabs(voltage) - parameters["dead_zone"], 0.0)
    drive = (parameters["input_gain"] * voltage - parameters["torque_offset"]) / inertia
    coulomb = parameters["coulomb_friction"] / inertia
    rate = parameters["viscous_friction"] / inertia
    restart_sign = if_else(ca.fabs(drive) > coulomb, ca.sign(drive), 0.0)
    moving_sign = if_else(w != 0.0, ca.sign(w), restart_sign)
    target = (drive - coulomb * moving_sign) / rate
    decay = ca.exp(-rate * dt)
    free = target + (w - target) * decay
    crosses = ca.logic_and(
        ca.logic_and(moving_sign != 0.0, moving_sign * target < 0.0), moving_sign * free < 0.0
    )
    safe_target = if_else(crosses, -target, 1.0)
    ratio = if_else(crosses, (w - target) / safe_target, 1.0)
    time_to_zero = ca.log(ca.fmax(ratio, 1.0)) / rate
    remaining = ca.fmin(ca.fmax(dt - time_to_zero, 0.0), dt)
    restart_target = (drive - coulomb * restart_sign) / rate
    restarted = restart_target * (1.0 - ca.exp(-rate * remaining))
    result = if_else(crosses, if_else(restart_sign != 0.0, restarted, 0.0), free)
    return if_else(moving_sign == 0.0, 0.0, result)
