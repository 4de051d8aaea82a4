"""The linear analysis as text, a heat-map figure and a report page, built only from a
:class:`mrba_tune.control.stability.StabilityAnalysis` (``mrba-tune analyse``; the tuning and study
reports can add :func:`robustness_figure` of their own gains).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from mrba_tune.control.stability import StabilityAnalysis
from mrba_tune.report.document import Report

_VERDICT = {True: "stable", False: "UNSTABLE"}


def _bandwidth_label(value: float | None) -> str:
    return "ideal" if value is None else f"{value:g}"


def _map_axes(rows: Sequence[Mapping[str, Any]]) -> tuple[list[Any], list[int], list[str]]:
    """The bandwidths, delays and observer inputs of a map, in their order of appearance."""
    bandwidths = list(dict.fromkeys(row["drive_bandwidth_rad_s"] for row in rows))
    delays = list(dict.fromkeys(int(row["delay_samples"]) for row in rows))
    inputs = list(dict.fromkeys(str(row["observer_input"]) for row in rows))
    return bandwidths, delays, inputs


def map_tables(rows: Sequence[Mapping[str, Any]]) -> dict[str, tuple[list[str], list[list[str]]]]:
    """Per observer input: (header, rows) of spectral radius, bandwidth x delay; an unstable
    entry (>= 1) is marked with '*'."""
    bandwidths, delays, inputs = _map_axes(rows)
    index = {
        (row["drive_bandwidth_rad_s"], int(row["delay_samples"]), row["observer_input"]): row
        for row in rows
    }
    tables = {}
    for name in inputs:
        header = ["drive bandwidth [rad/s]", *(f"delay {d}" for d in delays)]
        body = []
        for bandwidth in bandwidths:
            cells = [_bandwidth_label(bandwidth)]
            for delay in delays:
                row = index[(bandwidth, delay, name)]
                mark = "" if row["stable"] else "*"
                cells.append(f"{row['spectral_radius']:.4f}{mark}")
            body.append(cells)
        tables[name] = (header, body)
    return tables


def _poles_lines(analysis: StabilityAnalysis) -> list[str]:
    if analysis.observer is None:
        return ["observer poles: none (PID controller)"]
    lines = []
    for form in ("discrete", "continuous"):
        own = " (the gain set's form)" if form == analysis.observer.form else ""
        parts = []
        for axis in ("x", "y"):
            reading = analysis.observer.reading(axis, form)
            z = max(reading.z_poles, key=lambda p: p.imag)
            s = max(reading.s_poles, key=lambda p: p.imag)
            parts.append(
                f"{axis}: z = {z.real:.4f} +/- {abs(z.imag):.4f}j (|z| {abs(z):.4f}), "
                f"s = {s.real:.4g} +/- {abs(s.imag):.4g}j, damping {reading.damping:.3f}"
            )
        lines.append(f"observer poles, {form} reading{own}: " + "; ".join(parts))
    return lines


def analysis_text(analysis: StabilityAnalysis, gains_source: str, model_source: str) -> str:
    """What ``mrba-tune analyse`` prints: poles, spectral radius, delay margin, check, map."""
    limit = analysis.delay_limit

    def delay_text(value: int) -> str:
        if value < 0:
            return "none (unstable without delay)"
        if value >= limit:
            return f">= {value} samples (the search limit)"
        return "1 sample" if value == 1 else f"{value} samples"

    lines = [
        f"gains: {gains_source} ({analysis.gains.controller}, {analysis.gains.sample_rate_hz:g} "
        f"Hz); observer fed: {analysis.observer_input}",
        f"wheels: {model_source}",
        f"drive: {analysis.drive.label()}; computation delay {analysis.delay_samples} samples",
        *_poles_lines(analysis),
        f"closed-loop spectral radius: {analysis.spectral_radius:.4f} "
        f"({_VERDICT[analysis.spectral_radius < 1]}) with this drive at "
        f"{analysis.delay_samples} samples of delay; {analysis.spectral_radius_ideal:.4f} "
        f"({_VERDICT[analysis.spectral_radius_ideal < 1]}) with the ideal actuator",
        f"largest stable delay: {delay_text(analysis.max_stable_delay)} with this drive; "
        f"{delay_text(analysis.max_stable_delay_ideal)} with the ideal actuator",
        "gain-file check (the one export and the gain file enforce): "
        + ("passed" if analysis.safety.passed else f"FAILS: {analysis.safety.summary()}"),
        "robustness map: spectral radius of the linearised loop (* = unstable, >= 1); "
        "rows: drive speed-loop bandwidth (other drive settings as above), columns: delay",
    ]
    for name, (header, body) in map_tables(analysis.map).items():
        widths = [max(len(cell) for cell in column) for column in zip(header, *body, strict=True)]
        lines.append(f"  observer fed: {name}")
        for cells in (header, *body):
            lines.append(
                "    " + "  ".join(cell.rjust(w) for cell, w in zip(cells, widths, strict=True))
            )
    lines.append(
        "linear analysis: a radius below 1 is stable however close to 1; it does not model "
        "voltage saturation, speed limits or the d_hat clamp (saturation wind-up shows only in "
        "'mrba-tune simulate')"
    )
    return "\n".join(lines)


def robustness_figure(rows: Sequence[Mapping[str, Any]], title: str = "") -> Any:
    """Heat map of a robustness map: drive bandwidth x delay, one panel per observer input,
    colour = spectral radius (diverging at 1), unstable cells hatched and values printed."""
    import numpy as np
    from matplotlib.colors import TwoSlopeNorm
    from matplotlib.figure import Figure

    bandwidths, delays, inputs = _map_axes(rows)
    index = {
        (row["drive_bandwidth_rad_s"], int(row["delay_samples"]), row["observer_input"]): row
        for row in rows
    }
    radii = np.array(
        [
            [[index[(b, d, name)]["spectral_radius"] for d in delays] for b in bandwidths]
            for name in inputs
        ],
        dtype=float,
    )
    low = min(float(np.min(radii)), 0.999)
    high = max(float(np.max(radii)), 1.001)
    norm = TwoSlopeNorm(vmin=low, vcenter=1.0, vmax=high)
    fig = Figure(
        figsize=(2.9 * len(inputs) + 1.6, 0.42 * len(bandwidths) + 1.9), layout="constrained"
    )
    axes = fig.subplots(1, len(inputs), squeeze=False, sharey=True)[0]
    image = None
    for axis, name, grid in zip(axes, inputs, radii, strict=True):
        image = axis.imshow(grid, cmap="RdBu_r", norm=norm, aspect="auto", origin="upper")
        for i in range(len(bandwidths)):
            for j in range(len(delays)):
                value = grid[i, j]
                axis.text(
                    j,
                    i,
                    f"{value:.3f}" + ("" if value < 1 else "*"),
                    ha="center",
                    va="center",
                    fontsize=6.5,
                    color="black",
                )
        axis.set_xticks(range(len(delays)), [str(d) for d in delays])
        axis.set_xlabel("Computation delay [samples]")
        axis.set_title(f"observer fed: {name}", fontsize=9)
    axes[0].set_yticks(range(len(bandwidths)), [_bandwidth_label(b) for b in bandwidths])
    axes[0].set_ylabel("Drive bandwidth [rad/s]")
    if image is not None:
        bar = fig.colorbar(image, ax=list(axes), shrink=0.9)
        bar.set_label("Spectral radius (>= 1: unstable)")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def analysis_report(
    analysis: StabilityAnalysis,
    gains_source: str,
    model_source: str,
    command: str | Sequence[str] | None = None,
    inputs: Mapping[str, str | os.PathLike[str]] | None = None,
) -> Report:
    """The analysis page: summary, observer poles, the map as tables and as a heat map,
    provenance."""
    from mrba_tune.report.provenance import add_provenance

    report = Report("Linear stability analysis")
    report.heading("Summary")
    stable = analysis.spectral_radius < 1
    report.paragraph(
        f"Gains: {gains_source}; observer fed: {analysis.observer_input}. Wheels: "
        f"{model_source}. Drive: {analysis.drive.label()}; computation delay "
        f"{analysis.delay_samples} samples.",
    )
    report.paragraph(
        f"Closed-loop spectral radius {analysis.spectral_radius:.4f} with this drive "
        f"({_VERDICT[stable]}), {analysis.spectral_radius_ideal:.4f} with the ideal actuator. "
        f"Largest stable delay: {analysis.max_stable_delay} samples with this drive, "
        f"{analysis.max_stable_delay_ideal} with the ideal actuator.",
        "pass" if stable else "fail",
    )
    report.paragraph(
        "Gain-file check: "
        + ("passed." if analysis.safety.passed else f"fails: {analysis.safety.summary()}."),
        "pass" if analysis.safety.passed else "fail",
    )
    report.paragraph(
        "A spectral radius below 1 is stable, however close to 1. The linearisation leaves out "
        "voltage saturation, the controller's speed limits and the d_hat clamp: a linearly "
        "stable loop can still wind up and lose the person when the drives saturate, which only "
        "the nonlinear simulation shows. The drive model, the delay and the observer input are "
        "the toolkit's assumptions, not the paper's (the paper's base is kinematic, with no "
        "delay, and its LESO is fed the computed v)."
    )
    report.heading("Observer poles")
    report.bullets(_poles_lines(analysis))
    report.heading("Robustness map")
    report.figure(
        robustness_figure(analysis.map),
        caption="Spectral radius of the linearised loop over drive speed-loop bandwidth "
        "(ideal: the base follows the command exactly) and computation delay, one panel per "
        "observer input; * and red: unstable.",
        figure_id="robustness-map",
    )
    for name, (header, body) in map_tables(analysis.map).items():
        report.table(
            header,
            body,
            caption=f"Spectral radius, observer fed: {name} (* = unstable).",
            table_id=f"robustness-map-{name}",
        )
    add_provenance(report, command=command, inputs=dict(inputs or {}))
    return report
