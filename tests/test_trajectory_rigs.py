"""BVH files from differing exporters, marker-name families, units and trajectory plausibility.

Every BVH file here is written by the test from a chosen pelvis path (x, y, heading in a Z-up
world, plus a bounce and a pelvic roll); the loader must give that path back whatever the rig:
a static root above the pelvis, translation on the root or on the pelvis, Y-up or Z-up files,
metres, centimetres or inches, 30 or 120 Hz, and the naming families of different exporters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mrba_tune.data.trajectories import (
    MAX_PELVIS_SPEED_M_S,
    load_trajectory,
    parse_length_unit,
    trajectory_from_samples,
)
from mrba_tune.errors import TrajectoryFormatError

# File frame of a Y-up file from the Z-up world: file X = x, file Y = z (up), file Z = -y.
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
Z_UP = np.eye(3)


def pelvis_path(time_s):
    """The known truth: pelvis x, y, heading (Z-up world), height and roll."""
    x = 1.0 * time_s
    y = 0.3 * time_s + 0.02 * np.sin(2 * np.pi * 0.9 * time_s)
    heading = math.atan(0.3) + 0.08 * np.sin(2 * np.pi * 0.9 * time_s + 0.5)
    height = 0.95 + 0.01 * np.sin(2 * np.pi * 1.8 * time_s)
    roll = 0.05 * np.sin(2 * np.pi * 0.9 * time_s)
    return x, y, heading, height, roll


@dataclass(frozen=True)
class Rig:
    """How an exporter lays out the skeleton."""

    pelvis: str
    left_hip: str
    right_hip: str
    file_frame: np.ndarray  # Y_UP or Z_UP
    unit_m: float
    rate_hz: float
    root: str | None = None  # a static root above the pelvis ...
    root_translates: bool = False  # ... that carries the translation (else the pelvis does)
    zero_offset_hip: bool = False  # CMU: LHipJoint at the pelvis, then the hip centre
    order: str = "ZXY"  # rotation channel order
    root_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rest OFFSET of the pelvis root [m]


def _euler(matrices, order):
    return Rotation.from_matrix(matrices).as_euler(order.upper(), degrees=True)


def write_bvh(
    path: Path, rig: Rig, duration_s: float = 4.0, leg_scale: float = 1.0, truth=pelvis_path
) -> Path:
    """A BVH file of the known pelvis path for ``rig`` (independent of the loader's code).

    ``truth(time_s)`` gives the path: x, y, heading, height, roll (default :func:`pelvis_path`).
    """
    time_s = np.arange(int(round(duration_s * rig.rate_hz)) + 1) / rig.rate_hz
    x, y, heading, height, roll = truth(time_s)
    position = np.column_stack([x, y, height])  # world, Z up
    pelvis_rotation = Rotation.from_euler("ZX", np.column_stack([heading, roll])).as_matrix()
    C = rig.file_frame
    with_root = rig.root is not None
    # Offsets are written in the frame of the pelvis: the file frame without a rotated root.
    frame = np.eye(3) if (with_root and not rig.root_translates) else C
    u = 1.0 / rig.unit_m

    def off(vector):
        return " ".join(f"{v:.9f}" for v in (frame @ np.asarray(vector)) * u * leg_scale)

    rot = " ".join(f"{a}rotation" for a in rig.order)
    leg = []
    for side, name, sign in (("L", rig.left_hip, 1.0), ("R", rig.right_hip, -1.0)):
        hip = [0.0, sign * 0.09, -0.08]
        inner = ""
        if rig.zero_offset_hip:
            inner = f"JOINT {side}HipCentre\n{{\nOFFSET {off(hip)}\nCHANNELS 3 {rot}\n"
            hip = [0.0, 0.0, 0.0]
        leg.append(
            f"JOINT {name}\n{{\nOFFSET {off(hip)}\nCHANNELS 3 {rot}\n{inner}"
            f"JOINT {side}Knee\n{{\nOFFSET {off([0, 0, -0.43])}\nCHANNELS 3 {rot}\n"
            f"JOINT {side}Ankle\n{{\nOFFSET {off([0, 0, -0.42])}\nCHANNELS 3 {rot}\n"
            f"JOINT {side}Toe\n{{\nOFFSET {off([0.14, 0, -0.06])}\nCHANNELS 3 {rot}\n"
            f"End Site\n{{\nOFFSET {off([0.05, 0, 0])}\n}}\n}}\n}}\n}}\n"
            + ("}\n" if rig.zero_offset_hip else "")
            + "}\n"
        )
    spine = f"JOINT Spine\n{{\nOFFSET {off([0, 0, 0.1])}\nCHANNELS 3 {rot}\nEnd Site\n{{\n"
    spine += f"OFFSET {off([0, 0, 0.3])}\n}}\n}}\n"
    zeros3 = np.zeros((time_s.size, 3))
    if with_root and rig.root_translates:
        # Root: translation (file frame) and no rotation; pelvis: rotation only.
        root_head = (
            f"ROOT {rig.root}\n{{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition {rot}\n"
        )
        pelvis_head = f"JOINT {rig.pelvis}\n{{\nOFFSET 0 0 0\nCHANNELS 3 {rot}\n"
        root_values = np.column_stack([(position @ C.T) * u, zeros3])
        pelvis_values = _euler(C @ pelvis_rotation @ C.T, rig.order)
    elif with_root:
        # Static root: a constant rotation from the body's Z-up frame to the file frame; the
        # pelvis carries translation and rotation in the Z-up frame.
        root_head = f"ROOT {rig.root}\n{{\nOFFSET 0 0 0\nCHANNELS 3 {rot}\n"
        pelvis_head = (
            f"JOINT {rig.pelvis}\n{{\nOFFSET 0 0 0\n"
            f"CHANNELS 6 Xposition Yposition Zposition {rot}\n"
        )
        root_values = np.tile(_euler(C, rig.order), (time_s.size, 1))
        pelvis_values = np.column_stack([position * u, _euler(pelvis_rotation, rig.order)])
    else:
        root_head = ""
        # The rest OFFSET does not move the pelvis: its position channels replace it.
        rest_offset = " ".join(str(v / rig.unit_m) for v in rig.root_offset)
        pelvis_head = (
            f"ROOT {rig.pelvis}\n{{\nOFFSET {rest_offset}\n"
            f"CHANNELS 6 Xposition Yposition Zposition {rot}\n"
        )
        root_values = np.zeros((time_s.size, 0))
        pelvis_values = np.column_stack(
            [(position @ C.T) * u, _euler(C @ pelvis_rotation @ C.T, rig.order)]
        )
    joints_per_leg = 5 if rig.zero_offset_hip else 4
    rest = np.zeros((time_s.size, 3 * (2 * joints_per_leg + 1)))
    values = np.column_stack([root_values, pelvis_values, rest])
    text = "HIERARCHY\n" + root_head + pelvis_head + "".join(leg) + spine + "}\n"
    if with_root:
        text += "}\n"
    text += f"MOTION\nFrames: {time_s.size}\nFrame Time: {1.0 / rig.rate_hz:.10f}\n"
    text += "\n".join(" ".join(f"{v:.9f}" for v in row) for row in values) + "\n"
    path.write_text(text)
    return path


RIGS = {
    "hips-root-y-up-cm-120hz": Rig("Hips", "LeftUpLeg", "RightUpLeg", Y_UP, 0.01, 120.0),
    "static-rotated-root-inch-30hz": Rig(
        "pelvis", "UpperLeg_L", "UpperLeg_R", Y_UP, 0.0254, 30.0, root="Root", order="XYZ"
    ),
    "translating-root-z-up-m-120hz": Rig(
        "Hips", "l_hip", "r_hip", Z_UP, 1.0, 120.0, root="Reference", root_translates=True
    ),
    "cmu-like-zero-offset-hips-cm-30hz": Rig(
        "Root", "LHipJoint", "RHipJoint", Y_UP, 0.01, 30.0, zero_offset_hip=True, order="ZYX"
    ),
    "opensim-names-z-up-inch-120hz": Rig(
        "pelvis", "thigh_l", "thigh_r", Z_UP, 0.0254, 120.0, root="ground", order="YXZ"
    ),
    "lefthip-m-30hz": Rig("Hips", "LeftHip", "RightHip", Y_UP, 1.0, 30.0),
    "rest-offset-root-cm-120hz": Rig(
        "Hips", "LeftUpLeg", "RightUpLeg", Y_UP, 0.01, 120.0, root_offset=(0.12, 0.95, -0.07)
    ),
}


@pytest.mark.parametrize("rig_name", sorted(RIGS))
def test_bvh_rigs_give_the_pelvis_path_back(tmp_path, rig_name):
    rig = RIGS[rig_name]
    path = write_bvh(tmp_path / f"{rig_name}.bvh", rig)
    loaded = load_trajectory(path, sample_rate_hz=200.0, smoothing_hz=0.0)
    x, y, heading, _, _ = pelvis_path(loaded.time_s)
    assert loaded.duration_s == pytest.approx(4.0)
    np.testing.assert_allclose(loaded.x_m, x, atol=2e-4)
    np.testing.assert_allclose(loaded.y_m, y, atol=2e-4)
    np.testing.assert_allclose(loaded.heading_rad, heading, atol=2e-4)
    unit_note = next(note for note in loaded.notes if "BVH length unit" in note)
    assert f"({rig.unit_m} m)" in unit_note
    assert not any("turned by pi" in note for note in loaded.notes)  # left and right read right


def test_bvh_unit_override_and_pelvis_override(tmp_path):
    rig = RIGS["hips-root-y-up-cm-120hz"]
    path = write_bvh(tmp_path / "walk.bvh", rig)
    # Read as millimetres, everything is ten times smaller: the override is obeyed.
    as_mm = load_trajectory(path, smoothing_hz=0.0, length_unit_m=0.001)
    x, _, _, _, _ = pelvis_path(as_mm.time_s)
    np.testing.assert_allclose(as_mm.x_m, 0.1 * x, atol=2e-5)
    assert not any("BVH length unit taken" in note for note in as_mm.notes)
    named = load_trajectory(path, smoothing_hz=0.0, pelvis_joint="Hips")
    np.testing.assert_allclose(named.x_m, pelvis_path(named.time_s)[0], atol=2e-4)
    with pytest.raises(TrajectoryFormatError, match=r"'Hipz' not in the file.*Hips"):
        load_trajectory(path, pelvis_joint="Hipz")
    with pytest.raises(TrajectoryFormatError, match="'Spine' has no left and right hip"):
        load_trajectory(path, pelvis_joint="Spine")


def test_bvh_legs_of_no_known_unit_ask_for_the_unit(tmp_path):
    rig = RIGS["translating-root-z-up-m-120hz"]
    # Legs 3 file units long in metres -> 0.85 m * 3.5: no unit makes that an adult leg.
    path = write_bvh(tmp_path / "odd.bvh", rig, leg_scale=3.5)
    with pytest.raises(TrajectoryFormatError, match=r"odd\.bvh: cannot tell .*--length-unit"):
        load_trajectory(path)
    assert load_trajectory(path, length_unit_m=1.0).duration_s == pytest.approx(4.0)


def test_bvh_without_recognisable_legs_names_the_flag(tmp_path):
    rig = Rig("Becken", "Bein_A", "Bein_B", Y_UP, 0.01, 30.0)
    path = write_bvh(tmp_path / "german.bvh", rig)
    with pytest.raises(TrajectoryFormatError, match="--pelvis-joint"):
        load_trajectory(path)


def test_cmu_file_pelvis_is_found_by_its_hips():
    """The shipped CMU file: the unit from the legs agrees with the CMU FAQ's unit."""
    cmu = Path(__file__).resolve().parents[1] / "datasets" / "walking" / "cmu_131" / "131_01.bvh"
    loaded = load_trajectory(cmu)
    note = next(n for n in loaded.notes if "BVH length unit" in n)
    # LeftHip->LeftKnee |(2.49329, -6.85026)| + LeftKnee->LeftAnkle |(2.36770, -6.50520)|.
    left = math.hypot(2.49329, -6.85026) + math.hypot(2.36770, -6.50520)
    right = math.hypot(-2.46559, -6.77417) + math.hypot(-2.38450, -6.55136)
    assert f"{0.5 * (left + right):.4g} file units" in note
    assert "CMU units" in note


@pytest.mark.parametrize(
    ("text", "metres"),
    [("m", 1.0), ("CM", 0.01), ("mm", 0.001), ("in", 0.0254), ("inch", 0.0254), ("0.3", 0.3)],
)
def test_parse_length_unit(text, metres):
    assert parse_length_unit(text) == metres


@pytest.mark.parametrize("text", ["furlong", "0", "-1", "nan", "inf"])
def test_parse_length_unit_refuses_nonsense(text):
    with pytest.raises(ValueError, match="length unit"):
        parse_length_unit(text)


# ---------------------------------------------------------------- plausibility (issue 14)


def _walk(rate_hz=100.0, duration_s=3.0):
    time_s = np.arange(int(duration_s * rate_hz) + 1) / rate_hz
    return time_s, 1.2 * time_s, 0.02 * np.sin(2 * np.pi * 0.9 * time_s), 0 * time_s


def test_a_coordinate_near_the_float_limit_is_refused_with_file_and_time():
    time_s, x, y, heading = _walk()
    x[150] = 1e308
    with pytest.raises(TrajectoryFormatError, match=r"walk\.csv: x = 1e\+308 m at t = 1\.5 s"):
        trajectory_from_samples("walk", time_s, x, y, heading, source="walk.csv")


def test_a_50_m_jump_in_one_sample_is_refused_with_file_and_time():
    time_s, x, y, heading = _walk()
    x[200:] += 50.0
    with pytest.raises(
        TrajectoryFormatError,
        match=r"walk\.csv: the pelvis moves 50\.01 m between t = 1\.99 s and t = 2 s",
    ):
        trajectory_from_samples("walk", time_s, x, y, heading, source="walk.csv")


def test_speed_limit_boundary():
    """Just under the limit is a warning; just over is an error (speed over 0.02 s spans)."""
    time_s = np.arange(301) / 100.0
    zeros = 0 * time_s
    under = trajectory_from_samples(
        "fast", time_s, 0.99 * MAX_PELVIS_SPEED_M_S * time_s, zeros, zeros
    )
    assert any("peak pelvis speed 9.9 m/s" in note for note in under.notes)
    with pytest.raises(TrajectoryFormatError, match="does not exceed 10 m/s"):
        trajectory_from_samples("fast", time_s, 1.01 * MAX_PELVIS_SPEED_M_S * time_s, zeros, zeros)
    walk = trajectory_from_samples("walk", *_walk())
    assert not any("peak pelvis speed" in note for note in walk.notes)


def _nominal_model(tmp_path: Path) -> Path:
    from mrba_tune.plant.robot import nominal_motor_model

    model = tmp_path / "model.yaml"
    nominal_motor_model().save(model)
    return model


def test_cli_refuses_an_implausible_trajectory_with_exit_3(tmp_path, capsys):
    from mrba_tune.cli import main

    time_s, x, y, heading = _walk()
    x[200:] += 50.0
    path = tmp_path / "jump.csv"
    lines = ["time,x,y,heading"] + [
        f"{t:.6f},{a:.6f},{b:.6f},{c:.6f}" for t, a, b, c in zip(time_s, x, y, heading, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "metrics.json"
    argv = ["simulate", "--model", str(_nominal_model(tmp_path)), "--trajectory", str(path)]
    code = main([*argv, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3
    assert len(err) == 1 and "jump.csv: the pelvis moves 50.01 m between t = 1.99 s" in err[0]
    assert not out.exists()


def test_cli_simulates_a_bvh_walk_end_to_end(tmp_path, capsys):
    """simulate on a BVH from a rig with a rotated static root, in inches, at 30 Hz."""
    import json

    from mrba_tune.cli import main

    rig = RIGS["static-rotated-root-inch-30hz"]
    walk = write_bvh(tmp_path / "walk.bvh", rig, duration_s=3.0)
    model = _nominal_model(tmp_path)
    out = tmp_path / "metrics.json"
    base = ["simulate", "--model", str(model), "--trajectory", str(walk), "--no-compare"]
    base += ["--start", "walking", "--observer-input", "measured"]
    assert main([*base, "--pelvis-joint", "pelvis", "--out", str(out)]) == 0
    (run,) = json.loads(out.read_text())["runs"]
    assert run["trajectory"] == "walk"
    assert run["duration_s"] == pytest.approx(3.0 + 1 / 200)  # 601 samples at 200 Hz
    # The chosen path: from (0, 0) to (3, 0.9) m, sway smoothed away by human_path_m.
    assert run["human_path_m"] == pytest.approx(math.hypot(3.0, 0.9), rel=0.01)
    capsys.readouterr()
    # Read as metres, the inch walk is 39 times too fast: refused, naming file and flag's cause.
    refused = tmp_path / "refused.json"
    assert main([*base, "--length-unit", "m", "--out", str(refused)]) == 3
    err = capsys.readouterr().err
    assert "walk.bvh: the pelvis moves" in err and "length unit" in err
    assert not refused.exists()
    # A bad flag value is a usage error.
    assert main([*base, "--length-unit", "furlong"]) == 2
    assert "length unit 'furlong'" in capsys.readouterr().err
    assert main([*base, "--pelvis-joint", "Pelvis"]) == 3
    assert "'Pelvis' not in the file" in capsys.readouterr().err


def test_study_walking_keys_become_flags(tmp_path):
    from mrba_tune.errors import ConfigError
    from mrba_tune.fileio import dump_yaml
    from mrba_tune.study.pipeline import load_study

    (tmp_path / "log.csv").write_text("time,voltage,velocity\n")
    (tmp_path / "walk.bvh").write_text("")
    study = {
        "name": "s",
        "drive": {"estimation": ["log.csv"], "validation": ["log.csv"]},
        "walking": {
            "training": ["walk.bvh"],
            "pelvis_joint": "pelvis",
            "pelvis_markers": ["LASI", "RASI", "SACR"],
            "length_unit": "in",
        },
    }
    path = tmp_path / "s.yaml"
    path.write_text(dump_yaml(study))
    flags = load_study(path).trajectory_flags
    assert flags == (
        "--pelvis-joint",
        "pelvis",
        "--pelvis-markers",
        "LASI,RASI,SACR",
        "--length-unit",
        "in",
    )
    study["walking"]["length_unit"] = "furlong"
    path.write_text(dump_yaml(study))
    with pytest.raises(ConfigError, match="walking.length_unit: length unit 'furlong'"):
        load_study(path)


def test_tune_passes_the_reading_flags_to_the_loader(tmp_path, capsys):
    """The flags reach the loader of tune's walks (refused at load, before any tuning)."""
    from mrba_tune.cli import main

    walk = write_bvh(tmp_path / "walk.bvh", RIGS["hips-root-y-up-cm-120hz"], duration_s=2.0)
    argv = ["tune", "--model", str(_nominal_model(tmp_path)), "--trajectory", str(walk)]
    argv += ["--out", str(tmp_path / "gains.yaml")]
    assert main([*argv, "--pelvis-joint", "Hipz"]) == 3
    assert "walk.bvh: pelvis joint 'Hipz' not in the file" in capsys.readouterr().err
    assert main([*argv, "--length-unit", "m"]) == 3  # centimetres read as metres: 100x too fast
    assert "walk.bvh: the pelvis moves" in capsys.readouterr().err
    assert not (tmp_path / "gains.yaml").exists()
