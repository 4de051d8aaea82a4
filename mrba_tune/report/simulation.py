"""The simulation report page: the paper's Fig. 5, Fig. 6 and Table 1, and more.

Reads a :class:`mrba_tune.sim.closed_loop.SimulationStudy` (never simulates) and lays out:

- Table 1: mean and max |e_x|, |e_y| after the walking onset [cm] for the PID baseline and the
  proposed controller, with percentage reductions, next to the paper's own numbers;
- a table of every run (its status: kept, saturated or stopped; RMS, 95th percentile, the
  shares of samples with the voltage at the battery and with the speed limit binding,
  travel-limit events), the saturated and stopped runs named above Table 1;
- for every trajectory: Fig. 5 (human and robot in the world frame, with zooms at equal scale
  around the walking onset and the largest error), Fig. 6 (errors over time, PID against
  proposed), the observer's estimate against the true human velocity, and the wheel voltages
  with the saturation limits (:mod:`mrba_tune.report.figures`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mrba_tune.plant.settings import SATURATION_BUDGET
from mrba_tune.report.document import Report
from mrba_tune.report.table_1 import PAPER_TABLE_1 as PAPER_TABLE_1  # its old home, kept
from mrba_tune.report.table_1 import table_1_rows as rows_from_summary
from mrba_tune.sim.closed_loop import SimulationResult, SimulationStudy
from mrba_tune.sim.metrics import STATUS_SATURATED, run_metrics, status_counts, summarise

TABLE_1_ID = "table-1"
RUNS_TABLE_ID = "simulation-runs"


def _cm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def _runs_by_controller(study: SimulationStudy) -> dict[str, tuple[SimulationResult, ...]]:
    runs = {study.controller: study.results}
    if study.comparison:
        runs[study.comparison[0].controller] = study.comparison
    return runs


def table_1_rows(study: SimulationStudy) -> list[list[str]]:
    """Rows of Table 1 (paper layout): Avg. and Max., PID then proposed, then reductions."""
    runs = _runs_by_controller(study)
    return rows_from_summary(summarise([r for results in runs.values() for r in results]))


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"


def simulation_report(
    study: SimulationStudy,
    inputs: Mapping[str, Any] | None = None,
    command: str | None = None,
    saturation_budget: float = SATURATION_BUDGET,
    title: str = "Closed-loop simulation",
) -> Report:
    """The report page of a simulation study (see the module docstring); each run's status is
    judged against ``saturation_budget``."""
    from mrba_tune.report.provenance import add_provenance

    report = Report(title)
    runs = _runs_by_controller(study)
    all_results = [r for results in runs.values() for r in results]
    unstable = [r for r in all_results if not r.stable]
    metrics = [run_metrics(r, saturation_budget, study.start) for r in all_results]
    saturated = [m for m in metrics if m.status == STATUS_SATURATED]
    summary = summarise(all_results, saturation_budget, study.start)
    report.heading("Set-up")
    report.paragraph(
        f"Chosen controller: {study.controller} ({study.gains_source}). "
        + (
            f"Compared with: {study.comparison[0].controller} ({study.comparison_source}). "
            if study.comparison
            else ""
        )
        + f"Computation delay: {study.delay_samples} sample(s); start: {study.start}; "
        + f"observer fed the {study.observer_input}; "
        + (
            "ideal sensors (no quantisation)."
            if study.ideal_sensors
            else "quantised arm and wheel encoders."
        )
    )
    report.paragraph(
        "The loop is the high-fidelity closed loop of mrba_tune.sim.closed_loop: the identified "
        "wheel model with the drive's wheel-speed PI, battery saturation, encoder quantisation "
        "and a fixed-rate controller. Errors use the true relative pose after the walking onset."
    )
    if study.baseline is not None:
        text, css = pid_baseline_text(study.baseline)
        report.paragraph(text, css)
        rows = pid_tuned_on_rows(study.baseline)
        if rows:
            report.table(
                ["walk reported", "PID tuned on", "kp [1/s]", "ki [1/s^2]", "held out"],
                rows,
                caption="The PID baseline of each walk and the walks it was tuned on.",
                table_id="pid-tuned-on",
            )
    if study.baseline is not None and study.baseline.get("candidates"):
        report.table(
            ["kp [1/s]", "ki [1/s^2]", "stable", "mean square error [cm^2]", "saturated [s]"],
            [
                [
                    f"{c['kp']:g}",
                    f"{c['ki']:g}",
                    "yes" if c["stable"] else "NO",
                    "n/a"
                    if c["mean_square_error_cm2"] is None
                    else f"{c['mean_square_error_cm2']:.2f}",
                    f"{c['saturation_s']:.2f}",
                ]
                for c in study.baseline["candidates"]
            ],
            caption="PID baseline grid on the training walks (kd and the derivative filter fixed).",
            table_id="pid-baseline-grid",
        )
    report.table(
        ["controller", "source", "gains"],
        [
            [study.controller, study.gains_source, _gains_cell(study, study.gains)],
            *(
                [
                    [
                        study.comparison[0].controller,
                        study.comparison_source,
                        _gains_cell(study, study.comparison_gains),
                    ]
                ]
                if study.comparison and study.comparison_gains is not None
                else []
            ),
        ],
        caption="Gain sets simulated.",
    )
    if unstable:
        report.paragraph(
            f"{len(unstable)} of {len(all_results)} runs went unstable and stopped early; their "
            "errors up to the stop are included in the pooled numbers below: "
            + "; ".join(f"{r.controller} on {r.trajectory}: {r.stop_reason}" for r in unstable),
            "fail",
        )
    report.paragraph(
        "What the runs were: "
        + "; ".join(f"{controller}: {status_counts(s)}" for controller, s in summary.items())
        + ". A run is saturated when the wheel voltage sat at the battery limit or the speed "
        "limit scaled the command for more than the budget of its samples: it was dragged by "
        "the drive's limits, not followed.",
        "fail" if saturated or unstable else "",
    )
    if saturated:
        report.paragraph(
            f"{len(saturated)} of {len(all_results)} runs are saturated (budget "
            f"{100 * saturation_budget:.0f} %); their errors are in the pooled numbers below: "
            + "; ".join(
                f"{m.controller} on {m.trajectory}: voltage at the battery "
                f"{_percent(m.voltage_saturation_fraction)} %, speed limit "
                f"{_percent(m.limit_active_fraction)} % of the samples"
                for m in saturated
            ),
            "fail",
        )

    report.heading("Table 1: tracking errors after the walking onset")
    report.table(
        [
            "",
            "PID |e_x| [cm]",
            "PID |e_y| [cm]",
            "proposed |e_x| [cm]",
            "proposed |e_y| [cm]",
            "reduction e_x",
            "reduction e_y",
            "paper |e_x| PID / proposed",
            "paper |e_y| PID / proposed",
        ],
        table_1_rows(study),
        caption="Pooled over all samples after the walking onset of every trajectory; "
        "reductions are 100 (PID - proposed) / PID as in the paper. The paper's numbers come "
        "from its own, unpublished recordings and robot.",
        table_id=TABLE_1_ID,
    )
    rows = []
    for result, m in zip(all_results, metrics, strict=True):
        rows.append(
            [
                result.trajectory,
                result.controller,
                m.status if m.status != STATUS_SATURATED else m.status.upper(),
                _cm(m.mean_abs_ex_cm),
                _cm(m.mean_abs_ey_cm),
                _cm(m.max_abs_ex_cm),
                _cm(m.max_abs_ey_cm),
                _cm(m.rms_error_cm),
                _cm(m.p95_abs_ex_cm),
                _cm(m.p95_abs_ey_cm),
                _percent(m.voltage_saturation_fraction),
                _percent(m.limit_active_fraction),
                str(m.travel_limit_events),
                f"{m.duration_s:.1f}",
                f"{m.human_path_m:.2f}",
            ]
        )
    report.table(
        [
            "trajectory",
            "controller",
            "status",
            "mean |e_x| [cm]",
            "mean |e_y| [cm]",
            "max |e_x| [cm]",
            "max |e_y| [cm]",
            "RMS |e| [cm]",
            "p95 |e_x| [cm]",
            "p95 |e_y| [cm]",
            "voltage at battery [%]",
            "speed limit [%]",
            "arm limit events",
            "simulated [s]",
            "human path [m]",
        ],
        rows,
        caption="Every run: kept (followed within the saturation budget of "
        f"{100 * saturation_budget:.0f} %), SATURATED (the voltage or the speed limit bound "
        "longer) or stopped. Errors after the walking onset; saturation shares and arm-limit "
        "events over the whole run.",
        table_id=RUNS_TABLE_ID,
    )

    from mrba_tune.report.figures import RunTrace, fig5_figure, fig6_figure

    for index, chosen in enumerate(study.results):
        other = study.comparison[index] if study.comparison else None
        pair = {r.controller: r for r in (chosen, other) if r is not None}
        report.heading(f"Trajectory {chosen.trajectory}")
        if chosen.human_pose_world.shape[0] == 0:
            report.paragraph("The time series of this run were not recorded.", "warn")
            continue
        traces = [RunTrace.from_result(name, result) for name, result in pair.items()]
        report.figure(
            fig5_figure(traces),
            caption=f"Fig. 5: {chosen.trajectory}: human (pelvis) and robot in the world frame "
            "(upper, equal scale); zooms at equal scale around the walking onset and the "
            "largest error (lower).",
            figure_id=f"fig5-{chosen.trajectory}",
        )
        report.figure(
            fig6_figure(traces),
            caption=f"Fig. 6: {chosen.trajectory}: tracking errors e_x (upper) and e_y (lower); "
            "the dashed line is the walking onset.",
            figure_id=f"fig6-{chosen.trajectory}",
        )
        proposed = pair.get("proposed")
        if proposed is not None:
            report.figure(
                _observer_figure(proposed),
                caption="LESO estimate d_hat against the true human velocity d in the robot "
                "frame (proposed controller).",
                figure_id=f"observer-{chosen.trajectory}",
            )
        report.figure(
            _voltage_figure(pair, study.battery_voltage_V),
            caption="Wheel voltages; saturated samples are marked, the dashed lines are the "
            "battery limits.",
            figure_id=f"voltage-{chosen.trajectory}",
        )
    add_provenance(report, command=command, inputs=dict(inputs or {}))
    return report


def pid_baseline_text(record: Mapping[str, Any]) -> tuple[str, str]:
    """A paragraph on how the PID baseline was tuned, and its css class ("" or "warn").

    ``record`` is the baseline record (:attr:`SimulationStudy.baseline`, the metrics file's
    ``provenance.pid_baseline``): it names, for each walk reported, the walks its PID was
    tuned on.
    """
    per_walk = list(record.get("per_walk") or [])
    method = record.get("method")
    head = (
        "PID baseline: grid search of mrba_tune.tuner.pid_baseline (same objective, simulator "
        "and limits as the proposed controller), "
    )
    inside = [str(w.get("trajectory")) for w in per_walk if w.get("in_sample")]
    if method == "leave-one-out":
        text = head + (
            "leave-one-out: the PID of each walk is tuned on the other walks, never on the "
            "walk it is reported on, so its numbers are held out."
        )
    elif method == "training walks":
        names = ", ".join(str(n) for n in record.get("trajectories", []))
        text = head + f"tuned once on the training walks {names}. {record.get('note', '')}"
    else:  # a record from before the held-out baseline: tuned on the walks it reports
        return (
            head + "tuned on the trajectories shown here, so these are training numbers. "
            f"{record.get('note', '')}",
            "warn",
        )
    if inside:
        return (
            text + f" In-sample (training numbers): {', '.join(inside)}, also a training walk.",
            "warn",
        )
    if method == "training walks" and per_walk:
        text += " Every walk reported is held out (none is a training walk)."
    return text, ""


def pid_tuned_on_rows(record: Mapping[str, Any]) -> list[list[str]]:
    """Rows (walk, PID tuned on, kp, ki, held out) of a baseline record's ``per_walk``."""
    return [
        [
            str(w.get("trajectory")),
            ", ".join(str(n) for n in w.get("tuned_on", [])),
            f"{float(w['kp']):g}",
            f"{float(w['ki']):g}",
            "NO (in-sample)" if w.get("in_sample") else "yes",
        ]
        for w in record.get("per_walk") or []
    ]


def _gains_cell(study: SimulationStudy, gains: Any) -> str:
    if study.pid_gains and gains is not None and gains.controller == "pid":
        return "one PID a walk (leave-one-out): see the table of the walks each was tuned on"
    return _gains_text(gains)


def _gains_text(gains: Any) -> str:
    if gains is None:
        return ""
    if gains.controller == "pid" and gains.pid is not None:
        pid = gains.pid
        return (
            f"kp = {pid.kp[0]:g}/{pid.kp[1]:g}, ki = {pid.ki[0]:g}/{pid.ki[1]:g}, "
            f"kd = {pid.kd[0]:g}/{pid.kd[1]:g}, derivative filter {pid.derivative_filter_hz:g} Hz"
        )
    k = gains.k
    beta = ", ".join(f"{b:.4g}" for b in gains.beta)
    return (
        f"Q = diag({gains.q[0]:g}, {gains.q[1]:g}), R = diag({gains.r[0]:g}, {gains.r[1]:g}), "
        f"K = ({k[0]:.4f}, {k[1]:.4f}), beta = ({beta}), {gains.observer_form} observer"
    )


_COLOURS = {"proposed": "tab:blue", "pid": "tab:orange"}


def _new_figure(rows: int, height_in: float = 5.0) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from mrba_tune.report.figures import FIGURE_WIDTH_IN

    fig = Figure(figsize=(FIGURE_WIDTH_IN, height_in), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _observer_figure(result: SimulationResult) -> Any:
    fig, axes = _new_figure(2)
    for axis, label in enumerate(("d_x", "d_y")):
        axes[axis].plot(
            result.time_s, result.disturbance_m_s[:, axis], color="black", lw=1.0, label="true d"
        )
        axes[axis].plot(
            result.time_s, result.d_hat_m_s[:, axis], color="tab:blue", lw=0.8, label="d_hat"
        )
        axes[axis].set_ylabel(f"{label} [m/s]")
        axes[axis].grid(True, lw=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("Time [s]")
    return fig


def _voltage_figure(pair: Mapping[str, SimulationResult], battery_voltage_V: float) -> Any:
    fig, axes = _new_figure(len(pair), height_in=2.6 * len(pair))
    for ax, (name, result) in zip(axes, pair.items(), strict=True):
        for wheel, label in enumerate(("left", "right")):
            ax.plot(result.time_s, result.voltage_V[:, wheel], lw=0.7, label=f"{label}")
            saturated = result.voltage_saturated[:, wheel]
            if saturated.any():
                ax.plot(
                    result.time_s[saturated],
                    result.voltage_V[saturated, wheel],
                    ls="none",
                    marker=".",
                    ms=2,
                    color="tab:red",
                )
        ax.axhline(battery_voltage_V, color="grey", ls="--", lw=0.6)
        ax.axhline(-battery_voltage_V, color="grey", ls="--", lw=0.6)
        ax.set_ylabel(f"{name}: voltage [V]")
        ax.grid(True, lw=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("Time [s]")
    return fig


def runs_of(study: SimulationStudy) -> Sequence[SimulationResult]:
    """Every run of the study (chosen controller first)."""
    return [*study.results, *study.comparison]
