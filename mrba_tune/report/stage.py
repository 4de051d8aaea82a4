"""The report stage: rebuild a report from result files, without recomputing anything.

What ``mrba-tune report`` calls. The gain files are loaded with every check the robot's loader
runs (checksum, safety re-check) before anything is drawn, so a report never presents a
hand-edited gain file as what was tuned. Nothing is printed here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ReportStageResult", "check_gain_files", "report_stage"]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class ReportStageResult:
    """What :func:`report_stage` wrote.

    Attributes
    ----------
    html, pdf : Path
        The report page and its PDF.
    warnings : tuple of str
        The gain files' load warnings (forced gains, version 1 files).
    """

    html: Path
    pdf: Path
    warnings: tuple[str, ...] = ()


def check_gain_files(
    paths: Sequence[PathLike],
    *,
    actuator: PathLike | None = None,
    force: bool = False,
    reason: str | None = None,
) -> list[str]:
    """Load every gain file with its full checks; return its warnings (forced gains).

    Parameters
    ----------
    paths : sequence of path
        Gain files.
    actuator : path, optional
        The motor model file among the results: the actuator the gains are loaded with.
    force, reason
        Load gain files that record no real actuator without one
        (:func:`mrba_tune.control.gains.load_gains`).

    Returns
    -------
    list of str
        The load warnings, in order.

    Raises
    ------
    ConfigError, UnsafeGainsError
        A file whose checksum does not match its content (exit code 3), or whose recorded
        safety check fails now (exit code 4), exactly as the robot's loader would refuse it.
    """
    import warnings

    from mrba_tune.control.gains import load_gains

    messages = []
    for path in paths:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            load_gains(path, actuator=actuator, force=force, reason=reason)
        messages += [str(w.message) for w in caught]
    return messages


def report_stage(
    files: Sequence[PathLike],
    out: PathLike,
    *,
    kind: str = "auto",
    study: PathLike | None = None,
    command: str | None = None,
    stem: str | None = None,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    force: bool = False,
    reason: str | None = None,
) -> ReportStageResult:
    """Check the result files against each other and write ``OUT/KIND.html`` and ``.pdf``.

    Parameters
    ----------
    files : sequence of path
        Model, validation, metrics, series, tuning, gain files, drive logs, trajectories.
    out : path
        Output folder.
    kind : str
        ``auto`` (from the files), or one stage's report, or ``study``.
    study : path, optional
        The study file the results came from (hashed into the provenance).
    command : str, optional
        The command line shown in the provenance.
    stem : str, optional
        Output file name without extension (default: the kind).
    column_map, counts_per_rev
        How the drive logs are read.
    force, reason
        Load gain files that record no real actuator when no model file is among ``files``.

    Returns
    -------
    ReportStageResult
        Where the report went, and the gain files' warnings.
    """
    from mrba_tune.report.study import classify_result_files, rebuild_report

    classified = classify_result_files(list(files), study)
    warnings = check_gain_files(
        list(classified.gains), actuator=classified.model, force=force, reason=reason
    )
    html, pdf = rebuild_report(
        list(files),
        out,
        kind=kind,
        study=study,
        command=command,
        stem=stem,
        column_map=dict(column_map or {}),
        counts_per_rev=counts_per_rev,
    )
    return ReportStageResult(Path(html), Path(pdf), tuple(warnings))
