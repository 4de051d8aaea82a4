"""Report figures against known truth: hand-made inputs with answers computed here."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mrba_tune.report.figures import (
    RunTrace,
    bode_step_figure,
    envelope,
    fig5_figure,
    fig6_figure,
    linear_wheels,
    pareto_front,
    pole_map_figure,
    robustness_map_figure,
    zoom_window,
)

MODEL = Path(__file__).resolve().parents[1] / "datasets/drive/synthetic/reference_wheels.yaml"


def test_envelope_keeps_every_peak_and_leaves_short_series_alone() -> None:
    t = np.arange(10_000) / 200.0
    values = np.zeros_like(t)
    values[4321] = 7.0  # one spike a stride decimation would miss
    values[777] = -3.0
    times, low, high = envelope(t, values, max_points=500)
    assert times.size <= 501 and float(high.max()) == 7.0 and float(low.min()) == -3.0
    short_t, short_low, short_high = envelope(t[:100], values[:100], max_points=500)
    assert short_low is short_high and short_t.size == 100


def test_bode_and_step_of_the_linearised_wheel_match_the_first_order_formula() -> None:
    """k_u / (J s + b): |G(jw)| = k_u / sqrt(b^2 + J^2 w^2), step (k_u / b)(1 - exp(-b t / J))."""
    from mrba_tune.ident.motor_model import MotorModel

    model = MotorModel.load(MODEL)
    wheels = linear_wheels(model)
    assert [w.channel for w in wheels] == list(model.channels)
    left = model.channels["left"]
    J, k_u, b = (left.value(n) for n in ("inertia", "input_gain", "viscous_friction"))
    assert wheels[0].time_constant_s == pytest.approx(J / b)
    assert wheels[0].dc_gain == pytest.approx(k_u / b)
    fig = bode_step_figure(wheels)
    magnitude, _phase, step = fig.axes
    omega, decibels = magnitude.lines[0].get_data()
    expected = 20 * np.log10(k_u / np.sqrt(b**2 + (J * omega) ** 2))
    np.testing.assert_allclose(decibels, expected, rtol=1e-9, atol=1e-9)
    t, speed = step.lines[0].get_data()
    np.testing.assert_allclose(speed, (k_u / b) * (1 - np.exp(-b * t / J)), rtol=1e-6, atol=1e-9)


def test_coupled_models_have_no_single_wheel_linearisation() -> None:
    class Coupled:
        structure = "coupled"
        channels: dict[str, Any] = {}

    with pytest.raises(ValueError, match="coupled"):
        linear_wheels(Coupled())


def test_pareto_front_keeps_exactly_the_non_dominated_points() -> None:
    tracking = np.array([5.0, 3.0, 4.0, 1.0, 2.0, np.nan, 1.0])
    effort = np.array([1.0, 2.0, 3.0, 4.0, 2.5, 0.1, 5.0])
    # by effort: (1.0, 5) (2.0, 3) (2.5, 2) (3.0, 4: dominated) (4.0, 1) (5.0, 1: dominated)
    assert pareto_front(tracking, effort).tolist() == [0, 1, 4, 3]


def _map() -> list[dict[str, Any]]:
    entries = []
    for observer_input, offset in (("command", 0.0), ("measured", -0.01)):
        for bandwidth in (None, 30.0, 100.0):
            for delay in (0, 1, 2):
                radius = 0.95 + 0.03 * delay + (0.02 if bandwidth == 30.0 else 0.0) + offset
                entries.append(
                    {
                        "drive_bandwidth_rad_s": bandwidth,
                        "delay_samples": delay,
                        "observer_input": observer_input,
                        "spectral_radius": radius,
                        "stable": radius < 1.0,
                    }
                )
    return entries


def test_robustness_map_puts_each_radius_in_its_cell() -> None:
    entries = _map()
    fig = robustness_map_figure(entries)
    panels = [a for a in fig.axes if a.images]
    assert [a.get_title() for a in panels] == [
        "observer fed the command input",
        "observer fed the measured input",
    ]
    for axis, offset in zip(panels, (0.0, -0.01), strict=True):
        grid = axis.images[0].get_array()
        assert grid.shape == (3, 3)
        labels = [t.get_text() for t in axis.get_yticklabels()]
        assert labels == ["ideal", "100", "30"]  # ideal first, then by falling bandwidth
        for row, bandwidth in enumerate((None, 100.0, 30.0)):
            for delay in (0, 1, 2):
                expected = 0.95 + 0.03 * delay + (0.02 if bandwidth == 30.0 else 0.0) + offset
                assert grid[row, delay] == pytest.approx(expected)
        unstable = sum(
            1 for e in entries if e["observer_input"] in axis.get_title() and not e["stable"]
        )
        hatched = [p for p in axis.patches if p.get_hatch()]
        assert len(hatched) == unstable > 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"delay_samples": -1}, "entry 0: delay_samples must be an integer >= 0"),
        ({"drive_bandwidth_rad_s": 0.0}, "entry 0: drive_bandwidth_rad_s must be > 0 or null"),
        ({"drive_bandwidth_rad_s": float("nan")}, "drive_bandwidth_rad_s must be > 0"),
        ({"delay_samples": True}, "delay_samples must be an integer"),
    ],
)
def test_malformed_robustness_map_entries_are_named(change: dict[str, Any], message: str) -> None:
    entries = _map()
    entries[0] = {**entries[0], **change}
    with pytest.raises(ValueError, match=message):
        robustness_map_figure(entries)


def test_robustness_map_without_a_key_or_entries_is_refused() -> None:
    entries = _map()
    del entries[3]["stable"]
    with pytest.raises(ValueError, match=r"entry 3: keys \['stable'\] missing"):
        robustness_map_figure(entries)
    with pytest.raises(ValueError, match="non-empty list"):
        robustness_map_figure([])


def _run(label: str, lag_m: float, stable: bool = True, onset_s: float = 2.0) -> RunTrace:
    t = np.arange(0.0, 8.0, 0.005)
    speed = np.clip(t - onset_s, 0.0, None) * 0.6
    human = np.column_stack([speed * t * 0.5, 0.02 * np.sin(2 * math.pi * t)])
    robot = human - np.array([0.55 + lag_m, 0.0])
    error = np.column_stack([0.01 * np.sin(t) + lag_m, 0.005 * np.cos(3 * t)])
    return RunTrace(label, t, human, robot, error, onset_s, stable)


def test_zoom_window_is_square_and_holds_the_human_and_every_robot() -> None:
    runs = [_run("paper gains", 0.0), _run("PID baseline", 0.2)]
    (x0, x1), (y0, y1) = zoom_window(runs, 1.0, 3.0)
    assert x1 - x0 == pytest.approx(y1 - y0)
    for run in runs:
        window = (run.time_s >= 1.0) & (run.time_s <= 3.0)
        for points in (run.human_xy_m[window], run.robot_xy_m[window]):
            assert np.all((points[:, 0] > x0) & (points[:, 0] < x1))
            assert np.all((points[:, 1] > y0) & (points[:, 1] < y1))


def test_fig5_zooms_are_to_scale_and_show_human_and_robot() -> None:
    runs = [_run("paper gains", 0.0), _run("PID baseline", 0.2)]
    fig = fig5_figure(runs)
    whole, *zooms = fig.axes
    assert len(zooms) == 2
    for zoom in zooms:
        assert zoom.get_aspect() == 1.0  # equal axis scale
        (x0, x1), (y0, y1) = zoom.get_xlim(), zoom.get_ylim()
        assert x1 - x0 == pytest.approx(y1 - y0)
        drawn = [line for line in zoom.lines if line.get_label() in ("human", "robot, paper gains")]
        assert len(drawn) == 2
        for line in drawn:
            x, y = line.get_data()
            assert len(x) > 0
            assert np.all((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))
    assert whole.get_aspect() == 1.0


def test_fig6_keeps_the_stable_runs_readable_and_says_what_it_clipped() -> None:
    runs = [_run("tuned gains", 0.0), _run("paper gains", 0.0, stable=False)]
    diverging = runs[1]
    error = diverging.error_m.copy()
    error[-100:, 0] = 0.45  # 45 cm
    runs[1] = RunTrace(
        diverging.label,
        diverging.time_s,
        diverging.human_xy_m,
        diverging.robot_xy_m,
        error,
        diverging.walking_onset_s,
        False,
    )
    fig = fig6_figure(runs)
    top = fig.axes[0]
    limit = top.get_ylim()[1]
    assert limit == pytest.approx(1.15 * 100 * float(np.abs(runs[0].error_m).max()))
    labels = [t.get_text() for t in top.get_legend().get_texts()]
    assert labels[0] == "tuned gains"
    assert labels[1] == "paper gains (leaves the plot; max |e| 45.0 cm)"


def test_pole_map_draws_every_pole_and_its_radius() -> None:
    from mrba_tune.control.gains import paper_gains
    from mrba_tune.control.stability import closed_loop_poles

    poles = closed_loop_poles(paper_gains())
    fig = pole_map_figure([("paper gains", poles)])
    whole = fig.axes[0]
    offsets = whole.collections[0].get_offsets()
    np.testing.assert_allclose(offsets[:, 0] + 1j * offsets[:, 1], poles)
    radius = float(np.max(np.abs(poles)))
    assert whole.collections[0].get_label() == f"paper gains (max |z| {radius:.4f})"


def test_pareto_figure_draws_the_front_of_the_stable_sweep_points() -> None:
    from mrba_tune.report.figures import pareto_figure

    sweep = {
        "tracking_cm2": [5.0, 3.0, 4.0, 1.0, 0.5, None],
        "effort": [1.0, 2.0, 3.0, 4.0, 0.2, 0.1],
        "stable": [True, True, True, True, False, True],  # the best point is unstable
    }
    chosen = [{"label": "tuned", "tracking_cm2": 2.0, "effort": 2.5}]
    fig = pareto_figure({"proposed": sweep}, chosen)
    axis = fig.axes[0]
    (front,) = [line for line in axis.lines if line.get_label() == "proposed front"]
    x, y = front.get_data()
    assert list(x) == [1.0, 2.0, 4.0] and list(y) == [5.0, 3.0, 1.0]
    labels = [t.get_text() for t in axis.get_legend().get_texts()]
    assert labels == ["proposed sweep", "proposed front", "tuned"]
