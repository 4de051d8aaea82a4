"""Tests of mrba_tune.data.gait: the seeded gait generator and its agreement with real trials."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mrba_tune.cli import main
from mrba_tune.data.gait import (
    DEFAULT_MODES,
    LEAD_IN_S,
    MODES,
    GaitParameters,
    Segment,
    generate_scenario,
    render_segments,
)
from mrba_tune.data.trajectories import gait_features, load_trajectory, path_length_m
from mrba_tune.errors import ConfigError

DATA = Path(__file__).resolve().parents[1] / "datasets" / "walking"
REAL_TRIALS = {
    "Qualisys.c3d": DATA / "qualisys_c3d" / "Qualisys.c3d",
    "walk.c3d": DATA / "kineticstoolkit_c3d" / "walk.c3d",
    "motion_capture_walk.trc": DATA / "opensim_trc" / "motion_capture_walk.trc",
}
SHIPPED_SCENARIO = DATA / "generated" / "scenario_60s.csv"
SHIPPED_BACKWARD_SCENARIO = DATA / "generated" / "scenario_backward_37s_seed3.csv"

# Agreement of generated straight walking (same mean speed) with each real trial.
STEP_FREQUENCY_TOLERANCE_HZ = 0.2
SWAY_FREQUENCY_TOLERANCE_HZ = 0.15
SWAY_AMPLITUDE_TOLERANCE_M = 0.008
RIPPLE_TOLERANCE_M_S = 0.05
YAW_AMPLITUDE_TOLERANCE_RAD = 0.03


def straight(speed_m_s: float, walking_s: float = 3.0, **gait: float):
    """Standing, a 1.5 s speed-up, then ``walking_s`` at constant speed; returns the steady part."""
    trajectory = render_segments(
        [
            Segment("standing", 1.0, 0.0, 0.0, 0.0, 0.0),
            Segment("straight", 1.5, speed_m_s, 0.0, 0.0, 1.0),
            Segment("straight", walking_s, speed_m_s, 0.0, 0.0, 1.0),
        ],
        **gait,
    )
    start = int(round(3.0 * trajectory.sample_rate_hz))  # after the blend into walking
    return type(trajectory)(
        "straight",
        trajectory.time_s[start:] - trajectory.time_s[start],
        trajectory.x_m[start:],
        trajectory.y_m[start:],
        trajectory.heading_rad[start:],
        trajectory.sample_rate_hz,
        0.0,
    )


def test_features_of_generated_walking_recover_the_parameters():
    """Known truth: the features measure exactly what the generator was told to produce."""
    parameters = GaitParameters()
    for speed in (0.8, 1.3):
        features = gait_features(straight(speed))
        step_hz = parameters.cadence_base_hz + parameters.cadence_per_speed_hz_s_m * speed
        assert features.mean_speed_m_s == pytest.approx(speed, rel=0.01)
        assert features.step_frequency_hz == pytest.approx(step_hz, abs=0.01)
        assert features.lateral_sway_frequency_hz == pytest.approx(step_hz / 2, abs=0.01)
        assert features.yaw_frequency_hz == pytest.approx(step_hz / 2, abs=0.01)
        assert features.lateral_sway_amplitude_m == pytest.approx(
            parameters.sway_amplitude_m, rel=0.03
        )
        assert features.forward_speed_ripple_m_s == pytest.approx(
            parameters.ripple_per_speed * speed, rel=0.05
        )
        assert features.yaw_amplitude_rad == pytest.approx(parameters.yaw_amplitude_rad, rel=0.03)
    custom = gait_features(straight(1.0, sway_amplitude_m=0.035, yaw_amplitude_rad=0.05))
    assert custom.lateral_sway_amplitude_m == pytest.approx(0.035, rel=0.03)
    assert custom.yaw_amplitude_rad == pytest.approx(0.05, rel=0.03)


@pytest.mark.parametrize("trial", sorted(REAL_TRIALS))
def test_generated_walking_agrees_with_real_trials(trial):
    """Gait features of each real trial against generated straight walking at its speed.

    Measured (real / generated): Qualisys.c3d 1.47 m/s: step 2.08 / 1.97 Hz, sway 2.5 / 2.4 cm,
    ripple 0.21 / 0.20 m/s, yaw 0.072 / 0.075 rad; walk.c3d 0.90 m/s: 1.81 / 1.77 Hz,
    2.1 / 2.4 cm, 0.12 / 0.12 m/s, 0.090 / 0.075 rad; motion_capture_walk.trc 1.25 m/s:
    1.77 / 1.89 Hz, 2.5 / 2.4 cm, 0.16 / 0.17 m/s, 0.070 / 0.075 rad.
    """
    real = gait_features(load_trajectory(REAL_TRIALS[trial]))
    generated = gait_features(straight(real.mean_speed_m_s))
    assert generated.mean_speed_m_s == pytest.approx(real.mean_speed_m_s, rel=0.02)
    assert abs(generated.step_frequency_hz - real.step_frequency_hz) < (STEP_FREQUENCY_TOLERANCE_HZ)
    assert abs(generated.lateral_sway_frequency_hz - real.lateral_sway_frequency_hz) < (
        SWAY_FREQUENCY_TOLERANCE_HZ
    )
    assert abs(generated.lateral_sway_amplitude_m - real.lateral_sway_amplitude_m) < (
        SWAY_AMPLITUDE_TOLERANCE_M
    )
    assert abs(generated.forward_speed_ripple_m_s - real.forward_speed_ripple_m_s) < (
        RIPPLE_TOLERANCE_M_S
    )
    assert abs(generated.yaw_amplitude_rad - real.yaw_amplitude_rad) < YAW_AMPLITUDE_TOLERANCE_RAD
    # The real trials themselves show the structure the generator assumes.
    assert 1.6 < real.step_frequency_hz < 2.2
    assert real.lateral_sway_frequency_hz == pytest.approx(real.step_frequency_hz / 2, abs=0.15)
    assert 0.015 < real.lateral_sway_amplitude_m < 0.04


def test_scenario_is_seeded_and_starts_at_rest():
    first = generate_scenario(duration_s=30.0, seed=3)
    again = generate_scenario(duration_s=30.0, seed=3)
    other = generate_scenario(duration_s=30.0, seed=4)
    np.testing.assert_array_equal(first.x_m, again.x_m)
    assert not np.allclose(first.x_m, other.x_m)
    assert first.duration_s == pytest.approx(30.0)
    assert np.diff(first.time_s) == pytest.approx(1 / 200.0)
    lead_in = first.time_s <= 0.5 * LEAD_IN_S
    assert np.all(first.x_m[lead_in] == 0.0) and np.all(first.heading_rad[lead_in] == 0.0)
    assert "stepping_in_place 1.00-" in first.source


def test_scenario_is_smooth_with_bounded_acceleration():
    """C2 position: the jerk stays bounded when the sampling is refined (a jump in acceleration
    would make the finite-difference jerk grow as 1 / h)."""
    peaks = []
    for rate in (200.0, 800.0):
        trajectory = generate_scenario(duration_s=25.0, seed=1, sample_rate_hz=rate)
        h = 1.0 / rate
        velocity = trajectory.velocity_m_s()
        acceleration = np.gradient(velocity, h, axis=0)
        jerk = np.gradient(acceleration, h, axis=0)
        peaks.append((np.max(np.hypot(*acceleration.T)), np.max(np.hypot(*jerk.T))))
    (acceleration_200, jerk_200), (acceleration_800, jerk_800) = peaks
    assert acceleration_200 < 5.0  # m/s^2
    assert jerk_800 < 1.1 * jerk_200 < 60.0  # m/s^3


def _body_frame_velocity(trajectory):
    velocity = trajectory.velocity_m_s()
    c, s = np.cos(trajectory.heading_rad), np.sin(trajectory.heading_rad)
    return c * velocity[:, 0] + s * velocity[:, 1], -s * velocity[:, 0] + c * velocity[:, 1]


def test_each_mode_has_its_signature():
    for seed in (0, 1):
        in_place = generate_scenario(["stepping_in_place"], duration_s=10.0, seed=seed)
        assert path_length_m(in_place) < 0.1
        assert np.ptp(in_place.y_m) == pytest.approx(2 * GaitParameters().sway_amplitude_m, 0.1)
        assert in_place.walking_onset_s == 0.0  # no walking: everything counts
        walk = generate_scenario(["straight"], duration_s=10.0, seed=seed)
        assert 0.9 * (10.0 - LEAD_IN_S - 1.0) < path_length_m(walk) < 1.3 * 9.0
        assert np.max(np.abs(walk.heading_rad)) < 1.5 * GaitParameters().yaw_amplitude_rad
        assert 0.5 < walk.walking_onset_s < 1.5
        turning = generate_scenario(["turning"], duration_s=13.0, seed=seed)
        middle = turning.heading_rad[int(len(turning.heading_rad) * 0.54)]
        assert abs(middle) > 1.0  # turned by more than about 60 degrees, then back
        zigzag = generate_scenario(["direction_changes"], duration_s=13.0, seed=seed)
        yaw_rate = np.convolve(zigzag.yaw_rate_rad_s(), np.ones(41) / 41, mode="same")
        reversals = np.sum(np.diff(np.sign(yaw_rate[yaw_rate != 0])) != 0)
        assert reversals >= 4
        speeds = generate_scenario(["accelerate_decelerate"], duration_s=13.0, seed=seed)
        forward, _ = _body_frame_velocity(speeds)
        steady = forward[speeds.time_s > 3.0]
        assert np.min(steady) < 0.55 and np.max(steady) > 1.1
        side = generate_scenario(["side_steps"], duration_s=13.0, seed=seed)
        forward, sideways = _body_frame_velocity(side)
        assert np.max(np.abs(sideways)) > 0.15
        assert np.max(np.abs(side.heading_rad)) < 1.5 * GaitParameters().yaw_amplitude_rad


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_backward_steps_walk_backwards_slowly_facing_forward(seed):
    """A few steps backwards at 0.2-0.4 m/s, each followed by stepping in place, heading fixed."""
    trajectory = generate_scenario(["backward_steps"], duration_s=13.0, seed=seed)
    forward, sideways = _body_frame_velocity(trajectory)
    # The commanded backward speed is in [0.2, 0.4] m/s; the step ripple adds at most 13.5 %.
    assert -0.4 * (1 + GaitParameters().ripple_per_speed) - 0.02 < np.min(forward) < -0.2
    assert np.max(forward) < 0.4 * GaitParameters().ripple_per_speed + 0.02  # never forwards
    # Facing forward throughout: only the stride's yaw oscillation.
    assert np.max(np.abs(trajectory.heading_rad)) < 1.5 * GaitParameters().yaw_amplitude_rad
    # It goes backwards: against its heading, by 0.2-0.4 m/s over about half of the 12 s.
    assert -0.4 * 12.0 < trajectory.x_m[-1] < -0.2 * 3.0
    assert np.max(np.abs(sideways)) < 0.15  # sway only, no side-steps
    # Several separate backward stretches (steps back, pause, steps back ...).
    smooth = np.convolve(forward, np.ones(101) / 101, mode="same")
    stretches = np.sum(np.diff((smooth < -0.12).astype(int)) == 1)
    assert 2 <= stretches <= 4
    assert "backward_steps 1.00-13.00 s" in trajectory.source


def test_default_scenario_has_every_mode_and_starts_stepping_in_place():
    trajectory = generate_scenario()
    for mode in DEFAULT_MODES:
        assert mode in trajectory.source
    # backward_steps came later: the default schedule (and every seed's walk) is unchanged.
    assert set(MODES) - set(DEFAULT_MODES) == {"backward_steps"}
    assert "backward_steps" not in trajectory.source
    assert trajectory.source.index("stepping_in_place") < trajectory.source.index("straight")
    # Walking starts at the end of stepping in place (10.83 s), found at most half a window early.
    assert 10.3 < trajectory.walking_onset_s < 10.9


def test_shipped_scenario_is_what_the_generator_makes():
    """Written at 100 Hz with 6 decimals (`make-scenario --sample-rate 100`), read at 200 Hz."""
    shipped = load_trajectory(SHIPPED_SCENARIO, sample_rate_hz=100.0)
    fresh = generate_scenario(duration_s=60.0, seed=0, sample_rate_hz=100.0)
    for name in ("time_s", "x_m", "y_m", "heading_rad"):
        np.testing.assert_allclose(getattr(shipped, name), getattr(fresh, name), atol=5.1e-7)
    at_200 = load_trajectory(SHIPPED_SCENARIO, sample_rate_hz=200.0)
    fresh_200 = generate_scenario(duration_s=60.0, seed=0, sample_rate_hz=200.0)
    # Interpolation and the Simpson integration at two rates: micrometres apart.
    np.testing.assert_allclose(at_200.x_m, fresh_200.x_m, atol=1e-5)
    np.testing.assert_allclose(at_200.y_m, fresh_200.y_m, atol=1e-5)
    assert at_200.walking_onset_s == pytest.approx(fresh_200.walking_onset_s, abs=0.01)


def test_shipped_backward_scenario_is_what_the_generator_makes():
    """The command in PROVENANCE.md, rerun: the same walk, with its two backward-stepping parts."""
    shipped = load_trajectory(SHIPPED_BACKWARD_SCENARIO, sample_rate_hz=100.0)
    modes = ["stepping_in_place", "backward_steps", "straight", "backward_steps"]
    fresh = generate_scenario(modes, duration_s=37.0, seed=3, sample_rate_hz=100.0)
    for name in ("time_s", "x_m", "y_m", "heading_rad"):
        np.testing.assert_allclose(getattr(shipped, name), getattr(fresh, name), atol=5.1e-7)
    forward, _ = _body_frame_velocity(shipped)
    for start_s, end_s, slowest_m_s in ((10.0, 19.0, -0.242), (28.0, 37.0, -0.331)):
        part = (shipped.time_s >= start_s) & (shipped.time_s < end_s)
        assert np.min(forward[part]) == pytest.approx(slowest_m_s, abs=2e-3)
    assert shipped.walking_onset_s == pytest.approx(10.54, abs=0.01)


def test_invalid_settings_are_refused():
    with pytest.raises(ConfigError, match=r"unknown walking mode 'stright' \(did you mean"):
        generate_scenario(["stright"])
    with pytest.raises(ConfigError, match="no walking modes"):
        generate_scenario([])
    with pytest.raises(ConfigError, match="too short for 6 mode"):
        generate_scenario(duration_s=18.9)
    assert generate_scenario(duration_s=19.0).duration_s == pytest.approx(19.0)
    with pytest.raises(ConfigError, match=r"unknown key 'sway_amplitude' \(did you mean"):
        generate_scenario(sway_amplitude=0.03)
    with pytest.raises(ConfigError, match="sway_amplitude_m = -0.01"):
        generate_scenario(sway_amplitude_m=-0.01)
    with pytest.raises(ConfigError, match="sway_amplitude_m = nan"):
        generate_scenario(sway_amplitude_m=float("nan"))
    with pytest.raises(ConfigError, match="blend_s"):
        generate_scenario(blend_s=0.0)
    with pytest.raises(ConfigError, match="sample rate"):
        generate_scenario(sample_rate_hz=0.0)
    with pytest.raises(ConfigError, match="at least blend_s"):
        render_segments([Segment("straight", 0.5, 1.0, 0.0, 0.0, 1.0)])


def test_make_scenario_command(tmp_path, capsys):
    out = tmp_path / "scenario.csv"
    code = main(
        ["make-scenario", "--duration", "10", "--seed", "2", "--modes", "stepping_in_place",
         "straight", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    loaded = load_trajectory(out)
    expected = generate_scenario(["stepping_in_place", "straight"], duration_s=10.0, seed=2)
    np.testing.assert_allclose(loaded.x_m, expected.x_m, atol=1e-6)
    assert "wrote" in capsys.readouterr().out
    bad = tmp_path / "bad.csv"
    assert main(["make-scenario", "--modes", "walk", "--out", str(bad)]) == 3
    back = tmp_path / "back.csv"
    argv = ["make-scenario", "--duration", "7", "--modes", "backward_steps", "--out", str(back)]
    assert main(argv) == 0
    assert "backward_steps 1.00-7.00 s" in capsys.readouterr().out
    assert load_trajectory(back).x_m[-1] < -0.2
    assert main(["make-scenario", "--gait", "sway_amplitude_m", "--out", str(bad)]) == 3
    assert main(["make-scenario", "--decimals", "-1", "--out", str(bad)]) == 3
    assert not bad.exists()
