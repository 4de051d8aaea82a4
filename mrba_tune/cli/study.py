"""Run a whole study: identify -> validate -> simulate (paper gains and PID) -> tune ->
held-out evaluation -> export -> report, into one output folder.

Every stage is reused when its inputs and settings are unchanged, so a rerun of an unchanged
study finishes in seconds, and a run that was interrupted resumes at the stage it was in.
The output folder is reports/<name>/ unless the study file or --out says otherwise.
"""

from __future__ import annotations

import argparse
import sys

HELP = "run a whole study file (identify -> ... -> report) with cached stages"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("study", metavar="STUDY.yaml", help="study file (see studies/paper.yaml)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: reports/<name>/)")


def run(args: argparse.Namespace) -> int:
    from mrba_tune.errors import EXIT_NUMERICAL
    from mrba_tune.report.provenance import command_line
    from mrba_tune.study.pipeline import load_study, run_study, table_1_summary

    study = load_study(args.study, output=args.out)
    result = run_study(study, report_command=command_line())
    reused = sum(o.reused for o in result.outcomes)
    print(f"{reused} of {len(result.outcomes)} stages reused", file=sys.stderr)
    print(table_1_summary(result))
    print(f"report: {result.report_html}")
    print(f"        {result.report_pdf}")
    if result.warnings:
        for warning in result.warnings:
            print(f"mrba-tune study: warning: {warning}", file=sys.stderr)
        return EXIT_NUMERICAL
    return 0
