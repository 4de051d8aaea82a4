"""Tune the LQR weights Q, R and the observer gains (and a PID baseline, for a fair comparison)
over a set of walking trajectories, then check them on held-out walks.

Writes the gain file (--out), the tuned PID baseline next to it (``<stem>_pid.yaml``), a tuning
JSON (``<stem>.tuning.json``: sweep, optimiser history, per-trajectory results, cross-validation,
robustness, sensitivity) and, with --report, a report page.

Everything runs on the robot and arm of --settings (its ``robot`` section with ``robot.drive``
and ``delay_samples``, its ``arm`` section, and ``simulation.observer_input`` for the tuned
gains unless the tuning config's ``loop.observer_input`` says otherwise; default ``applied``).
The tuned gain sets carry the observer input, the delay and the drive they were tuned for.

Outcome (``tuning_status`` in the gain files' provenance, ``status`` in the tuning JSON, and the
last line printed): ``converged``; ``budget-exhausted`` (IPOPT used the iteration budget,
``--budget`` or ``optimiser.max_iterations``, without converging: the best stable point found
is kept, exit code 0); ``failed-best-stable-kept`` (IPOPT failed otherwise: the best stable
point is kept and the command exits with code 4). Gains that fail the safety check are refused
(exit code 4, nothing written).

Example:
    mrba-tune tune --model model.yaml --trajectory walk1.csv walk2.csv --holdout walk3.csv \\
        --out gains.yaml --report reports/tuning
"""

from __future__ import annotations

import argparse
from typing import Any

from mrba_tune.cli._arguments import add_trajectory_arguments, trajectory_options

HELP = "tune Q, R and observer gains (and a PID baseline) over trajectories with CasADi"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``mrba-tune tune``."""
    parser.add_argument("--model", required=True, metavar="MODEL.yaml", help="motor model file")
    parser.add_argument(
        "--trajectory", required=True, nargs="+", metavar="TRAJ", help="training trajectories"
    )
    parser.add_argument(
        "--holdout", nargs="+", default=[], metavar="TRAJ", help="held-out trajectories"
    )
    add_trajectory_arguments(parser)
    parser.add_argument(
        "--out", default="tuned_gains.yaml", metavar="GAINS.yaml", help="gain file to write"
    )
    parser.add_argument("--report", metavar="DIR", help="write the tuning report page here")
    parser.add_argument(
        "--config", metavar="TUNING.yaml", help="tuning settings (a study's 'tuning' section)"
    )
    parser.add_argument(
        "--budget", type=int, metavar="N", help="IPOPT iterations per start (both controllers)"
    )
    parser.add_argument(
        "--scheduler", metavar="ADDRESS", help="run the sweeps on this Dask scheduler"
    )
    parser.add_argument(
        "--settings",
        metavar="FILE",
        help=(
            "settings file as for simulate: 'robot' (incl. drive, delay_samples), 'arm', "
            "'simulation.observer_input' (default: built-in robot and arm)"
        ),
    )
    parser.add_argument("--seed", type=int, help="random seed of the sweep and the draws")
    parser.add_argument(
        "--compiler",
        default="auto",
        metavar="CC",
        help=(
            "C compiler of the tuning objective: auto ($CC, gcc, cc, clang), a name or path, "
            "or none for CasADi's interpreter (same gains, slower)"
        ),
    )
    parser.add_argument(
        "--no-progress",
        action="store_true",
        help="say nothing on stderr while running (default: a line per phase, bars on a terminal)",
    )


def run(args: argparse.Namespace) -> int:
    """Parse -> run_tuning -> write the gain files, the tuning JSON and the report."""
    import dataclasses
    from pathlib import Path

    from mrba_tune.control.gains import WheelParameters, prepare_gains, save_gains
    from mrba_tune.errors import NumericalError
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.tune.tuning import STATUS_FAILED, run_tuning

    settings = load_settings_file(args.settings)
    if settings.simulation.start not in (None, "rest"):
        from mrba_tune.errors import ConfigError

        raise ConfigError(
            f"{args.settings}: simulation.start {settings.simulation.start!r}: the tuner's loop "
            "starts at rest; remove the key (or set it to rest) to tune"
        )
    job = run_tuning(
        args.model,
        args.trajectory,
        args.holdout,
        config=args.config,
        budget=args.budget,
        seed=args.seed,
        scheduler=args.scheduler,
        progress=not args.no_progress,
        robot=settings.robot,
        trajectory_options=trajectory_options(args),
        arm=settings.arm,
        observer_input=settings.simulation.observer_input,
        compiler=args.compiler,
    )
    out = Path(args.out)
    json_path = out.with_name(out.stem + ".tuning.json")
    pid_path = out.with_name(out.stem + "_pid" + out.suffix)
    analysis = job.linear_analysis()
    safety = analysis.safety_arguments()
    # The gain files record the actuator they were checked against (drive, delay, wheels), so
    # loading and export recompute the same check from the file alone.
    context = {
        "wheels": WheelParameters.from_plant(analysis.plant),
        "drive": job.robot.drive,
        "delay_samples": job.robot.delay_samples,
    }
    tuned = dataclasses.replace(
        job.tuned, provenance=job.provenance("proposed", json_path.name), **context
    )
    tuned_pid = dataclasses.replace(
        job.tuned_pid, provenance=job.provenance("pid", json_path.name), **context
    )
    # Check both before writing either, so no half set of outputs is left behind.
    prepare_gains(tuned, str(out), **safety)
    prepare_gains(tuned_pid, str(pid_path), **safety)
    write_json_atomic(json_path, job.result.to_dict())
    save_gains(tuned, out, **safety)
    save_gains(tuned_pid, pid_path, **safety)
    if args.report:
        from mrba_tune.report.provenance import add_provenance, command_line
        from mrba_tune.report.tuning import tuning_report

        report = tuning_report(job.result)
        inputs: dict[str, Any] = {"motor model": args.model, "training": list(args.trajectory)}
        if args.holdout:
            inputs["held-out"] = list(args.holdout)
        if args.config:
            inputs["tuning settings"] = args.config
        if args.settings:
            inputs["robot settings"] = args.settings
        inputs["gain file"] = str(out)
        inputs["PID gain file"] = str(pid_path)
        add_provenance(report, command=command_line(), inputs=inputs)
        report.write(Path(args.report), "tuning")
    for line in summary_lines(job.result.summary):
        print(line)
    written = f"wrote {out}, {pid_path}, {json_path}"
    print(written + (f", report in {args.report}" if args.report else ""))
    backend = job.result.backend
    print(
        f"objective evaluated {backend.get('kind', 'interpreted')}: "
        + "; ".join(f"{k} {v}" for k, v in backend.items() if k != "kind")
    )
    print(status_line(job.result.status, job.result.message))
    if job.result.status == STATUS_FAILED:
        raise NumericalError(
            f"the optimiser did not converge ({job.result.message}); the best stable point found "
            f"was kept in {out}, marked tuning_status: {job.result.status}"
        )
    return 0


def _objective(value: float | None) -> str:
    """An objective for printing: None (some walk went unstable: no finite cost) reads
    ``unstable``."""
    return "unstable" if value is None else f"{value:.4g}"


def _centimetres(value: float) -> str:
    return f"{value:.3f} cm" if value == value else "n/a"  # NaN: nothing was measured


def summary_lines(summary: dict[str, dict[str, Any]]) -> list[str]:
    """One line per (set, controller) of a tuning summary; an unstable objective reads
    ``unstable``, never ``None``."""
    lines = []
    for key, row in summary.items():
        stable = "" if row.get("all_stable", 1.0) else "  (not every walk stable)"
        lines.append(
            f"{key:20s} objective {_objective(row['objective'])}  "
            f"mean |e_x| {_centimetres(row['mean_abs_ex_cm'])}, "
            f"|e_y| {_centimetres(row['mean_abs_ey_cm'])}  "
            f"max |e_x| {_centimetres(row['max_abs_ex_cm'])}, "
            f"|e_y| {_centimetres(row['max_abs_ey_cm'])}{stable}"
        )
    return lines


def status_line(status: str, message: str) -> str:
    """The outcome in words."""
    from mrba_tune.tune.tuning import STATUS_BUDGET, STATUS_CONVERGED

    if status == STATUS_CONVERGED:
        return f"status: {status} ({message})"
    if status == STATUS_BUDGET:
        return (
            f"status: {status}: IPOPT used the iteration budget without converging ({message}); "
            "the best stable point found was kept"
        )
    return f"status: {status} ({message})"
