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

from mrba_tune.cli._arguments import add_gain_force_arguments, force_reason_error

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
    add_gain_force_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.control.stage.analyse_stage` -> print the analysis."""
    from mrba_tune.cli import usage_error
    from mrba_tune.control.stage import analyse_stage
    from mrba_tune.report.provenance import command_line

    problem = force_reason_error(args, "analyse")
    if problem:
        return usage_error(problem)
    done = analyse_stage(
        args.gains,
        model=args.model,
        force=args.force,
        reason=args.reason,
        settings=args.settings,
        json_path=args.json,
        report_dir=args.report,
        command=command_line(),
    )
    print(done.text)
    if done.json_path is not None:
        print(f"analysis written to {args.json}", file=sys.stderr)
    if done.report is not None:
        html_path, pdf_path = done.report
        print(f"report written to {html_path} and {pdf_path}", file=sys.stderr)
    return 0
