"""Linear stability analysis of a gain set on the robot's plant: observer poles, closed-loop
spectral radius, largest stable computation delay, and a robustness map.

    mrba-tune analyse GAINS.yaml|paper [--model MODEL.yaml] [--settings FILE]
                      [--json OUT] [--report DIR]

GAINS.yaml is a gain file (validated and checksum-checked as on the robot); 'paper' takes the
paper's gains (Q = diag(200, 200), R = I, beta = 1, 200/3, 1, 200/3 at 200 Hz, discrete form,
LESO fed the computed v). Without --model the wheels are the reference wheels of the synthetic
drive logs (mrba_tune.ident.synthetic.reference_model). The drive, the computation delay, the
arm and the rate come from --settings (robot.drive, robot.delay_samples; default: the built-in
robot with the 'default' drive); the settings' simulation.observer_input overrides the gains'
observer input.

Printed: the observer poles (both readings of the gains), the closed-loop spectral radius with
the settings' drive and delay and with the ideal actuator, the largest stable delay, the
gain-file safety check, and the robustness map: spectral radius over drive bandwidth (ideal,
10, 20, 30, 60, 100, 200 rad/s; the other speed-loop settings as in the settings' drive, or the
'default' preset's when that is ideal) x delay (0-3 samples) x observer input (applied,
command, measured). --json writes {"schema": "mrba-tune/analysis/1", "gains", "observer_poles",
"spectral_radius", "max_stable_delay", "map": [{"drive_bandwidth_rad_s" (null: ideal),
"delay_samples", "observer_input", "spectral_radius", "stable"}, ...], ...}. --report writes
analysis.html/.pdf with the map as a heat map.

A spectral radius below 1 is stable however close to 1; the analysis is linear and leaves out
voltage saturation, speed limits and the d_hat clamp (see 'mrba-tune simulate' for those).

Exit codes: 0 when the analysis ran (also for unstable gains: the output says so), 2 usage,
3 bad gain, model or settings file, 4 a gain file that claims to pass the safety check but fails
it.
"""

from __future__ import annotations

import argparse
import sys

HELP = "linear stability analysis: observer poles, spectral radius, delay margin, robustness map"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "gains", metavar="GAINS.yaml|paper", help="gain file, or 'paper' for the paper's gains"
    )
    parser.add_argument(
        "--model",
        metavar="MODEL.yaml",
        help="motor model file (default: the reference wheels of the synthetic drive logs)",
    )
    parser.add_argument(
        "--settings",
        metavar="FILE",
        help="robot, arm and simulation settings (YAML; robot.drive, robot.delay_samples, "
        "simulation.observer_input are used; e.g. studies/settings/paper.yaml)",
    )
    parser.add_argument("--json", metavar="OUT", help="write the analysis as JSON here")
    parser.add_argument("--report", metavar="DIR", help="write analysis.html/.pdf here")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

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
    from mrba_tune.report.provenance import command_line

    settings = load_settings_file(args.settings)
    robot, arm = settings.robot, settings.arm
    if args.gains == "paper":
        gains = paper_gains()
        gains_source = "the paper's gains"
    else:
        gains = load_gains(args.gains)
        gains_source = f"gain file {args.gains}"
    if args.model:
        from mrba_tune.ident.motor_model import MotorModel

        model = MotorModel.load(args.model)
        model_source = f"motor model {args.model}"
    else:
        from mrba_tune.ident.synthetic import reference_model

        model = reference_model()
        model_source = (
            "the reference wheels of the synthetic drive logs "
            "(mrba_tune.ident.synthetic.reference_model; no --model given)"
        )
    if gains.sample_rate_hz != robot.controller_rate_hz:
        # The gains define the controller rate; the robot's other settings are kept.
        robot = dataclasses.replace(robot, controller_rate_hz=float(gains.sample_rate_hz))
    plant = Plant.build(model, robot, arm)
    analysis = analyse_gains(gains, plant, observer_input=settings.simulation.observer_input)
    print(analysis_text(analysis, gains_source, model_source))

    payload = analysis.to_dict()
    payload["provenance"] = {
        "toolkit_version": __version__,
        "command": command_line(),
        "gains": args.gains,
        "model": args.model,
        "settings": args.settings,
        **({"gains_sha256": sha256_file(args.gains)} if args.gains != "paper" else {}),
        **({"model_sha256": sha256_file(args.model)} if args.model else {}),
        **({"settings_sha256": sha256_file(args.settings)} if args.settings else {}),
    }
    rendered = None
    if args.report:
        inputs = {
            name: path
            for name, path in (
                ("gain file", None if args.gains == "paper" else args.gains),
                ("motor model", args.model),
                ("settings", args.settings),
            )
            if path
        }
        report = analysis_report(analysis, gains_source, model_source, command_line(), inputs)
        # Both documents are made before anything is written: no half set of outputs.
        rendered = (report.to_html(), report.to_pdf())
    if args.json:
        write_json_atomic(args.json, payload)
        print(f"analysis written to {args.json}", file=sys.stderr)
    if rendered is not None:
        html_path = Path(args.report) / "analysis.html"
        pdf_path = Path(args.report) / "analysis.pdf"
        write_text_atomic(html_path, rendered[0])
        write_bytes_atomic(pdf_path, rendered[1])
        print(f"report written to {html_path} and {pdf_path}", file=sys.stderr)
    return 0
