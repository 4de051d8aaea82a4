"""Tests of mrba_tune.data.trajectories: readers, resampling, gaps, onset, validation, heading."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.data.trajectories import (
    CMU_UNIT_M,
    MIN_DURATION_S,
    ONSET_MIN_DURATION_S,
    ONSET_SPEED_M_S,
    ONSET_WINDOW_S,
    GaitFeatures,
    HumanTrajectory,
    _smoothed_velocity,
    detect_walking_onset,
    load_trajectory,
    path_length_m,
)
from mrba_tune.errors import TrajectoryFormatError

DATA = Path(__file__).resolve().parents[1] / "datasets" / "walking"
QUALISYS = DATA / "qualisys_c3d" / "Qualisys.c3d"
VICON = DATA / "kineticstoolkit_c3d" / "walk.c3d"
OPENSIM_WALK = DATA / "opensim_trc" / "motion_capture_walk.trc"
OPENSIM_IN_PLACE = DATA / "opensim_trc" / "subject01_walk1.trc"
CMU = DATA / "cmu_131" / "131_01.bvh"

OPENSIM_NAMES = ("L.ASIS", "R.ASIS", "L.PSIS", "R.PSIS")


# ---------------------------------------------------------------- helpers building known truth


def write_csv(path: Path, time_s, x_m, y_m, heading_rad) -> Path:
    lines = ["time,x,y,heading"]
    rows = zip(time_s, x_m, y_m, heading_rad, strict=True)
    lines += [",".join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def waist_markers_world(x_m, y_m, heading_rad, height_m=0.95):
    """Four waist markers (LA, RA, LP, RP), world coordinates (frames, 4, 3), Z up.

    Pelvis 0.26 m wide at the ASIS, 0.10 m at the PSIS, 0.16 m deep; the centroid is (x, y).
    """
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    local = np.array([[0.08, 0.13], [0.08, -0.13], [-0.08, 0.05], [-0.08, -0.05]])
    markers = np.empty((len(x_m), 4, 3))
    for m, (forward, left) in enumerate(local):
        markers[:, m, 0] = x_m + c * forward - s * left
        markers[:, m, 1] = y_m + s * forward + c * left
        markers[:, m, 2] = height_m + (0.02 if forward > 0 else 0.0)  # ASIS higher: tilt
    return markers


def write_trc(path: Path, time_s, markers_world, names=OPENSIM_NAMES, unit="mm") -> Path:
    """OpenSim TRC (Y up, file Z = -world y) from world markers in metres."""
    scale = {"mm": 1000.0, "cm": 100.0, "m": 1.0}[unit]
    frames, count, _ = markers_world.shape
    rate = (frames - 1) / (time_s[-1] - time_s[0])
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame"
        "\tOrigNumFrames",
        f"{rate:.2f}\t{rate:.2f}\t{frames}\t{count}\t{unit}\t{rate:.2f}\t1\t{frames}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(count)),
        "",
    ]
    for k in range(frames):
        fields = [str(k + 1), f"{time_s[k]:.6f}"]
        for m in range(count):
            x, y, z = markers_world[k, m]
            if np.isnan(x):
                fields += ["", "", ""]
            else:
                fields += [f"{x * scale:.6f}", f"{z * scale:.6f}", f"{-y * scale:.6f}"]
        lines.append("\t".join(fields))
    path.write_text("\n".join(lines) + "\n")
    return path


def write_c3d(path: Path, rate_hz, markers_world, names, unit="mm") -> Path:
    import ezc3d

    scale = {"mm": 1000.0, "m": 1.0}[unit]
    content = ezc3d.c3d()
    content["parameters"]["POINT"]["RATE"]["value"] = [float(rate_hz)]
    content["parameters"]["POINT"]["LABELS"]["value"] = tuple(names)
    content["parameters"]["POINT"]["UNITS"]["value"] = [unit]
    points = np.ones((4, markers_world.shape[1], markers_world.shape[0]))
    points[:3] = np.transpose(markers_world, (2, 1, 0)) * scale
    content["data"]["points"] = points
    content.write(str(path))
    return path


def straight_walk(duration_s=3.0, rate_hz=100.0, speed_m_s=1.2):
    time_s = np.arange(int(round(duration_s * rate_hz)) + 1) / rate_hz
    return time_s, speed_m_s * time_s, 0.02 * np.sin(2 * np.pi * 0.9 * time_s), 0 * time_s


# ---------------------------------------------------------------- CSV


def test_csv_round_trip_is_exact_at_the_controller_rate(tmp_path):
    time_s = np.arange(401) / 200.0
    trajectory = HumanTrajectory(
        "walk",
        time_s,
        np.sin(time_s) * 1.3,
        np.cos(time_s) * 0.1,
        0.3 * time_s,
        200.0,
        0.0,
    )
    trajectory.to_csv(tmp_path / "walk.csv")
    loaded = load_trajectory(tmp_path / "walk.csv")
    for name in ("time_s", "x_m", "y_m", "heading_rad"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(trajectory, name))


@settings(max_examples=25, deadline=None)
@given(
    samples=st.integers(min_value=201, max_value=400),
    positions=st.lists(
        st.floats(min_value=-1e3, max_value=1e3, allow_nan=False), min_size=3, max_size=3
    ),
    # Up to 0.09 rad a sample (18 rad/s at 200 Hz): faster is no pelvis and is refused as a
    # heading in degrees (check_heading_unit).
    heading_steps=st.lists(
        st.floats(min_value=-0.09, max_value=0.09, allow_nan=False), min_size=1, max_size=5
    ),
)
def test_csv_round_trip_property(tmp_path_factory, samples, positions, heading_steps):
    """Any finite walk at 200 Hz comes back bit for bit (heading turning at a human rate)."""
    rng = np.random.default_rng(samples)
    time_s = np.arange(samples) / 200.0
    x = positions[0] + np.cumsum(rng.normal(0.0, 0.01, samples))
    y = positions[1] + np.cumsum(rng.normal(0.0, 0.01, samples))
    steps = np.resize(np.asarray(heading_steps), samples)
    heading = positions[2] + np.concatenate([[0.0], np.cumsum(steps[1:])])
    trajectory = HumanTrajectory("p", time_s, x, y, heading, 200.0, 0.0)
    path = tmp_path_factory.mktemp("csv") / "p.csv"
    trajectory.to_csv(path)
    loaded = load_trajectory(path)
    np.testing.assert_array_equal(loaded.x_m, x)
    np.testing.assert_array_equal(loaded.y_m, y)
    np.testing.assert_array_equal(loaded.heading_rad, heading)


def test_to_dict_round_trip():
    time_s = np.arange(300) / 200.0
    trajectory = HumanTrajectory(
        "t", time_s, time_s, -time_s, 0 * time_s, 200.0, 0.25, "here", ("a note",)
    )
    back = HumanTrajectory.from_dict(trajectory.to_dict())
    assert back.to_dict() == trajectory.to_dict()
    assert back.notes == ("a note",) and back.walking_onset_s == 0.25


def test_csv_with_decimals_is_rounded(tmp_path):
    time_s = np.arange(300) / 200.0
    trajectory = HumanTrajectory("t", time_s, np.pi + 0 * time_s, 0 * time_s, 0 * time_s, 200, 0)
    trajectory.to_csv(tmp_path / "t.csv", decimals=6)
    assert "3.141593" in (tmp_path / "t.csv").read_text().splitlines()[1]


def test_resampling_of_a_smooth_function_is_exact_to_spline_accuracy(tmp_path):
    """A 100 Hz, slightly irregular recording resampled to 200 Hz: no lag, error < 1e-7 m."""
    rng = np.random.default_rng(1)
    time_s = np.arange(301) / 100.0 + rng.uniform(-1e-3, 1e-3, 301)
    time_s[0] = 0.0

    def x_of(t):
        return 0.8 * t + 0.03 * np.sin(2 * np.pi * 0.9 * t)

    def y_of(t):
        return 0.02 * np.cos(2 * np.pi * 1.8 * t)

    write_csv(tmp_path / "s.csv", time_s, x_of(time_s), y_of(time_s), 0.1 * np.sin(time_s))
    loaded = load_trajectory(tmp_path / "s.csv", sample_rate_hz=200.0)
    assert loaded.sample_rate_hz == 200.0
    np.testing.assert_allclose(np.diff(loaded.time_s), 1 / 200.0, rtol=0, atol=1e-12)
    assert loaded.time_s[-1] <= time_s[-1]
    inner = slice(10, -10)  # spline end conditions are less accurate in the first samples
    np.testing.assert_allclose(loaded.x_m[inner], x_of(loaded.time_s)[inner], atol=1e-7)
    np.testing.assert_allclose(loaded.y_m[inner], y_of(loaded.time_s)[inner], atol=1e-7)


def test_velocity_is_zero_phase():
    time_s = np.arange(1001) / 200.0
    x = np.sin(2 * np.pi * 1.0 * time_s)
    trajectory = HumanTrajectory("v", time_s, x, 0 * x, 0 * x, 200.0, 0.0)
    expected = 2 * np.pi * np.cos(2 * np.pi * time_s)
    # Central differences: error (2 pi)^3 h^2 / 6 = 1e-3 inside, one-sided ends twice that.
    np.testing.assert_allclose(trajectory.velocity_m_s()[1:-1, 0], expected[1:-1], atol=1.1e-3)
    np.testing.assert_allclose(trajectory.velocity_m_s()[[0, -1], 0], expected[[0, -1]], atol=3e-3)
    assert trajectory.velocity_m_s().shape == (1001, 2)


# ---------------------------------------------------------------- validation at the boundaries


def test_nan_in_csv_is_refused_naming_file_and_column(tmp_path):
    time_s, x, y, h = straight_walk()
    y = y.copy()
    y[17] = np.nan
    path = write_csv(tmp_path / "nan.csv", time_s, x, y, h)
    with pytest.raises(TrajectoryFormatError, match=r"nan\.csv.*NaN.*'y'.*row 18"):
        load_trajectory(path)


def test_empty_field_in_csv_is_refused(tmp_path):
    time_s, x, y, h = straight_walk()
    path = write_csv(tmp_path / "gap.csv", time_s, x, y, h)
    lines = path.read_text().splitlines()
    lines[5] = ",".join(lines[5].split(",")[:3]) + ","
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFormatError, match="'heading'"):
        load_trajectory(path)


def test_text_in_csv_is_refused(tmp_path):
    time_s, x, y, h = straight_walk()
    path = write_csv(tmp_path / "text.csv", time_s, x, y, h)
    lines = path.read_text().splitlines()
    lines[3] = "0.02,abc,0,0"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFormatError, match="'x'.*not a number"):
        load_trajectory(path)


def test_missing_column_is_refused(tmp_path):
    path = tmp_path / "cols.csv"
    path.write_text("time,x,y\n0,0,0\n1,1,1\n")
    with pytest.raises(TrajectoryFormatError, match=r"\['heading'\] missing"):
        load_trajectory(path)


@pytest.mark.parametrize(
    ("duration_s", "accepted"), [(MIN_DURATION_S - 0.005, False), (MIN_DURATION_S, True)]
)
def test_minimum_duration_boundary(tmp_path, duration_s, accepted):
    time_s = np.linspace(0.0, duration_s, 201)
    path = write_csv(tmp_path / "short.csv", time_s, time_s, 0 * time_s, 0 * time_s)
    if accepted:
        assert load_trajectory(path).duration_s == pytest.approx(duration_s, abs=5e-3)
    else:
        with pytest.raises(TrajectoryFormatError, match="shorter than 1.0 s"):
            load_trajectory(path)


def test_single_sample_is_refused(tmp_path):
    path = tmp_path / "one.csv"
    path.write_text("time,x,y,heading\n0,0,0,0\n")
    with pytest.raises(TrajectoryFormatError, match="1 sample"):
        load_trajectory(path)


@pytest.mark.parametrize("step", [0.0, -0.001])
def test_non_increasing_time_is_refused(tmp_path, step):
    time_s = np.arange(300) / 200.0
    time_s[100] = time_s[99] + step
    path = write_csv(tmp_path / "time.csv", time_s, time_s, 0 * time_s, 0 * time_s)
    with pytest.raises(
        TrajectoryFormatError, match=r"not strictly increasing at row 101 \(0\.495 then"
    ):
        load_trajectory(path)


def test_barely_increasing_time_is_accepted(tmp_path):
    time_s = np.arange(300) / 200.0
    time_s[100] = time_s[99] + 1e-6
    path = write_csv(tmp_path / "time.csv", time_s, time_s, 0 * time_s, 0 * time_s)
    assert load_trajectory(path).duration_s == pytest.approx(time_s[-1])


def test_unknown_extension_and_missing_file(tmp_path):
    (tmp_path / "walk.mat").write_text("x")
    with pytest.raises(TrajectoryFormatError, match=r"unknown .* extension '\.mat'.*\.c3d"):
        load_trajectory(tmp_path / "walk.mat")
    with pytest.raises(TrajectoryFormatError, match="file not found"):
        load_trajectory(tmp_path / "absent.csv")


def test_bad_sample_rate_is_refused(tmp_path):
    time_s, x, y, h = straight_walk()
    path = write_csv(tmp_path / "ok.csv", time_s, x, y, h)
    with pytest.raises(TrajectoryFormatError, match="not positive"):
        load_trajectory(path, sample_rate_hz=0.0)


# ---------------------------------------------------------------- marker files


def test_pelvis_centroid_matches_hand_computation_on_qualisys():
    import ezc3d

    raw = ezc3d.c3d(str(QUALISYS))
    labels = list(raw["parameters"]["POINT"]["LABELS"]["value"])
    points = raw["data"]["points"]
    index = [labels.index(name) for name in ("L_IAS", "R_IAS", "L_IPS", "R_IPS")]
    centroid_m = points[:3, index, :].mean(axis=1) / 1000.0  # (3, frames), mm -> m
    trajectory = load_trajectory(QUALISYS, sample_rate_hz=200.0, smoothing_hz=0.0)
    assert trajectory.x_m.size == points.shape[2]  # 200 Hz in, 200 Hz out: same samples
    np.testing.assert_allclose(trajectory.x_m, centroid_m[0], atol=1e-12)
    np.testing.assert_allclose(trajectory.y_m, centroid_m[1], atol=1e-12)
    # Heading perpendicular to the left-right line (mean of left pair minus mean of right pair).
    left = points[:3, [index[0], index[2]], 0].mean(axis=1) - points[
        :3, [index[1], index[3]], 0
    ].mean(axis=1)
    assert trajectory.heading_rad[0] == pytest.approx(math.atan2(-left[0], left[1]), abs=1e-12)


def test_qualisys_trial_walks_along_plus_x_with_heading_near_zero():
    trajectory = load_trajectory(QUALISYS)
    velocity = trajectory.velocity_m_s()
    assert np.median(velocity[:, 0]) == pytest.approx(1.44, abs=0.1)  # PROVENANCE.md
    assert abs(np.degrees(np.mean(trajectory.heading_rad))) < 10.0
    assert trajectory.walking_onset_s == 0.0  # walking from the first frame
    assert trajectory.notes == ()


def test_vicon_c3d_walks_along_plus_y_with_heading_near_90_degrees():
    trajectory = load_trajectory(VICON)
    assert np.degrees(np.mean(trajectory.heading_rad)) == pytest.approx(90.0, abs=10.0)
    assert np.median(np.hypot(*trajectory.velocity_m_s().T)) == pytest.approx(0.90, abs=0.05)


def test_opensim_trc_in_mm_with_y_up():
    trajectory = load_trajectory(OPENSIM_WALK)
    assert trajectory.x_m[-1] - trajectory.x_m[0] == pytest.approx(3.0, abs=0.1)
    assert abs(np.degrees(np.mean(trajectory.heading_rad))) < 10.0


def test_three_marker_pelvis_is_named_in_the_notes():
    trajectory = load_trajectory(OPENSIM_IN_PLACE)
    assert any("three markers" in note for note in trajectory.notes)
    assert any("no walking found" in note for note in trajectory.notes)
    assert path_length_m(trajectory) < 0.5  # treadmill-like: the pelvis stays in place


def test_mm_and_m_files_give_the_same_trajectory(tmp_path):
    time_s, x, y, heading = straight_walk(rate_hz=100.0)
    markers = waist_markers_world(x, y, heading + 0.1 * np.sin(time_s))
    in_mm = load_trajectory(write_trc(tmp_path / "mm.trc", time_s, markers, unit="mm"))
    in_m = load_trajectory(write_trc(tmp_path / "m.trc", time_s, markers, unit="m"))
    np.testing.assert_allclose(in_mm.x_m, in_m.x_m, atol=1e-6)  # the m file has 1 um digits
    from_c3d = load_trajectory(
        write_c3d(tmp_path / "mm.c3d", 100.0, markers, ("LASI", "RASI", "LPSI", "RPSI"), "mm")
    )
    np.testing.assert_allclose(from_c3d.x_m, in_m.x_m, atol=1e-5)  # C3D stores float32
    np.testing.assert_allclose(from_c3d.y_m, in_m.y_m, atol=1e-5)


@pytest.mark.parametrize(
    "names",
    [
        ("Subject1:LASI", "Subject1:RASI", "Subject1:LPSI", "Subject1:RPSI"),  # Vicon Nexus
        ("L_ASIS", "R_ASIS", "L_PSIS", "R_PSIS"),  # Qualisys gait / CAST
        ("WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack"),  # Qualisys animation
        ("l.asis", "r.asis", "l.psis", "r.psis"),  # lower-case OpenSim
    ],
)
def test_marker_name_families_and_cm_units(tmp_path, names):
    time_s, x, y, _ = straight_walk(rate_hz=100.0)
    heading = 0.1 * np.sin(2 * np.pi * 0.9 * time_s)
    markers = waist_markers_world(x, y, heading)
    path = write_trc(tmp_path / "walk.trc", time_s, markers, names=names, unit="cm")
    loaded = load_trajectory(path, sample_rate_hz=100.0, smoothing_hz=0.0)
    np.testing.assert_allclose(loaded.x_m, x, atol=1e-6)
    np.testing.assert_allclose(loaded.y_m, y, atol=1e-6)
    np.testing.assert_allclose(loaded.heading_rad, heading, atol=1e-5)
    # An explicit unit overrides the header (here: the file read as if in millimetres).
    as_mm = load_trajectory(path, sample_rate_hz=100.0, smoothing_hz=0.0, length_unit_m=1e-3)
    np.testing.assert_allclose(as_mm.x_m, 0.1 * x, atol=1e-6)
    assert any("the file declares 'cm'" in note for note in as_mm.notes)


def test_synthetic_markers_recover_the_true_pelvis_pose(tmp_path):
    """Heading convention: walking along +x gives heading ~0; a turned pelvis is recovered."""
    time_s, x, y, _ = straight_walk(rate_hz=100.0)
    heading = 0.1 * np.sin(2 * np.pi * 0.9 * time_s)
    markers = waist_markers_world(x, y, heading)
    loaded = load_trajectory(
        write_trc(tmp_path / "walk.trc", time_s, markers), sample_rate_hz=100.0, smoothing_hz=0.0
    )
    np.testing.assert_allclose(loaded.x_m, x, atol=1e-6)
    np.testing.assert_allclose(loaded.y_m, y, atol=1e-6)
    np.testing.assert_allclose(loaded.heading_rad, heading, atol=1e-5)


def test_heading_pointing_backwards_is_flipped_and_said(tmp_path):
    """Swapped left/right labels: the raw heading is the truth + pi, turned back by pi."""
    time_s, x, y, _ = straight_walk(rate_hz=100.0)
    heading = 0.1 * np.sin(2 * np.pi * 0.9 * time_s)  # the truth, walking along +x
    markers = waist_markers_world(x, y, heading)
    swapped = markers[:, [1, 0, 3, 2], :]  # left and right labels exchanged
    loaded = load_trajectory(
        write_trc(tmp_path / "swap.trc", time_s, swapped), sample_rate_hz=100.0, smoothing_hz=0.0
    )
    # Equal to the truth modulo 2 pi (the unwrapped start may sit at 0 or 2 pi) ...
    turns = (loaded.heading_rad - heading) / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns[0]), atol=1e-6)
    # ... and not the unflipped heading, which differs from the truth by pi everywhere.
    assert any("turned by pi" in note for note in loaded.notes)
    unflipped = load_trajectory(
        write_trc(tmp_path / "plain.trc", time_s, markers), sample_rate_hz=100.0, smoothing_hz=0.0
    )
    np.testing.assert_allclose(unflipped.heading_rad, heading, atol=1e-6)
    assert not any("turned by pi" in note for note in unflipped.notes)


def test_missing_waist_markers_are_named(tmp_path):
    time_s, x, y, heading = straight_walk(rate_hz=100.0)
    markers = waist_markers_world(x, y, heading)
    path = write_trc(
        tmp_path / "m.trc", time_s, markers, names=("L.ASIS", "R.ASIS", "L.PS", "R.PS")
    )
    with pytest.raises(
        TrajectoryFormatError, match=r"m\.trc: waist markers \['L.PSIS', 'R.PSIS'\] missing.*L\.PS"
    ):
        load_trajectory(path)
    with pytest.raises(TrajectoryFormatError, match=r"\['LHIP'\] missing"):
        load_trajectory(path, markers=("LHIP", "R.ASIS", "L.PS", "R.PS"))
    assert load_trajectory(path, markers=("L.ASIS", "R.ASIS", "L.PS", "R.PS")).duration_s == 3.0
    with pytest.raises(TrajectoryFormatError, match="give four"):
        load_trajectory(path, markers=("L.ASIS", "R.ASIS"))


@pytest.mark.parametrize(("gap_frames", "accepted"), [(9, True), (10, False)])
def test_marker_gap_boundary(tmp_path, gap_frames, accepted):
    """At 100 Hz, 9 missing frames span 0.10 s between valid neighbours: filled; 10 refused."""
    time_s, x, y, heading = straight_walk(rate_hz=100.0)
    markers = waist_markers_world(x, y, heading)
    truth = load_trajectory(write_trc(tmp_path / "full.trc", time_s, markers), smoothing_hz=0)
    markers[100 : 100 + gap_frames, 2, :] = np.nan
    path = write_c3d(tmp_path / "gap.c3d", 100.0, markers, ("LASI", "RASI", "LPSI", "RPSI"), "m")
    if accepted:
        loaded = load_trajectory(path, max_gap_s=0.1, smoothing_hz=0)
        np.testing.assert_allclose(loaded.x_m, truth.x_m, atol=1e-4)
        assert any(f"filled {gap_frames}" in note for note in loaded.notes)
    else:
        with pytest.raises(TrajectoryFormatError, match=r"'LPSI' is missing for 0\.110 s"):
            load_trajectory(path, max_gap_s=0.1)


def test_missing_markers_at_the_ends_are_trimmed(tmp_path):
    time_s, x, y, heading = straight_walk(rate_hz=100.0)
    markers = waist_markers_world(x, y, heading)
    markers[:30, 0, :] = np.nan
    loaded = load_trajectory(write_trc(tmp_path / "t.trc", time_s, markers))
    assert loaded.duration_s == pytest.approx(2.7)
    assert any("trimmed 30 frame(s)" in note for note in loaded.notes)


def test_bvh_cmu_units_and_heading_along_travel():
    trajectory = load_trajectory(CMU)
    assert any("CMU units" in note for note in trajectory.notes)
    assert 3.8 < path_length_m(trajectory) < 4.8  # PROVENANCE.md: 4.5 m
    velocity = trajectory.velocity_m_s()
    speed = np.hypot(*velocity.T)
    walking = speed > 0.3
    direction = np.arctan2(velocity[walking, 1], velocity[walking, 0])
    agreement = np.sum(speed[walking] * np.cos(trajectory.heading_rad[walking] - direction))
    assert agreement / np.sum(speed[walking]) > 0.5
    metres = load_trajectory(CMU, length_unit_m=CMU_UNIT_M)
    np.testing.assert_array_equal(metres.x_m, trajectory.x_m)


# ---------------------------------------------------------------- onset and path length


def test_onset_of_a_synthetic_walk_start():
    """Stepping in place (sway 2.5 cm) then walking at 1 m/s from t0 = 4 s.

    The rule smooths over ONSET_WINDOW_S, so a speed step is found
    ONSET_WINDOW_S / 2 - ONSET_WINDOW_S * threshold / speed early (0.3 s here).
    """
    rate = 200.0
    time_s = np.arange(int(10 * rate) + 1) / rate
    onset_s, speed = 4.0, 1.0
    x = speed * np.maximum(time_s - onset_s, 0.0)
    y = 0.025 * np.sin(2 * np.pi * 0.9 * time_s)
    expected = onset_s - ONSET_WINDOW_S / 2 + ONSET_WINDOW_S * ONSET_SPEED_M_S / speed
    found = detect_walking_onset(time_s, x, y, rate)
    assert found == pytest.approx(expected, abs=0.02)
    assert onset_s - ONSET_WINDOW_S / 2 <= found <= onset_s


def test_onset_needs_the_minimum_duration():
    """A burst of speed shorter than ONSET_MIN_DURATION_S is not a walking start."""
    rate = 200.0
    time_s = np.arange(int(10 * rate) + 1) / rate
    # A 0.21 m shuffle in 0.7 s at t = 2 s: its 1 s average peaks at 0.21 m/s, above the
    # threshold for about 0.37 s only.
    shuffle = 0.21 * np.clip((time_s - 2.0) / 0.7, 0.0, 1.0)
    smoothed = _smoothed_velocity(shuffle, 0 * time_s, rate, ONSET_WINDOW_S)[:, 0]
    above_s = np.sum(smoothed > ONSET_SPEED_M_S) / rate
    assert 0.2 < above_s < ONSET_MIN_DURATION_S
    walk = 1.0 * np.maximum(time_s - 6.0, 0.0)
    found = detect_walking_onset(time_s, shuffle + walk, 0 * time_s, rate)
    assert 5.5 <= found <= 6.0


def test_path_length_ignores_sway():
    rate = 200.0
    time_s = np.arange(int(10 * rate) + 1) / rate
    x = 1.0 * time_s
    y = 0.025 * np.sin(2 * np.pi * 0.9 * time_s) + 0.0005 * np.sin(2 * np.pi * 40 * time_s)
    trajectory = HumanTrajectory("p", time_s, x, y, 0 * x, rate, 0.0)
    raw = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
    assert path_length_m(trajectory) == pytest.approx(10.0, abs=0.05)
    assert raw > path_length_m(trajectory)


def test_gait_features_round_trip_and_short_walk_refused():
    features = GaitFeatures(1.0, 1.8, 0.1, 0.9, 0.02, 0.9, 0.07, 3.0)
    assert GaitFeatures.from_dict(features.to_dict()) == features
    from mrba_tune.data.trajectories import gait_features

    time_s = np.arange(400) / 200.0
    standing = HumanTrajectory("s", time_s, 0 * time_s, 0 * time_s, 0 * time_s, 200.0, 0.0)
    with pytest.raises(TrajectoryFormatError, match="walking"):
        gait_features(standing)


def test_default_smoothing_leaves_a_constant_speed_walk_unchanged(tmp_path):
    """The zero-phase smoothing has no lag and no end transient on a straight, steady walk."""
    time_s = np.arange(301) / 100.0
    x, y = 1.3 * time_s + 0.2, -0.4 * time_s
    markers = waist_markers_world(x, y, np.full_like(x, np.arctan2(-0.4, 1.3)))
    loaded = load_trajectory(write_trc(tmp_path / "steady.trc", time_s, markers))
    np.testing.assert_allclose(loaded.x_m, 1.3 * loaded.time_s + 0.2, atol=1e-6)
    np.testing.assert_allclose(loaded.y_m, -0.4 * loaded.time_s, atol=1e-6)
    assert loaded.walking_mask().all()


def test_smoothing_removes_marker_jitter_without_lag(tmp_path):
    rng = np.random.default_rng(7)
    time_s = np.arange(301) / 100.0
    x = 1.0 * time_s + 0.03 * np.sin(2 * np.pi * 0.9 * time_s)
    markers = waist_markers_world(x, 0 * x, 0 * x) + rng.normal(0, 0.002, (301, 4, 3))
    loaded = load_trajectory(write_trc(tmp_path / "noisy.trc", time_s, markers))
    truth = 1.0 * loaded.time_s + 0.03 * np.sin(2 * np.pi * 0.9 * loaded.time_s)
    error = loaded.x_m - truth
    assert np.sqrt(np.mean(error**2)) < 0.5e-3  # raw centroid noise is 1 mm
    # No lag: the error is not correlated with the velocity of the sway.
    sway_velocity = np.cos(2 * np.pi * 0.9 * loaded.time_s)
    assert abs(np.mean(error * sway_velocity)) < 1e-4


def test_negative_gap_limit_is_refused(tmp_path):
    time_s, x, y, heading = straight_walk(rate_hz=100.0)
    path = write_trc(tmp_path / "g.trc", time_s, waist_markers_world(x, y, heading))
    with pytest.raises(TrajectoryFormatError, match="max_gap_s"):
        load_trajectory(path, max_gap_s=-0.1)


def test_time_not_starting_at_zero_is_shifted_and_said(tmp_path):
    time_s, x, y, h = straight_walk()
    loaded = load_trajectory(write_csv(tmp_path / "late.csv", time_s + 5.0, x, y, h))
    assert loaded.time_s[0] == 0.0 and loaded.duration_s == pytest.approx(3.0)
    assert any("shifted by -5 s" in note for note in loaded.notes)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("bad.c3d", b"not a c3d file at all" * 40, "cannot read as C3D"),
        ("bad.trc", b"Frame#\tTime\n1\t0\n2\t0.01\n3\t0.02\n4\t0.03\n5\t0.04\n", "not an OpenSim"),
        ("bad.bvh", b"HIERARCHY\nnothing here\n", "not a BVH file"),
    ],
)
def test_malformed_files_are_refused(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(TrajectoryFormatError, match=message):
        load_trajectory(path)


def test_bvh_with_implausible_legs_asks_for_the_unit(tmp_path):
    """The CMU skeleton with every OFFSET divided by 5: no unit makes those legs an adult's."""
    import re

    text = CMU.read_text()
    head, _, motion = text.partition("MOTION")

    def shrink(match: re.Match[str]) -> str:
        return "OFFSET " + " ".join(f"{float(v) / 5:.6f}" for v in match.group(1).split())

    head = re.sub(r"OFFSET ([-\d.\s]+?)(?=\n)", shrink, head)
    path = tmp_path / "tiny.bvh"
    path.write_text(head + "MOTION" + motion)
    with pytest.raises(TrajectoryFormatError, match=r"tiny\.bvh: cannot tell .*--length-unit"):
        load_trajectory(path)
    assert load_trajectory(path, length_unit_m=0.3).duration_s == pytest.approx(8.275, abs=0.01)
