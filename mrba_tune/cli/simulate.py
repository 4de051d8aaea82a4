"""Simulate the closed loop on human trajectories and write the metrics (and a report page).

Without --gains the paper's gains are used (Q = diag(200, 200), R = I, beta = 1, 200/3 at
200 Hz, discrete observer form). With --controller pid and no --gains, the PID baseline is
simulated. Unless --no-compare is given, the other controller is simulated too (the PID baseline
next to the proposed controller, the paper's gains next to a PID) for Table 1 and Fig. 6; its
runs are in the metrics file under "comparison_runs". Without --out the metrics JSON goes to
stdout.

The PID baseline is never tuned on the walk it is reported on: by default leave-one-out (the
PID of each walk is the documented grid search of mrba_tune.tune.pid_baseline on the other
walks; needs two walks or more), or tuned once on --pid-training walks, or read from
--pid-gains. The metrics file's provenance.pid_baseline.per_walk and the report say which walks
each PID was tuned on, and mark a walk that is also a training walk as in-sample.

Exit codes: 0 also when a run goes unstable (the metrics say "stable": false); 3 for a bad
model, gain or trajectory file, or a set-point outside the arm's reach.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from mrba_tune.cli._arguments import (
    add_trajectory_arguments,
    non_negative_int,
    positive_int,
    trajectory_options,
)

HELP = "simulate the closed loop on human trajectories; write metrics and Table 1"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.yaml", help="motor model file")
    parser.add_argument(
        "--trajectory",
        required=True,
        nargs="+",
        metavar="TRAJ",
        help="human trajectories (CSV, C3D, BVH, TRC)",
    )
    add_trajectory_arguments(parser)
    parser.add_argument("--gains", metavar="GAINS.yaml", help="gain file (default: paper gains)")
    baseline = parser.add_mutually_exclusive_group()
    baseline.add_argument(
        "--pid-training",
        nargs="+",
        metavar="TRAJ",
        help="walks the PID baseline is tuned on, once for all reported walks (default: "
        "leave-one-out over the --trajectory walks: each walk's PID tuned on the others)",
    )
    baseline.add_argument(
        "--pid-gains",
        metavar="GAINS.yaml",
        help="a PID gain file used as the baseline on every walk (no tuning)",
    )
    parser.add_argument(
        "--controller",
        choices=("proposed", "pid"),
        help="controller to simulate (default: the gain file's, else proposed)",
    )
    parser.add_argument("--out", metavar="METRICS.json", help="metrics file to write")
    parser.add_argument(
        "--settings",
        metavar="FILE",
        help="robot, arm and simulation settings (YAML with 'robot', 'arm' and 'simulation' "
        "sections, e.g. studies/settings/paper.yaml for the paper's conditions; default: "
        "built-in)",
    )
    parser.add_argument(
        "--drive",
        metavar="PRESET",
        help="drive model preset (ideal, paper, default, pi-200hz); overrides the settings' "
        "robot.drive",
    )
    parser.add_argument("--report", metavar="DIR", help="write simulation.html/.pdf here")
    parser.add_argument(
        "--series",
        metavar="FILE.json.gz",
        help="also write the time series behind Fig. 5 and Fig. 6 (paths, errors, voltages, "
        "observer; at most 4000 samples a run) for 'mrba-tune report' and the study report",
    )
    parser.add_argument(
        "--delay-samples",
        type=non_negative_int,
        default=None,
        metavar="N",
        help="computation delay in controller samples (default 0)",
    )
    parser.add_argument(
        "--substeps",
        type=positive_int,
        default=1,
        metavar="N",
        help="plant integration substeps a drive period (default %(default)s)",
    )
    parser.add_argument(
        "--ideal-sensors", action="store_true", help="no arm or wheel encoder quantisation"
    )
    parser.add_argument(
        "--no-compare", action="store_true", help="do not simulate the other controller"
    )
    parser.add_argument(
        "--start",
        choices=("rest", "walking"),
        default=None,
        help="initial state: robot at rest (default), or already following a user who walks "
        "at the trajectory's initial velocity (for recordings that begin mid-walk)",
    )
    parser.add_argument(
        "--observer-input",
        choices=("applied", "command", "measured"),
        default=None,
        help="what the LESO is fed (default: the gain file's observer.input; the paper's gains: "
        "command): applied = the command after the limits, delayed like the plant's input; "
        "command = the computed v (the paper read literally; winds up under saturation); "
        "measured = the base velocity from the wheel encoders",
    )
    parser.add_argument(
        "--engine",
        choices=("compiled", "reference"),
        default="compiled",
        help="closed-loop implementation: compiled (numba; default) or reference (the numpy "
        "loop it is tested against; same results, a few hundred times slower)",
    )


def run(args: argparse.Namespace) -> int:
    from mrba_tune import __version__
    from mrba_tune.control.gains import load_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.fileio import sha256_file, write_json_atomic
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.drive import drive_from_setting
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.progress import Progress
    from mrba_tune.report.provenance import command_line
    from mrba_tune.sim.closed_loop import engine_used, run_simulation_study
    from mrba_tune.sim.metrics import metrics_report

    model = MotorModel.load(args.model)
    gains = load_gains(args.gains) if args.gains else None
    settings = load_settings_file(args.settings)
    robot, arm = settings.robot, settings.arm
    if args.drive:
        robot = dataclasses.replace(robot, drive=drive_from_setting(args.drive, "--drive"))
    start = args.start or settings.simulation.start or "rest"
    observer_input = args.observer_input or settings.simulation.observer_input
    rate_hz = gains.sample_rate_hz if gains is not None else robot.controller_rate_hz
    options = trajectory_options(args)
    trajectories = [
        load_trajectory(path, sample_rate_hz=rate_hz, **options)  # type: ignore[arg-type]
        for path in args.trajectory
    ]
    for path, trajectory in zip(args.trajectory, trajectories, strict=True):
        for note in trajectory.notes:  # what the reader decided: unit, pelvis, trimming, ...
            print(f"{path}: {note}", file=sys.stderr)
    chosen = args.controller or (gains.controller if gains is not None else "proposed")
    compare = not args.no_compare
    need_baseline = (chosen == "pid" and gains is None) or (chosen == "proposed" and compare)
    model.wheel_parameters()  # refuse a model that cannot drive the wheels before any tuning
    with Progress("simulate") as progress:
        baseline = None
        if need_baseline:  # (checked here too, so no flag is asked for when none is needed)
            baseline = _pid_baseline(args, trajectories, model, robot, arm, gains, start, progress)
        progress.phase(f"{len(trajectories)} trajectories")
        study = run_simulation_study(
            trajectories,
            model,
            gains=gains,
            gains_source=f"gain file {args.gains}" if args.gains else "",
            controller=args.controller,
            compare=compare,
            pid_baseline=baseline,
            robot=robot,
            arm=arm,
            delay_samples=args.delay_samples,
            ideal_sensors=args.ideal_sensors,
            substeps=args.substeps,
            start=start,
            observer_input=observer_input,
            engine=args.engine,
        )
    provenance = {
        "toolkit_version": __version__,
        "command": command_line(),
        "model": args.model,
        "model_sha256": sha256_file(args.model),
        "gains": args.gains or study.gains_source,
        "trajectories": {path: sha256_file(path) for path in args.trajectory},
        "controller": study.controller,
        "comparison": study.comparison_source,
        "delay_samples": study.delay_samples,
        "ideal_sensors": study.ideal_sensors,
        "start": start,
        "observer_input": study.observer_input,
        "engine": engine_used(args.engine),
        "drive": robot.drive.to_dict(),
        "settings": args.settings,
    }
    if args.settings:
        provenance["settings_sha256"] = sha256_file(args.settings)
    if args.gains:
        provenance["gains_sha256"] = sha256_file(args.gains)
    if args.pid_gains:
        provenance["pid_gains"] = args.pid_gains
        provenance["pid_gains_sha256"] = sha256_file(args.pid_gains)
    if args.pid_training:
        provenance["pid_training"] = {path: sha256_file(path) for path in args.pid_training}
    if study.baseline is not None:
        provenance["pid_baseline"] = study.baseline
    metrics = metrics_report(study.results, study.comparison, provenance)
    report = None
    if args.report:
        from mrba_tune.report.simulation import simulation_report

        inputs: dict[str, object] = {"motor model": args.model, "trajectory": list(args.trajectory)}
        if args.gains:
            inputs["gain file"] = args.gains
        if args.pid_gains:
            inputs["PID gain file"] = args.pid_gains
        if args.pid_training:
            inputs["PID training walk"] = list(args.pid_training)
        report = simulation_report(study, inputs, command_line())
    print(
        f"simulated: {study.gains_source or 'gains'} ({study.controller}), LESO fed "
        f"'{study.observer_input}'; comparison: {study.comparison_source or 'none'}; drive "
        f"{robot.drive.label()}; delay {study.delay_samples} sample(s); start {start}",
        file=sys.stderr,
    )
    for controller, summary in metrics.summary.items():
        print(
            f"{controller}: mean |e_x| {_cm(summary['mean_abs_ex_cm'])}, |e_y| "
            f"{_cm(summary['mean_abs_ey_cm'])}; max |e_x| {_cm(summary['max_abs_ex_cm'])}, "
            f"|e_y| {_cm(summary['max_abs_ey_cm'])} cm; "
            f"{summary['stable_runs']}/{summary['runs']} runs stable",
            file=sys.stderr,
        )
    payload = metrics.to_dict()
    if args.out:
        write_json_atomic(args.out, payload)
        print(f"metrics written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    if args.series:
        from mrba_tune.report.study import write_simulation_series

        references: dict[str, object] = {
            k: provenance[k] for k in ("model_sha256", "gains_sha256") if k in provenance
        }
        write_simulation_series(args.series, study, references, figures_only=True)
        print(f"time series written to {args.series}", file=sys.stderr)
    if report is not None:
        html, pdf = report.write(args.report, "simulation")
        print(f"report written to {html} and {pdf}", file=sys.stderr)
    return 0


def _pid_baseline(
    args: argparse.Namespace,
    trajectories: list[Any],
    model: Any,
    robot: Any,
    arm: Any,
    gains: Any,
    start: str,
    progress: Any,
) -> Any:
    """The PID baseline, from --pid-gains, tuned on --pid-training, or leave-one-out."""
    from mrba_tune.control.gains import load_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.errors import ConfigError
    from mrba_tune.tune.pid_baseline import DEFAULT_KI_GRID, DEFAULT_KP_GRID, simulation_baseline

    pid = load_gains(args.pid_gains) if args.pid_gains else None
    training = None
    if args.pid_training:
        rate_hz = gains.sample_rate_hz if gains is not None else robot.controller_rate_hz
        options = trajectory_options(args)
        training = [
            load_trajectory(path, sample_rate_hz=rate_hz, **options)  # type: ignore[arg-type]
            for path in args.pid_training
        ]
    elif pid is None and len(trajectories) < 2:
        raise ConfigError(
            f"{args.trajectory[0]}: one walk, so no other walk to tune the PID baseline on; "
            "give --pid-training WALK... (walks not reported), --pid-gains GAINS.yaml, or "
            "--no-compare"
        )
    if pid is None:
        how = "on the --pid-training walks" if training else "leave-one-out"
        progress.phase(f"PID baseline grid ({how})", len(DEFAULT_KP_GRID) * len(DEFAULT_KI_GRID))
    return simulation_baseline(
        trajectories,
        model,
        robot,
        arm,
        gains=gains,
        controller=args.controller,
        compare=not args.no_compare,
        training=training,
        pid_gains=pid,
        pid_source=f"PID gain file {args.pid_gains}" if args.pid_gains else "",
        delay_samples=args.delay_samples,
        ideal_sensors=args.ideal_sensors,
        substeps=args.substeps,
        start=start,
        progress=progress.update,
    )


def _cm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"
