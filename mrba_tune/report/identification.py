"""Report pages of the identification and the validation, built from their result objects only.

:func:`identification_report` reads a :class:`~mrba_tune.ident.fit.FitResult` (and the
validation of the model on its own estimation logs for the figures);
:func:`validation_report` reads a :class:`~mrba_tune.ident.validation.ValidationResult`. Figures:
the
paper's Fig. 4 (measured and estimated wheel speed above, input voltage below) per log, and the
residual autocorrelation and residual-voltage cross-correlation with their 99% bands.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mrba_tune.ident.fit import FitResult
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.ident.validation import ChannelValidation, ValidationResult, ValidationTrace
from mrba_tune.report.document import Report

MAX_PLOT_POINTS = 4000


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / MAX_PLOT_POINTS)))


def speed_voltage_figure(trace: ValidationTrace, title: str) -> Any:
    """Fig. 4 of the paper: measured vs estimated wheel speed (top), their difference (middle,
    at its own scale), input voltage (bottom); see :func:`mrba_tune.report.figures.fig4_figure`."""
    from mrba_tune.report.figures import fig4_figure

    return fig4_figure(trace, title)


def correlation_figure(channel: ChannelValidation) -> Any:
    """Residual autocorrelation and residual-voltage cross-correlation with their 99% bands."""
    from matplotlib.figure import Figure

    from mrba_tune.report.figures import FIGURE_WIDTH_IN

    fig = Figure(figsize=(FIGURE_WIDTH_IN, 3.0), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, test in zip(axes, (channel.whiteness, channel.cross_correlation), strict=False):
        lags = np.array(test.lags)
        values = np.array(test.values)
        ax.vlines(lags, 0, values, color="tab:blue", lw=1.2)
        ax.plot(lags, values, "o", ms=3, color="tab:blue")
        ax.axhspan(-test.band, test.band, color="tab:green", alpha=0.15, label="99% band")
        ax.axhline(0, color="black", lw=0.6)
        verdict = "pass" if test.passed else "FAIL"
        ax.set_title(
            f"{test.name}: {test.outside} outside (allowed {test.allowed}) - {verdict}", fontsize=9
        )
        ax.set_xlabel("Lag [samples]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Correlation [-]")
    axes[0].legend(fontsize=8)
    return fig


def _parameter_rows(fit: FitResult) -> list[list[str]]:
    rows = []
    for owner, params in fit.parameters.items():
        for name, e in params.items():
            if e.fixed:
                rows.append([owner, name, f"{e.value:.6g}", "fixed", "", e.unit])
            else:
                rows.append(
                    [
                        owner,
                        name,
                        f"{e.value:.6g}",
                        f"{e.stderr:.3g}",
                        f"[{e.lower_95:.6g}, {e.upper_95:.6g}]",
                        e.unit,
                    ]
                )
    return rows


def validation_rows(result: ValidationResult) -> list[list[str]]:
    rows = []
    for c in result.channels:
        rows.append(
            [
                c.log,
                c.channel,
                f"{c.fit_percent_free_run:.2f}",
                f"{c.fit_percent_k_step:.2f} (k = {c.horizon_samples}, {c.horizon_s:.3g} s)",
                f"{c.rmse_free_run:.4g}",
                "pass" if c.whiteness.passed else "FAIL",
                "pass" if c.cross_correlation.passed else "FAIL",
            ]
        )
    return rows


def speed_unit(axis: str) -> str:
    """The unit of the speed a model of ``axis`` ('rotary' or 'linear') outputs: rad/s or m/s."""
    from mrba_tune.ident.motor_model import SIGNAL_UNITS

    return SIGNAL_UNITS.get(axis, SIGNAL_UNITS["rotary"])["speed"]


def validation_header(unit: str = "rad/s") -> list[str]:
    """Header of :func:`validation_rows`; ``unit`` is the speed's (:func:`speed_unit`)."""
    return [
        "log",
        "channel",
        "fit % free run",
        "fit % k-step",
        f"RMSE free run [{unit}]",
        "whiteness",
        "cross-correlation",
    ]


def _fit_text(result: ValidationResult, log: str) -> str:
    return "; ".join(
        f"{c.channel} {c.fit_percent_free_run:.2f} % free run, {c.fit_percent_k_step:.2f} % "
        f"{c.horizon_samples}-step ahead"
        for c in result.channels
        if c.log == log
    )


def _figures(report: Report, result: ValidationResult, what: str) -> None:
    from pathlib import Path

    from mrba_tune.report.figures import residual_figure

    for trace in result.traces:
        name = Path(trace.log).name
        report.figure(
            speed_voltage_figure(trace, f"{name} ({what})"),
            caption=f"Fig. 4: {name}: measured and estimated wheel speed (free-run simulation, "
            "initial state estimated) above, estimated - measured speed in the middle, input "
            f"voltage below. Fit: {_fit_text(result, trace.log)}.",
        )
        if trace.residual is not None:
            unit = trace.residual_output.split("[")[-1].rstrip("]") or "-"
            report.figure(
                residual_figure(trace.time_s, trace.residual, trace.channel_names, unit),
                caption=f"{name}: the residual the tests ran on ({trace.residual_output}) over "
                "time and its histogram against the normal density of the same sigma.",
            )
    report.heading("Residual tests", 3)
    for channel in result.channels:
        report.figure(
            correlation_figure(channel),
            caption=f"{channel.log}, {channel.channel}: residual of the {channel.residual_output}"
            f" (free run). Band +/- {channel.whiteness.band:.3g}.",
        )


def identification_report(fit: FitResult, check: ValidationResult | None = None) -> Report:
    """The identification page: parameters, intervals, correlations, warnings, figures."""
    report = Report("Wheel-motor identification")
    report.heading("Summary")
    report.paragraph(
        f"Structure {fit.structure}, output error on {fit.measured}, {len(fit.logs)} log(s), "
        f"{fit.samples} residuals, {fit.free_variables} free variables (parameters and "
        f"per-log initial states). Optimiser: scipy least_squares (trf), {fit.jacobian} "
        f"Jacobian, loss {fit.loss}, {fit.starts} start(s) per fitted channel group (final "
        f"costs, in order: {', '.join(f'{c:.6g}' for c in fit.start_costs)}). Residual sigma "
        f"{fit.residual_sigma:.4g}."
    )
    report.paragraph(
        f"Scale: {fit.scale.get('note', '')}", "warn" if fit.scale.get("default") else ""
    )
    for warning in fit.warnings:
        report.paragraph(f"Warning: {warning}", "warn")
    report.heading("Parameters")
    report.table(
        ["owner", "parameter", "value", "stderr", "95% interval", "unit"],
        _parameter_rows(fit),
        caption="Gauss-Newton standard errors sigma^2 (J^T J)^-1, sigma^2 = SSE/(N - p); "
        "intervals are optimistic when the residuals are coloured.",
    )
    if fit.covariance_names:
        report.table(
            ["", *fit.covariance_names],
            [
                [n, *(f"{x:+.3f}" for x in row)]
                for n, row in zip(fit.covariance_names, fit.correlation, strict=False)
            ],
            caption="Correlation matrix of the free parameters.",
        )
    report.heading("Fit on the estimation logs")
    report.table(
        [
            "channel",
            "fit % (free run, initial state estimated)",
            f"RMSE [{speed_unit(fit.axis)}]",
            "samples",
        ],
        [
            [c, f"{v['fit_percent']:.2f}", f"{v['rmse']:.4g}", str(int(v["samples"]))]
            for c, v in fit.fit.items()
        ],
    )
    if check is not None:
        report.table(
            validation_header(speed_unit(fit.axis)),
            validation_rows(check),
            caption="The model on its own estimation logs (not a validation).",
        )
        _figures(report, check, "estimation log")
    _provenance(report, [log["path"] for log in fit.logs])
    return report


def validation_report(
    result: ValidationResult, model: MotorModel, model_path: str | None = None
) -> Report:
    """The validation page: fit % (free run and k-step), residual tests, Fig. 4-like figures."""
    report = Report("Wheel-motor validation")
    report.heading("Summary")
    verdict = "all residual tests pass" if result.passed else "some residual tests FAIL"
    report.paragraph(
        f"Model structure {result.structure}: {verdict}.", "pass" if result.passed else "fail"
    )
    for note in result.notes:
        report.paragraph(note)
    report.table(
        validation_header(speed_unit(model.axis)),
        validation_rows(result),
        caption="Fit % = 100 (1 - ||y - y_hat|| / ||y - mean(y)||) of the wheel speed.",
    )
    report.heading("Model parameters")
    rows = []
    for channel, entry in model.channels.items():
        for name, p in entry.parameters.items():
            rows.append(
                [channel, name, f"{p.value:.6g}", "fixed" if p.fixed else f"{p.stderr:.3g}", p.unit]
            )
    report.table(["channel", "parameter", "value", "stderr", "unit"], rows)
    report.heading("Figures")
    _figures(report, result, "validation log")
    paths = [c.log for c in result.channels]
    if model_path is not None:
        paths = [str(model_path), *paths]
    _provenance(report, list(dict.fromkeys(paths)))
    return report


def _provenance(report: Report, paths: list[str]) -> None:
    """The provenance section (:func:`mrba_tune.report.provenance.add_provenance`) of the files that
    still exist where the result recorded them."""
    from pathlib import Path

    from mrba_tune.report.provenance import add_provenance

    existing = [p for p in paths if Path(p).exists()]
    add_provenance(report, inputs={"input": existing} if existing else {})
