"""Arm kinematics: hand-computed poses, FK(IK) round trips, the faulty-sensor residual, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.errors import ConfigError
from mrba_tune.plant.arm import (
    ArmGeometry,
    clip_to_travel,
    forward_kinematics,
    in_workspace,
    inverse_kinematics,
    measure,
    quantise,
    slider_points,
    travel_limit_violation,
)

ARM = ArmGeometry()


def test_setpoint_pose_by_hand() -> None:
    # Set-point (0.5, 0, 0): sliders at (0.5, +-0.18), joints at (0, +-0.3).
    d = math.hypot(0.5, 0.12)
    angle = math.atan2(0.12, 0.5)
    reading = forward_kinematics(np.array([d, d, -angle, angle]), ARM)
    np.testing.assert_allclose(reading.pose, [0.5, 0.0, 0.0], atol=1e-15)
    assert abs(float(reading.residual_m)) < 1e-15
    assert not bool(reading.faulty)
    np.testing.assert_allclose(
        inverse_kinematics(np.array([0.5, 0.0, 0.0]), ARM), [d, d, -angle, angle]
    )


def test_rotated_pose_by_hand() -> None:
    # theta = 0.3: the chord S_L - S_R is W (-sin 0.3, cos 0.3) around P = (0.55, 0.05).
    encoders = inverse_kinematics(np.array([0.55, 0.05, 0.3]), ARM)
    left, right = slider_points(encoders, ARM)
    np.testing.assert_allclose(left, [0.55 - 0.18 * math.sin(0.3), 0.05 + 0.18 * math.cos(0.3)])
    np.testing.assert_allclose(right, [0.55 + 0.18 * math.sin(0.3), 0.05 - 0.18 * math.cos(0.3)])
    # slider distance measured from the joint at (0, 0.3)
    assert encoders[0] == pytest.approx(math.hypot(left[0], left[1] - 0.3))


poses = st.tuples(st.floats(0.35, 0.7), st.floats(-0.15, 0.15), st.floats(-0.6, 0.6)).map(np.array)


@settings(max_examples=60, deadline=None)
@given(poses)
def test_forward_inverts_inverse(pose: np.ndarray) -> None:
    reading = forward_kinematics(inverse_kinematics(pose, ARM), ARM)
    np.testing.assert_allclose(reading.pose, pose, atol=1e-12)
    assert abs(float(reading.residual_m)) < 1e-12


@settings(max_examples=30, deadline=None)
@given(poses)
def test_quantised_reading_is_close_and_not_faulty(pose: np.ndarray) -> None:
    encoders = inverse_kinematics(pose, ARM)
    counts = quantise(encoders, ARM) / ARM.encoder_resolution
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.all(np.abs(quantise(encoders, ARM) - encoders) <= ARM.encoder_resolution / 2 + 1e-15)
    reading = forward_kinematics(quantise(encoders, ARM), ARM)
    # one angle count at the slider is 0.8 mm
    assert np.max(np.abs(reading.pose[:2] - pose[:2])) < 2e-3
    assert not bool(reading.faulty)


def test_vectorised_over_leading_axes() -> None:
    pose = np.array([[[0.5, 0.0, 0.0], [0.6, 0.1, 0.2]], [[0.45, -0.1, -0.3], [0.5, 0.05, 0.1]]])
    encoders = inverse_kinematics(pose, ARM)
    assert encoders.shape == (2, 2, 4)
    reading = forward_kinematics(encoders, ARM)
    assert reading.pose.shape == (2, 2, 3) and reading.residual_m.shape == (2, 2)
    np.testing.assert_allclose(reading.pose, pose, atol=1e-12)
    np.testing.assert_allclose(forward_kinematics(encoders[1, 0], ARM).pose, pose[1, 0], atol=1e-12)


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_residual_flags_a_corrupted_encoder(index: int) -> None:
    pose = np.array([0.5, 0.0, 0.0])
    encoders = inverse_kinematics(pose, ARM)
    error = 0.10 if index < 2 else 0.08  # 10 cm slider or 4.6 deg angle error
    corrupted = encoders.copy()
    corrupted[index] += error
    reading = forward_kinematics(corrupted, ARM)
    assert abs(float(reading.residual_m)) > ARM.residual_threshold_m
    assert bool(reading.faulty)
    # To first order the residual is the slider displacement projected on the belt line.
    small = encoders.copy()
    small[index] += 1e-6
    left, right = slider_points(encoders, ARM)
    chord = (left - right) / ARM.belt_width_m
    moved_left, moved_right = slider_points(small, ARM)
    displacement = (moved_left - left) - (moved_right - right)
    assert float(forward_kinematics(small, ARM).residual_m) == pytest.approx(
        float(displacement @ chord), rel=1e-4
    )
    # a 2 mm / 2 mrad corruption stays within the threshold
    slight = encoders.copy()
    slight[index] += 0.002
    assert not bool(forward_kinematics(slight, ARM).faulty)


def test_travel_limits_and_stops() -> None:
    inside = inverse_kinematics(np.array([0.5, 0.0, 0.0]), ARM)
    too_far = inverse_kinematics(np.array([1.2, 0.0, 0.0]), ARM)
    assert not bool(travel_limit_violation(inside, ARM))
    assert bool(travel_limit_violation(too_far, ARM))
    held = clip_to_travel(too_far, ARM)
    assert held[0] == ARM.max_slider_m and held[1] == ARM.max_slider_m
    reading, at_limit = measure(np.array([[1.2, 0.0, 0.0], [0.5, 0.0, 0.0]]), ARM)
    assert at_limit.tolist() == [True, False]
    assert reading.pose[0, 0] < 1.2  # the arm reads its stop, not the person
    assert in_workspace(
        np.array([[0.5, 0.0, 0.0], [1.2, 0.0, 0.0], [-0.3, 0.0, 0.0]]), ARM
    ).tolist() == [
        True,
        False,
        False,
    ]


def test_boundary_of_slider_travel() -> None:
    at_max = np.array([ARM.max_slider_m, 0.5, 0.0, 0.0])
    assert not bool(travel_limit_violation(at_max, ARM))
    assert bool(travel_limit_violation(at_max + np.array([1e-9, 0, 0, 0]), ARM))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"joint_spacing_m": 0.0}, "joint_spacing_m must be > 0"),
        ({"belt_width_m": -0.1}, "belt_width_m must be > 0"),
        ({"slider_resolution_m": float("nan")}, "finite"),
        ({"min_slider_m": 0.9}, "min_slider_m < max_slider_m"),
        ({"max_angle_rad": 2.0}, "pi/2"),
    ],
)
def test_geometry_validation(changes: dict[str, float], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ArmGeometry(**changes)


def test_geometry_dict_round_trip_and_unknown_key() -> None:
    geometry = ArmGeometry(joint_spacing_m=0.55)
    assert ArmGeometry.from_dict(geometry.to_dict()) == geometry
    with pytest.raises(ConfigError, match="did you mean 'belt_width_m'"):
        ArmGeometry.from_dict({"belt_widht_m": 0.3})
