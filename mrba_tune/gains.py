"""Controller gains: the in-memory gain set and the paper's defaults.

Symbols keep the paper's meaning: ``k_x, k_y`` the diagonal LQR gain K = R^-1 B^T P, and
``beta_1 .. beta_4`` the LESO gains (beta_1, beta_2 on the x axis; beta_3, beta_4 on y).

Observer forms (DESIGN.md):

- ``discrete`` (Han's per-step reading, the default for the paper's numbers)::

      x_hat[k+1] = x_hat[k] + h (v[k] + d_hat[k]) - beta_1 e[k]
      d_hat[k+1] = d_hat[k] - beta_2 e[k]

- ``continuous`` (the paper's equations read literally, forward-Euler at the sample rate)::

      x_hat' = v + d_hat - beta_1 e,   d_hat' = -beta_2 e

with e = x_hat - x (the paper's e_1, e_2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

PAPER_SAMPLE_RATE_HZ = 200.0
PAPER_Q = (200.0, 200.0)
PAPER_R = (1.0, 1.0)
PAPER_BETA = (1.0, 200.0 / 3.0, 1.0, 200.0 / 3.0)


def lqr_gain(q: float, r: float) -> float:
    """The LQR gain of one decoupled axis (A = 0, B = 1): K = sqrt(q / r)."""
    return math.sqrt(q / r)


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


@dataclass(frozen=True)
class ControllerLimits:
    """Limits the runtime controller enforces on its output and input."""

    max_linear_speed_m_s: float = 2.0
    max_angular_speed_rad_s: float = 3.0
    min_x_m: float = 0.15  # feedback linearisation divides by x; refuse to act below this


@dataclass(frozen=True)
class GainSet:
    """Everything the runtime controller needs; the content of a gain file."""

    controller: str = "proposed"  # "proposed" (LESO + LQR) or "pid"
    sample_rate_hz: float = PAPER_SAMPLE_RATE_HZ
    setpoint_x_m: float = 0.5
    setpoint_y_m: float = 0.0
    q: tuple[float, float] = PAPER_Q
    r: tuple[float, float] = PAPER_R
    observer_form: str = "discrete"
    beta: tuple[float, float, float, float] = PAPER_BETA
    pid: PidGains | None = None
    limits: ControllerLimits = field(default_factory=ControllerLimits)
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def k(self) -> tuple[float, float]:
        """(k_x, k_y) = sqrt(q / r) per axis."""
        return (lqr_gain(self.q[0], self.r[0]), lqr_gain(self.q[1], self.r[1]))


def paper_gains(setpoint_x_m: float = 0.5, setpoint_y_m: float = 0.0) -> GainSet:
    """The paper's gains: Q = diag(200, 200), R = I, beta = (1, 200/3, 1, 200/3) at 200 Hz."""
    return GainSet(setpoint_x_m=setpoint_x_m, setpoint_y_m=setpoint_y_m)
