"""The identify and validate stages: files in, files out, a result object back.

These are what ``mrba-tune identify`` / ``mrba-tune validate`` and the study's stages call
(:mod:`mrba_tune.study.pipeline`): read and check the drive logs, fit or validate, write the
model file, the validation JSON and the report pages. Nothing is printed here; the result says
what was done, and the caller prints it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrba_tune.data.logs import DriveLog
    from mrba_tune.ident.fit import FitResult
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.ident.validation import ValidationResult

__all__ = [
    "IdentifyStageResult",
    "ValidateStageResult",
    "check_sample_rates",
    "identify_stage",
    "validate_stage",
]

PathLike = str | os.PathLike[str]

# A log sampled at another rate than the model's is refused: the k-step horizon, the residual
# tests and the fit figures all assume the model's sample time.
RATE_TOLERANCE = 0.02


@dataclass(frozen=True)
class IdentifyStageResult:
    """What :func:`identify_stage` did.

    Attributes
    ----------
    fit : FitResult
        The identification (parameters, intervals, fit, warnings).
    model : MotorModel
        The model file's content.
    logs : tuple of DriveLog
        The checked logs the fit was made from.
    model_path : Path or None
        The model file written (None: not written; the caller shows ``model.to_dict()``).
    report : tuple of Path or None
        (HTML, PDF) of the identification page, if one was asked for.
    """

    fit: FitResult
    model: MotorModel
    logs: tuple[DriveLog, ...]
    model_path: Path | None = None
    report: tuple[Path, Path] | None = None

    @property
    def summary(self) -> str:
        """Parameters with 95 % intervals, fit %, scale note and warnings, as text."""
        from mrba_tune.ident.fit import describe_fit

        return describe_fit(self.fit)


def _topics(topics: Mapping[str, str] | Sequence[tuple[str, str]] | None) -> dict[str, str] | None:
    """Checked ``ROLE -> /topic`` pairs (ROS 2 bags), or None without any."""
    from mrba_tune.data.ros_bag import parse_topics

    if not topics:
        return None
    pairs = list(topics.items()) if isinstance(topics, Mapping) else list(topics)
    return parse_topics(pairs)


def identify_stage(
    logs: Sequence[PathLike | DriveLog],
    *,
    structure: str = "first-order",
    fixes: Mapping[str, float] | None = None,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    topics: Mapping[str, str] | Sequence[tuple[str, str]] | None = None,
    time_unit: str = "s",
    loss: str = "linear",
    starts: int = 3,
    seed: int = 0,
    wheel_radius_m: float | None = None,
    track_width_m: float | None = None,
    axis: str | None = None,
    out: PathLike | None = None,
    report_dir: PathLike | None = None,
    progress: Callable[[str], object] | None = None,
) -> IdentifyStageResult:
    """Read drive logs, identify a motor model, write the model file and the report page.

    Parameters
    ----------
    logs : sequence of path or DriveLog
        Drive logs (CSV, Parquet, ROS 2 bag directories with ``topics``), one experiment each.
    structure : str
        Model structure (:data:`mrba_tune.ident.motor_model.STRUCTURES`).
    fixes : mapping, optional
        ``NAME`` or ``CHANNEL.NAME`` -> fixed value [SI].
    column_map, counts_per_rev, battery_voltage_V, topics, time_unit
        How the logs are read (:func:`mrba_tune.data.ros_bag.read_drive_sources`).
    loss, starts, seed, wheel_radius_m, track_width_m, axis
        Options of :func:`mrba_tune.ident.fit.identify` (``axis`` None: from the column names).
    out : path, optional
        Model file to write (YAML, ``mrba-tune/motor-model/1``).
    report_dir : path, optional
        Folder for ``identification.html`` and ``identification.pdf``.
    progress : callable, optional
        Called with a short message at each start of the fit.

    Returns
    -------
    IdentifyStageResult
        The fit, the model and what was written.
    """
    from mrba_tune.data.ros_bag import read_drive_sources
    from mrba_tune.ident.fit import identify_logs

    column_map = dict(column_map or {})
    # Read (and check) the logs here so time_unit applies; identify_logs takes them as read.
    checked = read_drive_sources(
        list(logs), column_map, counts_per_rev, battery_voltage_V, _topics(topics), time_unit
    )
    fit, checked = identify_logs(
        checked,
        structure=structure,
        fixes=dict(fixes or {}),
        column_map=column_map,
        counts_per_rev=counts_per_rev,
        battery_voltage_V=battery_voltage_V,
        loss=loss,
        starts=starts,
        seed=seed,
        wheel_radius_m=wheel_radius_m,
        track_width_m=track_width_m,
        axis=axis,
        progress=progress,
    )
    model = fit.to_motor_model()
    report = None
    if report_dir:
        from mrba_tune.ident.validation import validate
        from mrba_tune.report.identification import identification_report

        report = identification_report(fit, validate(model, checked))
    model_path = None
    if out:
        model.save(out)
        model_path = Path(out)
    pages = None
    if report is not None and report_dir:
        pages = report.write(report_dir, "identification")
    return IdentifyStageResult(fit, model, tuple(checked), model_path, pages)


@dataclass(frozen=True)
class ValidateStageResult:
    """What :func:`validate_stage` did.

    Attributes
    ----------
    result : ValidationResult
        Fit %, k-step fit % and residual tests per log and channel.
    model : MotorModel
        The model validated.
    payload : dict
        The validation JSON (with the traces when asked for).
    out_path : Path or None
        The validation JSON written (None: not written).
    report : tuple of Path or None
        (HTML, PDF) of the validation page, if one was asked for.
    """

    result: ValidationResult
    model: MotorModel
    payload: dict[str, Any]
    out_path: Path | None = None
    report: tuple[Path, Path] | None = None

    @property
    def summary(self) -> str:
        """The verdict per log and channel, as text."""
        from mrba_tune.ident.validation import describe_validation

        return describe_validation(self.result)


def check_sample_rates(model_rate_hz: float, model_path: str, logs: Sequence[Any]) -> None:
    """Refuse (exit 3) a log whose median sample rate differs from the model's by > 2 %.

    Parameters
    ----------
    model_rate_hz : float
        The model's sample rate [Hz].
    model_path : str
        The model's name in the message.
    logs : sequence of DriveLog
        The checked logs.

    Raises
    ------
    LogFormatError
        Naming the first log sampled at another rate.
    """
    from mrba_tune.errors import LogFormatError

    for log in logs:
        rate = log.sample_rate_hz
        if abs(rate - model_rate_hz) > RATE_TOLERANCE * model_rate_hz:
            raise LogFormatError(
                f"{log.path}: sampled at {rate:.6g} Hz, but the model {model_path} was "
                f"identified at {model_rate_hz:.6g} Hz; validate on logs at the model's rate "
                "(if the time column is in another unit, declare it with --time-unit)"
            )


def validate_stage(
    model: PathLike,
    logs: Sequence[PathLike | DriveLog],
    *,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    topics: Mapping[str, str] | Sequence[tuple[str, str]] | None = None,
    time_unit: str = "s",
    horizon_samples: int = 20,
    traces: bool = False,
    out: PathLike | None = None,
    report_dir: PathLike | None = None,
) -> ValidateStageResult:
    """Validate a model file on held-out drive logs; write the JSON and the report page.

    Parameters
    ----------
    model : path
        Motor model file.
    logs : sequence of path or DriveLog
        Held-out drive logs, at the model's sample rate (within 2 %).
    column_map, counts_per_rev, battery_voltage_V, topics, time_unit
        How the logs are read (:func:`mrba_tune.data.ros_bag.read_drive_sources`).
    horizon_samples : int
        k of the k-step-ahead prediction.
    traces : bool
        Keep the time series in the JSON (for ``mrba-tune report`` and the study report).
    out : path, optional
        Validation JSON to write.
    report_dir : path, optional
        Folder for ``validation.html`` and ``validation.pdf``.

    Returns
    -------
    ValidateStageResult
        The validation, its JSON and what was written.
    """
    from mrba_tune.data.ros_bag import read_drive_sources
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.ident.validation import validate_logs

    column_map = dict(column_map or {})
    checked = read_drive_sources(
        list(logs), column_map, counts_per_rev, battery_voltage_V, _topics(topics), time_unit
    )
    check_sample_rates(MotorModel.load(model).sample_rate_hz, str(model), checked)
    loaded, result = validate_logs(
        model,
        checked,
        column_map=column_map,
        counts_per_rev=counts_per_rev,
        battery_voltage_V=battery_voltage_V,
        horizon_samples=horizon_samples,
    )
    report = None
    if report_dir:
        from mrba_tune.report.identification import validation_report

        report = validation_report(result, loaded, str(model))
    payload = result.to_dict(include_traces=traces)
    out_path = None
    if out:
        write_json_atomic(out, payload)
        out_path = Path(out)
    pages = None
    if report is not None and report_dir:
        pages = report.write(report_dir, "validation")
    return ValidateStageResult(result, loaded, payload, out_path, pages)
