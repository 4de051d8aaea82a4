"""Figures of the reports, drawn from result objects only (never from a computation of the fit,
the loop or the tuning; the only arithmetic here is what a plot needs: decimation, the linearised
wheel's frequency and step response from its parameters, a Pareto front of recorded points).

Every figure is a :class:`matplotlib.figure.Figure` (no pyplot, no global state) at most
:data:`FIGURE_WIDTH_IN` wide, the text width of an A4 page, with a constrained layout, so the
PDF shows it at its own size and the HTML scales it to the page.

- :func:`fig4_figure`: the paper's Fig. 4 (measured and estimated wheel speed, their difference,
  the input voltage) of one validation log;
- :func:`residual_figure`: the residual the validation's tests ran on, over time and as a
  histogram against the normal density of the same standard deviation;
- :func:`bode_step_figure`: Bode plot and step response of the linearised wheel
  ``k_u / (J s + b)`` per channel, with the 95 % band of the parameter uncertainty;
- :func:`fig5_figure`: the paper's Fig. 5 (human and robot in the world frame, with a zoom at
  equal scale in which both are visible);
- :func:`fig6_figure`: the paper's Fig. 6 (tracking errors e_x, e_y over time) of several
  controllers on one walk;
- :func:`pareto_figure`: tracking error against voltage effort of the tuning sweep;
- :func:`pole_map_figure`: closed-loop poles in the z-plane;
- :func:`robustness_map_figure`: spectral radius over drive bandwidth x delay, one panel per
  observer input.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Width of every figure [in]: the text width of an A4 page with 50 pt margins.
FIGURE_WIDTH_IN = 6.8
#: Points a line is drawn with at most (longer series are decimated for the page).
MAX_PLOT_POINTS = 1500
#: Colours of the controllers, the same in every figure.
CONTROLLER_COLOURS = {
    "paper": "tab:red",
    "proposed": "tab:blue",
    "tuned": "tab:blue",
    "pid": "tab:orange",
    "tuned PID": "tab:green",
    "PID baseline": "tab:orange",
    "paper gains": "tab:red",
    "tuned gains": "tab:blue",
}
_FALLBACK_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
#: Seed of the parameter draws behind the uncertainty bands (fixed: reproducible figures).
BAND_SEED = 20261215
BAND_DRAWS = 400
#: Keys of one robustness map entry (see :func:`robustness_map_figure`).
ROBUSTNESS_KEYS = (
    "drive_bandwidth_rad_s",
    "delay_samples",
    "observer_input",
    "spectral_radius",
    "stable",
)


def _figure(height_in: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(FIGURE_WIDTH_IN, height_in), layout="constrained")


def colour_of(label: str, index: int = 0) -> str:
    """The colour of a controller label (stable across figures)."""
    return CONTROLLER_COLOURS.get(label, _FALLBACK_COLOURS[index % len(_FALLBACK_COLOURS)])


def stride(samples: int, max_points: int = MAX_PLOT_POINTS) -> int:
    """Every how many samples a series of ``samples`` is drawn (at most ``max_points``)."""
    return max(1, -(-samples // max_points))


def envelope(
    time_s: NDArray[np.float64], values: NDArray[np.float64], max_points: int = MAX_PLOT_POINTS
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(time, lower, upper) of ``values`` in buckets, so decimation keeps every peak.

    With at most ``max_points`` samples, lower = upper = values.
    """
    n = values.shape[0]
    step = stride(n, max_points)
    if step == 1:
        return time_s, values, values
    buckets = n // step
    cut = buckets * step
    shaped = values[:cut].reshape(buckets, step)
    lower, upper = np.nanmin(shaped, axis=1), np.nanmax(shaped, axis=1)
    times = time_s[:cut].reshape(buckets, step)[:, 0]
    if cut < n:  # the tail bucket
        times = np.append(times, time_s[cut])
        lower = np.append(lower, np.nanmin(values[cut:]))
        upper = np.append(upper, np.nanmax(values[cut:]))
    return times, lower, upper


def _plot_envelope(axis: Any, time_s: Any, values: Any, **style: Any) -> None:
    """A line through each bucket's minimum, then its maximum: every peak survives the
    decimation and, at page resolution, the line looks like the full series."""
    t = np.asarray(time_s, float)
    y = np.asarray(values, float)
    times, low, high = envelope(t, y, max(2, MAX_PLOT_POINTS // 2))
    if low is high:
        axis.plot(times, low, **style)
        return
    step = np.diff(times, append=times[-1] + (times[-1] - times[-2] if times.size > 1 else 1.0))
    axis.plot(
        np.column_stack([times, times + 0.5 * step]).ravel(),
        np.column_stack([low, high]).ravel(),
        **style,
    )


# ------------------------------------------------------------------------------------------------
# Identification and validation
# ------------------------------------------------------------------------------------------------


def fig4_figure(
    trace: Any, title: str = "", speed_unit: str = "rad/s", quantity: str = "Wheel speed"
) -> Any:
    """The paper's Fig. 4 for one log: speed (measured, estimated), error, voltage.

    ``trace`` is a :class:`mrba_tune.ident.validation.ValidationTrace`. The error panel shows
    estimated - measured speed at its own scale, so a 98 % fit does not hide it.
    """
    fig = _figure(5.8)
    top, middle, bottom = fig.subplots(3, 1, sharex=True, height_ratios=(2.2, 1.2, 1.2))
    step = stride(trace.time_s.size)
    t = trace.time_s[::step]
    colours = ("tab:blue", "tab:red", "tab:green", "tab:purple")
    for k, name in enumerate(trace.channel_names):
        c = colours[k % len(colours)]
        measured = trace.measured_speed_rad_s[:, k]
        estimated = trace.simulated_speed_rad_s[:, k]
        top.plot(t, measured[::step], color=c, lw=0.7, alpha=0.5, label=f"{name} measured")
        top.plot(t, estimated[::step], color=c, lw=1.0, ls="--", label=f"{name} estimated")
        _plot_envelope(middle, trace.time_s, estimated - measured, color=c, lw=0.7, label=name)
        bottom.plot(t, trace.voltage_V[::step, k], color=c, lw=0.8, label=name)
    top.set_ylabel(f"{quantity} [{speed_unit}]")
    middle.set_ylabel(f"Error [{speed_unit}]")
    middle.axhline(0.0, color="black", lw=0.5)
    bottom.set_ylabel("Voltage [V]")
    bottom.set_xlabel("Time [s]")
    if title:
        top.set_title(title, fontsize=9)
    top.legend(fontsize=7, ncol=2, loc="upper right")
    middle.legend(fontsize=7, ncol=2, loc="upper right")
    for axis in (top, middle, bottom):
        axis.grid(alpha=0.3)
    return fig


def residual_figure(
    time_s: NDArray[np.float64],
    residual: NDArray[np.float64],
    channel_names: Sequence[str],
    unit: str,
) -> Any:
    """The residual over time (left) and its histogram (right), one row per channel.

    ``residual`` has shape (N, C). The histogram is a density; the curve is the normal density
    with the residual's own mean and standard deviation (a visual check of the Gaussian
    assumption behind the intervals).
    """
    channels = len(channel_names)
    fig = _figure(1.9 * channels + 0.6)
    axes = fig.subplots(channels, 2, squeeze=False, width_ratios=(2.6, 1.0))
    for k, name in enumerate(channel_names):
        e = np.asarray(residual[:, k], dtype=float)
        finite = e[np.isfinite(e)]
        left, right = axes[k]
        _plot_envelope(left, time_s, e, color="tab:blue", lw=0.6, label=name)
        left.axhline(0.0, color="black", lw=0.5)
        left.set_ylabel(f"{name}: residual [{unit}]", fontsize=8)
        left.grid(alpha=0.3)
        if finite.size:
            mean, sigma = float(np.mean(finite)), float(np.std(finite))
            right.hist(finite, bins=40, density=True, color="tab:blue", alpha=0.6)
            if sigma > 0:
                grid = np.linspace(mean - 4 * sigma, mean + 4 * sigma, 200)
                density = np.exp(-0.5 * ((grid - mean) / sigma) ** 2) / (
                    sigma * math.sqrt(2 * math.pi)
                )
                right.plot(grid, density, color="black", lw=0.9, label="normal, same sigma")
            right.set_title(f"mean {mean:.3g}, sigma {sigma:.3g}", fontsize=8)
            right.legend(fontsize=6, loc="upper right")
        right.set_xlabel(f"Residual [{unit}]", fontsize=8)
        right.set_ylabel("Density", fontsize=8)
    axes[-1][0].set_xlabel("Time [s]")
    return fig


@dataclass(frozen=True)
class LinearWheel:
    """The linearised wheel of one channel: ``speed / voltage = k_u / (J s + b)``.

    Coulomb friction and the torque offset are constant inputs away from zero speed and drop out
    of the linearisation (the slope of sgn(w) is 0 for w != 0); a dead zone is left out too.
    ``covariance`` is that of (inertia, input_gain, viscous_friction) where they are free (0 for
    a fixed one), for the uncertainty band.
    """

    channel: str
    inertia: float
    input_gain: float
    viscous_friction: float
    covariance: NDArray[np.float64]
    speed_unit: str

    @property
    def time_constant_s(self) -> float:
        return self.inertia / self.viscous_friction

    @property
    def dc_gain(self) -> float:
        return self.input_gain / self.viscous_friction

    def transfer_function(self) -> Any:
        """The python-control transfer function k_u / (J s + b)."""
        import control

        return control.tf([self.input_gain], [self.inertia, self.viscous_friction])


_LINEAR_NAMES = ("inertia", "input_gain", "viscous_friction")


def linear_wheels(model: Any) -> list[LinearWheel]:
    """The linearised wheel of every channel of a first-order (or dead-zone) model.

    Raises
    ------
    ValueError
        The structure has no per-channel first-order wheel (``coupled``).
    """
    from mrba_tune.ident.structures import get_structure

    if not get_structure(model.structure).single_wheel_linearisation:
        raise ValueError(
            f"structure '{model.structure}' has no single-wheel linearisation k_u / (J s + b)"
        )
    out = []
    for channel, entry in model.channels.items():
        values = [entry.value(n) for n in _LINEAR_NAMES]
        covariance = np.zeros((3, 3))
        names = list(entry.covariance_names)
        for i, a in enumerate(_LINEAR_NAMES):
            for j, b in enumerate(_LINEAR_NAMES):
                if a in names and b in names:
                    covariance[i, j] = entry.covariance[names.index(a)][names.index(b)]
        linear = entry.parameters["inertia"].unit.strip() == "kg"
        out.append(
            LinearWheel(
                channel,
                inertia=values[0],
                input_gain=values[1],
                viscous_friction=values[2],
                covariance=covariance,
                speed_unit="m/s" if linear else "rad/s",
            )
        )
    return out


def _draws(wheel: LinearWheel) -> NDArray[np.float64]:
    """Parameter draws (BAND_DRAWS, 3) from N(value, covariance), physical ones only."""
    mean = np.array([wheel.inertia, wheel.input_gain, wheel.viscous_friction])
    if not np.any(wheel.covariance):
        return mean[None, :]
    rng = np.random.default_rng(BAND_SEED)
    draws = rng.multivariate_normal(mean, wheel.covariance, size=BAND_DRAWS, method="svd")
    return np.asarray(draws[np.all(draws > 0, axis=1)])


def bode_step_figure(wheels: Sequence[LinearWheel]) -> Any:
    """Bode magnitude and phase (left) and the 1 V step response (right) of each wheel.

    Nominal curves from python-control (``frequency_response``, ``step_response``); the shaded
    bands are the 2.5-97.5 % range over parameter draws from the identification covariance.
    """
    import control

    fig = _figure(4.6)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.25, 1.0))
    magnitude = fig.add_subplot(grid[0, 0])
    phase = fig.add_subplot(grid[1, 0], sharex=magnitude)
    step = fig.add_subplot(grid[:, 1])
    corners = [1.0 / w.time_constant_s for w in wheels]
    omega = np.logspace(
        math.log10(min(corners)) - 2, math.log10(max(corners)) + 2, 300, dtype=float
    )
    horizon = 5.0 * max(w.time_constant_s for w in wheels)
    time_s = np.linspace(0.0, horizon, 400)
    for k, wheel in enumerate(wheels):
        colour = ("tab:blue", "tab:red", "tab:green")[k % 3]
        system = wheel.transfer_function()
        response = control.frequency_response(system, omega)
        gain = np.abs(np.asarray(response.complex).reshape(-1))
        angle = np.degrees(np.angle(np.asarray(response.complex).reshape(-1)))
        label = (
            f"{wheel.channel}: {wheel.dc_gain:.4g} {wheel.speed_unit}/V, "
            f"tau {wheel.time_constant_s:.4g} s"
        )
        magnitude.semilogx(omega, 20 * np.log10(gain), color=colour, lw=1.1, label=label)
        phase.semilogx(omega, angle, color=colour, lw=1.1)
        stepped = control.step_response(system, T=time_s)
        step.plot(stepped.time, np.asarray(stepped.outputs).reshape(-1), color=colour, lw=1.1)
        draws = _draws(wheel)
        if draws.shape[0] > 1:
            J, k_u, b = draws[:, 0:1], draws[:, 1:2], draws[:, 2:3]
            mags = 20 * np.log10(k_u / np.sqrt(b**2 + (J * omega[None, :]) ** 2))
            steps = (k_u / b) * (1.0 - np.exp(-b * time_s[None, :] / J))
            for axis, x, values in ((magnitude, omega, mags), (step, time_s, steps)):
                low, high = np.percentile(values, [2.5, 97.5], axis=0)
                axis.fill_between(x, low, high, color=colour, alpha=0.25, lw=0)
    magnitude.set_ylabel("Magnitude [dB]")
    phase.set_ylabel("Phase [deg]")
    phase.set_xlabel("Frequency [rad/s]")
    unit = wheels[0].speed_unit if wheels else "rad/s"
    step.set_xlabel("Time [s]")
    step.set_ylabel(f"Speed after a 1 V step [{unit}]")
    magnitude.legend(fontsize=6, loc="lower left")
    for axis in (magnitude, phase, step):
        axis.grid(alpha=0.3, which="both")
    return fig


# ------------------------------------------------------------------------------------------------
# Closed loop
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunTrace:
    """What Fig. 5 and Fig. 6 draw of one run (arrays with time along axis 0)."""

    label: str
    time_s: NDArray[np.float64]
    human_xy_m: NDArray[np.float64]  # (N, 2) world frame
    robot_xy_m: NDArray[np.float64]  # (N, 2) world frame
    error_m: NDArray[np.float64]  # (N, 2) e_x, e_y in the robot frame
    walking_onset_s: float
    stable: bool = True

    @classmethod
    def from_result(cls, label: str, result: Any) -> RunTrace:
        """From a :class:`mrba_tune.sim.closed_loop.SimulationResult`."""
        return cls(
            label,
            np.asarray(result.time_s, dtype=float),
            np.asarray(result.human_pose_world, dtype=float)[:, :2],
            np.asarray(result.robot_pose_world, dtype=float)[:, :2],
            np.asarray(result.error_m, dtype=float)[:, :2],
            float(result.walking_onset_s),
            bool(result.stable),
        )


def zoom_window(
    runs: Sequence[RunTrace], start_s: float, end_s: float, margin: float = 0.15
) -> tuple[tuple[float, float], tuple[float, float]]:
    """A square (x, y) window [m] holding the human and every robot over [start_s, end_s]."""
    points = []
    for run in runs:
        window = (run.time_s >= start_s) & (run.time_s <= end_s)
        points += [run.human_xy_m[window], run.robot_xy_m[window]]
    stacked = np.vstack([p for p in points if p.size] or [np.zeros((1, 2))])
    stacked = stacked[np.all(np.isfinite(stacked), axis=1)]
    low, high = stacked.min(axis=0), stacked.max(axis=0)
    centre = 0.5 * (low + high)
    half = 0.5 * float(np.max(high - low)) * (1.0 + 2.0 * margin) + 0.02
    return (
        (float(centre[0] - half), float(centre[0] + half)),
        (float(centre[1] - half), float(centre[1] + half)),
    )


def zoom_times(run: RunTrace) -> list[tuple[str, tuple[float, float]]]:
    """The two zoom windows of Fig. 5 [s]: around the walking onset, and around the largest
    tracking error after it (of ``run``)."""
    t0, t1 = float(run.time_s[0]), float(run.time_s[-1])
    onset = run.walking_onset_s
    windows = [("onset", (max(t0, onset - 1.5), min(t1, onset + 1.0)))]
    after = run.time_s >= onset
    if np.any(after) and run.error_m.size:
        size = np.hypot(run.error_m[after, 0], run.error_m[after, 1])
        if np.any(np.isfinite(size)):
            peak = float(run.time_s[after][int(np.nanargmax(size))])
            windows.append(("largest error", (max(t0, peak - 1.0), min(t1, peak + 1.0))))
    return windows


def _draw_paths(axis: Any, runs: Sequence[RunTrace], start: float, end: float) -> None:
    first = runs[0]
    keep = (first.time_s >= start) & (first.time_s <= end)
    human = first.human_xy_m[keep]
    step = stride(human.shape[0])
    axis.plot(human[::step, 0], human[::step, 1], color="black", lw=1.3, label="human")
    for k, run in enumerate(runs):
        mask = (run.time_s >= start) & (run.time_s <= end)
        robot = run.robot_xy_m[mask]
        colour = colour_of(run.label, k)
        step = stride(robot.shape[0])
        label = f"robot, {run.label}" + ("" if run.stable else " (stopped: unstable)")
        axis.plot(robot[::step, 0], robot[::step, 1], color=colour, lw=1.0, label=label)
        if not run.stable and robot.shape[0] and run.time_s[-1] <= end:
            axis.plot(*robot[-1], marker="x", color=colour, ms=7, mew=1.5)
    axis.set_xlabel("X^W [m]")
    axis.set_ylabel("Y^W [m]")
    axis.grid(alpha=0.3)


def fig5_figure(runs: Sequence[RunTrace]) -> Any:
    """The paper's Fig. 5: the human's pelvis and each robot in the world frame.

    Upper panel: the whole walk at equal scale. Lower panels: two zooms at equal scale, square
    and large enough that the human and every robot are inside: around the walking onset
    (from 1.5 s before to 1 s after) and around the largest tracking error of the first run
    (+/- 1 s). Thin grey lines join the human and the first run's robot every 0.25 s, so the
    reader sees which positions belong together; the dashed boxes in the upper panel are the
    zooms.
    """
    from matplotlib.patches import Rectangle

    fig = _figure(6.8)
    grid = fig.add_gridspec(2, 2, height_ratios=(1.0, 1.15))
    whole = fig.add_subplot(grid[0, :])
    first = runs[0]
    _draw_paths(whole, runs, -math.inf, math.inf)
    whole.set_aspect("equal", adjustable="datalim")
    windows = zoom_times(first)
    for column, (name, (start, end)) in enumerate(windows):
        zoom = fig.add_subplot(grid[1, column])
        _draw_paths(zoom, runs, start, end)
        for t in np.arange(start, end + 1e-9, 0.25):
            index = min(int(np.searchsorted(first.time_s, t)), first.time_s.size - 1)
            h, r = first.human_xy_m[index], first.robot_xy_m[index]
            zoom.plot([h[0], r[0]], [h[1], r[1]], color="grey", lw=0.5, alpha=0.7)
            zoom.plot(*h, marker="o", ms=2.5, color="black")
            zoom.plot(*r, marker="o", ms=2.5, color=colour_of(first.label, 0))
        window_x, window_y = zoom_window(runs, start, end)
        zoom.set_aspect("equal", adjustable="box")  # a square window in a square panel
        zoom.set_xlim(*window_x)
        zoom.set_ylim(*window_y)
        zoom.set_title(f"zoom: {name}, {start:.1f}-{end:.1f} s", fontsize=8)
        whole.add_patch(
            Rectangle(
                (window_x[0], window_y[0]),
                window_x[1] - window_x[0],
                window_y[1] - window_y[0],
                fill=False,
                ls="--",
                lw=0.8,
                color="grey",
            )
        )
        whole.annotate(name, (window_x[0], window_y[1]), fontsize=7, color="grey", va="bottom")
    whole.set_title(
        f"whole walk (onset {first.walking_onset_s:.1f} s; dashed boxes: the zooms below, grey "
        "lines join human and robot every 0.25 s)",
        fontsize=8,
    )
    whole.legend(fontsize=7, loc="best")
    return fig


def fig6_figure(runs: Sequence[RunTrace]) -> Any:
    """The paper's Fig. 6: e_x (upper) and e_y (lower) [cm] over time, one line per run.

    The vertical scale covers the runs that stay stable; a run that leaves it (an unstable
    one) is clipped and its maximum is given in the legend. The dashed line is the onset.
    """
    fig = _figure(4.4)
    axes = fig.subplots(2, 1, sharex=True)
    stable_peaks = [
        float(np.nanmax(np.abs(100 * run.error_m)))
        for run in runs
        if run.stable and run.time_s.size
    ]
    limit = 1.15 * max(stable_peaks) if stable_peaks else None
    for k, run in enumerate(runs):
        colour = colour_of(run.label, k)
        for axis_index, axis in enumerate(axes):
            values = 100 * run.error_m[:, axis_index]
            peak = float(np.nanmax(np.abs(values))) if values.size else 0.0
            label = run.label
            if limit is not None and peak > limit:
                label += f" (leaves the plot; max |e| {peak:.1f} cm)"
            _plot_envelope(axis, run.time_s, values, color=colour, lw=0.8, label=label)
    for axis, name in zip(axes, ("e_x [cm]", "e_y [cm]"), strict=True):
        axis.axvline(runs[0].walking_onset_s, color="grey", ls="--", lw=0.8)
        axis.axhline(0.0, color="black", lw=0.4)
        axis.set_ylabel(name)
        axis.grid(alpha=0.3)
        if limit is not None and limit > 0:
            axis.set_ylim(-limit, limit)
        axis.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("Time [s]")
    return fig


# ------------------------------------------------------------------------------------------------
# Tuning and stability
# ------------------------------------------------------------------------------------------------

#: Keys of a tuning sweep table that give a full Pareto front (one value per sweep point).
PARETO_SWEEP_KEYS = ("tracking_cm2", "effort")


def pareto_front(tracking: NDArray[np.float64], effort: NDArray[np.float64]) -> NDArray[np.int64]:
    """Indices of the non-dominated points (lower is better in both), sorted by effort."""
    finite = np.flatnonzero(np.isfinite(tracking) & np.isfinite(effort))
    order = finite[np.lexsort((tracking[finite], effort[finite]))]
    front: list[int] = []
    best = math.inf
    for index in order:
        if tracking[index] < best:
            front.append(int(index))
            best = float(tracking[index])
    return np.array(front, dtype=np.int64)


def pareto_figure(
    sweeps: Mapping[str, Mapping[str, Any]], chosen: Sequence[Mapping[str, Any]] = ()
) -> Any:
    """Tracking error against voltage effort: each sweep's stable points and their front.

    ``sweeps`` maps a controller to a sweep table with :data:`PARETO_SWEEP_KEYS` (and
    ``stable``); ``chosen`` are named points drawn on top (``label``, ``tracking_cm2``,
    ``effort``), e.g. the paper, tuned and tuned PID gains on the training walks.
    """
    fig = _figure(3.8)
    axis = fig.subplots()
    for k, (controller, sweep) in enumerate(sweeps.items()):
        tracking = np.array([np.nan if v is None else v for v in sweep["tracking_cm2"]], float)
        effort = np.array([np.nan if v is None else v for v in sweep["effort"]], float)
        stable = np.array(sweep.get("stable", [True] * tracking.size), dtype=bool)
        tracking[~stable] = np.nan
        colour = _FALLBACK_COLOURS[k % len(_FALLBACK_COLOURS)]
        axis.scatter(effort, tracking, s=12, color=colour, alpha=0.5, label=f"{controller} sweep")
        front = pareto_front(tracking, effort)
        if front.size:
            axis.step(
                effort[front],
                tracking[front],
                where="post",
                color=colour,
                lw=1.0,
                label=f"{controller} front",
            )
    for k, point in enumerate(chosen):
        axis.scatter(
            [point["effort"]],
            [point["tracking_cm2"]],
            marker="*",
            s=140,
            color=colour_of(str(point["label"]), k),
            edgecolor="black",
            lw=0.5,
            zorder=5,
            label=str(point["label"]),
        )
    axis.set_xlabel("Voltage effort: mean (V_L^2 + V_R^2) / (2 V_bat^2) [-]")
    axis.set_ylabel("Tracking: mean |e|^2 after onset [cm^2]")
    axis.set_yscale("log")
    axis.grid(alpha=0.3, which="both")
    axis.legend(fontsize=7, loc="best")
    return fig


def pole_map_figure(entries: Sequence[tuple[str, NDArray[np.complex128]]]) -> Any:
    """Closed-loop z-plane poles of each (label, poles): unit circle (left), zoom near z = 1."""
    fig = _figure(3.6)
    whole, near = fig.subplots(1, 2)
    circle = np.exp(1j * np.linspace(0.0, 2 * math.pi, 721))
    markers = ("o", "s", "^", "D", "v")
    all_poles = np.concatenate([np.asarray(p) for _, p in entries]) if entries else np.zeros(0)
    for axis in (whole, near):
        axis.plot(circle.real, circle.imag, color="black", lw=0.7)
        axis.axhline(0.0, color="grey", lw=0.4)
        axis.axvline(0.0, color="grey", lw=0.4)
        for k, (label, poles) in enumerate(entries):
            poles = np.asarray(poles)
            radius = float(np.max(np.abs(poles))) if poles.size else math.nan
            axis.scatter(
                poles.real,
                poles.imag,
                marker=markers[k % len(markers)],
                s=22,
                facecolor="none",
                edgecolor=colour_of(label, k),
                lw=1.0,
                label=f"{label} (max |z| {radius:.4f})",
            )
        axis.set_aspect("equal", adjustable="datalim")
        axis.set_xlabel("Re z")
        axis.grid(alpha=0.3)
    whole.set_ylabel("Im z")
    whole.set_title("unit circle", fontsize=8)
    if all_poles.size:
        slow = all_poles[np.abs(all_poles) > 0.8]
        slow = slow if slow.size else all_poles
        half = max(0.02, 1.1 * float(np.max(np.abs(slow - 1.0))))
        near.set_aspect("equal", adjustable="box")
        near.set_xlim(1.0 - half, 1.0 + 0.3 * half)
        near.set_ylim(-0.65 * half, 0.65 * half)
    near.set_title("zoom near z = 1 (slow modes)", fontsize=8)
    whole.legend(fontsize=6, loc="lower left")
    return fig


def check_robustness_map(map_entries: Sequence[Mapping[str, Any]]) -> None:
    """Raise ValueError naming the first malformed entry of a robustness map."""
    if not isinstance(map_entries, Sequence) or not map_entries:
        raise ValueError("robustness map: expected a non-empty list of entries")
    for index, entry in enumerate(map_entries):
        if not isinstance(entry, Mapping):
            raise ValueError(f"robustness map entry {index}: expected a mapping")
        missing = [k for k in ROBUSTNESS_KEYS if k not in entry]
        if missing:
            raise ValueError(f"robustness map entry {index}: keys {missing} missing")
        bandwidth = entry["drive_bandwidth_rad_s"]
        if bandwidth is not None and not (
            isinstance(bandwidth, (int, float)) and math.isfinite(bandwidth) and bandwidth > 0
        ):
            raise ValueError(
                f"robustness map entry {index}: drive_bandwidth_rad_s must be > 0 or null "
                f"(ideal), found {bandwidth!r}"
            )
        delay = entry["delay_samples"]
        if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
            raise ValueError(
                f"robustness map entry {index}: delay_samples must be an integer >= 0, "
                f"found {delay!r}"
            )


def robustness_map_figure(map_entries: Sequence[Mapping[str, Any]]) -> Any:
    """Spectral radius over drive bandwidth (rows) x computation delay (columns).

    ``map_entries`` are dicts with :data:`ROBUSTNESS_KEYS`: ``drive_bandwidth_rad_s`` (None =
    ideal actuator, the top row), ``delay_samples``, ``observer_input``, ``spectral_radius``
    and ``stable``. One panel per observer input; each cell is coloured by the spectral radius
    (diverging at 1), printed in the cell, and an unstable cell is hatched and marked "x".
    A combination that is not in the map stays blank.
    """
    from matplotlib.colors import TwoSlopeNorm

    check_robustness_map(map_entries)
    inputs = sorted({str(e["observer_input"]) for e in map_entries})
    bandwidths = sorted(
        {e["drive_bandwidth_rad_s"] for e in map_entries},
        key=lambda b: (b is not None, -(b or 0.0)),
    )
    delays = sorted({int(e["delay_samples"]) for e in map_entries})
    radii = [float(e["spectral_radius"]) for e in map_entries if e["spectral_radius"] is not None]
    low = min([*radii, 0.9])
    high = max([*radii, 1.1])
    norm = TwoSlopeNorm(vmin=min(low, 0.999), vcenter=1.0, vmax=max(high, 1.001))
    rows = len(bandwidths)
    fig = _figure(max(2.4, 0.42 * rows + 1.6) * (1 if len(inputs) <= 2 else 1.6))
    columns = min(len(inputs), 2)
    panel_rows = -(-len(inputs) // columns)
    axes = np.atleast_1d(fig.subplots(panel_rows, columns, squeeze=False).ravel())
    image = None
    for axis, observer_input in zip(axes, inputs, strict=False):
        grid = np.full((rows, len(delays)), np.nan)
        unstable = np.zeros_like(grid, dtype=bool)
        for entry in map_entries:
            if str(entry["observer_input"]) != observer_input:
                continue
            r = bandwidths.index(entry["drive_bandwidth_rad_s"])
            c = delays.index(int(entry["delay_samples"]))
            radius = entry["spectral_radius"]
            grid[r, c] = np.nan if radius is None else float(radius)
            unstable[r, c] = not bool(entry["stable"])
        image = axis.imshow(grid, cmap="RdYlGn_r", norm=norm, aspect="auto")
        for r in range(rows):
            for c in range(len(delays)):
                if math.isnan(grid[r, c]) and not unstable[r, c]:
                    continue
                text = "n/a" if math.isnan(grid[r, c]) else f"{grid[r, c]:.4f}"
                if unstable[r, c]:
                    text += "\nx"
                    axis.add_patch(_hatch(c, r))
                axis.text(c, r, text, ha="center", va="center", fontsize=6)
        axis.set_xticks(range(len(delays)), [str(d) for d in delays])
        axis.set_yticks(
            range(rows), ["ideal" if b is None else f"{float(b):g}" for b in bandwidths]
        )
        axis.set_xlabel("Computation delay [samples]")
        axis.set_ylabel("Drive bandwidth [rad/s]")
        axis.set_title(f"observer fed the {observer_input} input", fontsize=8)
    for axis in axes[len(inputs) :]:
        axis.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=list(axes[: len(inputs)]), label="spectral radius (< 1 stable)")
    return fig


def _hatch(column: int, row: int) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle(
        (column - 0.5, row - 0.5), 1.0, 1.0, fill=False, hatch="///", lw=0.0, color="black"
    )
