"""Rebuild a report (HTML and PDF) from result files, without recomputing anything.

Give the files the stages wrote; each is recognised by its schema (YAML/JSON) or extension:
motor model (model.yaml), validation JSON, metrics JSON, simulation series (.json or
.json.gz, schema mrba-tune/simulation/1: the time series behind Fig. 5 and Fig. 6), tuning
JSON, gain files (YAML), drive logs (.csv/.parquet, checked against the model's channels) and
human trajectories (hashed into the provenance). The files are checked against each other
first: a drive log or validation whose channels are not the model's, a gain file tuned on
another model, a metrics file simulated with another gain file or not from the runs of the
series given, or a gain file that is not the tuning result are refused (exit code 3) and
nothing is written. A gain file whose checksum does not match its content (edited by hand) is
refused too (exit code 3), never shown with a recomputed checksum.

--kind auto (default) makes the one stage report the files describe, or the whole-study report
when they span several stages. Output: DIR/KIND.html (one self-contained page: open it in any
browser, no network needed) and DIR/KIND.pdf (the same content, A4, vector figures). The same
files give byte-identical reports.

Examples:
    mrba-tune report out/model.yaml out/validation.json --out reports
    mrba-tune report out/model.yaml out/metrics.json out/gains.yaml --kind simulation --out r
    mrba-tune report out/*.yaml out/*.json --study studies/paper.yaml --out reports
"""

from __future__ import annotations

import argparse
import shlex
import sys

from mrba_tune.cli._arguments import (
    add_gain_force_arguments,
    add_log_arguments,
    force_reason_error,
)

HELP = "rebuild HTML and PDF reports from result files (no recomputation)"

_KINDS = ("auto", "identification", "validation", "simulation", "tuning", "gains", "study")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``mrba-tune report``."""
    parser.add_argument(
        "files",
        nargs="+",
        metavar="RESULT_FILE",
        help="model/gain YAML, validation/metrics/tuning JSON, drive logs, trajectories",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for KIND.html/.pdf")
    parser.add_argument(
        "--kind",
        choices=_KINDS,
        default="auto",
        help="which report to make (default %(default)s: from the files given)",
    )
    parser.add_argument(
        "--study", metavar="STUDY.yaml", help="study file the results came from (hashed)"
    )
    parser.add_argument("--stem", metavar="NAME", help="output file name without extension")
    add_log_arguments(parser)
    add_gain_force_arguments(parser)


def _command(args: argparse.Namespace) -> str:
    """The command line as given (rebuilt from the parsed flags, so it is deterministic)."""
    words = ["mrba-tune", "report", *args.files, "--out", args.out]
    if args.kind != "auto":
        words += ["--kind", args.kind]
    if args.study:
        words += ["--study", args.study]
    if args.stem:
        words += ["--stem", args.stem]
    for name, column in args.map:
        words += ["--map", f"{name}={column}"]
    if args.counts_per_rev != 4096:
        words += ["--counts-per-rev", str(args.counts_per_rev)]
    return shlex.join(words)


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.report.stage.report_stage` -> print where the report went."""
    from mrba_tune.cli import usage_error
    from mrba_tune.report.stage import report_stage

    problem = force_reason_error(args, "report")
    if problem:
        return usage_error(problem)
    done = report_stage(
        args.files,
        args.out,
        kind=args.kind,
        study=args.study,
        command=_command(args),
        stem=args.stem,
        column_map=dict(args.map),
        counts_per_rev=args.counts_per_rev,
        force=args.force,
        reason=args.reason,
    )
    for message in done.warnings:
        print(f"mrba-tune report: {message}", file=sys.stderr)
    print(f"report written to {done.html} and {done.pdf}", file=sys.stderr)
    return 0
