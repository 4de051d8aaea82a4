"""Start detection: does a walk begin at rest or mid-stride (its first second above 0.3 m/s)?"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.data.gait import Segment, generate_scenario, render_segments
from mrba_tune.data.trajectories import (
    START_SPEED_M_S,
    START_WINDOW_S,
    HumanTrajectory,
    StartDetection,
    detect_start,
)
from mrba_tune.errors import ConfigError

RATE_HZ = 200.0


def line(speed_m_s: float, direction_rad: float = 0.0, duration_s: float = 3.0, x0=0.0, y0=0.0):
    """A pelvis moving at a constant velocity (the known truth: its speed)."""
    t = np.arange(int(round(duration_s * RATE_HZ)) + 1) / RATE_HZ
    x = x0 + speed_m_s * math.cos(direction_rad) * t
    y = y0 + speed_m_s * math.sin(direction_rad) * t
    return HumanTrajectory("line", t, x, y, 0 * t + direction_rad, RATE_HZ, 0.0)


def cut(trajectory: HumanTrajectory, from_s: float) -> HumanTrajectory:
    """The part of a walk from ``from_s`` on, restarted at time 0 (a clip cut mid-stride)."""
    keep = trajectory.time_s >= from_s - 1e-9
    t = trajectory.time_s[keep] - trajectory.time_s[keep][0]
    return HumanTrajectory(
        "clip",
        t,
        trajectory.x_m[keep],
        trajectory.y_m[keep],
        trajectory.heading_rad[keep],
        trajectory.sample_rate_hz,
        0.0,
    )


def test_a_generated_rest_start_is_rest():
    """The generator's one second standing (the sway fades in over its last half second)."""
    walk = generate_scenario(duration_s=20.0, seed=4)
    found = detect_start(walk)
    assert found.start == "rest" and found.window_s == START_WINDOW_S
    # Only the sway has begun: at most its amplitude (2.4 cm) in the second.
    assert 0.0 < found.speed_m_s < 0.024
    assert found.speed_m_s == pytest.approx(math.hypot(walk.x_m[200], walk.y_m[200]), abs=1e-12)
    assert "begins at rest" in found.note and f"{found.speed_m_s:.2f} m/s" in found.note


def test_stepping_in_place_from_the_first_sample_is_rest():
    """Sway (2.4 cm at the stride frequency) moves the pelvis, but not along a path."""
    walk = render_segments([Segment("stepping_in_place", 5.0, 0.0, 0.0, 0.0, 1.0)])
    found = detect_start(walk)
    assert found.start == "rest"
    # The lateral sway over the first second, a * sin(pi * 1.45 Hz * 1 s): 0.0237 m in 1 s.
    assert found.speed_m_s == pytest.approx(0.024 * abs(math.sin(math.pi * 1.45)), abs=2e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("from_s", [4.0, 4.37, 6.81])
def test_a_clip_cut_mid_stride_is_walking_at_its_speed(seed, from_s):
    whole = generate_scenario(["straight"], duration_s=12.0, seed=seed)
    clip = cut(whole, from_s)
    found = detect_start(clip)
    assert found.start == "walking"
    # The walking speed, from the distance over four strides (the ripple and sway average out).
    four = int(round(4.0 * RATE_HZ))
    reference = math.hypot(clip.x_m[four] - clip.x_m[0], clip.y_m[four] - clip.y_m[0]) / 4.0
    assert 0.9 <= reference <= 1.3  # the straight mode's range
    # Within one second, the step ripple (+-0.013 m at 1.1 m/s) moves the chord by < 0.03 m.
    assert found.speed_m_s == pytest.approx(reference, abs=0.03)
    assert "begins mid-stride" in found.note and "start 'walking'" in found.note


@pytest.mark.parametrize(
    ("speed_m_s", "start"),
    [(0.0, "rest"), (0.299, "rest"), (START_SPEED_M_S, "rest"), (0.301, "walking")],
)
def test_the_boundary_is_above_0_3_m_s(speed_m_s, start):
    found = detect_start(line(speed_m_s))
    assert found.start == start
    assert found.speed_m_s == pytest.approx(speed_m_s, abs=1e-12)


def test_a_walk_accelerating_from_standing_counts_by_its_mean_speed():
    """x = a t^2 / 2: the mean speed over 1 s is a / 2, so a = 0.6 m/s^2 is the boundary."""
    t = np.arange(601) / RATE_HZ
    for acceleration, start in ((0.58, "rest"), (0.62, "walking")):
        walk = HumanTrajectory("a", t, 0.5 * acceleration * t**2, 0 * t, 0 * t, RATE_HZ, 0.0)
        found = detect_start(walk)
        assert (found.start, found.speed_m_s) == (start, pytest.approx(acceleration / 2))


@settings(max_examples=40, deadline=None)
@given(
    speed=st.floats(0.0, 2.0),
    direction=st.floats(-math.pi, math.pi),
    x0=st.floats(-100.0, 100.0),
    y0=st.floats(-100.0, 100.0),
)
def test_speed_is_the_line_speed_wherever_and_whichever_way_it_goes(speed, direction, x0, y0):
    found = detect_start(line(speed, direction, x0=x0, y0=y0))
    assert found.speed_m_s == pytest.approx(speed, abs=1e-9)
    assert found.start == ("walking" if found.speed_m_s > START_SPEED_M_S else "rest")


def test_window_and_threshold_options_and_their_boundaries():
    walk = line(0.5, duration_s=1.0)
    assert detect_start(walk).window_s == pytest.approx(1.0)
    # A window longer than the walk measures the whole walk.
    assert detect_start(walk, window_s=5.0).window_s == pytest.approx(1.0)
    assert detect_start(walk, window_s=0.5).window_s == pytest.approx(0.5)
    assert detect_start(walk, threshold_m_s=0.6).start == "rest"
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="window_s"):
            detect_start(walk, window_s=bad)
        with pytest.raises(ConfigError, match="threshold_m_s"):
            detect_start(walk, threshold_m_s=bad)


def test_start_detection_round_trips():
    found = detect_start(line(0.8))
    assert StartDetection.from_dict(found.to_dict()) == found
