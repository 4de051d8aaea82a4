"""Controller gains: the in-memory gain set, the paper's defaults, and the gain file.

Symbols keep the paper's meaning: ``k_x, k_y`` the diagonal LQR gain K = R^-1 B^T P, and
``beta_1 .. beta_4`` the LESO gains (beta_1, beta_2 on the x axis; beta_3, beta_4 on y).

Observer forms:

- ``discrete`` (Han's per-step reading, the default for the paper's numbers)::

      x_hat[k+1] = x_hat[k] + h (v[k] + d_hat[k]) - beta_1 e[k]
      d_hat[k+1] = d_hat[k] - beta_2 e[k]

- ``continuous`` (the paper's equations read literally, forward-Euler at the sample rate)::

      x_hat' = v + d_hat - beta_1 e,   d_hat' = -beta_2 e

with e = x_hat - x (the paper's e_1, e_2).

The gain file (schema ``mrba-tune/gains/2``, YAML) is the one artefact that reaches the robot.
:func:`save_gains` writes it atomically, only after the gain set passed the safety check
(:func:`recheck_safety`; or was forced, with a reason recorded in the file), with a SHA-256
checksum over its canonical content; :func:`load_gains` validates every key, type, range and the
checksum, so a hand-edited or corrupted file is refused, and then recomputes the safety check
from the gains and the actuator the file records: the file's own claims are checked, never
trusted. Layout::

    schema: mrba-tune/gains/2
    controller: proposed                 # or pid
    sample_rate_hz: 200.0
    setpoint: {x_m: 0.5, y_m: 0.0}
    lqr: {Q: [q_x, q_y], R: [r_x, r_y], K: [k_x, k_y]}      # K = sqrt(Q / R) per axis
    observer: {form: discrete, beta: [beta_1, beta_2, beta_3, beta_4], input: applied}
    pid: {kp: [..], ki: [..], kd: [..], derivative_filter_hz: ..}   # only when controller: pid
    limits: {max_linear_speed_m_s: .., max_angular_speed_rad_s: .., min_x_m: ..}
    actuator:                            # what the gains were checked against
      delay_samples: 0                   # computation delay; 'applied' is delayed by it
      drive: {preset: .., kind: .., rate_hz: .., bandwidth_rad_s: .., speed_estimate: ..,
              speed_filter_hz: .., feedforward: .., saturation: ..}      # or null
      wheels: {inertia: [J_L, J_R], input_gain: [..], viscous_friction: [..]}  # or null
    safety: {passed: .., forced: .., delay_samples: .., margin: .., extra_delay_samples: ..,
             actuator_included: .., spectral_radius: .., max_stable_delay: ..,
             actuator_spectral_radius: .., actuator_max_stable_delay: ..}  # + reason if forced
    provenance: {toolkit_version: .., created_utc: .., ...}
    checksum: sha256:<64 hex digits>     # over the canonical JSON of everything above

What the loader refuses (exit code 3, one line naming the field): duplicated YAML keys (this
module's own loader checks them, whatever the shared YAML reader does), tags, anchors, unknown
or missing keys, speed limits above the hard ceilings
:data:`mrba_tune.plant.robot.MAX_LINEAR_SPEED_CEILING_M_S` and
:data:`~mrba_tune.plant.robot.MAX_ANGULAR_SPEED_CEILING_RAD_S`, a ``safety.margin`` below
:data:`SAFETY_MARGIN_FLOOR`, and safety claims (``spectral_radius``, ``max_stable_delay`` and
their actuator counterparts, ``actuator_included``, ``delay_samples``) that differ from the
recomputed check. A file that claims ``passed`` but fails the recomputed check is refused with
exit code 4.

Version 1 files (``mrba-tune/gains/1``) still load, by this rule (with a
:class:`LegacyGainFileWarning`): v1 controllers fed the LESO the computed v, so
``observer.input`` is ``command``; no actuator was recorded, so ``drive`` and ``wheels`` are
None and the safety check is recomputed with the ideal actuator at the safety record's
``delay_samples`` (which becomes the controller's delay). Their checksum is verified over the
file's content as written. ``mrba-tune export OLD.yaml --format gains --out NEW.yaml`` writes
them as version 2.
"""

from __future__ import annotations

import functools
import json
import math
import os
import warnings
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mrba_tune import checks
from mrba_tune.control.kinds import ANTI_WINDUP_MODES, CONTROLLER_KINDS
from mrba_tune.control.kinds import CONTROLLERS as CONTROLLERS
from mrba_tune.control.kinds import OBSERVER_FORMS as OBSERVER_FORMS
from mrba_tune.control.kinds import OBSERVER_INPUTS as OBSERVER_INPUTS
from mrba_tune.control.pid_section import PidGains as PidGains
from mrba_tune.control.stability import check_gains
from mrba_tune.errors import ConfigError, UnsafeGainsError, reject_unknown_keys
from mrba_tune.plant.drive import DriveModel

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

    from mrba_tune.control.stability import SafetyReport
    from mrba_tune.plant.model import Plant

SCHEMA = "mrba-tune/gains/2"
#: The first gain-file version, still read (module docstring: the load rule).
SCHEMA_V1 = "mrba-tune/gains/1"
OBSERVER_KEYS = ("form", "beta", "input")
CHECKSUM_PREFIX = "sha256:"
#: Relative tolerance of the stored K against sqrt(Q / R).
K_RELATIVE_TOLERANCE = 1e-9
#: The smallest stability margin the safety check is run with, whatever a file or a caller asks
#: for: spectral radius <= 1 - 0.005 = 0.995. At 200 Hz that refuses any loop mode decaying more
#: slowly than a time constant of -h / ln(0.995) = 1.0 s; a file can raise it, never lower it.
SAFETY_MARGIN_FLOOR = 0.005
#: The smallest extra delay [samples] the loop must tolerate (the ``delay_robustness`` check).
EXTRA_DELAY_FLOOR = 1
#: Absolute tolerance of a file's claimed spectral radii against the recomputed ones: far above
#: the rounding of an eigenvalue computation (~1e-15), far below any margin (0.005).
SPECTRAL_RADIUS_TOLERANCE = 1e-6

PAPER_SAMPLE_RATE_HZ = 200.0
PAPER_Q = (200.0, 200.0)
PAPER_R = (1.0, 1.0)
PAPER_BETA = (1.0, 200.0 / 3.0, 1.0, 200.0 / 3.0)

_HEADER = (
    "# mrba-tune gain file. Do not edit by hand: the checksum covers every value, and a\n"
    "# changed file is refused. Regenerate it with 'mrba-tune tune', or re-sign an intended\n"
    "# edit with 'mrba-tune export FILE --format gains --accept-edits --out FILE'.\n"
)


class ForcedGainsWarning(UserWarning):
    """Loading a gain file whose gains failed the safety check and were written with force."""


class LegacyGainFileWarning(UserWarning):
    """Loading a version 1 gain file, read by the documented rule (module docstring)."""


class GainFileChecksumError(ConfigError):
    """A gain file whose checksum does not match its content (changed after it was written)."""


def lqr_gain(q: float, r: float) -> float:
    """The LQR gain of one decoupled axis (A = 0, B = 1): K = sqrt(q / r)."""
    return math.sqrt(q / r)


@dataclass(frozen=True)
class ControllerLimits:
    """Limits the runtime controller enforces on its output and input."""

    max_linear_speed_m_s: float = 2.0
    max_angular_speed_rad_s: float = 3.0
    min_x_m: float = 0.15  # feedback linearisation divides by x; refuse to act below this

    def to_dict(self) -> dict[str, Any]:
        return {
            "max_linear_speed_m_s": float(self.max_linear_speed_m_s),
            "max_angular_speed_rad_s": float(self.max_angular_speed_rad_s),
            "min_x_m": float(self.min_x_m),
        }

    @classmethod
    def from_dict(cls, data: Any, where: str) -> ControllerLimits:
        mapping = checks.mapping(data, where)
        names = ("max_linear_speed_m_s", "max_angular_speed_rad_s", "min_x_m")
        checks.exact_keys(mapping, names, where)
        values = [checks.number(mapping[name], f"{where}.{name}", above=0.0) for name in names]
        limits = cls(*values)
        limits.check_ceilings(where)
        return limits

    def check_ceilings(self, where: str) -> None:
        """Refuse speed limits above the hard ceilings of :mod:`mrba_tune.plant.robot`
        (:class:`ConfigError` naming the field)."""
        from mrba_tune.plant.robot import (
            MAX_ANGULAR_SPEED_CEILING_RAD_S,
            MAX_LINEAR_SPEED_CEILING_M_S,
        )

        ceilings = (
            ("max_linear_speed_m_s", self.max_linear_speed_m_s, MAX_LINEAR_SPEED_CEILING_M_S),
            (
                "max_angular_speed_rad_s",
                self.max_angular_speed_rad_s,
                MAX_ANGULAR_SPEED_CEILING_RAD_S,
            ),
        )
        for name, value, ceiling in ceilings:
            if not value <= ceiling:
                raise ConfigError(
                    f"{where}.{name} = {value} is above the hard ceiling {ceiling} that the "
                    "toolkit enforces behind a person with poor balance; lower it"
                )


@dataclass(frozen=True)
class SafetyRecord:
    """What the gain file says about the safety check it passed (or was forced past).

    ``passed`` is the outcome of :func:`mrba_tune.control.stability.check_gains` when the file was
    written; ``forced`` and ``reason`` record a deliberate override (``forced`` implies
    ``passed`` is false). The other fields are the check's settings and headline figures.
    """

    passed: bool = True
    forced: bool = False
    reason: str = ""
    delay_samples: int = 0
    margin: float = 0.005
    extra_delay_samples: int = 1
    actuator_included: bool = False
    spectral_radius: float | None = None
    max_stable_delay: int | None = None
    actuator_spectral_radius: float | None = None
    actuator_max_stable_delay: int | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "passed": self.passed,
            "forced": self.forced,
            "delay_samples": int(self.delay_samples),
            "margin": float(self.margin),
            "extra_delay_samples": int(self.extra_delay_samples),
            "actuator_included": self.actuator_included,
            "spectral_radius": None
            if self.spectral_radius is None
            else float(self.spectral_radius),
            "max_stable_delay": self.max_stable_delay,
            "actuator_spectral_radius": None
            if self.actuator_spectral_radius is None
            else float(self.actuator_spectral_radius),
            "actuator_max_stable_delay": self.actuator_max_stable_delay,
        }
        if self.forced:
            out["reason"] = self.reason
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str, schema: str = SCHEMA) -> SafetyRecord:
        """Validate a safety section (``schema`` v1 has no ``actuator_*`` figures)."""
        mapping = checks.mapping(data, where)
        required: tuple[str, ...] = (
            "passed",
            "forced",
            "delay_samples",
            "margin",
            "extra_delay_samples",
            "actuator_included",
            "spectral_radius",
            "max_stable_delay",
        )
        if schema != SCHEMA_V1:
            required = (*required, "actuator_spectral_radius", "actuator_max_stable_delay")
        reject_unknown_keys(mapping, (*required, "reason"), where)
        checks.require_keys(mapping, required, where)
        passed = checks.boolean(mapping["passed"], f"{where}.passed")
        forced = checks.boolean(mapping["forced"], f"{where}.forced")
        reason = mapping.get("reason", "")
        if forced:
            if not isinstance(reason, str) or not reason.strip():
                raise ConfigError(f"{where}: forced: true needs a non-empty 'reason' (a string)")
            if passed:
                raise ConfigError(f"{where}: forced: true contradicts passed: true")
        elif "reason" in mapping:
            raise ConfigError(f"{where}: 'reason' is only allowed with forced: true")
        elif not passed:
            raise ConfigError(
                f"{where}: passed: false without forced: true; a gain file that failed the "
                "safety check can only be written with --force and a reason"
            )
        radius = mapping["spectral_radius"]
        delay = mapping["max_stable_delay"]
        actuator_radius = mapping.get("actuator_spectral_radius")
        actuator_delay = mapping.get("actuator_max_stable_delay")
        return cls(
            passed=passed,
            forced=forced,
            reason=str(reason) if forced else "",
            delay_samples=checks.integer(
                mapping["delay_samples"], f"{where}.delay_samples", minimum=0
            ),
            margin=_margin(mapping["margin"], f"{where}.margin"),
            extra_delay_samples=checks.integer(
                mapping["extra_delay_samples"], f"{where}.extra_delay_samples", minimum=0
            ),
            actuator_included=checks.boolean(
                mapping["actuator_included"], f"{where}.actuator_included"
            ),
            spectral_radius=None
            if radius is None
            else checks.number(radius, f"{where}.spectral_radius", minimum=0.0),
            max_stable_delay=None
            if delay is None
            else checks.integer(delay, f"{where}.max_stable_delay", minimum=-1),
            actuator_spectral_radius=None
            if actuator_radius is None
            else checks.number(actuator_radius, f"{where}.actuator_spectral_radius", minimum=0.0),
            actuator_max_stable_delay=None
            if actuator_delay is None
            else checks.integer(actuator_delay, f"{where}.actuator_max_stable_delay", minimum=-1),
        )

    @classmethod
    def from_report(
        cls, report: SafetyReport, forced: bool = False, reason: str = ""
    ) -> SafetyRecord:
        return cls(
            passed=report.passed,
            forced=forced,
            reason=reason if forced else "",
            delay_samples=report.delay_samples,
            margin=report.margin,
            extra_delay_samples=report.extra_delay_samples,
            actuator_included=report.actuator_included,
            spectral_radius=report.spectral_radius,
            max_stable_delay=report.max_stable_delay,
            actuator_spectral_radius=report.actuator_spectral_radius,
            actuator_max_stable_delay=report.actuator_max_stable_delay,
        )


_TOP_LEVEL_KEYS_V1 = (
    "schema",
    "controller",
    "sample_rate_hz",
    "setpoint",
    "lqr",
    "observer",
    "pid",
    "limits",
    "safety",
    "provenance",
    "checksum",
)
_TOP_LEVEL_KEYS = (*_TOP_LEVEL_KEYS_V1[:8], "actuator", *_TOP_LEVEL_KEYS_V1[8:])
_WHEEL_NAMES = ("inertia", "input_gain", "viscous_friction")


@dataclass(frozen=True)
class WheelParameters:
    """The linear parameters of the two wheels (left, right) that the drive analysis needs.

    Rotary SI units at the wheel: ``inertia`` [kg m^2] and ``input_gain`` [N m/V] (> 0),
    ``viscous_friction`` [N m s/rad] (>= 0), of the first-order wheel of the motor model
    ``inertia w' = input_gain V - viscous_friction w - ...``. Coulomb friction and the torque
    offset drop out of the linearised loop, so they are not recorded.
    """

    inertia: tuple[float, float]
    input_gain: tuple[float, float]
    viscous_friction: tuple[float, float]

    def to_dict(self) -> dict[str, Any]:
        return {name: [float(v) for v in getattr(self, name)] for name in _WHEEL_NAMES}

    @classmethod
    def from_dict(cls, data: Any, where: str) -> WheelParameters:
        mapping = checks.mapping(data, where)
        checks.exact_keys(mapping, _WHEEL_NAMES, where)
        inertia = checks.number_list(mapping["inertia"], 2, f"{where}.inertia", above=0.0)
        gain = checks.number_list(mapping["input_gain"], 2, f"{where}.input_gain", above=0.0)
        friction = checks.number_list(
            mapping["viscous_friction"], 2, f"{where}.viscous_friction", minimum=0.0
        )
        return cls((inertia[0], inertia[1]), (gain[0], gain[1]), (friction[0], friction[1]))

    @classmethod
    def from_model(cls, model: Any) -> WheelParameters:
        """The wheels of a :class:`~mrba_tune.ident.motor_model.MotorModel`: channels ``left`` and
        ``right``, or one channel (``axis``) used for both wheels."""
        channels = model.channels
        if "left" in channels and "right" in channels:
            chosen = (channels["left"], channels["right"])
        elif len(channels) == 1:
            only = next(iter(channels.values()))
            chosen = (only, only)
        else:
            raise ConfigError(
                f"motor model channels {sorted(channels)}: expected 'left' and 'right', or one "
                "channel for both wheels"
            )

        def pair(name: str) -> tuple[float, float]:
            return (float(chosen[0].value(name)), float(chosen[1].value(name)))

        return cls(pair("inertia"), pair("input_gain"), pair("viscous_friction"))

    @classmethod
    def from_plant(cls, plant: Any) -> WheelParameters:
        """The wheels of a :class:`mrba_tune.plant.model.Plant` (its per-wheel arrays)."""

        def pair(values: Any) -> tuple[float, float]:
            return (float(values[0]), float(values[1]))

        return cls(pair(plant.inertia), pair(plant.input_gain), pair(plant.viscous_friction))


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
    safety: SafetyRecord = field(default_factory=SafetyRecord)
    observer_input: str = "measured"  # one of OBSERVER_INPUTS (the tuner's winner, measured)
    # The LESO's anti-windup, one of ANTI_WINDUP_MODES (a file without the key: "none", what
    # gain files were made with before it existed).
    anti_windup: str = "conditional"
    # The actuator the gains are for: the computation delay [samples] the controller accounts
    # for (the 'applied' observer input is delayed by it) and the drive model (None: not recorded).
    delay_samples: int = 0
    drive: DriveModel | None = None
    # The linear wheel parameters the drive analysis needs (None: made without a motor model).
    wheels: WheelParameters | None = None

    @property
    def k(self) -> tuple[float, float]:
        """(k_x, k_y) = sqrt(q / r) per axis."""
        return (lqr_gain(self.q[0], self.r[0]), lqr_gain(self.q[1], self.r[1]))

    @property
    def period_s(self) -> float:
        """Controller period h = 1 / sample_rate_hz [s]."""
        return 1.0 / self.sample_rate_hz

    def to_dict(self) -> dict[str, Any]:
        """The gain file's content without the checksum (JSON/YAML-ready, floats as floats)."""
        out: dict[str, Any] = {
            "schema": SCHEMA,
            "controller": self.controller,
            "sample_rate_hz": float(self.sample_rate_hz),
            "setpoint": {"x_m": float(self.setpoint_x_m), "y_m": float(self.setpoint_y_m)},
            "lqr": {
                "Q": [float(v) for v in self.q],
                "R": [float(v) for v in self.r],
                "K": [float(v) for v in self.k],
            },
            "observer": {
                "form": self.observer_form,
                "beta": [float(v) for v in self.beta],
                "input": self.observer_input,
                "anti_windup": self.anti_windup,
            },
        }
        if self.pid is not None:
            out["pid"] = self.pid.to_dict()
        out["limits"] = self.limits.to_dict()
        out["actuator"] = {
            "delay_samples": int(self.delay_samples),
            "drive": None if self.drive is None else self.drive.to_dict(),
            "wheels": None if self.wheels is None else self.wheels.to_dict(),
        }
        out["safety"] = self.safety.to_dict()
        out["provenance"] = checks.plain(self.provenance, "provenance")
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "gain set") -> GainSet:
        """Validate a gain file's content (schema, keys, types, finiteness, ranges).

        A ``checksum`` key is allowed (and its format checked) but not verified here: that is
        :func:`load_gains`'s job, since it needs the file's whole content. Version 1 content is
        read by the rule of the module docstring (observer input ``command``, no actuator,
        the safety record's delay).
        """
        mapping = checks.mapping(data, where)
        version = mapping.get("schema")
        if version not in (SCHEMA, SCHEMA_V1):
            raise ConfigError(
                f"{where}: schema is {version!r}; this toolkit reads {SCHEMA!r} (and "
                f"{SCHEMA_V1!r}) gain files"
            )
        legacy = version == SCHEMA_V1
        reject_unknown_keys(mapping, _TOP_LEVEL_KEYS_V1 if legacy else _TOP_LEVEL_KEYS, where)
        required: tuple[str, ...] = (
            "controller",
            "sample_rate_hz",
            "setpoint",
            "lqr",
            "observer",
            "limits",
        )
        if not legacy:
            required = (*required, "actuator")
        checks.require_keys(mapping, (*required, "safety", "provenance"), where)
        controller = checks.choice(mapping["controller"], CONTROLLERS, f"{where}: controller")
        kind = CONTROLLER_KINDS[controller]
        rate = checks.number(mapping["sample_rate_hz"], f"{where}.sample_rate_hz", above=0.0)

        setpoint = checks.mapping(mapping["setpoint"], f"{where}.setpoint")
        checks.exact_keys(setpoint, ("x_m", "y_m"), f"{where}.setpoint")
        x_m = checks.number(setpoint["x_m"], f"{where}.setpoint.x_m", above=0.0)
        y_m = checks.number(setpoint["y_m"], f"{where}.setpoint.y_m")

        lqr = checks.mapping(mapping["lqr"], f"{where}.lqr")
        checks.exact_keys(lqr, ("Q", "R", "K"), f"{where}.lqr")
        q = checks.number_list(lqr["Q"], 2, f"{where}.lqr.Q", above=0.0)
        r = checks.number_list(lqr["R"], 2, f"{where}.lqr.R", above=0.0)
        k = checks.number_list(lqr["K"], 2, f"{where}.lqr.K", above=0.0)
        expected_k = [lqr_gain(q[i], r[i]) for i in range(2)]
        for i in range(2):
            if abs(k[i] - expected_k[i]) > K_RELATIVE_TOLERANCE * expected_k[i]:
                raise ConfigError(
                    f"{where}.lqr.K = {k} is inconsistent with sqrt(Q / R) = {expected_k} "
                    f"(relative tolerance {K_RELATIVE_TOLERANCE}); K is derived from Q and R: "
                    "change Q or R instead and re-export"
                )

        observer = dict(checks.mapping(mapping["observer"], f"{where}.observer"))
        anti_windup = observer.pop("anti_windup", "none")
        checks.choice(anti_windup, ANTI_WINDUP_MODES, f"{where}.observer.anti_windup")
        checks.exact_keys(
            observer, ("form", "beta") if legacy else OBSERVER_KEYS, f"{where}.observer"
        )
        # v1 controllers fed the LESO the v the law computed: the 'command' input.
        observer_input = "command" if legacy else observer["input"]
        checks.choice(observer_input, OBSERVER_INPUTS, f"{where}.observer.input")
        form = checks.choice(observer["form"], OBSERVER_FORMS, f"{where}.observer.form")
        beta = checks.number_list(observer["beta"], 4, f"{where}.observer.beta", above=0.0)

        # Each kind's own section (the registry's gain_section): required for that kind only.
        sections: dict[str, Any] = {}
        for other in CONTROLLER_KINDS.values():
            section = other.gain_section
            if section is None or other.read_section is None:
                continue
            if other is kind:
                if section not in mapping:
                    raise ConfigError(
                        f"{where}: controller is {kind.name!r} but the {section!r} section is "
                        "missing"
                    )
                sections[section] = other.read_section(mapping[section], f"{where}.{section}", rate)
            elif section in mapping:
                raise ConfigError(
                    f"{where}: a {section!r} section is present but controller is "
                    f"{controller!r}; remove it or set controller: {other.name}"
                )
        pid: PidGains | None = sections.get("pid")
        limits = ControllerLimits.from_dict(mapping["limits"], f"{where}.limits")
        if limits.min_x_m >= x_m:
            raise ConfigError(
                f"{where}.limits.min_x_m = {limits.min_x_m} must be below setpoint.x_m = {x_m}"
            )
        safety = SafetyRecord.from_dict(mapping["safety"], f"{where}.safety", str(version))
        drive: DriveModel | None = None
        wheels: WheelParameters | None = None
        if legacy:
            delay_samples = safety.delay_samples  # the delay v1 gains were checked at
        else:
            actuator = checks.mapping(mapping["actuator"], f"{where}.actuator")
            checks.exact_keys(actuator, ("delay_samples", "drive", "wheels"), f"{where}.actuator")
            delay_samples = checks.integer(
                actuator["delay_samples"], f"{where}.actuator.delay_samples", minimum=0
            )
            if actuator["drive"] is not None:
                drive = _drive(actuator["drive"], f"{where}.actuator.drive", rate)
            if actuator["wheels"] is not None:
                wheels = WheelParameters.from_dict(actuator["wheels"], f"{where}.actuator.wheels")
        provenance = checks.mapping(mapping["provenance"], f"{where}.provenance")
        checks.plain(provenance, f"{where}.provenance")
        if "checksum" in mapping:
            _checksum_format(mapping["checksum"], where)
        return cls(
            controller=str(controller),
            sample_rate_hz=rate,
            setpoint_x_m=x_m,
            setpoint_y_m=y_m,
            q=(q[0], q[1]),
            r=(r[0], r[1]),
            observer_form=str(form),
            beta=(beta[0], beta[1], beta[2], beta[3]),
            pid=pid,
            limits=limits,
            provenance=dict(provenance),
            safety=safety,
            observer_input=str(observer_input),
            anti_windup=str(anti_windup),
            delay_samples=delay_samples,
            drive=drive,
            wheels=wheels,
        )


def paper_gains(
    setpoint_x_m: float = 0.5,
    setpoint_y_m: float = 0.0,
    observer_input: str = "command",
    anti_windup: str = "none",
) -> GainSet:
    """The paper's gains: Q = diag(200, 200), R = I, beta = (1, 200/3, 1, 200/3) at 200 Hz.

    By default as the paper reads them: the LESO fed ``command`` (the v the law computed, eq. 14
    read literally) and no anti-windup (the paper has none); pass ``observer_input`` and
    ``anti_windup="conditional"`` for another reading.
    """
    return GainSet(
        setpoint_x_m=setpoint_x_m,
        setpoint_y_m=setpoint_y_m,
        observer_input=observer_input,
        anti_windup=anti_windup,
    )


# --------------------------------------------------------------------------------------------
# Checksum, provenance, save and load
# --------------------------------------------------------------------------------------------


def canonical_json(content: Mapping[str, Any]) -> str:
    """The canonical text the checksum covers: key-sorted, compact JSON; NaN/inf refused."""
    return json.dumps(
        content, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    )


def gains_checksum(gains: GainSet) -> str:
    """``"sha256:<hex>"`` of the canonical JSON of ``gains.to_dict()`` (everything but the
    checksum itself)."""
    from mrba_tune.fileio import sha256_text

    return CHECKSUM_PREFIX + sha256_text(canonical_json(gains.to_dict()))


def make_provenance(
    study: str | None = None,
    model_path: str | os.PathLike[str] | None = None,
    trajectory_paths: Iterable[str | os.PathLike[str]] = (),
    objective: Mapping[str, Any] | str | None = None,
    holdout_metrics: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The provenance section: toolkit version, UTC time, study, SHA-256 of the inputs.

    Parameters
    ----------
    study : str, optional
        Name or path of the study file.
    model_path : path, optional
        The motor model file the gains were tuned on (its SHA-256 is recorded).
    trajectory_paths : paths
        The tuning trajectories (SHA-256 of each, keyed by file name as given).
    objective : mapping or str, optional
        The tuning objective (its definition and final value).
    holdout_metrics : mapping, optional
        Metrics on trajectories not used for tuning.
    extra : mapping, optional
        More JSON-compatible entries.
    """
    from mrba_tune import __version__
    from mrba_tune.fileio import sha256_file

    out: dict[str, Any] = {"toolkit_version": __version__, "created_utc": _utc_now()}
    if study is not None:
        out["study"] = str(study)
    try:
        if model_path is not None:
            out["model_sha256"] = sha256_file(model_path)
        hashes = {str(path): sha256_file(path) for path in trajectory_paths}
    except OSError as error:
        raise ConfigError(f"provenance: cannot hash an input file ({error})") from None
    if hashes:
        out["trajectories_sha256"] = hashes
    if objective is not None:
        out["objective"] = objective if isinstance(objective, str) else dict(objective)
    if holdout_metrics is not None:
        out["holdout_metrics"] = dict(holdout_metrics)
    if extra:
        out.update(extra)
    return checks.plain(out, "provenance")


# --------------------------------------------------------------------------------------------
# The safety check, recomputed from the gains and the actuator they record
# --------------------------------------------------------------------------------------------


def actuator_plant(gains: GainSet) -> Plant | None:
    """The plant the gain set records, for the safety check: its wheels (Coulomb friction and
    torque offset 0: they drop out of the linear loop), its drive and its delay.

    None (the ideal actuator) when the drive is not recorded, is ``ideal``, or no wheels are
    recorded (the drive's loop cannot be built without them).
    """
    from mrba_tune.ident.motor_model import ChannelModel, MotorModel, Parameter
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig

    drive, wheels = gains.drive, gains.wheels
    if drive is None or drive.ideal or wheels is None:
        return None
    channels = {
        name: ChannelModel(
            {
                "inertia": Parameter(wheels.inertia[i]),
                "input_gain": Parameter(wheels.input_gain[i]),
                "viscous_friction": Parameter(wheels.viscous_friction[i]),
                "coulomb_friction": Parameter(0.0),
                "torque_offset": Parameter(0.0),
            }
        )
        for i, name in enumerate(("left", "right"))
    }
    model = MotorModel("first-order", float(gains.sample_rate_hz), channels)
    robot = RobotConfig(
        controller_rate_hz=float(gains.sample_rate_hz),
        delay_samples=int(gains.delay_samples),
        drive=drive,
    )
    return Plant.build(model, robot)


def recheck_safety(
    gains: GainSet, *, margin: float | None = None, extra_delay_samples: int | None = None
) -> SafetyReport:
    """The safety check of a gain set, from its gains and the actuator it records.

    This is the one place the gain file, the runtime loader and the export call the stability
    analysis (:func:`mrba_tune.control.stability.check_gains` on the one Plant): the delay is
    ``gains.delay_samples``, the observer input ``gains.observer_input``, the drive the plant of
    :func:`actuator_plant`; ``margin`` (default: the gain set's ``safety.margin``) and
    ``extra_delay_samples`` (default: its ``safety.extra_delay_samples``) are raised to
    :data:`SAFETY_MARGIN_FLOOR` and :data:`EXTRA_DELAY_FLOOR` if below.
    """
    chosen = gains.safety.margin if margin is None else float(margin)
    extra = gains.safety.extra_delay_samples if extra_delay_samples is None else extra_delay_samples
    return check_gains(
        gains,
        delay_samples=int(gains.delay_samples),
        plant=actuator_plant(gains),
        margin=max(chosen, SAFETY_MARGIN_FLOOR),
        extra_delay_samples=max(int(extra), EXTRA_DELAY_FLOOR),
    )


def check_safety_claims(
    gains: GainSet, report: SafetyReport, where: str, *, legacy: bool = False
) -> None:
    """Hold a gain file's safety record to the recomputed ``report`` (:func:`recheck_safety`).

    Raises :class:`UnsafeGainsError` (exit code 4) when the file says ``passed`` and the check
    fails, and :class:`ConfigError` (exit code 3) for any claim that differs from the
    recomputation: ``passed`` on a forced file that now passes, ``margin`` below the floor,
    ``delay_samples`` other than the actuator's, ``actuator_included``, and the spectral radii
    (tolerance :data:`SPECTRAL_RADIUS_TOLERANCE`) and largest stable delays. ``legacy`` (a v1
    file, whose actuator was never recorded) skips the actuator claims.
    """
    record = gains.safety
    if not report.passed and not record.forced:
        raise UnsafeGainsError(
            f"{where}: safety.passed: the file says its gains passed the safety check, but the "
            f"check recomputed from its gains and actuator fails: {report.summary()}"
        )
    regenerate = "regenerate the file with 'mrba-tune tune' (or re-check it with 'mrba-tune "
    regenerate += f"export {where} --format gains --accept-edits --out FILE')"
    if report.passed and record.forced:
        raise ConfigError(
            f"{where}: safety.passed: the file says its gains failed the safety check, but the "
            f"recomputed check passes; {regenerate}"
        )
    if record.margin < SAFETY_MARGIN_FLOOR:
        raise ConfigError(
            f"{where}: safety.margin = {record.margin} is below the floor "
            f"{SAFETY_MARGIN_FLOOR} that a gain file cannot lower"
        )
    if record.delay_samples != gains.delay_samples:
        raise ConfigError(
            f"{where}: safety.delay_samples = {record.delay_samples} differs from "
            f"actuator.delay_samples = {gains.delay_samples}: the check must be at the delay "
            f"the controller accounts for; {regenerate}"
        )
    claims: list[tuple[str, Any, Any]] = [
        ("spectral_radius", record.spectral_radius, report.spectral_radius),
        ("max_stable_delay", record.max_stable_delay, report.max_stable_delay),
    ]
    if not legacy:
        claims += [
            ("actuator_included", record.actuator_included, report.actuator_included),
            (
                "actuator_spectral_radius",
                record.actuator_spectral_radius,
                report.actuator_spectral_radius,
            ),
            (
                "actuator_max_stable_delay",
                record.actuator_max_stable_delay,
                report.actuator_max_stable_delay,
            ),
        ]
    for name, claimed, actual in claims:
        if isinstance(claimed, float) and isinstance(actual, float):
            same = abs(claimed - actual) <= SPECTRAL_RADIUS_TOLERANCE
        else:
            same = claimed == actual and type(claimed) is type(actual)
        if not same:
            shown = f"{actual:.9f}" if isinstance(actual, float) else repr(actual)
            tolerance = f" (tolerance {SPECTRAL_RADIUS_TOLERANCE:g})" if "radius" in name else ""
            raise ConfigError(
                f"{where}: safety.{name} = {claimed!r} differs from the recomputed {shown}"
                f"{tolerance}: "
                f"the file's safety claims do not match its gains; {regenerate}"
            )


def with_actuator(
    gains: GainSet,
    *,
    delay_samples: int | None = None,
    actuator: Plant | Sequence[Plant] | None = None,
    drive: DriveModel | None = None,
    wheels: WheelParameters | None = None,
    where: str = "gain set",
) -> GainSet:
    """The gain set with its recorded actuator replaced where given.

    ``actuator`` (a :class:`~mrba_tune.plant.model.Plant`, or the per-wheel plants of
    :func:`mrba_tune.control.stability.single_wheel_plants`: the first gives the left wheel, the
    last the
    right) is the older way to say it: its wheels and its drive are recorded.
    """
    from mrba_tune.plant.model import Plant

    changes: dict[str, Any] = {}
    if delay_samples is not None:
        if isinstance(delay_samples, bool) or int(delay_samples) != delay_samples:
            raise ConfigError(f"{where}: delay_samples must be an integer >= 0")
        if delay_samples < 0:
            raise ConfigError(f"{where}: delay_samples must be >= 0, found {delay_samples}")
        changes["delay_samples"] = int(delay_samples)
    chosen_drive = drive if drive is not None else gains.drive
    if actuator is not None:
        units = (actuator,) if isinstance(actuator, Plant) else tuple(actuator)
        if not units:
            raise ConfigError(f"{where}: no plant given for the actuator")
        left, right = units[0], units[-1]
        wheels = WheelParameters(
            (float(left.inertia[0]), float(right.inertia[-1])),
            (float(left.input_gain[0]), float(right.input_gain[-1])),
            (float(left.viscous_friction[0]), float(right.viscous_friction[-1])),
        )
        chosen_drive = left.drive
    if chosen_drive is not gains.drive:
        changes["drive"] = chosen_drive
    if wheels is not None:
        changes["wheels"] = wheels
    return replace(gains, **changes) if changes else gains


def save_gains(
    gains: GainSet,
    path: str | os.PathLike[str],
    *,
    force: bool = False,
    reason: str | None = None,
    delay_samples: int | None = None,
    actuator: Plant | Sequence[Plant] | None = None,
    margin: float | None = None,
) -> GainSet:
    """Check a gain set, then write the gain file atomically; return the gain set as written.

    The safety check runs on the gain set's own actuator (``delay_samples``, ``drive``,
    ``wheels``; :func:`recheck_safety`), which the file records. The safety record and the
    checksum are computed here; ``toolkit_version`` and ``created_utc`` are added to the
    provenance if absent. Nothing is written on any error.

    Parameters
    ----------
    gains : GainSet
    path : path
        The gain file (YAML) to write.
    force : bool
        Write a gain set that fails the safety check; needs ``reason``, which is recorded in
        the file (``safety: {forced: true, reason: ...}``).
    reason : str, optional
        Why the safety check is overridden.
    delay_samples : int, optional
        Computation delay [samples] of the robot (replaces ``gains.delay_samples``).
    actuator : Plant or sequence of Plants, optional
        The plant(s) whose wheels and drive to record (see :func:`with_actuator`).
    margin : float, optional
        Stability margin (default and minimum :data:`SAFETY_MARGIN_FLOOR`).

    Raises
    ------
    ConfigError
        The gain set is malformed, the margin is below the floor, or ``force`` is given
        without a reason.
    UnsafeGainsError
        The gain set fails the safety check and ``force`` is not given.
    """
    written = prepare_gains(
        gains,
        str(path),
        force=force,
        reason=reason,
        delay_samples=delay_samples,
        actuator=actuator,
        margin=margin,
    )
    write_gain_file(written, path)
    return written


def prepare_gains(
    gains: GainSet,
    where: str,
    *,
    force: bool = False,
    reason: str | None = None,
    delay_samples: int | None = None,
    actuator: Plant | Sequence[Plant] | None = None,
    margin: float | None = None,
    report_out: list[Any] | None = None,
) -> GainSet:
    """Validate and safety-check a gain set and attach its safety record (see :func:`save_gains`).

    Returns the gain set exactly as :func:`write_gain_file` would store it; the
    :class:`~mrba_tune.control.stability.SafetyReport` is appended to ``report_out`` if given.
    """
    if force and (reason is None or not reason.strip()):
        raise ConfigError(f"{where}: forcing unsafe gains needs a reason (--reason TEXT)")
    chosen_margin = SAFETY_MARGIN_FLOOR if margin is None else float(margin)
    if not chosen_margin >= SAFETY_MARGIN_FLOOR:
        raise ConfigError(
            f"{where}: margin = {chosen_margin} is below the floor {SAFETY_MARGIN_FLOOR}"
        )
    gains = with_actuator(gains, delay_samples=delay_samples, actuator=actuator, where=where)
    provenance = dict(gains.provenance)
    if "toolkit_version" not in provenance:
        from mrba_tune import __version__

        provenance["toolkit_version"] = __version__
    provenance.setdefault("created_utc", _utc_now())
    placeholder = SafetyRecord(delay_samples=gains.delay_samples, margin=chosen_margin)
    candidate = replace(gains, provenance=provenance, safety=placeholder)
    # The in-memory set must survive the file's own validation, so what is written will load.
    GainSet.from_dict(candidate.to_dict(), where)
    report = recheck_safety(candidate, margin=chosen_margin)
    if not report.passed and not force:
        raise UnsafeGainsError(
            f"{where}: refused: the gains fail the safety check: {report.summary()}; fix the "
            "gains, or override with --force --reason TEXT (recorded in the file)"
        )
    if report_out is not None:
        report_out.append(report)
    forced = force and not report.passed
    return replace(
        candidate,
        safety=SafetyRecord.from_report(report, forced=forced, reason=(reason or "").strip()),
    )


def write_gain_file(gains: GainSet, path: str | os.PathLike[str]) -> None:
    """Write an already prepared gain set (its safety record as given) with its checksum."""
    from mrba_tune.fileio import write_text_atomic

    content = gains.to_dict()
    content["checksum"] = gains_checksum(gains)
    write_text_atomic(path, _HEADER + _dump_gain_yaml(content))


def _dump_gain_yaml(content: dict[str, Any]) -> str:
    """Block-style YAML in insertion order, lists of numbers on one line, no anchors."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        def ignore_aliases(self, data: Any) -> bool:
            return True

    def represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
        flat = all(not isinstance(item, (list, dict)) for item in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)

    _Dumper.add_representer(list, represent_list)
    return yaml.dump(content, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def read_gain_yaml(path: str | os.PathLike[str]) -> Any:
    """The YAML content of a gain file; refuses, with one line naming the file: an unreadable,
    oversized or non-UTF-8 file, invalid YAML, a duplicated key (with its line), tags and
    anchors.

    :func:`mrba_tune.fileio.read_yaml` reads it first; then, independently of it, this module's
    own loader (a ``yaml.SafeLoader`` subclass that checks the keys of every mapping it
    constructs) reads it again, so a duplicated key is refused even if the shared reader
    stopped checking (PyYAML alone silently keeps the last value).
    """
    import yaml

    from mrba_tune import fileio

    target = Path(path)
    fileio.read_yaml(target)
    try:
        text = target.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{target}: cannot read ({error})") from None
    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            mark = getattr(event, "start_mark", None)
            line = f" (line {mark.line + 1})" if mark is not None else ""
            if getattr(event, "anchor", None) is not None or isinstance(event, yaml.AliasEvent):
                raise ConfigError(
                    f"{target}: YAML anchors and aliases are not allowed in a gain file{line}; "
                    "write values out"
                )
            tag = getattr(event, "tag", None)
            if tag is not None:
                raise ConfigError(
                    f"{target}: YAML tags such as {tag!r} are not allowed in a gain file{line}"
                )
        loader = _unique_key_loader()(text)
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except _DuplicateKeyError as error:
        raise ConfigError(
            f"{target}: duplicated key '{error.key}' at line {error.line}: a gain file names "
            "each key once (YAML would silently keep the last value); remove one"
        ) from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(f"{target}: invalid YAML{where}: {problem}") from None


def load_gains(path: str | os.PathLike[str], *, verify_checksum: bool = True) -> GainSet:
    """Read and validate a gain file, and recompute its safety check.

    Refuses (``ConfigError``, exit code 3): duplicated keys, YAML tags and anchors, unknown keys
    (with the closest match), missing keys, wrong types (a boolean is not a number),
    non-finite values, values out of range, speed limits above the hard ceilings, K
    inconsistent with sqrt(Q / R), an unknown observer form, input or controller, a missing
    checksum, a mismatching one (:class:`GainFileChecksumError`: a hand-edited file), and
    safety claims that differ from the check recomputed from the gains and the recorded
    actuator (:func:`check_safety_claims`). A file that claims to have passed but fails the
    recomputed check is refused with ``UnsafeGainsError`` (exit code 4). A file whose gains
    were forced past the check loads with a :class:`ForcedGainsWarning`; a version 1 file
    with a :class:`LegacyGainFileWarning` (module docstring: the load rule).

    Parameters
    ----------
    path : path
        The gain file.
    verify_checksum : bool
        Only for re-signing an intended hand edit (``export --accept-edits``): skips the
        checksum and the safety re-check (the re-signing write runs the full check).
    """
    where = str(path)
    data = read_gain_yaml(path)
    gains = GainSet.from_dict(data, where)
    legacy = data.get("schema") == SCHEMA_V1
    if "checksum" not in data:
        raise ConfigError(
            f"{where}: 'checksum' missing; gain files are written by 'mrba-tune tune' or "
            "'mrba-tune export --format gains', which add it"
        )
    if verify_checksum:
        from mrba_tune.fileio import sha256_text

        stored = data["checksum"]
        # v1 content is checked as written (its layout is no longer GainSet.to_dict()'s).
        if legacy:
            body = {key: value for key, value in data.items() if key != "checksum"}
            actual = CHECKSUM_PREFIX + sha256_text(canonical_json(body))
        else:
            content = gains.to_dict()
            observer = data.get("observer")
            if isinstance(observer, dict) and "anti_windup" not in observer:
                # written before observer.anti_windup existed: signed without the key
                del content["observer"]["anti_windup"]
            actual = CHECKSUM_PREFIX + sha256_text(canonical_json(content))
        if stored != actual:
            raise GainFileChecksumError(
                f"{where}: checksum mismatch (stored {stored[:19]}..., content "
                f"{actual[:19]}...): the file was changed after it was written. Regenerate it "
                "with 'mrba-tune tune', or if the edit is intended re-sign it with "
                f"'mrba-tune export {where} --format gains --accept-edits --out {where}'"
            )
    if legacy:
        warnings.warn(
            f"{where}: a {SCHEMA_V1} gain file, read as observer.input = command (what v1 "
            "controllers fed the LESO) with no actuator recorded: the safety check is "
            f"recomputed with the ideal actuator at the recorded {gains.delay_samples} "
            f"sample(s) of delay. Write it as {SCHEMA} with 'mrba-tune export {where} "
            "--format gains --out NEW.yaml'.",
            LegacyGainFileWarning,
            stacklevel=2,
        )
    if verify_checksum:
        # Re-signing (verify_checksum=False) re-runs the full check when it writes the file.
        check_safety_claims(gains, recheck_safety(gains), where, legacy=legacy)
    if gains.safety.forced:
        warnings.warn(
            f"{where}: WARNING: these gains FAILED the safety check and were written with "
            f"--force (reason: {gains.safety.reason!r}). Do not run them with a person attached "
            "unless you have checked them yourself.",
            ForcedGainsWarning,
            stacklevel=2,
        )
    return gains


class _DuplicateKeyError(Exception):
    def __init__(self, key: Any, line: int) -> None:
        super().__init__(key, line)
        self.key, self.line = key, line


@functools.lru_cache(maxsize=1)
def _unique_key_loader() -> Any:
    """A ``yaml.SafeLoader`` subclass that refuses duplicated keys (built on first use, so
    importing this module does not import yaml)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        """``yaml.SafeLoader`` that refuses a key given twice in one mapping."""

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, yaml.MappingNode):
                seen: set[Any] = set()
                for key_node, _ in node.value:
                    key = self.construct_object(key_node, deep=True)
                    try:
                        duplicate = key in seen
                    except TypeError:  # an unhashable key; construct_mapping reports it
                        continue
                    if duplicate:
                        raise _DuplicateKeyError(key, key_node.start_mark.line + 1)
                    seen.add(key)
            return super().construct_mapping(node, deep)

    return UniqueKeyLoader


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def _utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _suggest(name: Any, candidates: Iterable[str]) -> str:
    from mrba_tune.errors import closest_match

    return closest_match(str(name), candidates)


def _margin(value: Any, where: str) -> float:
    margin = checks.number(value, where, minimum=0.0)
    if margin >= 1.0:
        raise ConfigError(
            f"{where}: must be below 1 (spectral radius <= 1 - margin), found {margin}"
        )
    return margin


def _drive(value: Any, where: str, controller_rate_hz: float) -> DriveModel:
    """A recorded drive: every :class:`~mrba_tune.plant.drive.DriveModel` field, exactly as written
    (``preset`` is a label here, nothing is filled in from it)."""
    from dataclasses import fields

    mapping = checks.mapping(value, where)
    names = [item.name for item in fields(DriveModel)]
    checks.exact_keys(mapping, names, where)
    default = DriveModel()
    values = {
        name: checks.like_default(mapping[name], getattr(default, name), f"{where}.{name}")
        for name in names
    }
    try:
        drive = DriveModel(**values)
        drive.periods_per_sample(controller_rate_hz)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
    return drive


def _checksum_format(value: Any, where: str) -> None:
    digits = value[len(CHECKSUM_PREFIX) :] if isinstance(value, str) else ""
    if (
        not isinstance(value, str)
        or not value.startswith(CHECKSUM_PREFIX)
        or len(digits) != 64
        or any(c not in "0123456789abcdef" for c in digits)
    ):
        raise ConfigError(
            f"{where}.checksum: expected 'sha256:' and 64 lower-case hex digits, found "
            f"{checks.type_name(value)}"
        )
