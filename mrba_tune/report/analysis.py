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


def margin_tables(
    rows: Sequence[Mapping[str, Any]],
) -> dict[str, tuple[list[str], list[list[str]]]]:
    """Per observer input: (header, rows) of the loop margins, bandwidth x delay; each cell
    'disk margin / delay margin [samples]', '-' for an unstable entry. Empty without margins."""
    if not rows or "disk_margin" not in rows[0]:
        return {}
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
                if not row["stable"]:
                    cells.append("-")
                    continue
                delay_margin = row["delay_margin_samples"]
                shown = "inf" if delay_margin is None else f"{delay_margin:.2f}"
                cells.append(f"{row['disk_margin']:.3f} / {shown}")
            body.append(cells)
        tables[name] = (header, body)
    return tables


def margin_lines(analysis: StabilityAnalysis) -> list[str]:
    """The loop margins (worst axis and wheel) with this drive and with the ideal actuator."""
    lines = []
    pairs = (("this drive", analysis.margins), ("ideal actuator", analysis.margins_ideal))
    for label, found in pairs:
        if found is not None:
            lines.append(f"loop margins at the plant input, {label}: {found.text()}")
    if analysis.margins is not None:
        from mrba_tune.control.margins import MARGIN_FLOORS

        floors = ", ".join(f"{key} {value:.3g}" for key, value in MARGIN_FLOORS.items())
        lines.append(f"margin floors of the gain-file check: {floors}")
    return lines


def drive_table_rows(analysis: StabilityAnalysis) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of the drive table: speed-step overshoot with and without feed-forward."""
    header = [
        "bandwidth [rad/s]",
        "feed-forward",
        "overshoot [%]",
        "peak at [ms]",
        "settles (2 %) at [ms]",
    ]
    body = [
        [
            f"{row.bandwidth_rad_s:g}",
            "on" if row.feedforward else "off",
            f"{row.overshoot_percent:.1f}",
            "-" if row.peak_time_ms is None else f"{row.peak_time_ms:.0f}",
            f"{row.settling_time_ms:.0f}",
        ]
        for row in analysis.drive_table
    ]
    return header, body


def _aligned(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(cell) for cell in column) for column in zip(header, *body, strict=True)]
    return [
        "    " + "  ".join(cell.rjust(w) for cell, w in zip(cells, widths, strict=True))
        for cells in (header, *body)
    ]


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
        *margin_lines(analysis),
        "gain-file check (the one export and the gain file enforce): "
        + ("passed" if analysis.safety.passed else f"FAILS: {analysis.safety.summary()}"),
        "robustness map: spectral radius of the linearised loop (* = unstable, >= 1); "
        "rows: drive speed-loop bandwidth (other drive settings as above), columns: delay",
    ]
    for name, (header, body) in map_tables(analysis.map).items():
        lines.append(f"  observer fed: {name}")
        lines.extend(_aligned(header, body))
    margins = margin_tables(analysis.map)
    if margins:
        lines.append(
            "robustness map: disk margin / delay margin [samples beyond the column's delay] "
            "(- = unstable)"
        )
        for name, (header, body) in margins.items():
            lines.append(f"  observer fed: {name}")
            lines.extend(_aligned(header, body))
    if analysis.drive_table:
        lines.append(
            f"drive table: wheel-speed step of {analysis.drive_table[0].step_rad_s:g} rad/s from "
            "rest on these wheels, the drive's other settings as above, no voltage limit "
            "(feedforward: true|false of the drive)"
        )
        lines.extend(_aligned(*drive_table_rows(analysis)))
    lines.append(
        "linear analysis: a radius below 1 is stable however close to 1; it does not model "
        "voltage saturation, speed limits or the d_hat clamp (saturation wind-up shows only in "
        "'mrba-tune simulate')"
    )
    return "\n".join(lines)


def margin_figure(rows: Sequence[Mapping[str, Any]], key: str = "disk_margin") -> Any:
    """Heat map of one loop margin of a robustness map (``disk_margin`` or
    ``delay_margin_samples``): drive bandwidth x delay, one panel per observer input, coloured
    diverging at the margin's floor (:data:`mrba_tune.control.margins.MARGIN_FLOORS`: red
    below it), values printed; unstable cells are 0 and marked '-'."""
    import numpy as np
    from matplotlib.colors import TwoSlopeNorm
    from matplotlib.figure import Figure

    from mrba_tune.control.margins import MARGIN_FLOORS

    bandwidths, delays, inputs = _map_axes(rows)
    index = {
        (row["drive_bandwidth_rad_s"], int(row["delay_samples"]), row["observer_input"]): row
        for row in rows
    }
    cap = 2.0 if key == "disk_margin" else 5.0

    def value(row: Mapping[str, Any]) -> float:
        found = row.get(key)
        return cap if found is None else min(float(found), cap)

    grid = np.array(
        [[[value(index[(b, d, name)]) for d in delays] for b in bandwidths] for name in inputs],
        dtype=float,
    )
    floor = MARGIN_FLOORS[key]
    norm = TwoSlopeNorm(vmin=0.0, vcenter=floor, vmax=max(cap, floor * 1.01))
    fig = Figure(
        figsize=(2.9 * len(inputs) + 1.6, 0.42 * len(bandwidths) + 1.9), layout="constrained"
    )
    axes = fig.subplots(1, len(inputs), squeeze=False, sharey=True)[0]
    image = None
    for axis, name, panel in zip(axes, inputs, grid, strict=True):
        image = axis.imshow(panel, cmap="RdBu", norm=norm, aspect="auto", origin="upper")
        for i, bandwidth in enumerate(bandwidths):
            for j, delay in enumerate(delays):
                stable = index[(bandwidth, delay, name)]["stable"]
                axis.text(
                    j,
                    i,
                    f"{panel[i, j]:.2f}" if stable else "-",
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
        label = "Disk margin alpha" if key == "disk_margin" else "Delay margin [samples]"
        bar.set_label(f"{label} (floor {floor:.3g}; red below)")
    return fig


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
    if margin_tables(analysis.map):
        report.heading("Loop margins")
        report.paragraph(
            "Margins of the loop broken at the plant input (the command the drive receives), "
            "worst axis and wheel: unlike the spectral radius, which the wheel's own slow mode "
            "pins near exp(-h b / J) for every speed-loop drive, they measure how far the loop "
            "is from instability. The gain-file check holds them to floors: disk margin >= "
            "0.536 (the disk alone then guarantees 30 deg of phase), gain margin >= 6 dB, phase "
            "margin >= 30 deg (classic single-loop guidance), delay margin > 1 sample of delay "
            "the controller does not know of."
        )
        report.bullets(margin_lines(analysis))
        for key, caption in (
            ("disk_margin", "Disk margin at the plant input"),
            ("delay_margin_samples", "Delay margin [samples beyond the column's delay]"),
        ):
            report.figure(
                margin_figure(analysis.map, key),
                caption=f"{caption} over drive bandwidth and computation delay, one panel per "
                "observer input; red: below the gain-file check's floor; '-': unstable.",
                figure_id=f"robustness-{key.replace('_', '-')}",
            )
        for name, (header, body) in margin_tables(analysis.map).items():
            report.table(
                header,
                body,
                caption=f"Disk margin / delay margin [samples], observer fed: {name}.",
                table_id=f"robustness-margins-{name}",
            )
    if analysis.drive_table:
        report.heading("Drive table")
        report.paragraph(
            "The drive's answer to a wheel-speed step from rest, with and without the static "
            "feed-forward on top of the pole-zero-cancelling PI (feedforward: true|false of "
            "the drive). Without it the loop is first order; with it the wheel's slow mode "
            "(time constant J / b) shows as overshoot and a long tail."
        )
        header, body = drive_table_rows(analysis)
        report.table(header, body, caption="Drive table: speed-step overshoot.", table_id="drive")
    add_provenance(report, command=command, inputs=dict(inputs or {}))
    return report
