"""The interface every wheel-motor model structure implements.

A structure says which parameters each channel has (with units, per axis kind), which parameters
it shares between channels (the ``coupling`` section of the model file), how one sample is
advanced exactly (numpy, for simulation) and symbolically (CasADi, for the exact Jacobian of the
identification), which channels are fitted together, and which parameters can be fixed and which
of them set the scale. Everything that differs between structures lives in one subclass in one
module of this package; the fit, the model file, validation and simulation ask the structure.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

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
#: The model-file section (and qualified-name owner) of parameters shared between channels.
SHARED_SECTION = "coupling"
#: The scale fixed by default when a structure allows it and nothing else set the scale.
DEFAULT_SCALE = ("input_gain", 1.0)

#: (channel, local fixes, per-channel units) -> equation-error start of one channel.
ChannelEstimator = Callable[[str, Mapping[str, float], Mapping[str, str]], dict[str, float]]


class ModelStructure:
    """One model structure: parameters with units, exact and symbolic step, fixable groups.

    Subclasses set the class attributes and implement :meth:`step` and :meth:`step_symbolic`;
    the defaults describe independent first-order channels.
    """

    #: The name in the model file's ``structure`` and in ``--model``.
    name: ClassVar[str] = ""
    #: One line for ``--help`` and reports.
    description: ClassVar[str] = ""
    #: Axis kinds the structure can describe, and why when it is restricted.
    axes: ClassVar[tuple[str, ...]] = AXIS_KINDS
    axis_note: ClassVar[str] = ""
    #: Parameters shared by the channels (model file ``coupling.parameters``) -> unit.
    shared_parameters: ClassVar[dict[str, str]] = {}
    #: The channels form one system (fitted together; needs ``left`` and ``right``).
    couples_channels: ClassVar[bool] = False
    #: The step needs the robot geometry (``wheel_radius_m``, ``track_width_m``).
    needs_geometry: ClassVar[bool] = False
    #: Per-channel parameters beyond the first-order five -> unit.
    extra_channel_parameters: ClassVar[dict[str, str]] = {}
    #: True when the channel is a first-order wheel ``k_u / (J s + b)`` away from zero speed.
    single_wheel_linearisation: ClassVar[bool] = True

    # -- parameters -------------------------------------------------------------------------
    def channel_parameter_units(self, axis: str = "rotary") -> dict[str, str]:
        """Per-channel parameter names -> units for ``axis`` (``rotary`` or ``linear``)."""
        units = dict(LINEAR_PARAMETERS if axis == "linear" else FIRST_ORDER_PARAMETERS)
        units.update(self.extra_channel_parameters)
        return units

    def fixable_groups(self, axis: str = "rotary") -> dict[str, tuple[str, ...]]:
        """Names a user may fix, by where they live: ``channel`` (every channel, or
        ``CHANNEL.NAME``) and the shared section (``coupling``)."""
        groups = {"channel": tuple(self.channel_parameter_units(axis))}
        if self.shared_parameters:
            groups[SHARED_SECTION] = tuple(self.shared_parameters)
        return groups

    def scale_groups(self) -> tuple[tuple[str, ...], ...]:
        """Groups of which one parameter must be fixed (non-zero) to set the physical scale.

        Voltage and speed identify only ratios. For independent channels one scale-carrying
        parameter per channel is enough (and ``input_gain = 1`` is fixed by default).
        """
        return (tuple(FIRST_ORDER_PARAMETERS),)

    def fit_groups(self, channel_names: Sequence[str]) -> list[tuple[str, ...]]:
        """Channels fitted together: independent channels alone, coupled channels as one."""
        if self.couples_channels:
            return [tuple(channel_names)]
        return [(c,) for c in channel_names]

    # -- dynamics ---------------------------------------------------------------------------
    def step(
        self,
        speed: NDArray[np.float64],
        voltage_V: NDArray[np.float64],
        dt_s: float,
        channels: Mapping[str, NDArray[np.float64]],
        shared: Mapping[str, float],
    ) -> NDArray[np.float64]:
        """Advance speeds of shape (..., C) by ``dt_s`` under held voltages (exact step).

        ``channels`` maps each per-channel parameter to an array of shape (C,); ``shared`` holds
        the shared parameters and, when :attr:`needs_geometry`, the robot geometry [m].
        """
        raise NotImplementedError

    def step_symbolic(
        self,
        speed: Any,
        voltage_V: Any,
        dt_s: Any,
        channels: Sequence[Mapping[str, Any]],
        shared: Mapping[str, Any],
    ) -> Any:
        """:meth:`step` as a CasADi expression; ``speed`` and ``voltage_V`` are C x 1 and
        ``channels`` holds one mapping of parameter expressions per channel."""
        raise NotImplementedError

    def mass_matrix(
        self, inertia: NDArray[np.float64], shared: Mapping[str, float]
    ) -> NDArray[np.float64]:
        """Inertia (mass) matrix of the channels: diagonal for independent channels."""
        return np.diag(np.asarray(inertia, dtype=float))

    def straight_line_inertia(
        self, inertia: NDArray[np.float64], shared: Mapping[str, float]
    ) -> NDArray[np.float64]:
        """Each wheel's inertia in straight-line motion (the row sums of the mass matrix)."""
        return np.asarray(inertia, dtype=float)

    # -- identification ---------------------------------------------------------------------
    def scale_decision(
        self, channel_names: Sequence[str], fixed: dict[str, float], axis: str = "rotary"
    ) -> dict[str, Any]:
        """Make the scale explicit: which fixed parameter sets the units.

        Adds ``DEFAULT_SCALE`` to ``fixed`` (qualified names) for channels without one.
        """
        scale_names = {name for group in self.scale_groups() for name in group}
        gain_unit, forces, length = (
            ("N/V", "forces", "m") if axis == "linear" else ("N m/V", "torques", "rad")
        )
        decisions: dict[str, str | None] = {}
        for channel in channel_names:
            setters = [
                q
                for q, v in fixed.items()
                if q.startswith(f"{channel}.") and q.split(".")[1] in scale_names and v != 0.0
            ]
            if setters:
                decisions[channel] = setters[0]
            else:
                name, value = DEFAULT_SCALE
                fixed[f"{channel}.{name}"] = value
                decisions[channel] = None
        if all(v is None for v in decisions.values()):
            return {
                "fixed_parameter": DEFAULT_SCALE[0],
                "value": DEFAULT_SCALE[1],
                "default": True,
                "note": f"no scale-setting parameter was fixed, so input_gain = 1 {gain_unit} was "
                f"fixed by default: a voltage-normalised model whose {forces} read as "
                f"volt-equivalents and inertia as V s^2/{length}. Only ratios are identifiable "
                "from voltage and speed; give --fix input_gain=VALUE (or another known parameter) "
                "for physical units",
            }
        set_by = sorted({v for v in decisions.values() if v is not None})
        defaulted = [c for c, v in decisions.items() if v is None]
        note = f"scale set by the fixed {', '.join(set_by)}"
        if defaulted:
            note += f"; channels {defaulted} had none and use input_gain = 1 (normalised)"
        return {"fixed_parameter": ", ".join(set_by), "default": bool(defaulted), "note": note}

    def initial_values(
        self,
        group: tuple[str, ...],
        fixed: Mapping[str, float],
        geometry: Mapping[str, float],
        estimate: ChannelEstimator,
    ) -> dict[str, float]:
        """Start of the output-error fit for one channel group (qualified names).

        ``estimate`` is the equation-error estimate of one channel
        (:func:`mrba_tune.ident.fit.equation_error_estimate` on the logs).
        """
        units = self.channel_parameter_units()
        start: dict[str, float] = {}
        for channel in group:
            local_fixed = {
                q.split(".", 1)[1]: v for q, v in fixed.items() if q.startswith(f"{channel}.")
            }
            values = estimate(channel, local_fixed, units)
            start.update({f"{channel}.{k}": v for k, v in values.items()})
        return start
