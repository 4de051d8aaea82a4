"""The experiment-design page, built from an :class:`~mrba_tune.ident.experiment.ExperimentDesign`.

One figure (the schedule per channel above, the prior model's predicted speed with the speed
bound in the middle, the predicted net travel with its bound below) and the tables of the
predicted standard errors of the design next to the hand-made baselines of the same duration and
bounds, and the information per parameter.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mrba_tune.ident.experiment import ExperimentDesign
from mrba_tune.report.document import Report


def schedule_figure(design: ExperimentDesign) -> Any:
    """Voltage schedule (top), predicted speed (middle) and travel (bottom) of the design."""
    from matplotlib.figure import Figure

    from mrba_tune.report.figures import FIGURE_WIDTH_IN, stride

    fig = Figure(figsize=(FIGURE_WIDTH_IN, 6.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    step = stride(design.time_s.size, 6000)
    t = design.time_s[::step]
    limits = design.limits
    for k, channel in enumerate(design.channel_names):
        colour = f"C{k}"
        axes[0].step(
            t, design.voltage_V[::step, k], where="post", lw=0.8, color=colour, label=channel
        )
        axes[1].plot(t, design.predicted_speed[::step, k], lw=0.9, color=colour, label=channel)
        axes[2].plot(t, design.predicted_travel_m[::step, k], lw=0.9, color=colour, label=channel)
    for sign in (-1, 1):
        axes[0].axhline(sign * limits["max_voltage_V"], color="black", lw=0.6, ls="--")
        axes[1].axhline(sign * limits["max_speed"], color="tab:red", lw=0.8, ls="--")
        axes[1].axhline(sign * limits["speed_limit"], color="black", lw=0.6, ls=":")
        if limits.get("max_travel_m") is not None:
            axes[2].axhline(sign * limits["max_travel_m"], color="tab:red", lw=0.8, ls="--")
    axes[0].set_ylabel("Voltage [V]")
    axes[1].set_ylabel(f"Predicted speed [{design.speed_unit}]")
    axes[2].set_ylabel("Predicted travel [m]")
    axes[2].set_xlabel("Time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    return fig


def _percent(value: float) -> str:
    return f"{100 * value:.3g}" if np.isfinite(value) else "inf"


def experiment_report(design: ExperimentDesign, model_path: str | None = None) -> Report:
    """The page: summary, the figure, predicted errors against the baselines, information."""
    from mrba_tune.report.provenance import add_provenance

    report = Report("Identification experiment design")
    report.heading("Summary")
    limits = design.limits
    duration = design.time_s[-1] + 1.0 / design.sample_rate_hz
    travel = (
        f", net travel within {limits['max_travel_m']:g} m"
        if limits.get("max_travel_m") is not None
        else ""
    )
    report.paragraph(
        f"{design.criterion.upper()}-optimal piecewise-constant voltage schedule of "
        f"{duration:g} s at {design.sample_rate_hz:g} Hz ({design.hold_s:g} s segments) for the "
        f"{design.structure} prior model: |V| <= {limits['max_voltage_V']:g} V, predicted "
        f"|speed| <= {limits['speed_limit']:.4g} {design.speed_unit} (the bound "
        f"{limits['max_speed']:g} less a {100 * limits['margin']:.1f} % margin for the prior's "
        f"uncertainty){travel}. Standard errors assume white speed noise of "
        f"{design.noise:.3g} {design.speed_unit} (the output-error fit's sigma)."
    )
    for warning in design.warnings:
        report.paragraph(f"Warning: {warning}", "warn")
    report.figure(
        schedule_figure(design),
        caption="The schedule to replay (top), the prior model's predicted speed with the bound "
        "(red dashed) and the bound less the margin (dotted), and each wheel's predicted net "
        "travel.",
        figure_id="experiment-schedule",
    )
    evaluations = {"designed": design.designed, **design.baselines}
    report.heading("Predicted standard errors")
    rows = []
    for name in design.designed.parameter_names:
        rows.append([name, *(_percent(e.relative_stderr[name]) for e in evaluations.values())])
    rows.append(
        ["max |correlation|", *(f"{e.max_abs_correlation:.3f}" for e in evaluations.values())]
    )
    rows.append(
        ["zero crossings (fewest)", *(str(min(e.zero_crossings)) for e in evaluations.values())]
    )
    rows.append(["amplitude scale", *(f"{e.amplitude_scale:.3g}" for e in evaluations.values())])
    report.table(
        ["parameter [% of value]", *evaluations],
        rows,
        caption="Predicted relative standard errors sqrt(diag(F^-1)) / |value| of the fit's "
        "free parameters on the prior model; the baselines are the shipped synthetic logs' "
        "signals at the same voltage bound and duration, scaled down until they keep the same "
        "speed and travel bounds (amplitude scale).",
        table_id="experiment-errors",
    )
    report.heading("Information per parameter")
    names = design.designed.parameter_names
    information = np.array(design.designed.information)
    rows = [
        [
            name,
            f"{information[k, k]:.4g}",
            f"{design.designed.stderr[name]:.4g}",
        ]
        for k, name in enumerate(names)
    ]
    report.table(
        ["parameter", "Fisher information F_ii [1/unit^2]", "predicted stderr [unit]"],
        rows,
        caption="Diagonal of the Fisher information of the designed schedule and the predicted "
        "standard error (which also carries the correlations).",
        table_id="experiment-information",
    )
    add_provenance(report, inputs={"prior model": [model_path]} if model_path else {})
    return report
