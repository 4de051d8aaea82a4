"""The design-experiment stage: prior model file in, schedule CSV and report page out.

What ``mrba-tune design-experiment`` and :func:`mrba_tune.design_experiment` call: read and check
the prior, design the schedule (:func:`mrba_tune.ident.experiment.design_experiment`), then
write the schedule (atomically, only once the design succeeded) and the report page. Nothing is
printed here; the result says what was done.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrba_tune.ident.experiment import ExperimentDesign
    from mrba_tune.ident.motor_model import MotorModel

__all__ = ["DesignStageResult", "design_experiment_stage", "write_schedule"]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class DesignStageResult:
    """What :func:`design_experiment_stage` did.

    Attributes
    ----------
    design : ExperimentDesign
        The schedule, its predicted response and errors, the baselines.
    schedule_path : Path or None
        The schedule CSV written (None: not written).
    report : tuple of Path or None
        (HTML, PDF) of the design page, if one was asked for.
    """

    design: ExperimentDesign
    schedule_path: Path | None = None
    report: tuple[Path, Path] | None = None

    @property
    def summary(self) -> str:
        """The predicted standard errors of the design and the baselines, as text."""
        return self.design.describe()


def write_schedule(design: ExperimentDesign, path: PathLike) -> Path:
    """Write the schedule as a drive-log-shaped CSV (``time``, ``voltage_left``, ...) atomically."""
    from mrba_tune.data.logs import write_drive_log

    write_drive_log(path, design.time_s, design.columns(), float_format="%.6g")
    return Path(path)


def design_experiment_stage(
    model: PathLike | MotorModel | Any,
    *,
    duration_s: float,
    max_voltage_V: float,
    max_speed: float,
    max_travel_m: float | None = None,
    rate_hz: float | None = None,
    criterion: str = "d",
    hold_s: float | None = None,
    margin: float = 0.1,
    noise: float | None = None,
    fixed: Sequence[str] | None = None,
    wheel_radius_m: float | None = None,
    seed: int = 0,
    out: PathLike | None = None,
    report_dir: PathLike | None = None,
    progress: Callable[[str], object] | None = None,
) -> DesignStageResult:
    """Design an identification experiment for a prior model; write the schedule and the page.

    Parameters
    ----------
    model : path, MotorModel or FitResult
        The prior (a model file, e.g. a first identification: the sequential design is one
        more call).
    duration_s, max_voltage_V, max_speed, max_travel_m, rate_hz, criterion, hold_s, margin,
    noise, fixed, wheel_radius_m, seed
        As :func:`mrba_tune.ident.experiment.design_experiment`.
    out : path, optional
        Schedule CSV to write (``time`` [s], ``voltage_left``, ``voltage_right`` [V], or
        ``voltage`` for a single axis).
    report_dir : path, optional
        Folder for ``experiment.html`` and ``experiment.pdf``.
    progress : callable, optional
        Called with a short message during the optimisation.

    Returns
    -------
    DesignStageResult

    Raises
    ------
    ConfigError
        A bad model file or setting (the message names the model file).
    NumericalError
        The design failed (singular information, bounds that cannot be kept).
    """
    from mrba_tune.errors import ConfigError, NumericalError
    from mrba_tune.ident.experiment import design_experiment
    from mrba_tune.ident.motor_model import MotorModel

    where = str(model) if isinstance(model, (str, os.PathLike)) else "prior model"
    if isinstance(model, (str, os.PathLike)):
        if not Path(model).is_file():
            raise ConfigError(
                f"{model}: no such model file; give a motor model YAML (e.g. from mrba-tune "
                "identify --out, or a datasheet guess in the same format)"
            )
        prior = MotorModel.load(model)
    elif hasattr(model, "to_motor_model"):
        prior = model.to_motor_model()
    elif isinstance(model, MotorModel):
        prior = model
    else:
        raise ConfigError(
            f"expected a motor model, an identification result or a model file, not "
            f"{type(model).__name__}"
        )
    try:
        design = design_experiment(
            prior,
            duration_s,
            max_voltage_V=max_voltage_V,
            max_speed=max_speed,
            max_travel_m=max_travel_m,
            rate_hz=rate_hz,
            criterion=criterion,
            hold_s=hold_s,
            margin=margin,
            noise=noise,
            fixed=fixed,
            wheel_radius_m=wheel_radius_m,
            seed=seed,
            progress=progress,
        )
    except ConfigError as error:
        message = str(error)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from None
    except NumericalError as error:
        raise NumericalError(f"{where}: {error}") from None
    report = None
    if report_dir:
        from mrba_tune.report.experiment import experiment_report

        report = experiment_report(design, where if where != "prior model" else None)
    schedule_path = write_schedule(design, out) if out else None
    pages = report.write(report_dir, "experiment") if report is not None and report_dir else None
    return DesignStageResult(design, schedule_path, pages)
