"""Export a gain set to the robot's software: a ROS 2 parameter file, and its reader.

A ROS 2 parameter file is ``node_name: {ros__parameters: {...}}``. Parameter types are taken
from the YAML text: ``50`` is an integer and ``50.0`` a double, and a node that declares a
double parameter rejects (or ignores) an integer value. So every real-valued parameter is
written with a decimal point (``50.0``, ``1.0e-05``; the exponent form keeps its ``.0`` so YAML
1.1 readers such as PyYAML also read it as a float), integers only for counts (delay samples),
and every string is double-quoted so no string is read as a number or a boolean.

Parameters, nested (``layout="nested"``, ROS 2 reads nested mappings as dotted names) or flat
(``layout="flat"``, the same dotted names written out)::

    gain_schema, controller, sample_rate_hz, setpoint.{x_m, y_m}, lqr.{Q, R, K},
    observer.{form, beta, input}, pid.{kp, ki, kd, derivative_filter_hz} (PID only),
    limits.{max_linear_speed_m_s, max_angular_speed_rad_s, min_x_m, min_distance_m,
    max_linear_deceleration_m_s2, max_angular_deceleration_rad_s2} (doubles; and
    min_distance_reason, a string, when the protected distance was forced below its floor),
    arm.{joint_spacing_m, belt_width_m, min_slider_m, max_slider_m, ...} (doubles),
    actuator.delay_samples (integer), actuator.drive.{preset, kind, rate_hz, bandwidth_rad_s,
    speed_estimate, speed_filter_hz, feedforward, saturation} (absent when the gain file records
    no drive), actuator.wheels.{inertia, input_gain, viscous_friction} ([left, right]; absent
    when it records no wheels), safety.{passed, forced, reason (if forced), delay_samples,
    margin}, provenance.{toolkit_version, created_utc, study} (those present),
    gain_file_checksum

The export never trusts the gain file's safety record: it recomputes the check
(:func:`mrba_tune.control.gains.recheck_safety`) from the gains and the actuator that is exported.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from mrba_tune.control.gains import (
    SAFETY_MARGIN_FLOOR,
    SCHEMA,
    ControllerLimits,
    GainSet,
    PidGains,
    SafetyRecord,
    WheelParameters,
    gains_checksum,
    recheck_safety,
    with_actuator,
)
from mrba_tune.errors import ConfigError, UnsafeGainsError
from mrba_tune.plant.arm import ArmGeometry

if TYPE_CHECKING:
    from mrba_tune.plant.model import Plant

DEFAULT_NODE_NAME = "mrba_user_following"
EXPORT_FORMATS = ("ros2", "gains")
LAYOUTS = ("nested", "flat")
_NODE_NAME = re.compile(r"^(/\*\*|(/?[A-Za-z_][A-Za-z0-9_]*)+)$")
_PROVENANCE_KEYS = ("toolkit_version", "created_utc", "study")


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_gains` wrote."""

    out_path: str
    format: str
    node_name: str | None
    forced: bool
    safety_summary: str
    warnings: tuple[str, ...] = ()


def ros2_parameters(
    gains: GainSet,
    forced: bool = False,
    reason: str = "",
    delay_samples: int | None = None,
    *,
    gain_file_checksum: str | None = None,
) -> dict[str, Any]:
    """The nested ``ros__parameters`` mapping of a gain set.

    ``forced``/``reason`` record an export that overrode the safety check; a gain file that was
    itself forced keeps its reason as ``safety.gain_file_reason``. ``delay_samples`` replaces
    the gain set's computation delay (``actuator.delay_samples``). ``gain_file_checksum`` is the
    checksum of the gain file the parameters come from (default: the gain set's own).
    """
    if delay_samples is not None:
        gains = with_actuator(gains, delay_samples=delay_samples)
    # The gain file's own content, without its safety record and provenance (written below).
    content = gains.to_dict()
    del content["safety"], content["provenance"]
    # ROS 2 parameters have no null: a drive or wheels the gain file does not record is absent.
    content["actuator"] = {k: v for k, v in content["actuator"].items() if v is not None}
    params: dict[str, Any] = {"gain_schema": content.pop("schema"), **content}
    safety: dict[str, Any] = {
        "passed": bool(gains.safety.passed and not forced),
        "forced": bool(forced or gains.safety.forced),
        "delay_samples": int(gains.delay_samples),
        "margin": float(max(gains.safety.margin, SAFETY_MARGIN_FLOOR)),
    }
    if forced:
        safety["reason"] = reason
    if gains.safety.forced:
        safety["gain_file_reason"] = gains.safety.reason
    params["safety"] = safety
    provenance = {
        key: str(gains.provenance[key]) for key in _PROVENANCE_KEYS if key in gains.provenance
    }
    if provenance:
        params["provenance"] = provenance
    params["gain_file_checksum"] = (
        gains_checksum(gains) if gain_file_checksum is None else gain_file_checksum
    )
    return params


def format_ros2_parameter_file(
    parameters: dict[str, Any], node_name: str = DEFAULT_NODE_NAME, layout: str = "nested"
) -> str:
    """The text of a ROS 2 parameter file for ``parameters`` (nested mapping) of one node."""
    _check_node_name(node_name)
    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; expected one of {list(LAYOUTS)}")
    lines = [
        "# ROS 2 parameter file written by mrba-tune from a gain file; real values are doubles.",
        f"{node_name}:",
        "  ros__parameters:",
    ]
    if layout == "nested":
        _emit_mapping(parameters, 4, lines)
    else:
        for name, value in flatten_parameters(parameters).items():
            lines.append(f"    {name}: {_scalar_or_list(value, name)}")
    return "\n".join(lines) + "\n"


def write_ros2_parameter_file(
    gains: GainSet,
    path: str | os.PathLike[str],
    node_name: str = DEFAULT_NODE_NAME,
    layout: str = "nested",
    *,
    force: bool = False,
    reason: str | None = None,
    delay_samples: int | None = None,
    actuator: Plant | Sequence[Plant] | None = None,
    source: str | None = None,
    gain_file_checksum: str | None = None,
) -> ExportResult:
    """Check the gains, then write the ROS 2 parameter file atomically.

    The safety check is recomputed (:func:`mrba_tune.control.gains.recheck_safety`) from the gains
    and
    their actuator: the recorded one, with ``delay_samples`` and ``actuator`` (wheel-speed
    loops, :func:`mrba_tune.control.gains.with_actuator`) replacing it where given; what is checked
    is
    what is exported. Gains that fail it are refused (:class:`UnsafeGainsError`) unless
    ``force`` with a ``reason``, which the file records. Nothing is written on any error.
    ``source`` names the gain file in messages.
    """
    from mrba_tune.fileio import write_text_atomic

    where = str(path) if source is None else source
    if force and (reason is None or not reason.strip()):
        raise ConfigError(f"{where}: forcing unsafe gains needs a reason (--reason TEXT)")
    checked = with_actuator(gains, delay_samples=delay_samples, actuator=actuator, where=where)
    checked.limits.check_ceilings(f"{where}: limits")
    report = recheck_safety(checked)
    if not report.passed and not force:
        raise UnsafeGainsError(
            f"{where}: refused to export: the gains fail the safety check: {report.summary()}; "
            "fix the gains, or override with --force --reason TEXT (recorded in the file)"
        )
    forced = force and not report.passed
    parameters = ros2_parameters(
        checked, forced, (reason or "").strip(), gain_file_checksum=gain_file_checksum
    )
    text = format_ros2_parameter_file(parameters, node_name, layout)
    write_text_atomic(path, text)
    return ExportResult(str(path), "ros2", node_name, forced, report.summary())


def flatten_parameters(parameters: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested parameter mapping -> {dotted name: value}, in order."""
    flat: dict[str, Any] = {}
    for key, value in parameters.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten_parameters(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def read_ros2_parameter_file(
    path: str | os.PathLike[str], node_name: str | None = None
) -> tuple[str, dict[str, Any]]:
    """Read a ROS 2 parameter file: (node name, {dotted parameter name: value}).

    Nested and dotted names are both accepted and merged. With ``node_name`` None the file must
    hold exactly one node.
    """
    from mrba_tune.fileio import read_yaml

    where = str(path)
    data = read_yaml(path)
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{where}: expected 'node_name: {{ros__parameters: ...}}'")
    if node_name is None:
        if len(data) != 1:
            raise ConfigError(f"{where}: holds nodes {sorted(map(str, data))}; name one (--node)")
        node_name = str(next(iter(data)))
    if node_name not in data:
        raise ConfigError(f"{where}: node {node_name!r} not found; found {sorted(map(str, data))}")
    node = data[node_name]
    if not isinstance(node, dict) or not isinstance(node.get("ros__parameters"), dict):
        raise ConfigError(f"{where}: node {node_name!r} has no 'ros__parameters' mapping")
    return node_name, flatten_parameters(node["ros__parameters"])


def gains_from_ros2(path: str | os.PathLike[str], node_name: str | None = None) -> GainSet:
    """Rebuild the gain set from a ROS 2 parameter file (:func:`write_ros2_parameter_file`).

    Every value must have the type the export writes (a double is never an integer). The
    provenance holds only the exported entries; ``gain_file_checksum`` identifies the gain file
    the parameters came from.
    """
    where = str(path)
    _, flat = read_ros2_parameter_file(path, node_name)

    def get(name: str, kind: type | tuple[type, ...], length: int | None = None) -> Any:
        if name not in flat:
            raise ConfigError(f"{where}: parameter '{name}' missing")
        value = flat[name]
        items = value if length is not None else [value]
        if length is not None and (not isinstance(value, list) or len(value) != length):
            raise ConfigError(f"{where}: parameter '{name}' must be a list of {length}")
        for item in items:
            if isinstance(item, bool) != (kind is bool) or not isinstance(item, kind):
                raise ConfigError(
                    f"{where}: parameter '{name}' must be of type {getattr(kind, '__name__', kind)}"
                    f", found {item!r}"
                )
        return value

    if get("gain_schema", str) != SCHEMA:
        raise ConfigError(f"{where}: gain_schema is {flat['gain_schema']!r}, expected {SCHEMA!r}")
    pid = None
    if "pid.kp" in flat:
        pid = PidGains(
            tuple(get("pid.kp", float, 2)),
            tuple(get("pid.ki", float, 2)),
            tuple(get("pid.kd", float, 2)),
            get("pid.derivative_filter_hz", float),
        )
    forced = get("safety.forced", bool)
    drive = None
    if "actuator.drive.kind" in flat:
        from mrba_tune.plant.drive import DriveModel

        drive = DriveModel(
            kind=get("actuator.drive.kind", str),
            rate_hz=get("actuator.drive.rate_hz", float),
            bandwidth_rad_s=get("actuator.drive.bandwidth_rad_s", float),
            speed_estimate=get("actuator.drive.speed_estimate", str),
            speed_filter_hz=get("actuator.drive.speed_filter_hz", float),
            feedforward=get("actuator.drive.feedforward", bool),
            saturation=get("actuator.drive.saturation", bool),
            preset=get("actuator.drive.preset", str),
        )
    wheels = None
    if "actuator.wheels.inertia" in flat:
        wheels = WheelParameters(
            tuple(get("actuator.wheels.inertia", float, 2)),
            tuple(get("actuator.wheels.input_gain", float, 2)),
            tuple(get("actuator.wheels.viscous_friction", float, 2)),
        )
    provenance = {
        key: get(f"provenance.{key}", str)
        for key in _PROVENANCE_KEYS
        if f"provenance.{key}" in flat
    }
    gains = GainSet(
        controller=get("controller", str),
        sample_rate_hz=get("sample_rate_hz", float),
        setpoint_x_m=get("setpoint.x_m", float),
        setpoint_y_m=get("setpoint.y_m", float),
        q=tuple(get("lqr.Q", float, 2)),
        r=tuple(get("lqr.R", float, 2)),
        observer_form=get("observer.form", str),
        beta=tuple(get("observer.beta", float, 4)),
        pid=pid,
        limits=ControllerLimits(
            get("limits.max_linear_speed_m_s", float),
            get("limits.max_angular_speed_rad_s", float),
            get("limits.min_x_m", float),
            get("limits.min_distance_m", float),
            get("limits.max_linear_deceleration_m_s2", float),
            get("limits.max_angular_deceleration_rad_s2", float),
            get("limits.min_distance_reason", str) if "limits.min_distance_reason" in flat else "",
        ),
        arm=ArmGeometry(**{name: get(f"arm.{name}", float) for name in ArmGeometry().to_dict()}),
        provenance=provenance,
        safety=SafetyRecord(
            passed=get("safety.passed", bool),
            forced=forced,
            reason=flat.get("safety.reason", flat.get("safety.gain_file_reason", "")),
            delay_samples=get("safety.delay_samples", int),
            margin=get("safety.margin", float),
        ),
        observer_input=get("observer.input", str),
        delay_samples=get("actuator.delay_samples", int),
        drive=drive,
        wheels=wheels,
    )
    k = get("lqr.K", float, 2)
    for index, value in enumerate(k):
        if not math.isclose(value, gains.k[index], rel_tol=1e-9):
            raise ConfigError(f"{where}: lqr.K {k} is inconsistent with sqrt(Q / R) {gains.k}")
    return gains


def export_gains(
    gains_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    format: str = "ros2",
    *,
    node_name: str = DEFAULT_NODE_NAME,
    layout: str = "nested",
    force: bool = False,
    reason: str | None = None,
    model_path: str | os.PathLike[str] | None = None,
    drive_bandwidth_rad_s: float | None = None,
    delay_samples: int | None = None,
    accept_edits: bool = False,
) -> ExportResult:
    """Load a gain file, check it, and write it as ``format`` ("ros2", or "gains" to re-sign).

    Loading (:func:`mrba_tune.control.gains.load_gains`) recomputes the safety check from the file's
    gains and recorded actuator and refuses a file whose claims differ. The export then checks
    the actuator it exports: the recorded one, where given replaced by ``model_path`` (that
    motor model's wheels; the drive is the file's speed loop, or the default preset when the file
    records none or the ideal drive), ``drive_bandwidth_rad_s`` (the drive's bandwidth; needs a
    speed loop and wheels) and ``delay_samples``. ``accept_edits`` (format "gains" only)
    re-signs a hand-edited gain file after every check has passed again; format "gains" also
    writes a version 1 file as version 2. Warnings (a forced or version 1 gain file) are
    returned, not printed.
    """
    import warnings as warnings_module

    from mrba_tune.control.gains import load_gains, prepare_gains, read_gain_yaml, write_gain_file

    if format not in EXPORT_FORMATS:
        raise ConfigError(
            f"unknown export format {format!r}; expected one of {list(EXPORT_FORMATS)}"
        )
    if accept_edits and format != "gains":
        raise ConfigError("--accept-edits re-signs a gain file: use it with --format gains")
    with warnings_module.catch_warnings(record=True) as caught:
        warnings_module.simplefilter("always")
        gains = load_gains(
            gains_path,
            actuator=model_path,
            force=force,
            reason=reason,
            verify_checksum=not accept_edits,
        )
    messages = tuple(str(item.message) for item in caught)
    where = str(gains_path)
    drive, wheels = None, None
    if model_path is not None:
        from mrba_tune.ident.motor_model import MotorModel
        from mrba_tune.plant.drive import DEFAULT_DRIVE

        wheels = WheelParameters.from_model(MotorModel.load(model_path))
        recorded = gains.drive
        drive = recorded if recorded is not None and not recorded.ideal else DEFAULT_DRIVE
    if drive_bandwidth_rad_s is not None:
        base = drive if drive is not None else gains.drive
        if base is None or base.ideal or (wheels is None and gains.wheels is None):
            raise ConfigError(
                f"{where}: --drive-bandwidth needs a speed-loop drive and the wheels; the file "
                "records none: give --model MODEL.yaml"
            )
        drive = replace(
            base, bandwidth_rad_s=float(drive_bandwidth_rad_s), preset=f"{base.preset} (modified)"
        )
    checked = with_actuator(
        gains, delay_samples=delay_samples, drive=drive, wheels=wheels, where=where
    )
    if format == "ros2":
        result = write_ros2_parameter_file(
            checked,
            out_path,
            node_name,
            layout,
            force=force,
            reason=reason,
            source=where,
            gain_file_checksum=str(read_gain_yaml(gains_path)["checksum"]),
        )
        return replace(result, warnings=messages)
    if accept_edits:
        from mrba_tune.control.gains import _utc_now

        checked = replace(checked, provenance={**checked.provenance, "re_signed_utc": _utc_now()})
    report_holder: list[Any] = []
    prepared = prepare_gains(
        checked,
        where,
        force=force,
        reason=reason,
        margin=max(gains.safety.margin, SAFETY_MARGIN_FLOOR),
        report_out=report_holder,
    )
    write_gain_file(prepared, out_path)
    return ExportResult(
        str(out_path), format, None, prepared.safety.forced, report_holder[0].summary(), messages
    )


# --------------------------------------------------------------------------------------------
# The emitter
# --------------------------------------------------------------------------------------------


def format_double(value: float) -> str:
    """A double as YAML text that every reader takes as a float: always a '.' in the mantissa.

    >>> format_double(50.0), format_double(1e-05), format_double(2e16)
    ('50.0', '1.0e-05', '2.0e+16')
    """
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(f"a ROS 2 parameter must be finite, found {number}")
    text = repr(number)
    if "e" in text and "." not in text.split("e")[0]:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _scalar(value: Any, name: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format_double(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid double-quoted YAML scalar
    raise ConfigError(f"parameter '{name}': unsupported type {type(value).__name__}")


def _scalar_or_list(value: Any, name: str) -> str:
    if isinstance(value, list):
        kinds = {type(item) for item in value}
        if not value or len(kinds) != 1:
            raise ConfigError(f"parameter '{name}': a ROS 2 array must be non-empty, one type")
        return "[" + ", ".join(_scalar(item, name) for item in value) + "]"
    return _scalar(value, name)


def _emit_mapping(mapping: dict[str, Any], indent: int, lines: list[str], prefix: str = "") -> None:
    for key, value in mapping.items():
        if isinstance(value, dict):
            lines.append(f"{' ' * indent}{key}:")
            _emit_mapping(value, indent + 2, lines, f"{prefix}{key}.")
        else:
            lines.append(f"{' ' * indent}{key}: {_scalar_or_list(value, prefix + key)}")


def _check_node_name(node_name: str) -> None:
    if not _NODE_NAME.match(node_name):
        raise ConfigError(
            f"node name {node_name!r} is not a valid ROS 2 node name (letters, digits and "
            "underscores, not starting with a digit, optionally with a /namespace)"
        )
