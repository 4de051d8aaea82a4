"""The controller kinds, registered in one place: what each provides to the rest of the toolkit.

Two kinds (the gain file's ``controller: proposed | pid``):

- ``proposed``: the paper's law, feedback linearisation + LQR on the tracking error + a linear
  extended state observer (LESO) estimating the human's velocity ``d_hat``;
- ``pid``: the baseline, a PID per feedback-linearised axis (no observer).

For each kind the registry gives the gain-file section only that kind has (``pid``, or none), the
gains the symbolic loop takes in order (the CasADi parameter vector), the default tuning
variables, whether it runs the LESO, and the labels reports use. The gain file, the controller,
the stability analysis and the CasADi loop ask the kind instead of comparing names.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from mrba_tune.control.pid_section import PidGains
from mrba_tune.errors import ConfigError, closest_match

#: Discretisations of the LESO (``observer.form`` of a gain file): the gains are per step
#: (``discrete``, the paper's) or per second and scaled by the period (``continuous``).
OBSERVER_FORMS = ("discrete", "continuous")

#: Gains of the symbolic loop (mrba_tune.sim.casadi_loop), in the order of its parameter vector.
PROPOSED_GAIN_NAMES = ("k_x", "k_y", "beta_1", "beta_2", "beta_3", "beta_4")
PID_GAIN_NAMES = ("kp_x", "kp_y", "ki_x", "ki_y", "kd_x", "kd_y")
#: What the LESO is fed as v (``observer.input``): ``applied``, M(x) times the command after the
#: limits, delayed by the computation delay (what the base was given; the default);
#: ``command``, the unclipped v the law computed (the paper's eq. 14 read literally);
#: ``measured``, M(x) times the base velocity from the wheel encoders; ``predicted``, M(x)
#: times the drive model's base velocity for the commands actually sent (what ``applied``
#: should be on a lagging drive). The order is the index the loops use: append, never reorder.
OBSERVER_INPUTS = ("applied", "command", "measured", "predicted")
#: The LESO's anti-windup (``observer.anti_windup``): ``conditional`` integration (d_hat is
#: held on a sample where a limit binds that the observer input does not show) or ``none``.
ANTI_WINDUP_MODES = ("conditional", "none")
#: The proposed law's default tuning variables: LQR gains and one observer bandwidth per axis.
PROPOSED_TUNING_VARIABLES = (
    "k_x",
    "k_y",
    "observer_bandwidth_x_rad_s",
    "observer_bandwidth_y_rad_s",
)


def _read_pid_section(data: Any, where: str, sample_rate_hz: float) -> Any:
    return PidGains.from_dict(data, where, sample_rate_hz)


def _write_pid_section(section: Any) -> dict[str, Any]:
    return dict(section.to_dict())


@dataclass(frozen=True)
class ControllerKind:
    """One controller kind and what it provides.

    ``read_section(data, where, sample_rate_hz)`` validates the kind's own gain-file section
    (``gain_section``) and ``write_section(value)`` writes it back; both are None when the kind
    has no section of its own (the ``lqr`` and ``observer`` sections are in every gain file).
    """

    name: str
    description: str
    #: Label in figures and tables.
    label: str
    #: The label of a tuned gain file of this kind (``gains.yaml`` / ``gains_pid.yaml``).
    tuned_label: str
    gain_names: tuple[str, ...]
    tuning_variables: tuple[str, ...]
    uses_observer: bool
    gain_section: str | None = None
    read_section: Callable[[Any, str, float], Any] | None = None
    write_section: Callable[[Any], dict[str, Any]] | None = None


_REGISTERED = (
    ControllerKind(
        name="proposed",
        description="feedback linearisation + LQR + linear extended state observer (the paper)",
        label="proposed",
        tuned_label="tuned",
        gain_names=PROPOSED_GAIN_NAMES,
        tuning_variables=PROPOSED_TUNING_VARIABLES,
        uses_observer=True,
    ),
    ControllerKind(
        name="pid",
        description="PID per feedback-linearised axis with derivative filter and anti-windup",
        label="PID",
        tuned_label="tuned_pid",
        gain_names=PID_GAIN_NAMES,
        tuning_variables=PID_GAIN_NAMES,
        uses_observer=False,
        gain_section="pid",
        read_section=_read_pid_section,
        write_section=_write_pid_section,
    ),
)

#: Every controller kind by name (``proposed`` first: the default).
CONTROLLER_KINDS: Mapping[str, ControllerKind] = MappingProxyType(
    {kind.name: kind for kind in _REGISTERED}
)
#: The controller names a gain file, ``--controller`` and the loops accept.
CONTROLLERS: tuple[str, ...] = tuple(CONTROLLER_KINDS)
DEFAULT_CONTROLLER = CONTROLLERS[0]
#: Gain-file sections that belong to one kind only.
KIND_SECTIONS: tuple[str, ...] = tuple(k.gain_section for k in _REGISTERED if k.gain_section)


def controller_kind(name: Any, where: str = "controller") -> ControllerKind:
    """The kind called ``name``; :class:`ConfigError` naming ``where`` and the closest match."""
    kind = CONTROLLER_KINDS.get(name) if isinstance(name, str) else None
    if kind is None:
        raise ConfigError(
            f"{where}: controller {name!r} unknown{closest_match(str(name), CONTROLLERS)}; "
            f"expected one of {list(CONTROLLERS)}"
        )
    return kind


def check_observer_form(form: Any, where: str = "observer.form") -> str:
    """``form`` if it is one of :data:`OBSERVER_FORMS`, else :class:`ConfigError`."""
    if form not in OBSERVER_FORMS:
        raise ConfigError(
            f"{where} {form!r} is unknown{closest_match(str(form), OBSERVER_FORMS)}; expected "
            f"one of {list(OBSERVER_FORMS)}"
        )
    return str(form)
