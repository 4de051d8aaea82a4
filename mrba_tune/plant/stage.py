"""The fit-drive stage: the drive's closed speed loop from a logged speed step.

What ``mrba-tune fit-drive`` calls: read the step log (CSV or Parquet: ``time`` [s],
``reference`` [rad/s], ``velocity`` [rad/s]), fit it (:func:`mrba_tune.plant.drive.fit_speed_step`)
and write the JSON. Nothing is printed here; the result carries the line to print.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrba_tune.plant.drive import SpeedStepFit

__all__ = ["DriveFitStageResult", "fit_drive_stage"]


@dataclass(frozen=True)
class DriveFitStageResult:
    """What :func:`fit_drive_stage` did.

    Attributes
    ----------
    fit : SpeedStepFit
        Bandwidth (or natural frequency and damping), delay, gain, fit %.
    summary : str
        One line: the fit and what to put in ``robot.drive``.
    json_path : Path or None
        The JSON written (None: not written).
    """

    fit: SpeedStepFit
    summary: str
    json_path: Path | None = None

    @property
    def payload(self) -> dict[str, Any]:
        """The fit as JSON (``mrba-tune/drive-fit/1`` when written to a file)."""
        return self.fit.to_dict()


def fit_drive_stage(
    log: str | os.PathLike[str], *, order: int = 1, json_path: str | os.PathLike[str] | None = None
) -> DriveFitStageResult:
    """Fit the drive's closed speed loop from a logged speed step.

    Parameters
    ----------
    log : path
        CSV or Parquet with ``time`` [s], ``reference`` [rad/s] (exactly one step) and
        ``velocity`` [rad/s].
    order : int
        1 (bandwidth, delay, gain) or 2 (natural frequency, damping, delay, gain).
    json_path : path, optional
        Where to write the fit.

    Returns
    -------
    DriveFitStageResult
        The fit, its summary line and what was written.
    """
    import pandas as pd

    from mrba_tune.errors import BadInputError
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.plant.drive import fit_speed_step

    path = Path(log)
    if not path.is_file():
        raise BadInputError(f"{path}: file not found")
    try:
        frame = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except (ValueError, OSError) as error:
        raise BadInputError(f"{path}: cannot read ({error})") from None
    missing = [c for c in ("time", "reference", "velocity") if c not in frame.columns]
    if missing:
        raise BadInputError(
            f"{path}: column(s) {missing} missing; found {sorted(map(str, frame.columns))}; "
            "a speed-step log needs time [s], reference and velocity [rad/s] (a drive log for "
            "identify is not a step log)"
        )
    try:
        fit = fit_speed_step(
            frame["time"].to_numpy(float),
            frame["reference"].to_numpy(float),
            frame["velocity"].to_numpy(float),
            order=order,
        )
    except BadInputError as error:
        raise BadInputError(f"{path}: {error}") from None
    if fit.damping is None:
        shape = f"bandwidth {fit.bandwidth_rad_s:.2f} rad/s (1 / time constant)"
        advice = f"robot.drive.bandwidth_rad_s: {fit.bandwidth_rad_s:.4g}"
    else:
        shape = f"natural frequency {fit.bandwidth_rad_s:.2f} rad/s, damping {fit.damping:.3f}"
        advice = (
            "a second-order loop; robot.drive models a first-order closed speed loop, so fit "
            "with --order 1 for its bandwidth_rad_s"
        )
    summary = (
        f"{path.name}: order {fit.order}, {shape}, delay {1000 * fit.delay_s:.2f} ms, gain "
        f"{fit.gain:.4f}, fit {fit.fit_percent:.1f} %; {advice}"
    )
    written = None
    if json_path:
        write_json_atomic(json_path, {"schema": "mrba-tune/drive-fit/1", **fit.to_dict()})
        written = Path(json_path)
    return DriveFitStageResult(fit, summary, written)
