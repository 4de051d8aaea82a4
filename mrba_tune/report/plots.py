"""Quick-look plots for result objects in a notebook: Axes in, Axes out.

The results' ``plot(ax=None)`` methods call these; they only read the results (duck-typed, so
this module imports nothing from the stages that compute them). The report pages use the
richer figures of :mod:`mrba_tune.report.figures`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "plot_parameter_intervals",
    "plot_tracking_errors",
    "plot_tuning_history",
    "plot_validation",
]


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, new = plt.subplots()
    return new


def plot_parameter_intervals(fit: Any, ax: Axes | None = None) -> Axes:
    """Each free parameter's 95 % interval relative to its estimate [%].

    Parameters
    ----------
    fit : FitResult
        An identification (:class:`mrba_tune.ident.fit.FitResult`).
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure's).

    Returns
    -------
    matplotlib Axes
        ``ax``, one horizontal bar per free parameter, ``owner.name`` on the y axis.
    """
    ax = _axes(ax)
    names, lower, upper = [], [], []
    for owner, parameters in fit.parameters.items():
        for name, estimate in parameters.items():
            if estimate.fixed or estimate.value == 0.0:
                continue
            names.append(f"{owner}.{name}")
            lower.append(100.0 * (estimate.lower_95 - estimate.value) / abs(estimate.value))
            upper.append(100.0 * (estimate.upper_95 - estimate.value) / abs(estimate.value))
    rows = np.arange(len(names))
    ax.errorbar(
        np.zeros(len(names)),
        rows,
        xerr=[np.abs(lower), np.abs(upper)],
        fmt="o",
        capsize=3,
    )
    ax.set_yticks(rows, names)
    ax.axvline(0.0, color="0.6", linewidth=0.8)
    ax.set_xlabel("95 % interval relative to the estimate [%]")
    ax.set_title(f"Identification: {fit.structure}")
    return ax


def plot_validation(result: Any, ax: Axes | None = None) -> Axes:
    """Measured and free-run simulated speed over time, for every log and channel.

    Parameters
    ----------
    result : ValidationResult
        A validation with its traces (:func:`mrba_tune.ident.validation.validate`).
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure's).

    Returns
    -------
    matplotlib Axes
        ``ax``.

    Raises
    ------
    ValueError
        The result has no traces (read from a JSON written without ``--traces``).
    """
    if not result.traces:
        raise ValueError(
            "this validation has no traces to plot (a validation JSON keeps them only with "
            "--traces); validate again to plot"
        )
    ax = _axes(ax)
    for trace in result.traces:
        for index, channel in enumerate(trace.channel_names):
            label = f"{Path(trace.log).name}: {channel}"
            ax.plot(trace.time_s, trace.measured_speed_rad_s[:, index], label=f"{label} measured")
            ax.plot(
                trace.time_s,
                trace.simulated_speed_rad_s[:, index],
                linestyle="--",
                label=f"{label} free run",
            )
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Speed [rad/s] (m/s for a linear axis)")
    ax.set_title("Validation: measured and simulated speed")
    ax.legend(fontsize="small")
    return ax


def plot_tracking_errors(results: Iterable[Any], ax: Axes | None = None) -> Axes:
    """The tracking errors e_x, e_y [cm] over time of closed-loop runs.

    Parameters
    ----------
    results : iterable of SimulationResult
        Runs with their series recorded (:func:`mrba_tune.sim.closed_loop.simulate`).
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure's).

    Returns
    -------
    matplotlib Axes
        ``ax``; a dotted vertical line marks each run's walking onset.
    """
    ax = _axes(ax)
    for run in results:
        error_cm = 100.0 * np.asarray(run.error_m)
        name = f"{run.trajectory} ({run.controller})"
        ax.plot(run.time_s, error_cm[:, 0], label=f"{name} e_x")
        ax.plot(run.time_s, error_cm[:, 1], label=f"{name} e_y")
        ax.axvline(run.walking_onset_s, color="0.6", linestyle=":", linewidth=0.8)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Tracking error [cm]")
    ax.set_title("Closed loop: tracking error")
    ax.legend(fontsize="small")
    return ax


def plot_tuning_history(
    history: Mapping[str, Sequence[Mapping[str, Any]]], ax: Axes | None = None
) -> Axes:
    """The optimiser's objective over its iterations, one line per controller and start.

    Parameters
    ----------
    history : mapping
        :attr:`mrba_tune.tuner.tuning.TuningResult.history`: controller -> starts, each with a
        ``trace`` of ``{iteration, objective}``.
    ax : matplotlib Axes, optional
        Where to draw (default: a new figure's).

    Returns
    -------
    matplotlib Axes
        ``ax``, the objective on a log scale.
    """
    ax = _axes(ax)
    for controller, starts in history.items():
        for start in starts:
            trace = start.get("trace", [])
            if not trace:
                continue
            iterations = [point["iteration"] for point in trace]
            objective = [point["objective"] for point in trace]
            ax.plot(
                iterations, objective, marker=".", label=f"{controller}, start {start['start']}"
            )
    ax.set_yscale("log")
    ax.set_xlabel("IPOPT iteration")
    ax.set_ylabel("Smooth objective")
    ax.set_title("Tuning: optimiser history")
    if ax.lines:
        ax.legend(fontsize="small")
    return ax
