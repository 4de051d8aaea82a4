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

The structures (``first-order``, ``first-order-dead-zone``, ``coupled``) and their steps live in
:mod:`mrba_tune.ident.structures`, one module each; this module holds the model file and asks the
model's structure (:attr:`MotorModel.structure_spec`) for everything that differs between them.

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
from mrba_tune.ident.structures import STRUCTURES as _REGISTRY
from mrba_tune.ident.structures import ModelStructure, get_structure
from mrba_tune.ident.structures.base import (
    AXIS_KINDS,
    FIRST_ORDER_PARAMETERS,
    LINEAR_PARAMETERS,
    SHARED_SECTION,
)
from mrba_tune.ident.structures.coupled import (
    COUPLING_PARAMETERS,
    coupled_step,
    coupled_step_symbolic,
)
from mrba_tune.ident.structures.first_order import (
    dead_zone_voltage,
    first_order_step,
    first_order_step_symbolic,
)

# Re-exported: the step functions and unit tables live with their structure
# (mrba_tune.ident.structures); these names stay importable from here.
__all__ = [
    "AXIS_KINDS",
    "COUPLING_PARAMETERS",
    "FIRST_ORDER_PARAMETERS",
    "LINEAR_PARAMETERS",
    "SCHEMA",
    "STRUCTURES",
    "ChannelModel",
    "MotorModel",
    "Parameter",
    "channel_parameter_units",
    "check_axis",
    "coupled_step",
    "coupled_step_symbolic",
    "dead_zone_voltage",
    "first_order_step",
    "first_order_step_symbolic",
]

SCHEMA = "mrba-tune/motor-model/1"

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
# Parameters whose value sets the common scale of all torques and inertias.
SCALE_PARAMETERS = (*FIRST_ORDER_PARAMETERS, "base_mass", "yaw_inertia")
#: Names of the registered model structures (mrba_tune.ident.structures), default first.
STRUCTURES = tuple(_REGISTRY)


def check_axis(axis: str, structure: str | None = None) -> str:
    """``axis`` if it is a known axis kind that ``structure`` allows, else :class:`ConfigError`."""
    from mrba_tune.errors import closest_match

    if axis not in AXIS_KINDS:
        raise ConfigError(
            f"unknown axis kind '{axis}'{closest_match(axis, AXIS_KINDS)}; use one of "
            f"{list(AXIS_KINDS)}"
        )
    spec = _REGISTRY.get(structure) if isinstance(structure, str) else None
    if spec is not None and axis not in spec.axes:
        others = [name for name, s in _REGISTRY.items() if axis in s.axes]
        raise ConfigError(
            f"the {spec.name} structure {spec.axis_note}: it is {' or '.join(spec.axes)}; use "
            f"{' or '.join(others)} for a {axis} axis"
        )
    return axis


def channel_parameter_units(structure: str, axis: str = "rotary") -> dict[str, str]:
    """Per-channel parameter names and units of a structure (raises ConfigError if unknown)."""
    spec = get_structure(structure)
    check_axis(axis, structure)
    return spec.channel_parameter_units(axis)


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
        """Validate one parameter entry in the toolkit's one dialect (:mod:`mrba_tune.checks`):
        ``value`` and ``stderr`` numbers (never booleans or text), finite, ``stderr >= 0``;
        ``unit`` text; ``fixed`` true or false."""
        from mrba_tune import checks

        mapping = checks.mapping(data, where)
        checks.check_keys(mapping, ("value", "stderr", "unit", "fixed"), where, required=("value",))
        value = checks.number(mapping["value"], f"{where}.value")
        stderr = checks.number(mapping.get("stderr", 0.0), f"{where}.stderr", minimum=0.0)
        unit = checks.text(mapping.get("unit", ""), f"{where}.unit", empty=True)
        fixed = checks.boolean(mapping.get("fixed", False), f"{where}.fixed")
        return cls(value, stderr, unit, fixed)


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
    def structure_spec(self) -> ModelStructure:
        """The registered structure this model is (:mod:`mrba_tune.ident.structures`)."""
        return get_structure(self.structure)

    def shared_values(self) -> dict[str, float]:
        """Shared parameters and geometry the structure's step needs (empty if none)."""
        spec = self.structure_spec
        if not (spec.shared_parameters or spec.needs_geometry):
            return {}
        return self.coupling_values()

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
        own["inertia"] = self.structure_spec.straight_line_inertia(
            own["inertia"], self.shared_values()
        )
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
        p["dead_zone"] = self._channel_array("dead_zone")
        return self.structure_spec.step(speed_rad_s, voltage_V, dt_s, p, self.shared_values())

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
        shared = bool(self.structure_spec.shared_parameters)
        coupling = self.extra.get(SHARED_SECTION) if shared else None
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
        return self.structure_spec.mass_matrix(inertia, self.shared_values())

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
            if self.structure_spec.couples_channels:
                raise ConfigError(
                    f"the {self.structure} structure's wheels share one mass matrix: linearise "
                    "both (channel=None)"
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
        from mrba_tune import checks

        if "sample_rate_hz" not in data:
            raise ConfigError(f"{where}: required key 'sample_rate_hz' missing")
        low, high = SAMPLE_RATE_RANGE_HZ
        rate = checks.number(data["sample_rate_hz"], f"{where}: sample_rate_hz", above=0.0)
        if not low <= rate <= high:
            raise ConfigError(
                f"{where}: sample_rate_hz = {rate:g} is outside the documented range "
                f"{low:g}-{high:g} Hz of drive logs"
            )
        structure = data.get("structure")
        if not isinstance(structure, str) or structure not in _REGISTRY:
            from mrba_tune.errors import closest_match

            raise ConfigError(
                f"{where}: structure {structure!r} is unknown"
                f"{closest_match(str(structure), _REGISTRY)}; expected one of {list(_REGISTRY)}"
            )
        try:
            axis = check_axis(str(data.get("axis", "rotary")), structure)
        except ConfigError as error:
            raise ConfigError(f"{where}: axis: {error}") from None
        expected = get_structure(structure).channel_parameter_units(axis)
        for name, channel in channels.items():
            here = f"{where}: channels.{name}.parameters"
            reject_unknown_keys(channel.parameters, expected, here)
            checks.require_keys(channel.parameters, tuple(expected), here)
            for parameter, (lowest, highest) in PARAMETER_RANGES.items():
                if parameter not in channel.parameters:
                    continue
                value = channel.parameters[parameter].value
                if not lowest <= value <= highest:
                    raise ConfigError(
                        f"{here}.{parameter}.value = {value:g} is outside the plausible range "
                        f"{lowest:g}..{highest:g} {expected[parameter]}; check the units of the "
                        "model (or the fit it came from)"
                    )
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


#: Plausible ranges of the first-order parameters of a model file, in the file's SI units
#: (rotary: kg m^2, N m/V, N m s/rad, N m; a linear axis reads the same numbers in kg, N/V, N s/m,
#: N). From a small hobby motor's rotor (about 1e-6 kg m^2) to a loaded base's equivalent
#: inertia or mass (hundreds), with two decades of margin each side; the gains and frictions
#: are bounded where a 24 V drive would deliver absurd torques (1e4 N m/V is 2.4e5 N m). A value
#: outside is a units mistake or an unidentifiable fit, never a wheel.
PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "inertia": (1e-8, 1e5),
    "input_gain": (1e-8, 1e4),
    "viscous_friction": (0.0, 1e6),
    "coulomb_friction": (0.0, 1e6),
    "torque_offset": (-1e6, 1e6),
}
#: The sample-rate range of a model file [Hz]: drive logs are sampled at 1 Hz-100 kHz.
SAMPLE_RATE_RANGE_HZ = (1e-3, 1e6)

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
