"""Tune the LQR weights Q, R and the observer gains (and a PID baseline, for a fair comparison)
over a set of walking trajectories, then check them on held-out walks.

Writes the gain file (--out), the tuned PID baseline next to it (``<stem>_pid.yaml``), a tuning
JSON (``<stem>.tuning.json``: sweep, optimiser history, per-trajectory results, cross-validation,
robustness, sensitivity) and, with --report, a report page. If the optimiser fails, the best
stable point found is written, marked ``tuning_status: failed-best-stable-kept`` in the gain
file's provenance, and the command exits with code 4.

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
        help="robot settings (YAML with a 'robot' section, as for simulate; default: built-in)",
    )
    parser.add_argument("--seed", type=int, help="random seed of the sweep and the draws")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Parse -> run_tuning -> write the gain files, the tuning JSON and the report."""
    import dataclasses
    from pathlib import Path

    from mrba_tune.errors import NumericalError
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.gains import prepare_gains, save_gains
    from mrba_tune.settings import load_settings
    from mrba_tune.stability import actuators_from_model
    from mrba_tune.tuning import STATUS_CONVERGED, run_tuning

    robot, _arm = load_settings(args.settings)
    job = run_tuning(
        args.model,
        args.trajectory,
        args.holdout,
        config=args.config,
        budget=args.budget,
        seed=args.seed,
        scheduler=args.scheduler,
        progress=not args.no_progress,
        robot=robot,
        trajectory_options=trajectory_options(args),
    )
    out = Path(args.out)
    json_path = out.with_name(out.stem + ".tuning.json")
    pid_path = out.with_name(out.stem + "_pid" + out.suffix)
    actuators = actuators_from_model(job.model, job.robot)
    delay = job.robot.delay_samples
    tuned = dataclasses.replace(job.tuned, provenance=job.provenance("proposed", json_path.name))
    tuned_pid = dataclasses.replace(job.tuned_pid, provenance=job.provenance("pid", json_path.name))
    # Check both before writing either, so no half set of outputs is left behind.
    prepare_gains(tuned, str(out), delay_samples=delay, actuator=actuators)
    prepare_gains(tuned_pid, str(pid_path), delay_samples=delay, actuator=actuators)
    write_json_atomic(json_path, job.result.to_dict())
    save_gains(tuned, out, delay_samples=delay, actuator=actuators)
    save_gains(tuned_pid, pid_path, delay_samples=delay, actuator=actuators)
    if args.report:
        from mrba_tune.provenance import add_provenance, command_line
        from mrba_tune.tuning_report import tuning_report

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
    for key, row in job.result.summary.items():
        objective = row["objective"]
        print(
            f"{key:20s} objective {objective if objective is None else f'{objective:.4g}'}  "
            f"mean |e_x| {row['mean_abs_ex_cm']:.3f} cm, |e_y| {row['mean_abs_ey_cm']:.3f} cm  "
            f"max |e_x| {row['max_abs_ex_cm']:.3f} cm, |e_y| {row['max_abs_ey_cm']:.3f} cm"
        )
    written = f"wrote {out}, {pid_path}, {json_path}"
    print(written + (f", report in {args.report}" if args.report else ""))
    if job.result.status != STATUS_CONVERGED:
        raise NumericalError(
            f"the optimiser did not converge ({job.result.message}); the best stable point found "
            f"was kept in {out}, marked tuning_status: {job.result.status}"
        )
    return 0
