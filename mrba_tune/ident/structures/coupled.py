"""The coupled structure: two wheels coupled through the base's mass and yaw inertia.

With wheel radius r and track width T::

    M_w [w_L', w_R']^T = tau_L, tau_R    (each tau as the first-order right-hand side)
    M_w = [[J_L + m + i, m - i], [m - i, J_R + m + i]],  m = base_mass r^2 / 4,
                                                            i = yaw_inertia r^2 / T^2

where ``inertia`` is each wheel's own (wheel, rotor and gearbox) inertia. Scheme: trapezoidal
(Crank-Nicolson, second order, A-stable) for the inertia and viscous terms with the voltage held,
Coulomb friction held at the sign of the speed at the start of the sample; a wheel whose speed
would cross zero inside the sample stops at zero, and a wheel at rest stays at rest while its
drive torque does not exceed its Coulomb friction. At 200 Hz with a 0.25 s time constant the
trapezoidal error is about (h/tau)^2 / 12 = 5e-5 relative.

Scale: the data give the mass matrix only up to a common factor (three entries, two ratios); with
one torque scale fixed the entries are known, and with the base mass fixed they give the wheel
inertias and the yaw inertia. Both must be fixed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError
from mrba_tune.ident.structures.base import (
    FIRST_ORDER_PARAMETERS,
    SHARED_SECTION,
    ChannelEstimator,
    ModelStructure,
)

COUPLING_PARAMETERS: dict[str, str] = {"base_mass": "kg", "yaw_inertia": "kg m^2"}


class Coupled(ModelStructure):
    """Left and right wheels coupled through the base (rotary only)."""

    name: ClassVar[str] = "coupled"
    description: ClassVar[str] = (
        "two wheels coupled through the base mass and yaw inertia, trapezoidal step"
    )
    axes: ClassVar[tuple[str, ...]] = ("rotary",)
    axis_note: ClassVar[str] = "couples two wheels through the base"
    shared_parameters: ClassVar[dict[str, str]] = COUPLING_PARAMETERS
    couples_channels: ClassVar[bool] = True
    needs_geometry: ClassVar[bool] = True
    single_wheel_linearisation: ClassVar[bool] = False

    def scale_groups(self) -> tuple[tuple[str, ...], ...]:
        return (("base_mass",), tuple(FIRST_ORDER_PARAMETERS))

    def step(
        self,
        speed: NDArray[np.float64],
        voltage_V: NDArray[np.float64],
        dt_s: float,
        channels: Mapping[str, NDArray[np.float64]],
        shared: Mapping[str, float],
    ) -> NDArray[np.float64]:
        return coupled_step(
            speed,
            voltage_V,
            dt_s,
            channels["inertia"],
            channels["input_gain"],
            channels["viscous_friction"],
            channels["coulomb_friction"],
            channels["torque_offset"],
            shared["base_mass"],
            shared["yaw_inertia"],
            shared["wheel_radius_m"],
            shared["track_width_m"],
        )

    def step_symbolic(
        self,
        speed: Any,
        voltage_V: Any,
        dt_s: Any,
        channels: Sequence[Mapping[str, Any]],
        shared: Mapping[str, Any],
    ) -> Any:
        left, right = channels
        return coupled_step_symbolic(speed, voltage_V, dt_s, dict(left), dict(right), dict(shared))

    def mass_matrix(
        self, inertia: NDArray[np.float64], shared: Mapping[str, float]
    ) -> NDArray[np.float64]:
        r, track = shared["wheel_radius_m"], shared["track_width_m"]
        m = shared["base_mass"] * r**2 / 4.0
        i = shared["yaw_inertia"] * r**2 / track**2
        return np.array([[inertia[0] + m + i, m - i], [m - i, inertia[1] + m + i]])

    def straight_line_inertia(
        self, inertia: NDArray[np.float64], shared: Mapping[str, float]
    ) -> NDArray[np.float64]:
        # Own inertia plus half the base: the row sum of the mass matrix.
        half_base = shared["base_mass"] * shared["wheel_radius_m"] ** 2 / 2.0
        return np.asarray(inertia, dtype=float) + half_base

    def scale_decision(
        self, channel_names: Sequence[str], fixed: dict[str, float], axis: str = "rotary"
    ) -> dict[str, Any]:
        torque_scale = [
            q
            for q, v in fixed.items()
            if not q.startswith(f"{SHARED_SECTION}.")
            and q.split(".")[1] in self.scale_groups()[1]
            and v != 0.0
        ]
        if fixed.get(f"{SHARED_SECTION}.base_mass", 0.0) <= 0 or not torque_scale:
            raise ConfigError(
                "the coupled structure needs the base mass and one torque scale, e.g. "
                "--fix base_mass=KG --fix input_gain=NM_PER_V: voltage and speed identify the "
                "wheels' mass matrix only up to a common factor, and the base mass alone does "
                "not fix that factor (wheel and yaw inertia can absorb it)"
            )
        return {
            "fixed_parameter": ", ".join([f"{SHARED_SECTION}.base_mass", *torque_scale]),
            "default": False,
            "note": f"the fixed base mass and {', '.join(torque_scale)} set the scale; all "
            "parameters are in physical units",
        }

    def initial_values(
        self,
        group: tuple[str, ...],
        fixed: Mapping[str, float],
        geometry: Mapping[str, float],
        estimate: ChannelEstimator,
    ) -> dict[str, float]:
        units = self.channel_parameter_units()
        start: dict[str, float] = {}
        for channel in group:
            # Normalised start (input gain 1), rescaled below by the fixed base mass.
            values = estimate(channel, {"input_gain": 1.0}, units)
            start.update({f"{channel}.{k}": v for k, v in values.items()})
        # Start decoupled (m = i) with wheel inertia 10% of m, scaled so that the diagonal of the
        # mass matrix matches each wheel's normalised equivalent inertia.
        mass = fixed[f"{SHARED_SECTION}.base_mass"]
        r, track = geometry["wheel_radius_m"], geometry["track_width_m"]
        m = mass * r**2 / 4.0
        yaw = fixed.get(f"{SHARED_SECTION}.yaw_inertia", m * track**2 / r**2)
        i = yaw * r**2 / track**2
        start[f"{SHARED_SECTION}.base_mass"] = mass
        start[f"{SHARED_SECTION}.yaw_inertia"] = yaw
        for channel in group:
            diagonal = 0.1 * m + m + i
            factor = diagonal / max(start[f"{channel}.inertia"], 1e-9)
            for p in ("input_gain", "viscous_friction", "coulomb_friction", "torque_offset"):
                start[f"{channel}.{p}"] *= factor
            start[f"{channel}.inertia"] = 0.1 * m
        return start


def coupled_step(
    speed: NDArray[np.float64],
    voltage: NDArray[np.float64],
    dt: float,
    inertia: NDArray[np.float64],
    input_gain: NDArray[np.float64],
    viscous_friction: NDArray[np.float64],
    coulomb_friction: NDArray[np.float64],
    torque_offset: NDArray[np.float64],
    base_mass: float,
    yaw_inertia: float,
    wheel_radius_m: float,
    track_width_m: float,
) -> NDArray[np.float64]:
    """One sample of the coupled two-wheel structure (module docstring); speeds (..., 2).

    Per-wheel parameters have shape (2,) [left, right].
    """
    w = np.asarray(speed, dtype=float)
    v = np.asarray(voltage, dtype=float)
    m = base_mass * wheel_radius_m**2 / 4.0
    i = yaw_inertia * wheel_radius_m**2 / track_width_m**2
    inertia = np.asarray(inertia, dtype=float)
    b = np.asarray(viscous_friction, dtype=float)
    tau_c = np.asarray(coulomb_friction, dtype=float)
    drive = np.asarray(input_gain) * v - np.asarray(torque_offset)
    sign = np.where(w != 0.0, np.sign(w), np.where(np.abs(drive) > tau_c, np.sign(drive), 0.0))
    rhs_torque = drive - tau_c * sign
    # (M + h/2 B) w+ = (M - h/2 B) w + h tau, solved in closed form for the 2x2 system.
    a11 = inertia[0] + m + i + 0.5 * dt * b[0]
    a22 = inertia[1] + m + i + 0.5 * dt * b[1]
    a12 = m - i
    r1 = (inertia[0] + m + i - 0.5 * dt * b[0]) * w[..., 0] + a12 * w[..., 1]
    r1 = r1 + dt * rhs_torque[..., 0]
    r2 = a12 * w[..., 0] + (inertia[1] + m + i - 0.5 * dt * b[1]) * w[..., 1]
    r2 = r2 + dt * rhs_torque[..., 1]
    det = a11 * a22 - a12 * a12
    nxt = np.stack([(a22 * r1 - a12 * r2) / det, (a11 * r2 - a12 * r1) / det], axis=-1)
    # Stop at zero instead of crossing it; a stuck wheel stays at rest.
    nxt = np.where((sign == 0.0) | (sign * nxt < 0.0), 0.0, nxt)
    return np.asarray(nxt, dtype=float)


def coupled_step_symbolic(
    w: Any,
    voltage: Any,
    dt: Any,
    left: dict[str, Any],
    right: dict[str, Any],
    coupling: dict[str, Any],
) -> Any:
    """The coupled step (:func:`coupled_step`) as a CasADi expression; ``w``, ``voltage`` 2x1."""
    import casadi as ca

    if_else = ca.if_else
    r, track = coupling["wheel_radius_m"], coupling["track_width_m"]
    m = coupling["base_mass"] * r**2 / 4.0
    i = coupling["yaw_inertia"] * r**2 / track**2
    signs, torques = [], []
    for k, p in enumerate((left, right)):
        drive = p["input_gain"] * voltage[k] - p["torque_offset"]
        restart = if_else(ca.fabs(drive) > p["coulomb_friction"], ca.sign(drive), 0.0)
        sign = if_else(w[k] != 0.0, ca.sign(w[k]), restart)
        signs.append(sign)
        torques.append(drive - p["coulomb_friction"] * sign)
    a11 = left["inertia"] + m + i + 0.5 * dt * left["viscous_friction"]
    a22 = right["inertia"] + m + i + 0.5 * dt * right["viscous_friction"]
    a12 = m - i
    r1 = (left["inertia"] + m + i - 0.5 * dt * left["viscous_friction"]) * w[0] + a12 * w[1]
    r1 = r1 + dt * torques[0]
    r2 = a12 * w[0] + (right["inertia"] + m + i - 0.5 * dt * right["viscous_friction"]) * w[1]
    r2 = r2 + dt * torques[1]
    det = a11 * a22 - a12 * a12
    nxt = [(a22 * r1 - a12 * r2) / det, (a11 * r2 - a12 * r1) / det]
    out = [
        if_else(ca.logic_or(signs[k] == 0.0, signs[k] * nxt[k] < 0.0), 0.0, nxt[k])
        for k in range(2)
    ]
    return ca.vertcat(*out)
