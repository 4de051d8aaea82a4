"""The ``mrba-tune`` command line: a thin layer over the library.

Each command lives in its own module of this package and defines::

    HELP: str                                   # one line for the command list
    def add_arguments(parser) -> None           # its flags
    def run(args) -> int                        # parse -> one library call -> print
    def side_outputs(args) -> list              # optional: (path, kind, label) written beside
                                                # the output flags' paths
    def replaceable_inputs(args) -> list        # optional: inputs an output may replace (an
                                                # in-place rewrite the user asked for)

The library call is a stage function (``mrba_tune.ident.stage``, ``sim.stage``, ``tuner.stage``,
``control.stage``, ``plant.stage``, ``report.stage``, ``export.ros2``) that reads the inputs,
computes, writes the outputs and returns a result object; the study calls the same functions.
Nothing is computed here, and nothing below this package imports it.

Output paths (``--out``, ``--report``, ``--json``, ``--series`` and the side files of
``side_outputs``) are checked before a command runs: writable, the right kind, and never one
of the command's inputs (:func:`mrba_tune.fileio.check_outputs`). Errors
raised by the library are mapped to exit codes (:mod:`mrba_tune.errors`) and printed as one
line on stderr, without a traceback; "internal error" is printed only for an exception no check
anticipated, which is a bug.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import pkgutil
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from mrba_tune import __version__
from mrba_tune.cli._arguments import check_output_arguments, output_arguments
from mrba_tune.errors import EXIT_OTHER, EXIT_USAGE, MrbaTuneError, ToolkitWarning

# Order of the commands in --help: the order of the pipeline.
_ORDER = (
    "design_experiment",
    "identify",
    "validate",
    "simulate",
    "tune",
    "analyse",
    "export",
    "report",
    "study",
    "make_drive_logs",
    "make_scenario",
)


def _command_modules() -> list[str]:
    found = {info.name for info in pkgutil.iter_modules(__path__) if not info.name.startswith("_")}
    return [name for name in _ORDER if name in found] + sorted(found - set(_ORDER))


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one sub-command per module of this package."""
    parser = argparse.ArgumentParser(
        prog="mrba-tune",
        description=(
            "Identify wheel-motor models, simulate the MRBA user-following loop on recorded "
            "walks, tune its gains and export a gain file the robot reads."
        ),
        epilog="Exit codes: 0 ok, 2 usage error, 3 bad input, 4 numerical failure or unsafe "
        "gains, 1 other. Run 'mrba-tune COMMAND --help' for each command.",
    )
    parser.add_argument("--version", action="version", version=f"mrba-tune {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _command_modules():
        module = importlib.import_module(f"{__name__}.{name}")
        sub = commands.add_parser(
            name.replace("_", "-"),
            help=module.HELP,
            description=(module.__doc__ or module.HELP).strip(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(sub)
        sub.add_argument(
            "--quiet",
            action="store_true",
            help="no progress bars or progress lines on stderr (results and errors still print)",
        )
        sub.set_defaults(
            _run=module.run,
            _outputs=output_arguments(sub),
            _side_outputs=getattr(module, "side_outputs", None),
            _replaceable_inputs=getattr(module, "replaceable_inputs", None),
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # argparse exits 2 on usage errors, 0 on --help
        return int(stop.code) if isinstance(stop.code, int) else EXIT_USAGE
    from mrba_tune import progress

    quiet_before, progress.QUIET = progress.QUIET, bool(args.quiet) or progress.QUIET
    try:
        # Output paths are checked before any work, so a bad --out fails at once, not after a fit.
        check_output_arguments(args)
        with warnings.catch_warnings():
            # The toolkit's own warnings (a forced or legacy gain file) are one line each.
            warnings.simplefilter("always", ToolkitWarning)
            warnings.showwarning = functools.partial(_show_warning, args.command)
            return int(args._run(args))
    except MrbaTuneError as error:
        print(f"mrba-tune {args.command}: error: {error}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:
        print(f"mrba-tune {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # a traceback is a bug: report it in one line, exit 1
        print(
            f"mrba-tune {args.command}: internal error: {type(error).__name__}: {error} "
            "(please report this)",
            file=sys.stderr,
        )
        return EXIT_OTHER
    finally:
        progress.QUIET = quiet_before


def _show_warning(
    command: str,
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    if issubclass(category, ToolkitWarning):
        print(f"mrba-tune {command}: {message}", file=sys.stderr)
    else:
        print(warnings.formatwarning(message, category, filename, lineno, line), file=sys.stderr)


def usage_error(message: str) -> int:
    """Print a usage error for a flag value argparse could not check, and return exit code 2."""
    print(f"mrba-tune: error: {message}", file=sys.stderr)
    return EXIT_USAGE
