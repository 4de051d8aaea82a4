"""The analyse stage: the linear analysis of one gain set, its JSON and its report page.

What ``mrba-tune analyse`` calls: load the gains (a file, or the paper's), the wheels and the
settings, analyse the loop on the one plant (:func:`mrba_tune.control.stability.analyse_gains`),
and write the JSON and the report. Nothing is printed here; the result carries the text.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrba_tune.control.stability import StabilityAnalysis

__all__ = ["AnalyseStageResult", "analyse_stage"]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class AnalyseStageResult:
    """What :func:`analyse_stage` did.

    Attributes
    ----------
    analysis : StabilityAnalysis
        Observer poles, spectral radii, largest stable delay, safety check, robustness map.
    text : str
        The analysis as the command prints it.
    payload : dict
        The analysis JSON (``mrba-tune/analysis/1``) with its provenance.
    json_path : Path or None
        The JSON written (None: not written).
    report : tuple of Path or None
        (HTML, PDF) of the analysis page, if one was asked for.
    """

    analysis: StabilityAnalysis
    text: str
    payload: dict[str, Any]
    json_path: Path | None = None
    report: tuple[Path, Path] | None = None


def analyse_stage(
    gains: PathLike,
    *,
    model: PathLike | None = None,
    settings: PathLike | None = None,
    json_path: PathLike | None = None,
    report_dir: PathLike | None = None,
    command: str = "",
    force: bool = False,
    reason: str | None = None,
) -> AnalyseStageResult:
    """Analyse a gain file (or ``"paper"``: the paper's gains) on the settings' plant.

    Parameters
    ----------
    gains : path or "paper"
        Gain file, validated and checksum-checked as on the robot; ``paper`` for the paper's.
    model : path, optional
        Motor model file (default: the reference wheels of the synthetic drive logs).
    settings : path, optional
        Settings file: ``robot.drive``, ``robot.delay_samples``, ``simulation.observer_input``.
    json_path : path, optional
        Where to write the analysis JSON.
    report_dir : path, optional
        Folder for ``analysis.html`` and ``analysis.pdf``.
    command : str
        The command line recorded in the provenance.
    force, reason
        Load a gain file that records no real actuator without ``model``
        (:func:`mrba_tune.control.gains.load_gains`; ``model`` is its actuator when given).

    Returns
    -------
    AnalyseStageResult
        The analysis, its text and JSON, and what was written.
    """
    from mrba_tune import __version__
    from mrba_tune.control.gains import load_gains, paper_gains
    from mrba_tune.control.stability import analyse_gains
    from mrba_tune.fileio import (
        sha256_file,
        write_bytes_atomic,
        write_json_atomic,
        write_text_atomic,
    )
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.report.analysis import analysis_report, analysis_text

    chosen = load_settings_file(settings)
    robot, arm = chosen.robot, chosen.arm
    is_paper = str(gains) == "paper"
    if is_paper:
        gain_set = paper_gains()
        gains_source = "the paper's gains"
    else:
        gain_set = load_gains(gains, actuator=model or None, force=force, reason=reason)
        gains_source = f"gain file {gains}"
    if model:
        from mrba_tune.ident.motor_model import MotorModel

        wheels = MotorModel.load(model)
        model_source = f"motor model {model}"
    else:
        from mrba_tune.ident.synthetic import reference_model

        wheels = reference_model()
        model_source = (
            "the reference wheels of the synthetic drive logs "
            "(mrba_tune.ident.synthetic.reference_model; no --model given)"
        )
    if gain_set.sample_rate_hz != robot.controller_rate_hz:
        # The gains define the controller rate; the robot's other settings are kept.
        robot = dataclasses.replace(robot, controller_rate_hz=float(gain_set.sample_rate_hz))
    plant = Plant.build(wheels, robot, arm)
    analysis = analyse_gains(gain_set, plant, observer_input=chosen.simulation.observer_input)
    text = analysis_text(analysis, gains_source, model_source)

    payload = analysis.to_dict()
    payload["provenance"] = {
        "toolkit_version": __version__,
        "command": command,
        "gains": str(gains),
        "model": None if model is None else str(model),
        "settings": None if settings is None else str(settings),
        **({"gains_sha256": sha256_file(gains)} if not is_paper else {}),
        **({"model_sha256": sha256_file(model)} if model else {}),
        **({"settings_sha256": sha256_file(settings)} if settings else {}),
    }
    rendered = None
    if report_dir:
        inputs = {
            name: str(path)
            for name, path in (
                ("gain file", None if is_paper else gains),
                ("motor model", model),
                ("settings", settings),
            )
            if path
        }
        report = analysis_report(analysis, gains_source, model_source, command, inputs)
        # Both documents are made before anything is written: no half set of outputs.
        rendered = (report.to_html(), report.to_pdf())
    written = None
    if json_path:
        write_json_atomic(json_path, payload)
        written = Path(json_path)
    pages = None
    if rendered is not None and report_dir:
        pages = (Path(report_dir) / "analysis.html", Path(report_dir) / "analysis.pdf")
        write_text_atomic(pages[0], rendered[0])
        write_bytes_atomic(pages[1], rendered[1])
    return AnalyseStageResult(analysis, text, payload, written, pages)
