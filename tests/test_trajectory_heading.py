"""Walking backwards is walking: the readers keep a heading the file names (left/right labels).

Every file here is written by the test from a chosen pelvis path of a person stepping backwards
(facing about 23 degrees, moving the opposite way at 0.35 m/s). The heading the file records
must come back within 1 mrad with ``heading="auto"`` and ``"as-recorded"``; ``"repair"`` turns
it by pi as the readers did before; a file whose labels do not say left and right (or
contradict its front/back labels) still gets the repair.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_trajectories import (
    OPENSIM_NAMES,
    waist_markers_world,
    write_c3d,
    write_csv,
    write_trc,
)
from test_trajectory_rigs import RIGS, write_bvh

from mrba_tune.data.trajectories import HEADING_MODES, load_trajectory
from mrba_tune.errors import ConfigError

RATE_HZ = 100.0
FACING_RAD = 0.4
BACKWARD_SPEED_M_S = 0.35
#: The loaded heading equals the recorded one within this [rad].
HEADING_TOLERANCE_RAD = 1e-3


def backward_path(time_s):
    """Pelvis x, y, heading (Z-up world), height and roll of a person stepping backwards."""
    c, s = math.cos(FACING_RAD), math.sin(FACING_RAD)
    sway = 0.02 * np.sin(2 * np.pi * 0.8 * time_s)  # sideways, perpendicular to the facing
    x = -BACKWARD_SPEED_M_S * c * time_s - s * sway
    y = -BACKWARD_SPEED_M_S * s * time_s + c * sway
    heading = FACING_RAD + 0.06 * np.sin(2 * np.pi * 0.8 * time_s + 0.3)
    height = 0.95 + 0.01 * np.sin(2 * np.pi * 1.6 * time_s)
    roll = 0.04 * np.sin(2 * np.pi * 0.8 * time_s)
    return x, y, heading, height, roll


def _turns(loaded_rad, truth_rad):
    """(loaded - truth) in units of pi, after removing whole turns: 0 kept, 1 turned by pi."""
    difference = np.asarray(loaded_rad) - np.asarray(truth_rad)
    return np.mod(difference + 0.5 * np.pi, 2 * np.pi) - 0.5 * np.pi


def _assert_kept(loaded, truth_rad):
    np.testing.assert_allclose(loaded.heading_rad, truth_rad, atol=HEADING_TOLERANCE_RAD)


def _assert_turned(loaded, truth_rad):
    np.testing.assert_allclose(_turns(loaded.heading_rad, truth_rad), np.pi, atol=1e-3)


def _markers(duration_s=4.0):
    time_s = np.arange(int(round(duration_s * RATE_HZ)) + 1) / RATE_HZ
    x, y, heading, _, _ = backward_path(time_s)
    return time_s, x, y, heading, waist_markers_world(x, y, heading)


def _load(path, heading):
    return load_trajectory(path, sample_rate_hz=RATE_HZ, smoothing_hz=0.0, heading=heading)


# ---------------------------------------------------------------- BVH


@pytest.mark.parametrize("rig_name", sorted(RIGS))
def test_a_backward_bvh_keeps_the_heading_its_named_hips_give(tmp_path, rig_name):
    rig = RIGS[rig_name]
    path = write_bvh(tmp_path / "back.bvh", rig, duration_s=4.0, truth=backward_path)
    loaded = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0)
    x, y, heading, _, _ = backward_path(loaded.time_s)
    np.testing.assert_allclose(loaded.x_m, x, atol=2e-4)
    np.testing.assert_allclose(loaded.y_m, y, atol=2e-4)
    _assert_kept(loaded, heading)
    # The person really walks backwards: the travel direction is opposite to the facing.
    assert loaded.x_m[-1] < -1.0 and loaded.walking_onset_s < 1.0
    note = next(note for note in loaded.notes if "against the walking direction" in note)
    assert "kept as recorded" in note and f"'{rig.left_hip}' (left)" in note
    assert f"'{rig.right_hip}' (right)" in note and "--heading repair" in note
    assert not any("turned by pi" in n for n in loaded.notes)


def test_a_backward_bvh_is_turned_by_pi_only_when_repair_is_asked(tmp_path):
    rig = RIGS["hips-root-y-up-cm-120hz"]
    path = write_bvh(tmp_path / "back.bvh", rig, duration_s=4.0, truth=backward_path)
    repaired = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0, heading="repair")
    _, _, heading, _, _ = backward_path(repaired.time_s)
    _assert_turned(repaired, heading)
    assert any(
        "turned by pi: --heading repair was asked for, although the skeleton names" in n
        for n in repaired.notes
    )
    recorded = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0, heading="as-recorded")
    _assert_kept(recorded, heading)
    assert any("kept as recorded (--heading as-recorded)" in n for n in recorded.notes)


def test_a_forward_bvh_is_never_turned_and_nothing_is_said(tmp_path):
    """Forward walking: the heading agrees with the travel in every mode, so no note."""
    path = write_bvh(tmp_path / "walk.bvh", RIGS["lefthip-m-30hz"], duration_s=4.0)
    for mode in HEADING_MODES:
        loaded = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0, heading=mode)
        assert abs(float(np.median(loaded.heading_rad)) - math.atan(0.3)) < 0.01
        assert not any("walking direction" in note for note in loaded.notes), mode


# ---------------------------------------------------------------- C3D and TRC


@pytest.mark.parametrize("kind", ["c3d", "trc"])
def test_backward_marker_files_keep_the_heading_their_labels_give(tmp_path, kind):
    time_s, x, y, heading, markers = _markers()
    if kind == "c3d":
        path = write_c3d(
            tmp_path / "back.c3d", RATE_HZ, markers, ("L_IAS", "R_IAS", "L_IPS", "R_IPS")
        )
    else:
        path = write_trc(tmp_path / "back.trc", time_s, markers, OPENSIM_NAMES)
    for mode in ("auto", "as-recorded"):
        loaded = _load(path, mode)
        np.testing.assert_allclose(loaded.x_m, x, atol=1e-5)
        np.testing.assert_allclose(loaded.y_m, y, atol=1e-5)
        _assert_kept(loaded, heading)
        assert any("kept as recorded" in note for note in loaded.notes)
    auto = _load(path, "auto")
    note = next(note for note in auto.notes if "kept as recorded" in note)
    assert "name left and right" in note and "consistently with front and back" in note
    repaired = _load(path, "repair")
    _assert_turned(repaired, heading)
    assert any("turned by pi" in note for note in repaired.notes)


def test_markers_that_do_not_say_left_and_right_still_get_the_repair(tmp_path):
    """Labels M1..M4 (roles given only by their order): the walking direction decides."""
    time_s, _, _, heading, markers = _markers()
    names = ("M1", "M2", "M3", "M4")
    path = write_trc(tmp_path / "plain.trc", time_s, markers, names)
    auto = load_trajectory(path, sample_rate_hz=RATE_HZ, smoothing_hz=0.0, markers=names)
    _assert_turned(auto, heading)
    note = next(note for note in auto.notes if "turned by pi" in note)
    assert "do not say left and right" in note and "--heading as-recorded keeps it" in note
    recorded = load_trajectory(
        path, sample_rate_hz=RATE_HZ, smoothing_hz=0.0, markers=names, heading="as-recorded"
    )
    _assert_kept(recorded, heading)


def test_left_right_labels_contradicting_front_back_still_get_the_repair(tmp_path):
    """Forward walk, left and right labels swapped: front/back disagree, so it is repaired."""
    time_s = np.arange(301) / RATE_HZ
    x, y = 1.2 * time_s, 0.02 * np.sin(2 * np.pi * 0.9 * time_s)
    heading = 0.1 * np.sin(2 * np.pi * 0.9 * time_s)
    swapped = waist_markers_world(x, y, heading)[:, [1, 0, 3, 2], :]
    path = write_c3d(tmp_path / "swap.c3d", RATE_HZ, swapped, ("LASI", "RASI", "LPSI", "RPSI"))
    auto = _load(path, "auto")
    np.testing.assert_allclose(_turns(auto.heading_rad, heading), 0.0, atol=1e-3)
    note = next(note for note in auto.notes if "turned by pi" in note)
    assert "contradict the front/back ones" in note and "180 degrees" in note
    recorded = _load(path, "as-recorded")
    _assert_turned(recorded, heading)


# ---------------------------------------------------------------- CSV, bad values, flags


def test_a_csv_keeps_its_heading_unless_repair_is_asked(tmp_path):
    time_s = np.arange(401) / RATE_HZ
    x, y, heading, _, _ = backward_path(time_s)
    path = write_csv(tmp_path / "back.csv", time_s, x, y, heading)
    _assert_kept(_load(path, "auto"), heading)
    _assert_turned(_load(path, "repair"), heading)


def test_an_unknown_heading_mode_is_refused_with_the_choices(tmp_path):
    time_s = np.arange(401) / RATE_HZ
    x, y, heading, _, _ = backward_path(time_s)
    path = write_csv(tmp_path / "back.csv", time_s, x, y, heading)
    with pytest.raises(ConfigError, match=r"back.csv: heading 'repiar' unknown \(did you mean"):
        _load(path, "repiar")


@pytest.mark.parametrize("command", ["simulate", "tune", "conditions"])
def test_every_command_that_reads_walks_takes_the_heading_flag(command, capsys):
    from mrba_tune.cli import build_parser
    from mrba_tune.cli._arguments import trajectory_options

    required = {
        "simulate": ["--model", "m.yaml", "--trajectory", "w.bvh"],
        "tune": ["--model", "m.yaml", "--trajectory", "w.bvh"],
        "conditions": ["--model", "m.yaml", "--stepping", "w.bvh", "--pid", "g.yaml"],
    }[command]
    parser = build_parser()
    for mode in HEADING_MODES:
        args = parser.parse_args([command, *required, "--heading", mode])
        assert trajectory_options(args)["heading"] == mode
    assert trajectory_options(parser.parse_args([command, *required]))["heading"] == "auto"
    with pytest.raises(SystemExit) as stop:
        parser.parse_args([command, *required, "--heading", "backwards"])
    assert stop.value.code == 2
    assert "invalid choice: 'backwards'" in capsys.readouterr().err


def test_the_study_walking_heading_reaches_the_loader(tmp_path):
    from mrba_tune.fileio import dump_yaml
    from mrba_tune.study.pipeline import load_study

    (tmp_path / "log.csv").write_text("time,voltage,velocity\n")
    (tmp_path / "walk.bvh").write_text("")
    study = {
        "name": "s",
        "drive": {"estimation": ["log.csv"], "validation": ["log.csv"]},
        "walking": {"training": ["walk.bvh"], "heading": "as-recorded"},
    }
    path = tmp_path / "s.yaml"
    path.write_text(dump_yaml(study))
    loaded = load_study(path)
    assert loaded.trajectory_flags == ("--heading", "as-recorded")
    assert loaded.trajectory_options == {"heading": "as-recorded"}
    study["walking"]["heading"] = "repare"
    path.write_text(dump_yaml(study))
    with pytest.raises(ConfigError, match=r"walking.heading: 'repare' unknown \(did you mean"):
        load_study(path)
    # Without the key nothing is passed (the stages' settings, and so their hashes, unchanged).
    del study["walking"]["heading"]
    path.write_text(dump_yaml(study))
    assert load_study(path).trajectory_options == {}


def test_conditions_passes_the_reading_flags_to_its_loader(tmp_path, capsys):
    """Refused at load, before any simulation: the flags reach the conditions walks."""
    import mrba_tune as mt
    from mrba_tune.cli import main
    from mrba_tune.plant.robot import nominal_motor_model

    model = mt.save_model(nominal_motor_model(), tmp_path / "model.yaml")
    walk = write_bvh(tmp_path / "back.bvh", RIGS["hips-root-y-up-cm-120hz"], truth=backward_path)
    argv = ["conditions", "--model", str(model), "--stepping", str(walk), "--pid", "none.yaml"]
    assert main([*argv, "--pelvis-joint", "Hipz"]) == 3
    assert "back.bvh: pelvis joint 'Hipz' not in the file" in capsys.readouterr().err


def test_a_bvh_whose_hip_names_contradict_its_feet_still_gets_the_repair(tmp_path):
    """Forward walk, hips named the wrong way round: the toes point backwards for those names."""
    import dataclasses

    from test_trajectory_rigs import pelvis_path

    rig = RIGS["hips-root-y-up-cm-120hz"]
    swapped = dataclasses.replace(rig, left_hip=rig.right_hip, right_hip=rig.left_hip)
    path = write_bvh(tmp_path / "swapped.bvh", swapped, duration_s=4.0)
    loaded = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0)
    _, _, heading, _, _ = pelvis_path(loaded.time_s)
    np.testing.assert_allclose(_turns(loaded.heading_rad, heading), 0.0, atol=HEADING_TOLERANCE_RAD)
    note = next(note for note in loaded.notes if "turned by pi" in note)
    assert "but its feet point 1" in note and "degrees from the front" in note
    recorded = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0, heading="as-recorded")
    _assert_turned(recorded, heading)


def test_the_shipped_cmu_skeletons_name_their_hips_consistently_with_their_feet():
    from mrba_tune.data.trajectories import TRAJECTORY_READERS, TrajectoryReadOptions

    for name in ("131_01.bvh", "131_02.bvh"):
        path = Path(__file__).resolve().parents[1] / "datasets" / "walking" / "cmu_131" / name
        *_, labels = TRAJECTORY_READERS[".bvh"].read(path, TrajectoryReadOptions(), [])
        assert labels.named and "'LHipJoint' (left) and 'RHipJoint' (right)" in labels.reason
