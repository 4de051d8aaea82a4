"""The PID section of a gain file (``pid``: per-axis kp, ki, kd and the derivative filter).

Its own module so the controller registry (:mod:`mrba_tune.control.kinds`) can read and write
the section without importing the whole gain file (:mod:`mrba_tune.control.gains` re-exports
:class:`PidGains`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mrba_tune import checks
from mrba_tune.errors import ConfigError

__all__ = ["PidGains"]


@dataclass(frozen=True)
class PidGains:
    """PID on the feedback-linearised axes, per axis (x, y): v = -(kp e + ki int e + kd de/dt).

    The derivative is filtered by a first-order low-pass with cut-off ``derivative_filter_hz``;
    the integrator stops integrating while the command is saturated (anti-windup).
    """

    kp: tuple[float, float]
    ki: tuple[float, float]
    kd: tuple[float, float]
    derivative_filter_hz: float = 20.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "kp": [float(v) for v in self.kp],
            "ki": [float(v) for v in self.ki],
            "kd": [float(v) for v in self.kd],
            "derivative_filter_hz": float(self.derivative_filter_hz),
        }

    @classmethod
    def from_dict(cls, data: Any, where: str, sample_rate_hz: float) -> PidGains:
        mapping = checks.mapping(data, where)
        checks.exact_keys(mapping, ("kp", "ki", "kd", "derivative_filter_hz"), where)
        kp = checks.number_list(mapping["kp"], 2, f"{where}.kp", above=0.0)
        ki = checks.number_list(mapping["ki"], 2, f"{where}.ki", minimum=0.0)
        kd = checks.number_list(mapping["kd"], 2, f"{where}.kd", minimum=0.0)
        cutoff = checks.number(
            mapping["derivative_filter_hz"], f"{where}.derivative_filter_hz", above=0.0
        )
        if cutoff >= sample_rate_hz / 2.0:
            raise ConfigError(
                f"{where}.derivative_filter_hz = {cutoff} must be below the Nyquist frequency "
                f"{sample_rate_hz / 2.0} Hz"
            )
        return cls((kp[0], kp[1]), (ki[0], ki[1]), (kd[0], kd[1]), cutoff)
