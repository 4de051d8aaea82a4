"""The wheel-motor model: parameters, the model file, and the one-sample simulation step.

First-order structure (INTERFACES.md), per wheel::

    inertia * w' = input_gain * V - viscous_friction * w - coulomb_friction * sgn(w) - torque_offset

Units: rotary kg m^2, N m/V, N m s/rad, N m, N m (a linear axis reads the same numbers in kg, N/V,
N s/m, N, N). The voltage is held constant over a sample (zero-order hold), and the step is the
exact solution of the piecewise-linear ODE over that sample, including a zero crossing and
sticking at zero speed when the drive torque cannot overcome Coulomb friction. It is exact at any
sample rate, so there is no integration error to discuss at 200 Hz.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError, reject_unknown_keys

SCHEMA = "mrba-tune/motor-model/1"

FIRST_ORDER_PARAMETERS: dict[str, str] = {
    "inertia": "kg m^2",
    "input_gain": "N m/V",
    "viscous_friction": "N m s/rad",
    "coulomb_friction": "N m",
    "torque_offset": "N m",
}


@dataclass(frozen=True)
class Parameter:
    """One model parameter with its standard error and unit; fixed parameters have stderr 0."""

    value: float
    stderr: float = 0.0
    unit: str = ""
    fixed: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "value": float(self.value),
            "stderr": float(self.stderr),
            "unit": self.unit,
            "fixed": bool(self.fixed),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> Parameter:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping with 'value', found {data!r}")
        reject_unknown_keys(data, ("value", "stderr", "unit", "fixed"), where)
        try:
            value = float(data["value"])
            stderr = float(data.get("stderr", 0.0))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{where}: 'value' and 'stderr' must be numbers") from None
        if not (np.isfinite(value) and np.isfinite(stderr)) or stderr < 0:
            raise ConfigError(f"{where}: value and stderr must be finite, stderr >= 0")
        return cls(value, stderr, str(data.get("unit", "")), bool(data.get("fixed", False)))


@dataclass(frozen=True)
class ChannelModel:
    """The identified model of one wheel (``left``/``right``) or one axis (``axis``)."""

    parameters: dict[str, Parameter]
    fit: dict[str, Any] = field(default_factory=dict)
    # Covariance of the free parameters, in the order of ``covariance_names``.
    covariance_names: tuple[str, ...] = ()
    covariance: tuple[tuple[float, ...], ...] = ()

    def value(self, name: str) -> float:
        """The value of parameter ``name`` in SI units."""
        return float(self.parameters[name].value)


@dataclass(frozen=True)
class MotorModel:
    """A wheel-motor model for one or two channels, as stored in the model file."""

    structure: str
    sample_rate_hz: float
    channels: dict[str, ChannelModel]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(self.channels)

    def wheel_parameters(self) -> dict[str, NDArray[np.float64]]:
        """First-order parameters of the (left, right) wheels as arrays of shape (2,).

        A single-axis model ('axis') is used for both wheels.
        """
        if "left" in self.channels and "right" in self.channels:
            names = ("left", "right")
        elif "axis" in self.channels:
            names = ("axis", "axis")
        else:
            raise ConfigError(
                f"motor model has channels {list(self.channels)}; need left and right"
            )
        return {
            p: np.array([self.channels[c].value(p) for c in names]) for p in FIRST_ORDER_PARAMETERS
        }

    def wheel_step(
        self, speed_rad_s: NDArray[np.float64], voltage_V: NDArray[np.float64], dt_s: float
    ) -> NDArray[np.float64]:
        """Advance wheel speeds of shape (..., 2) [left, right] by ``dt_s`` under held voltages."""
        p = self.wheel_parameters()
        return first_order_step(
            speed_rad_s,
            voltage_V,
            dt_s,
            p["inertia"],
            p["input_gain"],
            p["viscous_friction"],
            p["coulomb_friction"],
            p["torque_offset"],
        )

    def to_dict(self) -> dict[str, Any]:
        channels: dict[str, Any] = {}
        for name, channel in self.channels.items():
            entry: dict[str, Any] = {
                "parameters": {k: v.to_dict() for k, v in channel.parameters.items()},
                "fit": dict(channel.fit),
            }
            if channel.covariance_names:
                entry["covariance"] = {
                    "names": list(channel.covariance_names),
                    "matrix": [list(map(float, row)) for row in channel.covariance],
                }
            channels[name] = entry
        out: dict[str, Any] = {
            "schema": SCHEMA,
            "structure": self.structure,
            "sample_rate_hz": float(self.sample_rate_hz),
            "channels": channels,
        }
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "motor model") -> MotorModel:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping at the top level")
        if data.get("schema") != SCHEMA:
            raise ConfigError(f"{where}: schema is {data.get('schema')!r}, expected {SCHEMA!r}")
        known = ("schema", "structure", "sample_rate_hz", "channels")
        extra = {k: v for k, v in data.items() if k not in known}
        channels_in = data.get("channels")
        if not isinstance(channels_in, dict) or not channels_in:
            raise ConfigError(f"{where}: 'channels' must be a non-empty mapping")
        channels: dict[str, ChannelModel] = {}
        for name, entry in channels_in.items():
            here = f"{where}: channels.{name}"
            if not isinstance(entry, dict):
                raise ConfigError(f"{here}: expected a mapping")
            reject_unknown_keys(entry, ("parameters", "fit", "covariance"), here)
            params = {
                k: Parameter.from_dict(v, f"{here}.parameters.{k}")
                for k, v in (entry.get("parameters") or {}).items()
            }
            cov = entry.get("covariance") or {}
            channels[str(name)] = ChannelModel(
                parameters=params,
                fit=dict(entry.get("fit") or {}),
                covariance_names=tuple(cov.get("names", ())),
                covariance=tuple(tuple(float(x) for x in row) for row in cov.get("matrix", ())),
            )
        try:
            rate = float(data["sample_rate_hz"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{where}: 'sample_rate_hz' missing or not a number") from None
        return cls(str(data.get("structure", "")), rate, channels, extra)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model file atomically."""
        from mrba_tune.fileio import dump_yaml, write_text_atomic

        write_text_atomic(path, dump_yaml(self.to_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MotorModel:
        """Read and validate a model file."""
        from mrba_tune.fileio import read_yaml

        return cls.from_dict(read_yaml(path), where=str(path))


def first_order_step(
    speed: NDArray[np.float64] | float,
    voltage: NDArray[np.float64] | float,
    dt: float,
    inertia: NDArray[np.float64] | float,
    input_gain: NDArray[np.float64] | float,
    viscous_friction: NDArray[np.float64] | float,
    coulomb_friction: NDArray[np.float64] | float,
    torque_offset: NDArray[np.float64] | float,
) -> NDArray[np.float64]:
    """Exact one-sample solution of the first-order wheel under a held voltage (broadcasts).

    Requires ``viscous_friction > 0``. The speed decays exponentially towards the equilibrium of
    its current direction of motion; if that equilibrium lies across zero, the speed reaches zero
    within the sample, then either sticks (|drive torque| <= Coulomb friction) or moves off in the
    other direction for the rest of the sample.
    """
    w = np.asarray(speed, dtype=float)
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
