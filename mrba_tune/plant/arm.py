"""The passive 3-DoF parallel arm: geometry, forward and inverse kinematics, encoder quantisation
and travel limits.

Geometry (paper, section 2.1; robot frame O^R X^R Y^R, X^R forward)::

    left joint  J_L = (0, +D/2)          left slider  S_L = J_L + d_L (cos theta_L, sin theta_L)
    right joint J_R = (0, -D/2)          right slider S_R = J_R + d_R (cos theta_R, sin theta_R)

The HRI centre P (the pelvis) is the midpoint of the two slider points; its orientation theta
follows the line joining them: ``S_L - S_R = W (-sin theta, cos theta)`` with W the belt width, so
theta = 0 when the user faces along X^R. The four encoders (d_L, d_R, theta_L, theta_R)
over-determine the 3-DoF pose; the consistency residual ``|S_L - S_R| - W`` is zero for a healthy
arm and flags a faulty sensor when it exceeds a threshold. To first order it is the relative
displacement of the slider points projected on the belt line: an angle error moves a slider
across its arm and shows strongly, a slider-distance error moves it along its arm (nearly along
X^R) and shows only through the arm's inclination (about 0.23 of the error at the set-point).

Arrays: encoders are ``(..., 4)`` in the order (d_L, d_R, theta_L, theta_R) [m, m, rad, rad];
poses are ``(..., 3)`` in the order (x, y, theta) [m, m, rad]. Every function broadcasts over the
leading axes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError, reject_unknown_keys

Array = NDArray[np.float64]

ENCODER_NAMES = ("d_L", "d_R", "theta_L", "theta_R")


@dataclass(frozen=True)
class ArmGeometry:
    """Geometry, travel limits and encoder resolutions of the arm. SI units.

    Defaults: joints 0.60 m apart, belt width 0.36 m between the slider points. At the paper's
    set-point (x_d, y_d) = (0.5, 0), theta = 0 this puts both sliders at d = 0.514 m and
    theta_L = -theta_R = -0.237 rad, in the middle of their travel (0.25-0.85 m, +/- 1.1 rad).
    The slider distance is read by a 4096-count rotary encoder on a 10 mm pulley
    (15.3 um a count); the arm angles by 4096-count absolute rotary encoders (1.53 mrad a count,
    0.8 mm at the slider).
    """

    joint_spacing_m: float = 0.60
    belt_width_m: float = 0.36
    min_slider_m: float = 0.25
    max_slider_m: float = 0.85
    min_angle_rad: float = -1.1
    max_angle_rad: float = 1.1
    slider_resolution_m: float = 2.0 * math.pi * 0.010 / 4096
    angle_resolution_rad: float = 2.0 * math.pi / 4096
    # |S_L - S_R| - W above this flags a faulty sensor: a few counts of honest quantisation stay
    # below it (with the defaults at most half an angle count at each slider: 0.8 mm at the
    # set-point, 1.3 mm at full extension).
    residual_threshold_m: float = 0.005

    def __post_init__(self) -> None:
        values = asdict(self)
        for name, value in values.items():
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"arm geometry: {name} must be a finite number, found {value!r}")
        positive = (
            "joint_spacing_m",
            "belt_width_m",
            "slider_resolution_m",
            "angle_resolution_rad",
            "residual_threshold_m",
        )
        for name in positive:
            if values[name] <= 0:
                raise ConfigError(f"arm geometry: {name} must be > 0, found {values[name]}")
        if not 0 <= self.min_slider_m < self.max_slider_m:
            raise ConfigError(
                "arm geometry: need 0 <= min_slider_m < max_slider_m, found "
                f"{self.min_slider_m}, {self.max_slider_m}"
            )
        if not -math.pi / 2 < self.min_angle_rad < self.max_angle_rad < math.pi / 2:
            raise ConfigError(
                "arm geometry: need -pi/2 < min_angle_rad < max_angle_rad < pi/2, found "
                f"{self.min_angle_rad}, {self.max_angle_rad}"
            )

    @property
    def encoder_resolution(self) -> Array:
        """Resolution of the four encoders, shape (4,) [m, m, rad, rad]."""
        s, a = self.slider_resolution_m, self.angle_resolution_rad
        return np.array([s, s, a, a])

    @property
    def lower_limits(self) -> Array:
        """Lower travel limits of the four encoders, shape (4,)."""
        return np.array(
            [self.min_slider_m, self.min_slider_m, self.min_angle_rad, self.min_angle_rad]
        )

    @property
    def upper_limits(self) -> Array:
        """Upper travel limits of the four encoders, shape (4,)."""
        return np.array(
            [self.max_slider_m, self.max_slider_m, self.max_angle_rad, self.max_angle_rad]
        )

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any, where: str = "arm geometry") -> ArmGeometry:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping, found {data!r}")
        names = tuple(asdict(cls()).keys())
        reject_unknown_keys(data, names, where)
        try:
            return cls(**{k: float(v) for k, v in data.items()})
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: every value must be a number") from None


@dataclass(frozen=True)
class ArmReading:
    """Forward kinematics of one or many encoder readings.

    Attributes
    ----------
    pose : (..., 3) array
        Measured (x, y, theta) of the HRI centre in the robot frame [m, m, rad].
    residual_m : (...) array
        Consistency residual ``|S_L - S_R| - W`` [m].
    faulty : (...) bool array
        True where ``|residual_m|`` exceeds the geometry's threshold.
    """

    pose: Array
    residual_m: Array
    faulty: NDArray[np.bool_]


def slider_points(encoders: Array, geometry: ArmGeometry) -> tuple[Array, Array]:
    """Slider points (S_L, S_R), each of shape (..., 2) [m], from encoders (..., 4)."""
    enc = np.asarray(encoders, dtype=float)
    d_left, d_right, th_left, th_right = (enc[..., i] for i in range(4))
    half = 0.5 * geometry.joint_spacing_m
    left = np.stack([d_left * np.cos(th_left), half + d_left * np.sin(th_left)], axis=-1)
    right = np.stack([d_right * np.cos(th_right), -half + d_right * np.sin(th_right)], axis=-1)
    return left, right


def forward_kinematics(encoders: Array, geometry: ArmGeometry) -> ArmReading:
    """Pose of the HRI centre in the robot frame from the four arm encoders.

    Parameters
    ----------
    encoders : (..., 4) array
        (d_L, d_R, theta_L, theta_R) [m, m, rad, rad].
    geometry : ArmGeometry

    Returns
    -------
    ArmReading
        Pose (..., 3), consistency residual (...) and the faulty-sensor flag (...).
    """
    left, right = slider_points(encoders, geometry)
    centre = 0.5 * (left + right)
    chord = left - right
    theta = np.arctan2(-chord[..., 0], chord[..., 1])
    residual = np.hypot(chord[..., 0], chord[..., 1]) - geometry.belt_width_m
    pose = np.concatenate([centre, theta[..., None]], axis=-1)
    return ArmReading(pose, residual, np.abs(residual) > geometry.residual_threshold_m)


def inverse_kinematics(pose: Array, geometry: ArmGeometry) -> Array:
    """The four encoder values that place the HRI centre at ``pose``.

    Parameters
    ----------
    pose : (..., 3) array
        (x, y, theta) in the robot frame [m, m, rad]; the slider points must lie ahead of the
        joints (positive x), which the arm's mechanics guarantee.

    Returns
    -------
    (..., 4) array
        (d_L, d_R, theta_L, theta_R) [m, m, rad, rad], not clipped to the travel limits.
    """
    p = np.asarray(pose, dtype=float)
    x, y, theta = p[..., 0], p[..., 1], p[..., 2]
    half_belt = 0.5 * geometry.belt_width_m
    half_joint = 0.5 * geometry.joint_spacing_m
    offset_x, offset_y = -half_belt * np.sin(theta), half_belt * np.cos(theta)
    left_x, left_y = x + offset_x, y + offset_y - half_joint
    right_x, right_y = x - offset_x, y - offset_y + half_joint
    # A pose near the float range (a corrupt reading) gives an infinite slider length rather than
    # an overflow warning: the callers' travel and workspace checks refuse it.
    with np.errstate(over="ignore"):
        return np.stack(
            [
                np.hypot(left_x, left_y),
                np.hypot(right_x, right_y),
                np.arctan2(left_y, left_x),
                np.arctan2(right_y, right_x),
            ],
            axis=-1,
        )


def quantise(encoders: Array, geometry: ArmGeometry) -> Array:
    """Encoder values rounded to whole counts (absolute encoders), shape (..., 4)."""
    resolution = geometry.encoder_resolution
    return np.round(np.asarray(encoders, dtype=float) / resolution) * resolution


def travel_limit_violation(encoders: Array, geometry: ArmGeometry) -> NDArray[np.bool_]:
    """True where any of the four encoders lies outside its travel limits, shape (...)."""
    enc = np.asarray(encoders, dtype=float)
    outside = (enc < geometry.lower_limits) | (enc > geometry.upper_limits)
    return np.asarray(np.any(outside, axis=-1))


def clip_to_travel(encoders: Array, geometry: ArmGeometry) -> Array:
    """Encoder values held at the mechanical stops, shape (..., 4)."""
    return np.clip(np.asarray(encoders, dtype=float), geometry.lower_limits, geometry.upper_limits)


def measure(
    pose: Array, geometry: ArmGeometry, *, quantised: bool = True
) -> tuple[ArmReading, NDArray[np.bool_]]:
    """What the arm reports for a true pose: IK, stops, quantisation, then FK.

    Parameters
    ----------
    pose : (..., 3) array
        True (x, y, theta) of the pelvis in the robot frame.
    quantised : bool
        Round the encoders to whole counts (False: ideal encoders).

    Returns
    -------
    reading : ArmReading
        The measured pose, residual and faulty flag.
    at_limit : (...) bool array
        True where the true pose needs an encoder beyond its travel limits (a travel-limit event;
        the reading is then that of the arm held at its stop).
    """
    encoders = inverse_kinematics(pose, geometry)
    at_limit = travel_limit_violation(encoders, geometry)
    held = clip_to_travel(encoders, geometry)
    if quantised:
        held = quantise(held, geometry)
    return forward_kinematics(held, geometry), at_limit


def in_workspace(pose: Array, geometry: ArmGeometry) -> NDArray[np.bool_]:
    """True where ``pose`` (..., 3) is reachable: slider points ahead of the joints and every
    encoder within its travel limits."""
    p = np.asarray(pose, dtype=float)
    encoders = inverse_kinematics(p, geometry)
    ahead = np.all(np.abs(encoders[..., 2:]) < math.pi / 2, axis=-1)
    return np.asarray(ahead & ~travel_limit_violation(encoders, geometry))
