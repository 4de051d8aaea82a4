"""A seeded gait generator: long pelvis trajectories in the paper's walking modes.

The real trials are 1.7-10 s long; tuning and Table 1 need minutes of walking in the modes the
paper's subject walked: stepping in place, straight walking, turning, frequent direction changes,
accelerating and decelerating, side-steps.

Model (all in SI units). A base path is driven by three commands in the body frame, forward
speed ``u(t)`` [m/s], sideways speed ``s(t)`` [m/s] and yaw rate ``r(t)`` [rad/s], plus a gait
activity ``a(t)`` in [0, 1] (0 standing, 1 stepping). Each command is piecewise constant over
sub-segments and blended across every boundary by a quintic smoothstep (zero first and second
derivatives at its ends), so commands are C2 and positions C3: the pelvis acceleration is bounded
and continuous. On top of the base path the pelvis oscillates with the gait phase
``phi = 2 pi * integral of f_step``:

- step frequency ``f_step = cadence_base_hz + cadence_per_speed_hz_s_m * |(u, s)|``
  (1.45 + 0.35 v: 1.77 Hz at 0.9 m/s, 1.96 Hz at 1.47 m/s, as in the real trials);
- lateral sway ``a * sway_amplitude_m * sin(phi / 2)`` (one period a stride, half the step
  frequency);
- forward-speed ripple ``ripple_per_speed * u * sin(phi)`` at the step frequency (added as the
  position offset ``-ripple * u / (2 pi f_step) * cos(phi)``);
- pelvis yaw ``a * yaw_amplitude_rad * cos(phi / 2)`` at the stride frequency.

The modes and their random ranges (uniform, drawn once a mode from the seeded generator; the
alternating modes switch every 1.2-2.0 s, 1.5-2.5 s and 1.2-1.8 s, the last switch taking the rest):

======================  =====================================================================
stepping_in_place       u = s = r = 0, a = 1 (sway and yaw only)
straight                u in [0.9, 1.3] m/s
turning                 u in [0.6, 0.9] m/s, r = +/- [0.35, 0.6] rad/s, one way then back
direction_changes       u in [0.6, 0.9] m/s, r alternating +/- [0.8, 1.2] rad/s
accelerate_decelerate   u alternating between [1.1, 1.4] and [0.25, 0.45] m/s
side_steps              u = 0, s alternating +/- [0.15, 0.25] m/s, heading fixed
backward_steps          u alternating between -[0.2, 0.4] m/s and 0 (stepping in place), heading
                        fixed: a few steps backwards facing forward, as in balance training
======================  =====================================================================

``backward_steps`` is not in the default schedule (:data:`DEFAULT_MODES`, the paper's modes, so a
seed gives the same walk as before it was added); name it in ``modes``. Its backward stretches
last 1.5-2.5 s (three to five steps), each followed by 1.5-2.5 s of stepping in place.

The defaults are measured on the shipped real trials (``tests/test_gait.py`` compares them).
Every scenario starts at rest (one second standing) and ends in the last mode.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.data.trajectories import HumanTrajectory, detect_walking_onset
from mrba_tune.errors import ConfigError, closest_match, reject_unknown_keys

#: The paper's walking modes, in the order of the default scenario (it starts stepping in
#: place, as the paper's experiment did).
DEFAULT_MODES: tuple[str, ...] = (
    "stepping_in_place",
    "straight",
    "turning",
    "direction_changes",
    "accelerate_decelerate",
    "side_steps",
)
#: Every walking mode: the default ones and ``backward_steps`` (balance training).
MODES: tuple[str, ...] = (*DEFAULT_MODES, "backward_steps")
#: Backward walking speed range of ``backward_steps`` [m/s] (balance training: slow steps).
BACKWARD_SPEED_RANGE_M_S = (0.2, 0.4)

#: Shortest time a mode may be given [s] (a few strides and the blends around it).
MIN_MODE_DURATION_S = 3.0
#: Standing time at the start of every scenario [s].
LEAD_IN_S = 1.0


@dataclass(frozen=True)
class GaitParameters:
    """Pelvis-motion parameters of the generator (defaults measured on the real trials).

    Attributes
    ----------
    cadence_base_hz : float
        Step frequency at zero speed (stepping in place) [Hz].
    cadence_per_speed_hz_s_m : float
        Increase of the step frequency per unit walking speed [Hz / (m/s)].
    sway_amplitude_m : float
        Lateral pelvis sway amplitude [m].
    ripple_per_speed : float
        Forward-speed ripple amplitude as a fraction of the forward speed [-].
    yaw_amplitude_rad : float
        Pelvis yaw oscillation amplitude [rad].
    blend_s : float
        Duration of the quintic blend between sub-segments [s].
    """

    cadence_base_hz: float = 1.45
    cadence_per_speed_hz_s_m: float = 0.35
    sway_amplitude_m: float = 0.024
    ripple_per_speed: float = 0.135
    yaw_amplitude_rad: float = 0.075
    blend_s: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"gait parameter {name} = {value}: must be finite and >= 0")
        if self.blend_s <= 0:
            raise ConfigError(f"gait parameter blend_s = {self.blend_s}: must be > 0")
        if self.cadence_base_hz <= 0:
            raise ConfigError(
                f"gait parameter cadence_base_hz = {self.cadence_base_hz}: must be > 0"
            )


@dataclass(frozen=True)
class Segment:
    """A stretch of constant commands: body-frame speeds [m/s], yaw rate [rad/s], activity."""

    mode: str
    duration_s: float
    forward_m_s: float
    sideways_m_s: float
    yaw_rate_rad_s: float
    activity: float


def _mode_segments(
    mode: str, duration_s: float, rng: np.random.Generator, blend_s: float
) -> list[Segment]:
    """Sub-segments filling ``duration_s`` for one mode (random within documented ranges)."""

    def alternate(
        low_s: float, high_s: float, values: list[tuple[float, float, float]]
    ) -> list[Segment]:
        pieces: list[Segment] = []
        elapsed, index = 0.0, 0
        while duration_s - elapsed > 1e-9:
            length = float(rng.uniform(low_s, high_s))
            if duration_s - elapsed - length < max(blend_s, low_s):
                length = duration_s - elapsed
            u, s, r = values[index % len(values)]
            pieces.append(Segment(mode, length, u, s, r, 1.0))
            elapsed += length
            index += 1
        return pieces

    if mode == "stepping_in_place":
        return [Segment(mode, duration_s, 0.0, 0.0, 0.0, 1.0)]
    if mode == "straight":
        return [Segment(mode, duration_s, float(rng.uniform(0.9, 1.3)), 0.0, 0.0, 1.0)]
    if mode == "turning":
        speed = float(rng.uniform(0.6, 0.9))
        side = float(rng.choice([-1.0, 1.0]))
        rate = float(rng.uniform(0.35, 0.6))
        half = 0.5 * duration_s
        return [
            Segment(mode, half, speed, 0.0, side * rate, 1.0),
            Segment(mode, duration_s - half, speed, 0.0, -side * rate, 1.0),
        ]
    if mode == "direction_changes":
        speed = float(rng.uniform(0.6, 0.9))
        rate = float(rng.uniform(0.8, 1.2))
        side = float(rng.choice([-1.0, 1.0]))
        return alternate(1.2, 2.0, [(speed, 0.0, side * rate), (speed, 0.0, -side * rate)])
    if mode == "accelerate_decelerate":
        slow, fast = float(rng.uniform(0.25, 0.45)), float(rng.uniform(1.1, 1.4))
        return alternate(1.5, 2.5, [(fast, 0.0, 0.0), (slow, 0.0, 0.0)])
    if mode == "side_steps":
        sideways = float(rng.uniform(0.15, 0.25))
        side = float(rng.choice([-1.0, 1.0]))
        return alternate(1.2, 1.8, [(0.0, side * sideways, 0.0), (0.0, -side * sideways, 0.0)])
    if mode == "backward_steps":
        backward = float(rng.uniform(*BACKWARD_SPEED_RANGE_M_S))
        return alternate(1.5, 2.5, [(-backward, 0.0, 0.0), (0.0, 0.0, 0.0)])
    raise ConfigError(f"unknown walking mode '{mode}'{closest_match(mode, MODES)}; use {MODES}")


def _blended(
    time_s: NDArray[np.float64],
    boundaries_s: NDArray[np.float64],
    values: NDArray[np.float64],
    blend_s: float,
) -> NDArray[np.float64]:
    """Piecewise-constant ``values`` blended by quintic smoothsteps centred on the boundaries."""
    out = np.full_like(time_s, values[0])
    for boundary, step in zip(boundaries_s, np.diff(values), strict=True):
        if step != 0.0:
            out += step * _smoothstep((time_s - boundary) / blend_s + 0.5)
    return out


def _smoothstep(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quintic smoothstep 6z^5 - 15z^4 + 10z^3 on [0, 1]: C2 at both ends."""
    z = np.clip(z, 0.0, 1.0)
    return z * z * z * (z * (6.0 * z - 15.0) + 10.0)


def generate_scenario(
    modes: Sequence[str] | None = None,
    duration_s: float = 60.0,
    seed: int = 0,
    sample_rate_hz: float = 200.0,
    **gait_parameters: float,
) -> HumanTrajectory:
    """Generate a pelvis trajectory that walks through ``modes`` in order.

    Parameters
    ----------
    modes : sequence of str, optional
        Walking modes from :data:`MODES`, in order; default :data:`DEFAULT_MODES` (the paper's,
        starting stepping in place). A mode may repeat.
    duration_s : float
        Total duration [s], split equally between the modes (the first includes the
        :data:`LEAD_IN_S` standing start). Each mode gets at least :data:`MIN_MODE_DURATION_S`.
    seed : int
        Seed of the random choices (speeds, turn directions and rates, sub-segment lengths).
    sample_rate_hz : float
        Output rate [Hz].
    **gait_parameters : float
        Fields of :class:`GaitParameters` (unknown names are refused with the closest match).

    Returns
    -------
    HumanTrajectory
        Starting at the origin with heading 0; ``source`` holds the mode schedule.

    Examples
    --------
    >>> trajectory = generate_scenario(["stepping_in_place", "straight"], duration_s=8.0)
    >>> round(trajectory.duration_s, 3), trajectory.sample_rate_hz
    (8.0, 200.0)
    """
    reject_unknown_keys(gait_parameters, GaitParameters.__dataclass_fields__, "gait parameters")
    parameters = GaitParameters(**gait_parameters)
    chosen = list(DEFAULT_MODES if modes is None else modes)
    if not chosen:
        raise ConfigError(f"no walking modes given; use some of {MODES}")
    for mode in chosen:
        if mode not in MODES:
            raise ConfigError(
                f"unknown walking mode '{mode}'{closest_match(mode, MODES)}; use {MODES}"
            )
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ConfigError(f"sample rate {sample_rate_hz} Hz: must be > 0")
    per_mode_s = (duration_s - LEAD_IN_S) / len(chosen) if math.isfinite(duration_s) else 0.0
    if per_mode_s < MIN_MODE_DURATION_S:
        raise ConfigError(
            f"duration {duration_s} s is too short for {len(chosen)} mode(s): give at least "
            f"{LEAD_IN_S + MIN_MODE_DURATION_S * len(chosen):g} s (--duration), or fewer modes "
            "(--modes)"
        )
    if parameters.blend_s > 0.5 * MIN_MODE_DURATION_S:
        raise ConfigError(
            f"gait parameter blend_s = {parameters.blend_s}: must be <= "
            f"{0.5 * MIN_MODE_DURATION_S} s"
        )
    rng = np.random.default_rng(seed)
    segments = [Segment("standing", LEAD_IN_S, 0.0, 0.0, 0.0, 0.0)]
    for mode in chosen:
        segments.extend(_mode_segments(mode, per_mode_s, rng, parameters.blend_s))
    return render_segments(
        segments,
        sample_rate_hz,
        name=f"scenario_seed{seed}",
        description=f"generate_scenario(seed={seed}, modes={chosen})",
        **asdict(parameters),
    )


def _integral(
    values: NDArray[np.float64], time_s: NDArray[np.float64], initial: float
) -> NDArray[np.float64]:
    """Running integral by Simpson's rule (4th order: the result hardly depends on the rate)."""
    from scipy.integrate import cumulative_simpson

    return np.asarray(cumulative_simpson(values, x=time_s, initial=initial), dtype=float)


def render_segments(
    segments: Sequence[Segment],
    sample_rate_hz: float = 200.0,
    name: str = "segments",
    description: str = "render_segments",
    **gait_parameters: float,
) -> HumanTrajectory:
    """Integrate the blended commands of ``segments`` and add the gait oscillations.

    Parameters
    ----------
    segments : sequence of Segment
        Consecutive stretches of constant commands (each at least ``blend_s`` long).
    sample_rate_hz : float
        Output rate [Hz].
    name, description : str
        Name of the trajectory and the text that starts its ``source``.
    **gait_parameters : float
        Fields of :class:`GaitParameters`.

    Returns
    -------
    HumanTrajectory
        Starting at the origin with heading 0.
    """
    reject_unknown_keys(gait_parameters, GaitParameters.__dataclass_fields__, "gait parameters")
    parameters = GaitParameters(**gait_parameters)
    if not segments:
        raise ConfigError("no segments to render")
    for segment in segments:
        if not (math.isfinite(segment.duration_s) and segment.duration_s >= parameters.blend_s):
            raise ConfigError(
                f"segment {segment}: duration must be at least blend_s = {parameters.blend_s} s"
            )

    total_s = float(sum(segment.duration_s for segment in segments))
    count = int(round(total_s * sample_rate_hz)) + 1
    time_s = np.arange(count) / sample_rate_hz
    boundaries = np.cumsum([segment.duration_s for segment in segments])[:-1]

    def channel(name: str) -> NDArray[np.float64]:
        values = np.array([getattr(segment, name) for segment in segments], dtype=float)
        return _blended(time_s, boundaries, values, parameters.blend_s)

    forward = channel("forward_m_s")
    sideways = channel("sideways_m_s")
    yaw_rate = channel("yaw_rate_rad_s")
    activity = channel("activity")
    base_heading = _integral(yaw_rate, time_s, initial=0.0)
    cos_h, sin_h = np.cos(base_heading), np.sin(base_heading)
    base_x = _integral(cos_h * forward - sin_h * sideways, time_s, initial=0.0)
    base_y = _integral(sin_h * forward + cos_h * sideways, time_s, initial=0.0)
    step_hz = parameters.cadence_base_hz + parameters.cadence_per_speed_hz_s_m * np.hypot(
        forward, sideways
    )
    phase = 2.0 * np.pi * _integral(step_hz, time_s, initial=0.0)
    sway = activity * parameters.sway_amplitude_m * np.sin(0.5 * phase)
    surge = -parameters.ripple_per_speed * forward / (2.0 * np.pi * step_hz) * np.cos(phase)
    x = base_x + cos_h * surge - sin_h * sway
    y = base_y + sin_h * surge + cos_h * sway
    heading = base_heading + activity * parameters.yaw_amplitude_rad * np.cos(0.5 * phase)
    schedule: list[list[Any]] = []
    start = 0.0
    for segment in segments:
        if schedule and schedule[-1][0] == segment.mode:
            schedule[-1][2] = start + segment.duration_s
        else:
            schedule.append([segment.mode, start, start + segment.duration_s])
        start += segment.duration_s
    schedule_text = "; ".join(f"{m} {a:.2f}-{b:.2f} s" for m, a, b in schedule)
    settings = ", ".join(f"{k}={v:g}" for k, v in asdict(parameters).items())
    source = f"mrba_tune.data.gait.{description} [{settings}]: {schedule_text}"
    return HumanTrajectory(
        name=name,
        time_s=time_s,
        x_m=x,
        y_m=y,
        heading_rad=heading,
        sample_rate_hz=float(sample_rate_hz),
        walking_onset_s=detect_walking_onset(time_s, x, y, sample_rate_hz),
        source=source,
    )
