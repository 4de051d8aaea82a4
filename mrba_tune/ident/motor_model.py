"""The wheel-motor model: parameters, the model file, and the one-sample simulation step.

First-order structure (INTERFACES.md), per wheel::

    inertia * w' = input_gain * V - viscous_friction * w - coulomb_friction * sgn(w) - torque_offset

Units: rotary kg m^2, N m/V, N m s/rad, N m, N m; a linear axis (the model file's ``axis:
linear``) has the same equation in kg, N/V, N s/m, N, N with speeds in m/s and positions in m
(:attr:`MotorModel.units` gives the labels). The voltage is held constant over a sample
(zero-order hold), and the step is the
exact solution of the piecewise-linear ODE over that sample, including a zero crossing and
sticking at zero speed when the drive torque cannot overcome Coulomb friction. It is exact at any
sample rate, so there is no integration error to discuss at 200 Hz.

Optional dead-zone (structure ``first-order-dead-zone``): the drive passes no voltage below
``dead_zone`` [V] and ``sgn(V) (|V| - dead_zone)`` above it; the step stays exact.

Coupled structure (``coupled``): the two wheels are coupled through the base's mass ``base_mass``
[kg] and yaw inertia ``yaw_inertia`` [kg m^2] (wheel radius r, track width T)::

    M_w [w_L', w_R']^T = tau_L, tau_R    (each tau as the first-order right-hand side)
    M_w = [[J_L + m + i, m - i], [m - i, J_R + m + i]],  m = base_mass r^2 / 4,
                                                            i = yaw_inertia r^2 / T^2

where ``inertia`` is each wheel's own (wheel, rotor and gearbox) inertia. Scheme: trapezoidal
(Crank-Nicolson, second order, A-stable) for the inertia and viscous terms with the voltage held,
Coulomb friction held at the sign of the speed at the start of the sample; a wheel whose speed
would cross zero inside the sample stops at zero, and a wheel at rest stays at rest while its
drive torque does not exceed its Coulomb friction. At 200 Hz with a 0.25 s time constant the
trapezoidal error is about (h/tau)^2 / 12 = 5e-5 relative.

Identifiability: from voltage and speed alone only ratios are identifiable (every torque and
inertia can be scaled by one factor). Fix one scale-carrying parameter to get physical units:
:data:`SCALE_PARAMETERS` lists them. The coupled structure needs two: ``base_mass`` and one
torque scale such as ``input_gain``. The data give the mass matrix only up to a common factor
(three entries, two ratios); with the torque scale fixed the entries are known, and with the base
mass fixed they give the wheel inertias and the yaw inertia.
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
#: The same parameters of a linear (prismatic) axis: mass, force constant, forces.
LINEAR_PARAMETERS: dict[str, str] = {
    "inertia": "kg",
    "input_gain": "N/V",
    "viscous_friction": "N s/m",
    "coulomb_friction": "N",
    "torque_offset": "N",
}
#: Kinds of axis a model describes (the model file's ``axis``; rotary when absent).
AXIS_KINDS = ("rotary", "linear")
#: Units and names of the signals of each axis kind, for labels and reports.
SIGNAL_UNITS: dict[str, dict[str, str]] = {
    "rotary": {
        "position": "rad",
        "speed": "rad/s",
        "position_name": "angle",
        "speed_name": "speed",
        "position_label": "Wheel angle [rad]",
        "speed_label": "Wheel speed [rad/s]",
    },
    "linear": {
        "position": "m",
        "speed": "m/s",
        "position_name": "position",
        "speed_name": "speed",
        "position_label": "Position [m]",
        "speed_label": "Speed [m/s]",
    },
}
DEAD_ZONE_PARAMETER = ("dead_zone", "V")
COUPLING_PARAMETERS: dict[str, str] = {"base_mass": "kg", "yaw_inertia": "kg m^2"}
# Parameters whose value sets the common scale of all torques and inertias.
SCALE_PARAMETERS = (*FIRST_ORDER_PARAMETERS, "base_mass", "yaw_inertia")
STRUCTURES = ("first-order", "first-order-dead-zone", "coupled")


def check_axis(axis: str, structure: str | None = None) -> str:
    """``axis`` if it is a known axis kind that ``structure`` allows, else :class:`ConfigError`."""
    from mrba_tune.errors import closest_match

    if axis not in AXIS_KINDS:
        raise ConfigError(
            f"unknown axis kind '{axis}'{closest_match(axis, AXIS_KINDS)}; use one of "
            f"{list(AXIS_KINDS)}"
        )
    if axis == "linear" and structure == "coupled":
        raise ConfigError(
            "the coupled structure couples two wheels through the base: it is rotary; use "
            "first-order or first-order-dead-zone for a linear axis"
        )
    return axis


def channel_parameter_units(structure: str, axis: str = "rotary") -> dict[str, str]:
    """Per-channel parameter names and units of a structure (raises ConfigError if unknown)."""
    if structure not in STRUCTURES:
        from mrba_tune.errors import closest_match

        raise ConfigError(
            f"unknown model structure '{structure}'{closest_match(structure, STRUCTURES)}; "
            f"known structures are {list(STRUCTURES)}"
        )
    check_axis(axis, structure)
    units = dict(LINEAR_PARAMETERS if axis == "linear" else FIRST_ORDER_PARAMETERS)
    if structure == "first-order-dead-zone":
        units[DEAD_ZONE_PARAMETER[0]] = DEAD_ZONE_PARAMETER[1]
    return units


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
    """A wheel-motor model for one or two channels, as stored in the model file.

    ``axis`` is ``rotary`` (wheels: kg m^2, N m/V, ..., speeds in rad/s) or ``linear`` (a
    prismatic axis: kg, N/V, N s/m, N, N, speeds in m/s); the equations are the same.
    """

    structure: str
    sample_rate_hz: float
    channels: dict[str, ChannelModel]
    extra: dict[str, Any] = field(default_factory=dict)
    axis: str = "rotary"

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(self.channels)

    @property
    def units(self) -> dict[str, str]:
        """Units of this model for labels and reports.

        Keys: every parameter name (``inertia`` ... ``dead_zone``) -> its unit, and
        ``position``, ``speed`` (units), ``position_name``, ``speed_name`` (words) and
        ``position_label``, ``speed_label`` (axis labels such as ``Speed [m/s]``).
        """
        units = dict(SIGNAL_UNITS[self.axis])
        units.update(LINEAR_PARAMETERS if self.axis == "linear" else FIRST_ORDER_PARAMETERS)
        units[DEAD_ZONE_PARAMETER[0]] = DEAD_ZONE_PARAMETER[1]
        return units

    def wheel_parameters(self) -> dict[str, NDArray[np.float64]]:
        """First-order parameters of the (left, right) wheels as arrays of shape (2,).

        A single-axis model ('axis') is used for both wheels. For the coupled structure the
        ``inertia`` returned is each wheel's straight-line equivalent inertia
        ``J_i + base_mass r^2 / 2`` (its own inertia plus half the base, i.e. the row sum of the
        mass matrix), so that first-order users (drive PI design, first-order simulation) get
        the right straight-line dynamics; :meth:`wheel_step` simulates the full coupling.
        The dead-zone of ``first-order-dead-zone`` is not part of this dictionary: use
        :meth:`wheel_step` or pass ``dead_zone`` to :func:`first_order_step`.
        """
        own = self._own_wheel_parameters()
        if self.structure == "coupled":
            coupling = self.coupling_values()
            half_base = coupling["base_mass"] * coupling["wheel_radius_m"] ** 2 / 2.0
            own["inertia"] = own["inertia"] + half_base
        return own

    def _own_wheel_parameters(self) -> dict[str, NDArray[np.float64]]:
        if self.axis != "rotary":
            raise ConfigError(
                f"the motor model is a {self.axis} axis (kg, N/V, N s/m, N, N): it cannot drive "
                "the robot's wheels; identify the wheel drives (rotary) for simulate and tune"
            )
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
        """Advance wheel speeds of shape (..., 2) [left, right] by ``dt_s`` under held voltages.

        First-order structures use the exact step (with the dead-zone when the model has one);
        the coupled structure uses its trapezoidal step (module docstring).
        """
        p = self._own_wheel_parameters()
        dead_zone = self._channel_array("dead_zone")
        if self.structure == "coupled":
            coupling = self.coupling_values()
            return coupled_step(
                speed_rad_s,
                voltage_V,
                dt_s,
                p["inertia"],
                p["input_gain"],
                p["viscous_friction"],
                p["coulomb_friction"],
                p["torque_offset"],
                coupling["base_mass"],
                coupling["yaw_inertia"],
                coupling["wheel_radius_m"],
                coupling["track_width_m"],
            )
        return first_order_step(
            speed_rad_s,
            voltage_V,
            dt_s,
            p["inertia"],
            p["input_gain"],
            p["viscous_friction"],
            p["coulomb_friction"],
            p["torque_offset"],
            dead_zone=dead_zone,
        )

    def _channel_array(self, name: str) -> NDArray[np.float64]:
        """Parameter ``name`` of the (left, right) wheels, zero where a channel lacks it."""
        names = ("left", "right") if "left" in self.channels else ("axis", "axis")
        return np.array(
            [
                self.channels[c].value(name) if name in self.channels[c].parameters else 0.0
                for c in names
            ]
        )

    def coupling_values(self) -> dict[str, float]:
        """Base mass, yaw inertia, wheel radius and track width of a coupled model (SI)."""
        coupling = self.extra.get("coupling")
        if not isinstance(coupling, dict):
            raise ConfigError(f"{self.structure} motor model has no 'coupling' section")
        try:
            params = coupling["parameters"]
            return {
                "base_mass": float(params["base_mass"]["value"]),
                "yaw_inertia": float(params["yaw_inertia"]["value"]),
                "wheel_radius_m": float(coupling["wheel_radius_m"]),
                "track_width_m": float(coupling["track_width_m"]),
            }
        except (KeyError, TypeError, ValueError):
            raise ConfigError(
                "motor model: 'coupling' needs parameters.base_mass.value, "
                "parameters.yaw_inertia.value, wheel_radius_m and track_width_m"
            ) from None

    def sample(self, rng: np.random.Generator) -> MotorModel:
        """A model with the free parameters drawn from their estimated covariance.

        For robustness studies: each channel's free parameters (and the coupling parameters of a
        coupled model, jointly with the wheels) are drawn from the Gaussian N(value, covariance)
        stored in the model file; fixed parameters are kept. A draw that leaves the physical
        region (inertia, viscous friction, base mass, yaw inertia <= 0; Coulomb friction or
        dead-zone < 0) is redrawn (up to 100 times, then the nominal model is an error).
        Channels without a stored covariance are returned unchanged.
        """
        coupling = self.extra.get("coupling") if self.structure == "coupled" else None
        joint = coupling.get("covariance") if isinstance(coupling, dict) else None
        if joint:
            return self._sample_joint(rng, joint)
        channels = {}
        for name, channel in self.channels.items():
            if not channel.covariance_names:
                channels[name] = channel
                continue
            mean = np.array([channel.value(n) for n in channel.covariance_names])
            draw = _draw_physical(rng, mean, np.array(channel.covariance), channel.covariance_names)
            channels[name] = _with_values(
                channel, dict(zip(channel.covariance_names, draw, strict=False))
            )
        return MotorModel(
            self.structure, self.sample_rate_hz, channels, dict(self.extra), self.axis
        )

    def _sample_joint(self, rng: np.random.Generator, joint: dict[str, Any]) -> MotorModel:
        import copy

        names = [str(n) for n in joint["names"]]
        coupling = copy.deepcopy(self.extra["coupling"])

        def current(qualified: str) -> float:
            owner, _, parameter = qualified.partition(".")
            if owner == "coupling":
                return float(coupling["parameters"][parameter]["value"])
            return self.channels[owner].value(parameter)

        mean = np.array([current(n) for n in names])
        draw = _draw_physical(
            rng, mean, np.array(joint["matrix"], dtype=float), [n.split(".")[-1] for n in names]
        )
        updates: dict[str, dict[str, float]] = {}
        for qualified, value in zip(names, draw, strict=False):
            owner, _, parameter = qualified.partition(".")
            if owner == "coupling":
                coupling["parameters"][parameter]["value"] = float(value)
            else:
                updates.setdefault(owner, {})[parameter] = float(value)
        channels = {
            name: _with_values(channel, updates.get(name, {}))
            for name, channel in self.channels.items()
        }
        extra = dict(self.extra)
        extra["coupling"] = coupling
        return MotorModel(self.structure, self.sample_rate_hz, channels, extra, self.axis)

    def _mass_matrix(self) -> NDArray[np.float64]:
        """The inertia (mass) matrix of the channels: diagonal, or the coupled wheels' M_w."""
        inertia = np.array([self.channels[c].value("inertia") for c in self.channel_names])
        if self.structure != "coupled":
            return np.diag(inertia)
        coupling = self.coupling_values()
        r, track = coupling["wheel_radius_m"], coupling["track_width_m"]
        m = coupling["base_mass"] * r**2 / 4.0
        i = coupling["yaw_inertia"] * r**2 / track**2
        return np.array([[inertia[0] + m + i, m - i], [m - i, inertia[1] + m + i]])

    def _channel_values(self, name: str) -> NDArray[np.float64]:
        return np.array(
            [
                self.channels[c].value(name) if name in self.channels[c].parameters else 0.0
                for c in self.channel_names
            ]
        )

    def to_control(self) -> Any:
        """The model as a python-control nonlinear I/O system (continuous time).

        States and outputs ``speed_<channel>`` [rad/s or m/s], inputs ``voltage_<channel>`` [V];
        ``M w' = k_u dz(V) - b w - tau_c sgn(w) - tau_0`` with M the inertia (mass) matrix
        (diagonal, or the coupled wheels' M_w) and dz the dead-zone when the model has one. Use it
        with ``control.input_output_response``, or linearise it (:meth:`to_state_space`).

        Returns
        -------
        control.NonlinearIOSystem
        """
        import control

        names = self.channel_names
        inverse_mass = np.linalg.inv(self._mass_matrix())
        gain, viscous = self._channel_values("input_gain"), self._channel_values("viscous_friction")
        coulomb, offset = (
            self._channel_values("coulomb_friction"),
            self._channel_values("torque_offset"),
        )
        dead_zone = self._channel_values("dead_zone")

        def update(t: float, x: Any, u: Any, params: Any) -> NDArray[np.float64]:
            w, v = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
            drive = gain * dead_zone_voltage(v, dead_zone)
            torque = drive - viscous * w - coulomb * np.sign(w) - offset
            return np.asarray(inverse_mass @ torque)

        return control.nlsys(
            update,
            lambda t, x, u, params: np.asarray(x, dtype=float),
            inputs=[f"voltage_{c}" for c in names],
            outputs=[f"speed_{c}" for c in names],
            states=[f"speed_{c}" for c in names],
            name=f"motor_model_{self.structure}",
        )

    def to_state_space(self, channel: str | None = None) -> Any:
        """The linearisation as a python-control ``StateSpace`` (continuous time).

        Linearised about any speed away from zero and voltages outside the dead-zone, where
        Coulomb friction and the offset are constant torques that set the operating point but not
        the dynamics: ``A = -M^-1 diag(b)``, ``B = M^-1 diag(k_u)``, ``C = I``, ``D = 0``. For one
        first-order channel this is ``k_u / (J s + b)``.

        Parameters
        ----------
        channel : str, optional
            One channel's system (first-order structures); default: all channels (the coupled
            structure always gives both wheels, which its mass matrix couples).

        Returns
        -------
        control.StateSpace
        """
        import control

        names = self.channel_names
        inverse_mass = np.linalg.inv(self._mass_matrix())
        a = -inverse_mass @ np.diag(self._channel_values("viscous_friction"))
        b = inverse_mass @ np.diag(self._channel_values("input_gain"))
        if channel is not None:
            if channel not in names:
                raise ConfigError(f"motor model has no channel '{channel}'; it has {list(names)}")
            if self.structure == "coupled":
                raise ConfigError(
                    "the coupled structure's wheels share one mass matrix: linearise both "
                    "(channel=None)"
                )
            k = names.index(channel)
            a, b, names = a[k : k + 1, k : k + 1], b[k : k + 1, k : k + 1], (channel,)
        return control.ss(
            a,
            b,
            np.eye(len(names)),
            np.zeros((len(names), len(names))),
            inputs=[f"voltage_{c}" for c in names],
            outputs=[f"speed_{c}" for c in names],
            states=[f"speed_{c}" for c in names],
            name=f"motor_model_{self.structure}_linear",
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
            "axis": self.axis,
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
        known = ("schema", "structure", "axis", "sample_rate_hz", "channels")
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
        structure = str(data.get("structure", ""))
        try:
            axis = check_axis(str(data.get("axis", "rotary")), structure)
        except ConfigError as error:
            raise ConfigError(f"{where}: axis: {error}") from None
        return cls(structure, rate, channels, extra, axis)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model file atomically."""
        from mrba_tune.fileio import dump_yaml, write_text_atomic

        write_text_atomic(path, dump_yaml(self.to_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MotorModel:
        """Read and validate a model file."""
        from mrba_tune.fileio import read_yaml

        return cls.from_dict(read_yaml(path), where=str(path))


_POSITIVE = ("inertia", "viscous_friction", "base_mass", "yaw_inertia")
_NON_NEGATIVE = ("coulomb_friction", "dead_zone")


def _draw_physical(
    rng: np.random.Generator,
    mean: NDArray[np.float64],
    covariance: NDArray[np.float64],
    names: Any,
) -> NDArray[np.float64]:
    names = list(names)
    for _ in range(100):
        draw = rng.multivariate_normal(mean, covariance, method="eigh")
        ok = all(
            (n not in _POSITIVE or v > 0) and (n not in _NON_NEGATIVE or v >= 0)
            for n, v in zip(names, draw, strict=False)
        )
        if ok:
            return np.asarray(draw, dtype=float)
    raise ConfigError(
        "motor model: 100 draws from the parameter covariance all left the physical region; "
        "the covariance is too wide for a robustness study"
    )


def _with_values(channel: ChannelModel, values: dict[str, float]) -> ChannelModel:
    import dataclasses

    parameters = {
        name: dataclasses.replace(p, value=float(values[name])) if name in values else p
        for name, p in channel.parameters.items()
    }
    return dataclasses.replace(channel, parameters=parameters)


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
