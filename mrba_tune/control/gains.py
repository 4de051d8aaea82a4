"""Controller gains: the in-memory gain set, the paper's defaults, and the gain file.

Symbols keep the paper's meaning: ``k_x, k_y`` the diagonal LQR gain K = R^-1 B^T P, and
``beta_1 .. beta_4`` the LESO gains (beta_1, beta_2 on the x axis; beta_3, beta_4 on y).

Observer forms (DESIGN.md):

- ``discrete`` (Han's per-step reading, the default for the paper's numbers)::

      x_hat[k+1] = x_hat[k] + h (v[k] + d_hat[k]) - beta_1 e[k]
      d_hat[k+1] = d_hat[k] - beta_2 e[k]

- ``continuous`` (the paper's equations read literally, forward-Euler at the sample rate)::

      x_hat' = v + d_hat - beta_1 e,   d_hat' = -beta_2 e

with e = x_hat - x (the paper's e_1, e_2).

The gain file (schema ``mrba-tune/gains/3``, YAML) is the one artefact that reaches the robot.
:func:`save_gains` writes it atomically, only after the gain set passed the safety check
(:func:`recheck_safety`; or was forced, with a reason recorded in the file), with a SHA-256
checksum over its canonical content; :func:`load_gains` validates every key, type, range and the
checksum, so a hand-edited or corrupted file is refused, and then recomputes the safety check
from the gains and the actuator the file records: the file's own claims are checked, never
trusted. Layout::

    schema: mrba-tune/gains/3
    controller: proposed                 # or pid
    sample_rate_hz: 200.0
    setpoint: {x_m: 0.5, y_m: 0.0}
    lqr: {Q: [q_x, q_y], R: [r_x, r_y], K: [k_x, k_y]}      # K = sqrt(Q / R) per axis
    observer: {form: discrete, beta: [beta_1, beta_2, beta_3, beta_4], input: applied}
    pid: {kp: [..], ki: [..], kd: [..], derivative_filter_hz: ..}   # only when controller: pid
    limits: {max_linear_speed_m_s: .., max_angular_speed_rad_s: .., min_x_m: ..,
             min_distance_m: ..,                 # protected distance |p| [m]
             max_linear_deceleration_m_s2: .., max_angular_deceleration_rad_s2: ..}
             # (+ min_distance_reason when min_distance_m is below its floor, with --force)
    arm: {joint_spacing_m: .., belt_width_m: .., min_slider_m: .., ...}  # ArmGeometry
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
or missing keys, integers of more than 30 digits, values above their documented maxima
(:data:`mrba_tune.plant.robot.MAX_DELAY_SAMPLES`, the controller rate range
:data:`~mrba_tune.plant.robot.MIN_CONTROLLER_RATE_HZ`-
:data:`~mrba_tune.plant.robot.MAX_CONTROLLER_RATE_HZ`,
:data:`mrba_tune.plant.drive.MAX_DRIVE_RATE_HZ`,
:data:`~mrba_tune.plant.drive.MAX_DRIVE_PERIODS_PER_SAMPLE`, :data:`MAX_EXTRA_DELAY_SAMPLES`),
a set-point outside the arm's workspace, ``min_x_m`` below :data:`MIN_X_FLOOR_M`,
``min_distance_m`` below :data:`MIN_DISTANCE_FLOOR_M` without a recorded reason,
deceleration limits above :data:`MAX_LINEAR_DECELERATION_CEILING_M_S2` and
:data:`MAX_ANGULAR_DECELERATION_CEILING_RAD_S2`, speed limits above the hard ceilings
:data:`mrba_tune.plant.robot.MAX_LINEAR_SPEED_CEILING_M_S` and
:data:`~mrba_tune.plant.robot.MAX_ANGULAR_SPEED_CEILING_RAD_S`, a ``safety.margin`` below
:data:`SAFETY_MARGIN_FLOOR`, and safety claims (``spectral_radius``, ``max_stable_delay`` and
their actuator counterparts, ``actuator_included``, ``delay_samples``) that differ from the
recomputed check. A file that claims ``passed`` but fails the recomputed check is refused with
exit code 4.

**The loader trusts no downgrade.** A file without a real recorded actuator (``actuator.drive``
or ``actuator.wheels`` null, or an ``ideal`` drive), and any version 1 or 2 file, loads only
with the robot's actual actuator (``--model MODEL.yaml`` on every command that loads gains,
``actuator=`` in :func:`load_gains`) or with ``--force --reason TEXT``; otherwise exit code 3
naming what is missing. Where the file records an actuator and one is given, they must agree,
and the check is recomputed with the given one (:func:`load_gains`).

Version 1 and 2 files (``mrba-tune/gains/1``, ``/2``) still load by that rule, with a
:class:`LegacyGainFileWarning`. Version 2 has no ``arm`` (the default
:class:`~mrba_tune.plant.arm.ArmGeometry` is used) and only the first three limits (the others
take their defaults). Version 1 controllers fed the LESO the computed v, so
``observer.input`` is ``command``; no actuator was recorded, so the safety record's
``delay_samples`` becomes the controller's delay. Their checksum is verified over the file's
content as written. ``mrba-tune export OLD.yaml --format gains --model MODEL.yaml --out
NEW.yaml`` writes them as version 3, with that actuator recorded.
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
from mrba_tune.plant.arm import ArmGeometry
from mrba_tune.plant.drive import DriveModel
from mrba_tune.plant.robot import check_controller_rate, check_delay_samples

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

    from mrba_tune.control.stability import SafetyReport
    from mrba_tune.plant.model import Plant

SCHEMA = "mrba-tune/gains/3"
#: The earlier gain-file versions, still read (module docstring: the load rule).
SCHEMA_V2 = "mrba-tune/gains/2"
SCHEMA_V1 = "mrba-tune/gains/1"
#: The floor of ``limits.min_x_m`` [m]. Feedback linearisation divides by x (w_r = (k_y e_y +
#: d_hat_y) / x): at 0.10 m a 1 cm lateral error already asks 1.4 rad/s of the paper's gains,
#: and the default arm (sliders >= 0.25 m at most 1.1 rad off axis) cannot place the pelvis
#: closer than 0.25 cos(1.1) = 0.11 m ahead of its joints.
MIN_X_FLOOR_M = 0.10
#: The floor of ``limits.min_distance_m`` [m] (the protected distance): below it only with
#: ``--force --reason``. 0.35 m is the belt width of the default arm (0.36 m) less a centimetre:
#: closer than that the base's front is at the person's legs.
MIN_DISTANCE_FLOOR_M = 0.35
#: The default protected distance is the set-point distance less this clearance [m].
MIN_DISTANCE_CLEARANCE_M = 0.1
#: Controlled-stop decelerations: the ceilings a gain file may set [m/s^2, rad/s^2] and the
#: defaults. Powered-wheelchair practice (ISO 7176-3 braking tests, ISO 7176-14 control
#: systems) and ISO 13482 for personal-care robots leave the figure to the risk assessment; we
#: choose conservatively: 1.0 m/s^2 (about 0.1 g, the braking of a comfortable wheelchair stop
#: and below the 1.5-2 m/s^2 fore-aft pelvis accelerations of a person's own gait, so a
#: stop never pulls harder than walking does; from 1 m/s the base is at rest in 1 s and 0.5 m),
#: and 2.0 rad/s^2 (0.56 m/s^2 at the 0.28 m half-track: the wheels then decelerate less than in
#: the linear stop). The ceilings 3 m/s^2 and 6 rad/s^2 are the issue's hard limits.
MAX_LINEAR_DECELERATION_CEILING_M_S2 = 3.0
MAX_ANGULAR_DECELERATION_CEILING_RAD_S2 = 6.0
DEFAULT_LINEAR_DECELERATION_M_S2 = 1.0
DEFAULT_ANGULAR_DECELERATION_RAD_S2 = 2.0
#: The largest extra delay [samples] the safety record may ask the loop to tolerate (the
#: ``delay_robustness`` check runs one analysis per sample of it).
MAX_EXTRA_DELAY_SAMPLES = 50
#: Relative tolerance of a given actuator's wheel parameters against the recorded ones: the
#: same model file reproduces them to the last digit; a re-identified one differs by far more.
WHEEL_MATCH_TOLERANCE = 1e-9
_NEW_LIMITS = (
    "min_distance_m",
    "max_linear_deceleration_m_s2",
    "max_angular_deceleration_rad_s2",
)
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
    """Loading a version 1 or 2 gain file, read by the documented rule (module docstring)."""


class UnverifiedActuatorWarning(UserWarning):
    """Loading, with ``force`` and a reason, a gain file that records no real actuator."""


class GainFileChecksumError(ConfigError):
    """A gain file whose checksum does not match its content (changed after it was written)."""


def lqr_gain(q: float, r: float) -> float:
    """The LQR gain of one decoupled axis (A = 0, B = 1): K = sqrt(q / r)."""
    return math.sqrt(q / r)


@dataclass(frozen=True)
class ControllerLimits:
    """Limits the runtime controller enforces on its output and input.

    ``min_distance_m`` is the protected distance |p| [m] inside which the base must not close on
    the person (None: the default from the set-point, :func:`default_min_distance`, filled in
    by :class:`GainSet`). A value below :data:`MIN_DISTANCE_FLOOR_M` needs
    ``min_distance_reason`` (written by ``--force --reason``). The decelerations [m/s^2, rad/s^2]
    bound a controlled stop; defaults :data:`DEFAULT_LINEAR_DECELERATION_M_S2` and
    :data:`DEFAULT_ANGULAR_DECELERATION_RAD_S2`, ceilings
    :data:`MAX_LINEAR_DECELERATION_CEILING_M_S2` and
    :data:`MAX_ANGULAR_DECELERATION_CEILING_RAD_S2`.
    """

    max_linear_speed_m_s: float = 2.0
    max_angular_speed_rad_s: float = 3.0
    min_x_m: float = 0.15  # feedback linearisation divides by x; refuse to act below this
    min_distance_m: float | None = None
    max_linear_deceleration_m_s2: float = DEFAULT_LINEAR_DECELERATION_M_S2
    max_angular_deceleration_rad_s2: float = DEFAULT_ANGULAR_DECELERATION_RAD_S2
    min_distance_reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "max_linear_speed_m_s": float(self.max_linear_speed_m_s),
            "max_angular_speed_rad_s": float(self.max_angular_speed_rad_s),
            "min_x_m": float(self.min_x_m),
            "min_distance_m": None if self.min_distance_m is None else float(self.min_distance_m),
            "max_linear_deceleration_m_s2": float(self.max_linear_deceleration_m_s2),
            "max_angular_deceleration_rad_s2": float(self.max_angular_deceleration_rad_s2),
        }
        if self.min_distance_reason:
            out["min_distance_reason"] = self.min_distance_reason
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str, schema: str = SCHEMA) -> ControllerLimits:
        """Validate a limits section (v1 and v2 files have the first three limits only; the
        others then take their defaults)."""
        mapping = checks.mapping(data, where)
        names: tuple[str, ...] = ("max_linear_speed_m_s", "max_angular_speed_rad_s", "min_x_m")
        if schema == SCHEMA:
            names = (*names, *_NEW_LIMITS)
            checks.check_keys(mapping, (*names, "min_distance_reason"), where, required=names)
        else:
            checks.exact_keys(mapping, names, where)
        values = {
            name: checks.number(mapping[name], f"{where}.{name}", above=0.0) for name in names
        }
        reason = mapping.get("min_distance_reason", "")
        if "min_distance_reason" in mapping:
            reason = checks.text(reason, f"{where}.min_distance_reason").strip()
        limits = cls(**values, min_distance_reason=reason)
        limits.check_ceilings(where)
        return limits

    def check_ceilings(self, where: str) -> None:
        """Refuse speed and deceleration limits above their hard ceilings, and ``min_x_m``
        below :data:`MIN_X_FLOOR_M` (:class:`ConfigError` naming the field)."""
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
            (
                "max_linear_deceleration_m_s2",
                self.max_linear_deceleration_m_s2,
                MAX_LINEAR_DECELERATION_CEILING_M_S2,
            ),
            (
                "max_angular_deceleration_rad_s2",
                self.max_angular_deceleration_rad_s2,
                MAX_ANGULAR_DECELERATION_CEILING_RAD_S2,
            ),
        )
        for name, value, ceiling in ceilings:
            if not value <= ceiling:
                raise ConfigError(
                    f"{where}.{name} = {value} is above the hard ceiling {ceiling} that the "
                    "toolkit enforces behind a person with poor balance; lower it"
                )
        for name, value in (
            ("max_linear_deceleration_m_s2", self.max_linear_deceleration_m_s2),
            ("max_angular_deceleration_rad_s2", self.max_angular_deceleration_rad_s2),
        ):
            if not value > 0:
                raise ConfigError(f"{where}.{name} = {value} must be > 0")
        if not self.min_x_m >= MIN_X_FLOOR_M:
            raise ConfigError(
                f"{where}.min_x_m = {self.min_x_m} is below the floor {MIN_X_FLOOR_M} m "
                "(feedback linearisation divides by x, and the arm cannot reach closer); raise it"
            )


def default_min_distance(setpoint_x_m: float, setpoint_y_m: float, min_x_m: float) -> float:
    """The default protected distance [m]: the set-point distance |(x_d, y_d)| minus
    :data:`MIN_DISTANCE_CLEARANCE_M`, never below ``min_x_m``."""
    return max(math.hypot(setpoint_x_m, setpoint_y_m) - MIN_DISTANCE_CLEARANCE_M, min_x_m)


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
            delay_samples=check_delay_samples(mapping["delay_samples"], f"{where}.delay_samples"),
            margin=_margin(mapping["margin"], f"{where}.margin"),
            extra_delay_samples=checks.integer(
                mapping["extra_delay_samples"],
                f"{where}.extra_delay_samples",
                minimum=0,
                maximum=MAX_EXTRA_DELAY_SAMPLES,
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
_TOP_LEVEL_KEYS_V2 = (*_TOP_LEVEL_KEYS_V1[:8], "actuator", *_TOP_LEVEL_KEYS_V1[8:])
_TOP_LEVEL_KEYS = (*_TOP_LEVEL_KEYS_V1[:8], "arm", "actuator", *_TOP_LEVEL_KEYS_V1[8:])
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
    # The arm the set-point must be reachable with (v1/v2 files: the default geometry).
    arm: ArmGeometry = field(default_factory=ArmGeometry)

    def __post_init__(self) -> None:
        # The protected distance defaults from the set-point (ControllerLimits cannot know it).
        if isinstance(self.limits, ControllerLimits) and self.limits.min_distance_m is None:
            try:
                distance = default_min_distance(
                    float(self.setpoint_x_m), float(self.setpoint_y_m), float(self.limits.min_x_m)
                )
            except (TypeError, ValueError):
                return  # not numbers: check_gain_set names the field
            object.__setattr__(self, "limits", replace(self.limits, min_distance_m=distance))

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
        out["arm"] = self.arm.to_dict()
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
        if version not in (SCHEMA, SCHEMA_V2, SCHEMA_V1):
            raise ConfigError(
                f"{where}: schema is {version!r}; this toolkit reads {SCHEMA!r} (and "
                f"{SCHEMA_V2!r}, {SCHEMA_V1!r}) gain files"
            )
        legacy = version == SCHEMA_V1
        allowed = {SCHEMA: _TOP_LEVEL_KEYS, SCHEMA_V2: _TOP_LEVEL_KEYS_V2}
        reject_unknown_keys(mapping, allowed.get(str(version), _TOP_LEVEL_KEYS_V1), where)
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
        if version == SCHEMA:
            required = (*required, "arm")
        checks.require_keys(mapping, (*required, "safety", "provenance"), where)
        controller = checks.choice(mapping["controller"], CONTROLLERS, f"{where}: controller")
        kind = CONTROLLER_KINDS[controller]
        rate = check_controller_rate(mapping["sample_rate_hz"], f"{where}.sample_rate_hz")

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
        limits = ControllerLimits.from_dict(mapping["limits"], f"{where}.limits", str(version))
        arm = ArmGeometry()
        if version == SCHEMA:
            arm = _arm(mapping["arm"], f"{where}.arm")
        safety = SafetyRecord.from_dict(mapping["safety"], f"{where}.safety", str(version))
        drive: DriveModel | None = None
        wheels: WheelParameters | None = None
        if legacy:
            delay_samples = safety.delay_samples  # the delay v1 gains were checked at
        else:
            actuator = checks.mapping(mapping["actuator"], f"{where}.actuator")
            checks.exact_keys(actuator, ("delay_samples", "drive", "wheels"), f"{where}.actuator")
            delay_samples = check_delay_samples(
                actuator["delay_samples"], f"{where}.actuator.delay_samples"
            )
            if actuator["drive"] is not None:
                drive = _drive(actuator["drive"], f"{where}.actuator.drive", rate)
            if actuator["wheels"] is not None:
                wheels = WheelParameters.from_dict(actuator["wheels"], f"{where}.actuator.wheels")
        provenance = checks.mapping(mapping["provenance"], f"{where}.provenance")
        checks.plain(provenance, f"{where}.provenance")
        if "checksum" in mapping:
            _checksum_format(mapping["checksum"], where)
        gains = cls(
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
            arm=arm,
        )
        check_gain_set(gains, where)
        return gains


def check_gain_set(gains: GainSet, where: str) -> None:
    """The checks that relate a gain set's fields to each other and to its arm (one line
    naming the field, :class:`ConfigError`).

    - ``setpoint``: (x_d, y_d) with the pelvis facing forward must lie in the arm's reachable
      workspace (:func:`mrba_tune.plant.arm.in_workspace` with ``arm``: slider points ahead of
      the joints, every encoder within its travel);
    - ``limits.min_x_m``: at least :data:`MIN_X_FLOOR_M`, below ``setpoint.x_m``;
    - ``limits.min_distance_m``: at least ``min_x_m``, below the set-point distance, and at
      least :data:`MIN_DISTANCE_FLOOR_M` unless ``limits.min_distance_reason`` says why not;
    - the speed and deceleration ceilings.
    """
    import numpy as np

    from mrba_tune.plant.arm import in_workspace, inverse_kinematics

    limits, arm = gains.limits, gains.arm
    limits.check_ceilings(f"{where}.limits")
    x_m, y_m = float(gains.setpoint_x_m), float(gains.setpoint_y_m)
    pose = np.array([x_m, y_m, 0.0])
    if not bool(in_workspace(pose, arm)):
        d_left, d_right, a_left, a_right = (float(v) for v in inverse_kinematics(pose, arm))
        raise ConfigError(
            f"{where}.setpoint = ({x_m:g}, {y_m:g}) m is outside the arm's reachable workspace "
            f"(it needs sliders {d_left:.3f}, {d_right:.3f} m and angles {a_left:.3f}, "
            f"{a_right:.3f} rad; travel {arm.min_slider_m:g}-{arm.max_slider_m:g} m, "
            f"{arm.min_angle_rad:g}..{arm.max_angle_rad:g} rad); choose a reachable set-point"
        )
    if limits.min_x_m >= x_m:
        raise ConfigError(
            f"{where}.limits.min_x_m = {limits.min_x_m} must be below setpoint.x_m = {x_m}"
        )
    distance = math.hypot(x_m, y_m)
    protected = limits.min_distance_m
    if protected is None:
        return
    if protected < limits.min_x_m:
        raise ConfigError(
            f"{where}.limits.min_distance_m = {protected} must be at least limits.min_x_m = "
            f"{limits.min_x_m}"
        )
    if protected >= distance:
        raise ConfigError(
            f"{where}.limits.min_distance_m = {protected} must be below the set-point distance "
            f"|(x_d, y_d)| = {distance:.4g} m (the base would refuse to close to its own "
            "set-point)"
        )
    if protected < MIN_DISTANCE_FLOOR_M and not limits.min_distance_reason:
        raise ConfigError(
            f"{where}.limits.min_distance_m = {protected} is below the floor "
            f"{MIN_DISTANCE_FLOOR_M} m; raise it, or override with --force --reason TEXT "
            "(recorded as limits.min_distance_reason)"
        )
    if protected >= MIN_DISTANCE_FLOOR_M and limits.min_distance_reason:
        raise ConfigError(
            f"{where}.limits.min_distance_reason is only allowed with min_distance_m below "
            f"the floor {MIN_DISTANCE_FLOOR_M} m; remove it"
        )


def _arm(value: Any, where: str) -> ArmGeometry:
    """A recorded arm geometry: every :class:`~mrba_tune.plant.arm.ArmGeometry` field, a number."""
    mapping = checks.mapping(value, where)
    names = list(ArmGeometry().to_dict())
    checks.exact_keys(mapping, names, where)
    values = {name: checks.number(mapping[name], f"{where}.{name}") for name in names}
    try:
        return ArmGeometry(**values)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None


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
        changes["delay_samples"] = check_delay_samples(delay_samples, f"{where}: delay_samples")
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
    arm: ArmGeometry | None = None,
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
    arm : ArmGeometry, optional
        The arm geometry to record (replaces ``gains.arm``); the set-point must be reachable.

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
        arm=arm,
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
    arm: ArmGeometry | None = None,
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
    if arm is not None:
        gains = replace(gains, arm=arm)
    protected = gains.limits.min_distance_m
    if force and protected is not None and protected < MIN_DISTANCE_FLOOR_M:
        # --force --reason also records why the protected distance is below its floor.
        limits = replace(gains.limits, min_distance_reason=(reason or "").strip())
        gains = replace(gains, limits=limits)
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


def load_gains(
    path: str | os.PathLike[str],
    *,
    actuator: Any = None,
    force: bool = False,
    reason: str | None = None,
    verify_checksum: bool = True,
) -> GainSet:
    """Read and validate a gain file, and recompute its safety check.

    Refuses (``ConfigError``, exit code 3): duplicated keys, YAML tags and anchors, unknown keys
    (with the closest match), missing keys, wrong types (a boolean is not a number),
    non-finite values, values out of range or above their documented maxima, speed and
    deceleration limits above the hard ceilings, a set-point outside the arm's workspace
    (:func:`check_gain_set`), K inconsistent with sqrt(Q / R), an unknown observer form, input
    or controller, a missing checksum, a mismatching one (:class:`GainFileChecksumError`: a
    hand-edited file), and safety claims that differ from the check recomputed from the gains
    and the actuator (:func:`check_safety_claims`). A file that claims to have passed but fails
    the recomputed check is refused with ``UnsafeGainsError`` (exit code 4). A file whose gains
    were forced past the check loads with a :class:`ForcedGainsWarning`; a version 1 or 2 file
    with a :class:`LegacyGainFileWarning`.

    **No downgrade is trusted.** A file that does not record a real actuator (``actuator.drive``
    or ``actuator.wheels`` null, an ``ideal`` drive, or a version 1 or 2 file, whose records
    cannot be held to this version's rules) would have its safety check recomputed on the ideal
    actuator, where forged gains pass. It loads only with ``actuator`` (the robot's actual
    wheels, and drive) or with ``force`` and a ``reason`` (:class:`UnverifiedActuatorWarning`);
    otherwise ``ConfigError`` naming what is missing. When the file records an actuator and
    ``actuator`` is given, the two must agree (wheel parameters to
    :data:`WHEEL_MATCH_TOLERANCE`, every drive field but its ``preset`` label), and the check is
    recomputed with the given one.

    Parameters
    ----------
    path : path
        The gain file.
    actuator : Plant, sequence of Plants, MotorModel or path, optional
        The robot's actual actuator: a :class:`~mrba_tune.plant.model.Plant` (its wheels and
        drive), the per-wheel plants of
        :func:`mrba_tune.control.stability.single_wheel_plants`, or a motor model (a
        :class:`~mrba_tune.ident.motor_model.MotorModel` or the path of a model file: its
        wheels, with the file's speed-loop drive, or the default preset when the file records
        none or the ideal drive). The returned gain set carries it.
    force : bool
        Load a file that records no real actuator without one; needs ``reason``.
    reason : str, optional
        Why (shown in the warning).
    verify_checksum : bool
        Only for re-signing an intended hand edit (``export --accept-edits``): skips the
        checksum and the safety re-check (the re-signing write runs the full check).

    Returns
    -------
    GainSet
        The validated gains, with the given actuator where one was given.
    """
    where = str(path)
    if force and (reason is None or not str(reason).strip()):
        raise ConfigError(f"{where}: --force needs --reason TEXT (why the actuator is not given)")
    data = read_gain_yaml(path)
    gains = GainSet.from_dict(data, where)
    version = data.get("schema")
    legacy = version == SCHEMA_V1
    if "checksum" not in data:
        raise ConfigError(
            f"{where}: 'checksum' missing; gain files are written by 'mrba-tune tune' or "
            "'mrba-tune export --format gains', which add it"
        )
    if verify_checksum:
        from mrba_tune.fileio import sha256_text

        stored = data["checksum"]
        # Earlier versions are checked as written (their layout is not GainSet.to_dict()'s).
        if version != SCHEMA:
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
    if version != SCHEMA:
        warnings.warn(
            f"{where}: a {version} gain file, read by the rule of its version "
            + (
                "(observer.input = command, what v1 controllers fed the LESO; no actuator "
                "recorded) "
                if legacy
                else "(no protected distance or deceleration limits: the defaults; the "
                "default arm) "
            )
            + f"Write it as {SCHEMA} with 'mrba-tune export {where} --format gains --model "
            "MODEL.yaml --out NEW.yaml'.",
            LegacyGainFileWarning,
            stacklevel=2,
        )
    missing = _unrecorded_actuator(gains, str(version))
    filled_in = False
    if actuator is not None:
        given_drive, given_wheels = _given_actuator(actuator, gains, where)
        _refuse_actuator_mismatch(gains, given_drive, given_wheels, where)
        filled_in = bool(missing)
        gains = replace(gains, drive=given_drive, wheels=given_wheels)
    elif missing:
        if not force:
            raise ConfigError(
                f"{where}: {missing}, so its safety check would run on the ideal actuator, "
                "where forged gains pass; give the robot's actual actuator (--model "
                "MODEL.yaml; actuator= in load_gains), or --force --reason TEXT"
            )
        warnings.warn(
            f"{where}: WARNING: {missing}; loaded with --force (reason: {str(reason).strip()!r}) "
            "and checked on the ideal actuator only. Do not run these gains with a person "
            "attached until they pass with the robot's actuator (--model MODEL.yaml).",
            UnverifiedActuatorWarning,
            stacklevel=2,
        )
    if verify_checksum:
        # Re-signing (verify_checksum=False) re-runs the full check when it writes the file.
        report = recheck_safety(gains)
        if filled_in:
            # The file's claims were computed without this actuator: only 'passed' is held.
            if not report.passed and not gains.safety.forced:
                raise UnsafeGainsError(
                    f"{where}: safety.passed: the file says its gains passed the safety check, "
                    f"but with the given actuator they fail: {report.summary()}; do not run "
                    "them on this robot (re-tune with 'mrba-tune tune --model MODEL.yaml')"
                )
        else:
            check_safety_claims(gains, report, where, legacy=legacy)
    if gains.safety.forced:
        warnings.warn(
            f"{where}: WARNING: these gains FAILED the safety check and were written with "
            f"--force (reason: {gains.safety.reason!r}). Do not run them with a person attached "
            "unless you have checked them yourself.",
            ForcedGainsWarning,
            stacklevel=2,
        )
    if gains.limits.min_distance_reason:
        warnings.warn(
            f"{where}: WARNING: limits.min_distance_m = {gains.limits.min_distance_m} is below "
            f"the floor {MIN_DISTANCE_FLOOR_M} m, written with --force (reason: "
            f"{gains.limits.min_distance_reason!r})",
            ForcedGainsWarning,
            stacklevel=2,
        )
    return gains


def _unrecorded_actuator(gains: GainSet, version: str) -> str:
    """What the file does not record of a real actuator ('' when drive and wheels are there)."""
    if version != SCHEMA:
        return f"it is a {version} file, whose actuator record this version does not trust"
    missing = []
    if gains.drive is None:
        missing.append("actuator.drive is null")
    elif gains.drive.ideal:
        missing.append("actuator.drive is the ideal drive")
    if gains.wheels is None:
        missing.append("actuator.wheels is null")
    return " and ".join(missing)


def _given_actuator(
    actuator: Any, gains: GainSet, where: str
) -> tuple[DriveModel, WheelParameters]:
    """(drive, wheels) of the ``actuator`` argument of :func:`load_gains`."""
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.drive import DEFAULT_DRIVE
    from mrba_tune.plant.model import Plant

    if isinstance(actuator, (str, os.PathLike)):
        actuator = MotorModel.load(actuator)
    if isinstance(actuator, MotorModel):
        recorded = gains.drive
        drive = recorded if recorded is not None and not recorded.ideal else DEFAULT_DRIVE
        return drive, WheelParameters.from_model(actuator)
    units = (actuator,) if isinstance(actuator, Plant) else tuple(actuator)
    if not units or not all(isinstance(unit, Plant) for unit in units):
        raise ConfigError(
            f"{where}: actuator must be a Plant, a sequence of Plants, a MotorModel or the path "
            f"of a motor model file, found {type(actuator).__name__}"
        )
    given = with_actuator(gains, actuator=units, where=where)
    assert given.drive is not None and given.wheels is not None  # set from the plants
    return given.drive, given.wheels


def _refuse_actuator_mismatch(
    gains: GainSet, drive: DriveModel, wheels: WheelParameters, where: str
) -> None:
    """Refuse a given actuator that differs from the one the file records (one line, the
    field named)."""
    from dataclasses import fields

    fix = (
        "the gains were checked for another robot; re-tune for this one ('mrba-tune tune "
        "--model MODEL.yaml') or give the actuator the file was made for"
    )
    recorded_wheels = gains.wheels
    if recorded_wheels is not None:
        for name in _WHEEL_NAMES:
            for index, (mine, theirs) in enumerate(
                zip(getattr(recorded_wheels, name), getattr(wheels, name), strict=True)
            ):
                if not math.isclose(mine, theirs, rel_tol=WHEEL_MATCH_TOLERANCE, abs_tol=0.0):
                    raise ConfigError(
                        f"{where}: actuator.wheels.{name}[{index}] = {mine:.9g} differs from "
                        f"the given actuator's {theirs:.9g}; {fix}"
                    )
    recorded_drive = gains.drive
    if recorded_drive is not None and not recorded_drive.ideal:
        for item in fields(DriveModel):
            if item.name == "preset":
                continue
            mine, theirs = getattr(recorded_drive, item.name), getattr(drive, item.name)
            if mine != theirs:
                raise ConfigError(
                    f"{where}: actuator.drive.{item.name} = {mine!r} differs from the given "
                    f"actuator's {theirs!r}; {fix}"
                )


class _DuplicateKeyError(Exception):
    def __init__(self, key: Any, line: int) -> None:
        super().__init__(key, line)
        self.key, self.line = key, line


@functools.lru_cache(maxsize=1)
def _unique_key_loader() -> Any:
    """A ``yaml.SafeLoader`` subclass that refuses duplicated keys (built on first use, so
    importing this module does not import yaml)."""
    import yaml

    from mrba_tune.fileio import strict_safe_loader

    class UniqueKeyLoader(strict_safe_loader()):  # type: ignore[misc]
        """The toolkit's safe loader, refusing a key given twice in one mapping."""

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
