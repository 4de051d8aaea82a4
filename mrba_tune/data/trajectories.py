"""Human pelvis trajectories: reading motion capture, resampling, walking onset and gait features.

A :class:`HumanTrajectory` is the pelvis of the user in the WORLD frame (x, y in metres, heading in
radians, unwrapped), sampled uniformly at the controller rate from ``time_s = 0``. It drives the
closed loop (the robot follows it) and is what the paper's Table 1 is measured on.

Readers, chosen by file extension from one registry (:data:`TRAJECTORY_READERS`, used by
:func:`load_trajectory` and the study's file check; a new format is one read function and one
:class:`TrajectoryReader` entry in ``_READERS``); every reader ends with the same
plausibility check (:func:`check_plausible_motion`: no coordinate beyond 10 km, no pelvis faster
than 10 m/s, a warning above 3 m/s):

- ``.csv``: the project's own format (``time`` [s], ``x`` [m], ``y`` [m], ``heading`` [rad]).
- ``.c3d`` (ezc3d): pelvis = centroid of the four waist markers (Qualisys ``L_IAS R_IAS L_IPS
  R_IPS``, Vicon ``LASI RASI LPSI RPSI`` or OpenSim ``L.ASIS R.ASIS L.PSIS R.PSIS`` by default,
  and the other sets in :data:`DEFAULT_MARKER_SETS`), names compared without a ``Subject:``
  prefix, case or separators (``Subject1:LASI``, ``l_asis``); the unit from ``POINT:UNITS``.
- ``.trc`` (OpenSim): the same marker sets, the unit from the header's ``Units`` (mm, cm, m; mm
  when absent, said in the notes); a three-marker pelvis (two ASIS and one sacral marker)
  is accepted and the centroid is then the midpoint of the ASIS midpoint and the sacral marker,
  which is where the four-marker centroid lies when the sacral marker sits between the PSIS.
- ``.bvh``: forward kinematics of the skeleton. The pelvis is the joint closest to the root whose
  children are a left and a right hip or upper-leg joint (``Hips``/``pelvis``/``Root`` over
  ``LeftUpLeg``, ``LHipJoint``, ``thigh_l``, ``UpperLeg_L``, ``l_hip``, ``LeftHip`` ...; or
  ``pelvis_joint``), so a static root above it is handled; its world position is the path, taken
  from whichever joints carry translation (position channels replace the OFFSET, the rest
  translation). The heading is the line between the two hip centres. The up axis is the one the
  legs hang along; the length unit is the one that makes thigh + shank an adult's leg
  (:data:`LEG_LENGTH_RANGE_M`), or ``length_unit_m``. A frame time written rounded
  (``.0083333``) is read as the whole rate it means (120 Hz).

Conventions, the same for every reader:

- The up axis of marker files is the normal of the plane of the waist markers (forward x left),
  so Z-up (C3D labs) and Y-up (OpenSim) files are both handled without a setting. The horizontal
  world frame is right-handed about that up axis; for Z-up it is (X, Y), for Y-up (X, -Z).
- Heading is the direction perpendicular to the right-to-left marker line, pointing forward
  (anterior), so walking along +x with the pelvis square gives heading 0.
- Heading as recorded or repaired (``heading``, :data:`HEADING_MODES`). A person may walk
  backwards, so a heading that points against the direction of travel is not by itself an
  error. With ``heading="auto"`` (the default) the heading a file gives is kept whenever the
  file names the pelvis's left and right sides unambiguously: a BVH skeleton's left and right
  hips (the reader needs them to find the pelvis) unless its feet (ankle to toe, when the leg
  has such a segment) point against the front those names give; C3D/TRC waist markers whose
  left/right labels agree with their front/back labels (the left-to-right line turned to the
  front points within 60 degrees of the posterior-to-anterior line, on the median frame); a
  CSV's own ``heading`` column. Only where labels are missing (markers named without a side) or
  ambiguous (left/right contradicting front/back or the feet, as when one pair is swapped) is
  the heading checked against the direction of travel while walking and, if it points
  backwards on average, turned by pi.
  ``heading="repair"`` allows that turn for every file (the behaviour before backward walking
  was recognised), ``heading="as-recorded"`` never turns. A note says what was decided and why
  whenever the heading points against the travel direction.
- Short marker gaps (up to ``max_gap_s``) are filled by PCHIP interpolation per marker; longer
  gaps are refused. Frames missing a marker at the start or end of a recording are trimmed.
- Resampling to the controller rate is phase-free: optional zero-phase low-pass smoothing
  (forward-backward Butterworth) at the recording rate, then cubic-spline interpolation.

Start (:func:`detect_start`): a walk whose pelvis moves faster than ``START_SPEED_M_S`` (0.3 m/s)
on average over its first ``START_WINDOW_S`` (1 s) begins mid-stride (``walking``), else at rest.

Walking onset (:func:`detect_walking_onset`): the pelvis speed after a centred moving average
over one stride (``ONSET_WINDOW_S``) first exceeds ``ONSET_SPEED_M_S`` for at least
``ONSET_MIN_DURATION_S``. The centred window averages the lateral sway of stepping in place to
nearly zero; a walking start is found at most half a window early.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import TrajectoryFormatError
from mrba_tune.fileio import atomic_open

#: Shortest trajectory accepted [s].
MIN_DURATION_S = 1.0
#: Walking-onset rule: centred moving-average window [s], speed threshold [m/s], minimum time [s].
ONSET_WINDOW_S = 1.0
ONSET_SPEED_M_S = 0.2
ONSET_MIN_DURATION_S = 0.5
#: Default zero-phase smoothing of marker data before resampling [Hz] (None: no smoothing).
MARKER_SMOOTHING_HZ = 10.0
#: Zero-phase low-pass cut-off of the position before measuring the path length [Hz].
PATH_SMOOTHING_HZ = 0.5
#: CMU motion-capture BVH length unit in metres ((1/0.45) * 2.54 / 100, CMU FAQ).
CMU_UNIT_M = 0.056444

#: Default waist marker sets, tried in this order: (left anterior, right anterior, left posterior,
#: right posterior). A three-name set is (left anterior, right anterior, sacral).
DEFAULT_MARKER_SETS: tuple[tuple[str, ...], ...] = (
    ("L_IAS", "R_IAS", "L_IPS", "R_IPS"),  # Qualisys (the paper's set-up)
    ("LASI", "RASI", "LPSI", "RPSI"),  # Vicon Plug-in Gait / CGM
    ("L.ASIS", "R.ASIS", "L.PSIS", "R.PSIS"),  # OpenSim examples
    ("L.ASIS", "R.ASIS", "V.Sacral"),  # OpenSim gait2354 example (no PSIS markers)
    ("LASI", "RASI", "SACR"),  # Plug-in Gait with a sacral marker
    ("L_ASIS", "R_ASIS", "L_PSIS", "R_PSIS"),  # Qualisys sports/gait sets, CAST, OpenSim models
    ("LeftASIS", "RightASIS", "LeftPSIS", "RightPSIS"),
    ("WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack"),  # Qualisys animation set
    ("LFWT", "RFWT", "LBWT", "RBWT"),  # Vicon/CMU full-body (front and back waist)
    ("L_ASIS", "R_ASIS", "SACR"),
    ("LASI", "RASI", "SACRUM"),
)

#: How :func:`load_trajectory` treats a heading that points against the walking direction
#: (module docstring): ``auto`` turns it by pi only when the file's left/right labels are
#: missing or ambiguous, ``as-recorded`` never turns it, ``repair`` always may.
HEADING_MODES: tuple[str, ...] = ("auto", "as-recorded", "repair")
#: Left/right labels agree with front/back labels when the median cosine between the two
#: heading estimates is above this (60 degrees).
LABEL_AGREEMENT_COS = 0.5

_LENGTH_UNITS_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "in": 0.0254, "inch": 0.0254}


@dataclass(frozen=True)
class HumanTrajectory:
    """Pelvis of the user in the world frame, sampled uniformly.

    Attributes
    ----------
    name : str
        Short name (file stem or scenario name).
    time_s : ndarray, shape (N,)
        Sample times [s], starting at 0, uniform at ``sample_rate_hz``.
    x_m, y_m : ndarray, shape (N,)
        Pelvis position in the world frame [m].
    heading_rad : ndarray, shape (N,)
        Pelvis heading in the world frame [rad], unwrapped (continuous).
    sample_rate_hz : float
        Sample rate [Hz].
    walking_onset_s : float
        Time the user starts walking [s]; Table 1 counts errors after it.
    source : str
        File path or generator description.
    notes : tuple of str
        What the loader decided on the user's behalf (trimmed frames, flipped heading, ...).
    """

    name: str
    time_s: NDArray[np.float64]
    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    heading_rad: NDArray[np.float64]
    sample_rate_hz: float
    walking_onset_s: float
    source: str = ""
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        n = len(self.time_s)
        for label in ("x_m", "y_m", "heading_rad"):
            if len(getattr(self, label)) != n:
                raise ValueError(
                    f"HumanTrajectory {self.name!r}: {label} has {len(getattr(self, label))} "
                    f"samples, time_s has {n}"
                )

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.time_s[-1] - self.time_s[0])

    def walking_mask(self) -> NDArray[np.bool_]:
        """Samples at or after the walking onset, shape (N,) (the ones Table 1 counts)."""
        return np.asarray(self.time_s >= self.walking_onset_s)

    def positions_m(self) -> NDArray[np.float64]:
        """Pelvis position, shape (N, 2) [m]."""
        return np.column_stack([self.x_m, self.y_m])

    def velocity_m_s(self) -> NDArray[np.float64]:
        """World-frame pelvis velocity, shape (N, 2) [m/s].

        Central differences (second order, one-sided second order at the ends): zero phase, so
        this is the "true" human velocity the observer is compared with.
        """
        h = 1.0 / self.sample_rate_hz
        return np.column_stack(
            [np.gradient(self.x_m, h, edge_order=2), np.gradient(self.y_m, h, edge_order=2)]
        )

    def yaw_rate_rad_s(self) -> NDArray[np.float64]:
        """Heading rate, shape (N,) [rad/s] (central differences)."""
        return np.gradient(self.heading_rad, 1.0 / self.sample_rate_hz, edge_order=2)

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dictionary (lists of floats), inverse of :meth:`from_dict`."""
        return {
            "name": self.name,
            "time_s": self.time_s.tolist(),
            "x_m": self.x_m.tolist(),
            "y_m": self.y_m.tolist(),
            "heading_rad": self.heading_rad.tolist(),
            "sample_rate_hz": float(self.sample_rate_hz),
            "walking_onset_s": float(self.walking_onset_s),
            "source": self.source,
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HumanTrajectory:
        """Rebuild a trajectory written by :meth:`to_dict`."""
        return cls(
            name=str(data["name"]),
            time_s=np.asarray(data["time_s"], dtype=float),
            x_m=np.asarray(data["x_m"], dtype=float),
            y_m=np.asarray(data["y_m"], dtype=float),
            heading_rad=np.asarray(data["heading_rad"], dtype=float),
            sample_rate_hz=float(data["sample_rate_hz"]),
            walking_onset_s=float(data["walking_onset_s"]),
            source=str(data.get("source", "")),
            notes=tuple(str(note) for note in data.get("notes", ())),
        )

    def to_csv(self, path: str | Path, decimals: int | None = None) -> None:
        """Write the trajectory CSV (``time,x,y,heading``) atomically.

        Parameters
        ----------
        path : str or Path
            Output file.
        decimals : int, optional
            Digits after the decimal point (6 gives micrometres and microradians, small files).
            ``None`` writes every float exactly (shortest round-trip representation).
        """
        columns = (self.time_s, self.x_m, self.y_m, self.heading_rad)
        if decimals is None:
            rows = (",".join(repr(float(v)) for v in row) for row in zip(*columns, strict=True))
        else:
            fmt = f"{{:.{int(decimals)}f}}"
            rows = (",".join(fmt.format(v) for v in row) for row in zip(*columns, strict=True))
        with atomic_open(path, "w") as handle:
            handle.write("time,x,y,heading\n")
            for row in rows:
                handle.write(row + "\n")


@dataclass(frozen=True)
class GaitFeatures:
    """Pelvis-motion features of (straight) walking, measured after walking onset.

    Each oscillation is found by a least-squares sinusoid fit on top of a quadratic trend,
    scanning the frequency, which works on the 1.7-2.4 s real trials where an FFT cannot resolve
    the step frequency.

    Attributes
    ----------
    mean_speed_m_s : float
        Mean horizontal speed after onset [m/s].
    step_frequency_hz : float
        Frequency of the forward-speed ripple (one period a step) [Hz].
    forward_speed_ripple_m_s : float
        Amplitude of the forward-speed ripple at the step frequency [m/s].
    lateral_sway_frequency_hz : float
        Frequency of the lateral pelvis sway (one period a stride) [Hz].
    lateral_sway_amplitude_m : float
        Amplitude of the lateral sway (half the peak-to-peak) [m].
    yaw_frequency_hz : float
        Frequency of the pelvis yaw oscillation [Hz].
    yaw_amplitude_rad : float
        Amplitude of the pelvis yaw oscillation about the walking direction [rad].
    analysed_duration_s : float
        Length of the walking part the features were measured on [s].
    """

    mean_speed_m_s: float
    step_frequency_hz: float
    forward_speed_ripple_m_s: float
    lateral_sway_frequency_hz: float
    lateral_sway_amplitude_m: float
    yaw_frequency_hz: float
    yaw_amplitude_rad: float
    analysed_duration_s: float

    def to_dict(self) -> dict[str, float]:
        """Plain dictionary, inverse of :meth:`from_dict`."""
        return {name: float(getattr(self, name)) for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict[str, float]) -> GaitFeatures:
        """Rebuild features written by :meth:`to_dict`."""
        return cls(**{name: float(data[name]) for name in cls.__dataclass_fields__})


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def load_trajectory(
    path: str | Path,
    sample_rate_hz: float = 200.0,
    markers: Sequence[str] | None = None,
    max_gap_s: float = 0.1,
    smoothing_hz: float | None = None,
    length_unit_m: float | None = None,
    pelvis_joint: str | None = None,
    heading: str = "auto",
    time_unit: str = "s",
) -> HumanTrajectory:
    """Read a human pelvis trajectory and resample it to the controller rate.

    Parameters
    ----------
    path : str or Path
        ``.csv``, ``.c3d``, ``.trc`` or ``.bvh`` file (the reader is chosen by extension,
        :data:`TRAJECTORY_READERS`).
    sample_rate_hz : float
        Output sample rate [Hz] (the controller rate).
    markers : sequence of str, optional
        Waist marker names for C3D/TRC: (left anterior, right anterior, left posterior, right
        posterior), or (left anterior, right anterior, sacral). Default: try
        :data:`DEFAULT_MARKER_SETS` in order.
    max_gap_s : float
        Longest marker gap that is interpolated [s]; longer gaps are refused.
    smoothing_hz : float, optional
        Zero-phase low-pass cut-off applied before resampling [Hz]; 0 switches it off.
        Default: none for CSV, :data:`MARKER_SMOOTHING_HZ` for marker files and BVH.
    length_unit_m : float, optional
        Metres per file unit of a motion-capture file (:func:`parse_length_unit` reads names).
        Default: a BVH file's unit is detected from its leg length (m, CMU units, in, cm, mm);
        C3D and TRC files declare theirs (``POINT:UNITS``, the header's ``Units``), which this
        overrides. A CSV trajectory is in metres by definition and ignores it (a note says so).
    pelvis_joint : str, optional
        BVH pelvis joint. Default: the joint closest to the root whose children are a left and a
        right hip or upper-leg joint.
    heading : {"auto", "as-recorded", "repair"}
        What to do with a heading that points against the walking direction (someone walking
        backwards, or swapped labels): ``auto`` keeps the heading of a file that names the
        pelvis's left and right sides unambiguously and turns it by pi only where the labels
        are ambiguous; ``as-recorded`` never turns it; ``repair`` turns it whenever it points
        backwards on average. A note says what was decided and why.
    time_unit : str
        Unit of a CSV trajectory's ``time`` column: ``s`` (default), ``ms``, ``us`` or ``ns``
        (the drive logs' :data:`~mrba_tune.data.logs.TIME_UNITS`). Marker files and BVH take
        their times from the frame rate they declare and ignore it (a note says so).

    Returns
    -------
    HumanTrajectory
        Uniform at ``sample_rate_hz`` from ``time_s = 0``, with the walking onset detected.

    Raises
    ------
    TrajectoryFormatError
        Missing file, unknown extension, NaN samples, non-increasing time, a trajectory shorter
        than :data:`MIN_DURATION_S`, missing waist markers, a marker gap longer than
        ``max_gap_s``, sample times no walk has (:func:`check_time_column`: a rate or span that
        fits another time unit, a gap over ``max_gap_s``), a CSV heading in degrees
        (:func:`check_heading_unit`), or an implausible pelvis motion
        (:func:`check_plausible_motion`).
    ConfigError
        ``heading`` not one of :data:`HEADING_MODES`.
    """
    target = Path(path)
    if heading not in HEADING_MODES:
        from mrba_tune.errors import ConfigError, closest_match

        raise ConfigError(
            f"{target}: heading {heading!r} unknown{closest_match(str(heading), HEADING_MODES)}; "
            f"use one of {list(HEADING_MODES)}"
        )
    if not (sample_rate_hz > 0 and math.isfinite(sample_rate_hz)):
        raise TrajectoryFormatError(
            f"{target}: sample rate {sample_rate_hz} Hz is not positive; pass e.g. 200"
        )
    if not (max_gap_s >= 0 and math.isfinite(max_gap_s)):
        raise TrajectoryFormatError(
            f"{target}: max_gap_s = {max_gap_s} must be >= 0 s; pass e.g. 0.1"
        )
    suffix = target.suffix.lower()
    reader = TRAJECTORY_READERS.get(suffix)
    if reader is None:
        raise TrajectoryFormatError(
            f"{target}: unknown trajectory file extension '{target.suffix}'; "
            f"use one of {sorted(TRAJECTORY_READERS)}"
        )
    if not target.is_file():
        raise TrajectoryFormatError(f"{target}: file not found; check the path")
    if length_unit_m is not None and not (math.isfinite(length_unit_m) and length_unit_m > 0):
        raise TrajectoryFormatError(
            f"{target}: length unit {length_unit_m} m is not positive; pass e.g. 0.01 for cm"
        )
    notes: list[str] = []
    if pelvis_joint is not None and not reader.takes_pelvis_joint:
        notes.append(f"pelvis joint '{pelvis_joint}' ignored: it names a BVH joint")
    from mrba_tune.data.logs import TIME_UNITS

    if time_unit not in TIME_UNITS:
        raise TrajectoryFormatError(
            f"{target}: unknown time unit '{time_unit}'{closest_match(time_unit, TIME_UNITS)}; "
            f"use one of {list(TIME_UNITS)}"
        )
    options = TrajectoryReadOptions(markers, max_gap_s, length_unit_m, pelvis_joint, time_unit)
    time_s, x_m, y_m, heading_rad, labels = reader.read(target, options, notes)
    reads_time = reader.name == "csv"
    if time_unit != "s" and not reads_time:
        notes.append(f"time unit '{time_unit}' ignored: the file's frame rate gives the times")
    cutoff_hz = reader.smoothing_hz if smoothing_hz is None else smoothing_hz
    return trajectory_from_samples(
        target.stem,
        time_s,
        x_m,
        y_m,
        heading_rad,
        sample_rate_hz=sample_rate_hz,
        smoothing_hz=cutoff_hz,
        source=str(target),
        notes=notes,
        heading_mode=heading,
        heading_labels=labels,
        max_gap_s=max_gap_s,
        time_unit=time_unit if reads_time else None,
    )


def trajectory_from_samples(
    name: str,
    time_s: NDArray[np.float64],
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    heading_rad: NDArray[np.float64],
    sample_rate_hz: float = 200.0,
    smoothing_hz: float | None = None,
    source: str = "",
    notes: Sequence[str] = (),
    heading_mode: str | None = None,
    heading_labels: HeadingLabels | None = None,
    max_gap_s: float = 0.1,
    time_unit: str | None = "s",
) -> HumanTrajectory:
    """Validate raw pelvis samples, resample them phase-free and detect the walking onset.

    Parameters
    ----------
    name : str
        Trajectory name; also used in error messages together with ``source``.
    time_s, x_m, y_m, heading_rad : ndarray, shape (M,)
        Raw samples (time strictly increasing, any spacing) [s], [m], [m], [rad].
    sample_rate_hz : float
        Output rate [Hz].
    smoothing_hz : float, optional
        Zero-phase Butterworth cut-off applied at the input rate before resampling [Hz].
    source, notes :
        Stored on the result.
    heading_mode : {"auto", "as-recorded", "repair"}, optional
        Check the heading against the walking direction (:data:`HEADING_MODES`; with ``auto``
        it is turned by pi only when ``heading_labels`` says the labels are not named
        unambiguously). Default: not checked, the heading is taken as given.
    heading_labels : HeadingLabels, optional
        What the file says about left and right (default: nothing, labels missing).
    max_gap_s, time_unit :
        Longest step between samples [s] and the unit the times were read in (None: from the
        file's frame rate), for :func:`check_time_column`, which runs before any resampling.

    Returns
    -------
    HumanTrajectory
    """
    where = source or name
    columns = {"time": time_s, "x": x_m, "y": y_m, "heading": heading_rad}
    arrays = {key: np.asarray(value, dtype=float).reshape(-1) for key, value in columns.items()}
    for key, values in arrays.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise TrajectoryFormatError(
                f"{where}: {bad.size} NaN/inf sample(s) in '{key}' (first at row {bad[0] + 1}); "
                "fill or remove them"
            )
    time = arrays["time"]
    if time.size < 2:
        raise TrajectoryFormatError(
            f"{where}: {time.size} sample(s); a trajectory needs at least {MIN_DURATION_S} s"
        )
    steps = np.diff(time)
    if np.any(steps <= 0):
        row = int(np.flatnonzero(steps <= 0)[0]) + 2
        raise TrajectoryFormatError(
            f"{where}: time is not strictly increasing at row {row} "
            f"({float(time[row - 2])!r} then {float(time[row - 1])!r}); sort the samples and "
            "drop duplicates"
        )
    check_time_column(where, time, max_gap_s, time_unit)
    duration = float(time[-1] - time[0])
    if duration < MIN_DURATION_S:
        raise TrajectoryFormatError(
            f"{where}: trajectory lasts {duration:.3f} s, shorter than {MIN_DURATION_S} s; "
            "record a longer trial"
        )
    notes = list(notes)
    notes += check_plausible_motion(where, time, arrays["x"], arrays["y"])
    if time[0] != 0.0:
        notes.append(f"time shifted by {-float(time[0]):g} s to start at 0")
    time = time - time[0]
    heading = np.unwrap(arrays["heading"])
    x, y = arrays["x"], arrays["y"]
    if smoothing_hz is not None:
        x, y, heading = (
            _zero_phase_lowpass(time, values, smoothing_hz) for values in (x, y, heading)
        )
    out_time, (x, y, heading) = _resample(time, (x, y, heading), sample_rate_hz)
    mode = heading_mode
    if mode is not None and mode not in HEADING_MODES:
        from mrba_tune.errors import ConfigError, closest_match

        raise ConfigError(
            f"{where}: heading {mode!r} unknown{closest_match(str(mode), HEADING_MODES)}; "
            f"use one of {list(HEADING_MODES)}"
        )
    if mode is not None:
        labels = heading_labels if heading_labels is not None else HeadingLabels(False, "")
        heading, note = _decide_heading(x, y, heading, sample_rate_hz, mode, labels)
        if note:
            notes.append(note)
    onset_s, onset_note = detect_walking_onset_with_note(out_time, x, y, sample_rate_hz)
    if onset_note:
        notes.append(onset_note)
    return HumanTrajectory(
        name=name,
        time_s=out_time,
        x_m=x,
        y_m=y,
        heading_rad=heading,
        sample_rate_hz=float(sample_rate_hz),
        walking_onset_s=onset_s,
        source=source,
        notes=tuple(notes),
    )


#: Largest pelvis coordinate accepted [m] (a lab or a recorded walk spans metres, not km).
MAX_COORDINATE_M = 1e4
#: A human pelvis does not move faster than this [m/s] (sprinters peak near 10 m/s).
MAX_PELVIS_SPEED_M_S = 10.0
#: Faster than this [m/s] is no walk of a person who needs balance assistance: a warning.
WARN_PELVIS_SPEED_M_S = 3.0
#: Shortest span the pelvis speed is measured over [s], so marker jitter at 1 kHz is not a speed.
SPEED_SPAN_S = 0.02


def check_plausible_motion(
    where: str,
    time_s: NDArray[np.float64],
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
) -> list[str]:
    """Refuse a pelvis path no person can make; return warnings for one few people make.

    Errors (:class:`TrajectoryFormatError`, naming ``where`` and the time in the file's clock):
    a coordinate beyond :data:`MAX_COORDINATE_M`, or a speed above :data:`MAX_PELVIS_SPEED_M_S`
    measured over at least :data:`SPEED_SPAN_S` (a 50 m jump in one sample, a unit mistake).
    Warning (returned): a peak speed above :data:`WARN_PELVIS_SPEED_M_S`.
    """
    for label, values in (("x", x_m), ("y", y_m)):
        far = np.flatnonzero(np.abs(values) > MAX_COORDINATE_M)
        if far.size:
            k = int(far[0])
            raise TrajectoryFormatError(
                f"{where}: {label} = {values[k]:.6g} m at t = {time_s[k]:.6g} s, beyond "
                f"{MAX_COORDINATE_M:g} m from the origin: no recorded walk spans that; check the "
                "file's units and values"
            )
    median_step = float(np.median(np.diff(time_s)))
    span = max(1, int(math.ceil(SPEED_SPAN_S / median_step - 1e-9))) if median_step > 0 else 1
    span = min(span, time_s.size - 1)
    distance = np.hypot(x_m[span:] - x_m[:-span], y_m[span:] - y_m[:-span])
    speed = distance / (time_s[span:] - time_s[:-span])
    k = int(np.argmax(speed))
    peak = float(speed[k])
    if peak > MAX_PELVIS_SPEED_M_S:
        # Name the largest single step inside the fastest span: where a jump is.
        steps = np.hypot(np.diff(x_m[k : k + span + 1]), np.diff(y_m[k : k + span + 1]))
        j = k + int(np.argmax(steps))
        raise TrajectoryFormatError(
            f"{where}: the pelvis moves {float(np.max(steps)):.4g} m between t = "
            f"{time_s[j]:.6g} s and t = {time_s[j + 1]:.6g} s ({peak:.4g} m/s over "
            f"{time_s[k + span] - time_s[k]:.3g} s); a human pelvis does not exceed "
            f"{MAX_PELVIS_SPEED_M_S:g} m/s: check for a jump, a marker swap or the length unit"
        )
    if peak > WARN_PELVIS_SPEED_M_S:
        return [
            f"warning: peak pelvis speed {peak:.3g} m/s at t = {time_s[k]:.6g} s is faster than "
            f"{WARN_PELVIS_SPEED_M_S:g} m/s (running, not walking): check the file"
        ]
    return []


#: Sample rates a walk recording can have [Hz] (motion capture runs at 50 Hz to a few kHz;
#: below the lower bound every step is a gap). Outside, the time column is in another unit.
MIN_TRAJECTORY_RATE_HZ = 10.0
MAX_TRAJECTORY_RATE_HZ = 10e3
#: Longest walk recording accepted [s] (1 h; 720 000 samples at 200 Hz). Longer: cut it.
MAX_TRAJECTORY_DURATION_S = 3600.0
#: A heading that changes faster than this [rad/s] is not a pelvis (turns peak near 5 rad/s).
MAX_YAW_RATE_RAD_S = 20.0
#: Span the yaw rate is measured over [s], so marker jitter is not a turn.
YAW_RATE_SPAN_S = 0.1


def check_time_column(
    where: str,
    time_s: NDArray[np.float64],
    max_gap_s: float = 0.1,
    time_unit: str | None = "s",
) -> None:
    """Refuse sample times no walk recording has, before anything is allocated from them.

    Parameters
    ----------
    where : str
        The file (or trajectory name) for the message.
    time_s : ndarray, shape (N,)
        Sample times [s], strictly increasing, finite.
    max_gap_s : float
        Longest step between two samples [s] (the marker readers interpolate no longer gap).
    time_unit : str or None
        The unit the time column was read in (``s``, ``ms``, ``us``, ``ns``, as
        :data:`mrba_tune.data.logs.TIME_UNITS`); None when the times come from the file's own
        frame rate (C3D, TRC, BVH), which then is what to check.

    Raises
    ------
    TrajectoryFormatError
        A median sample rate outside :data:`MIN_TRAJECTORY_RATE_HZ` to
        :data:`MAX_TRAJECTORY_RATE_HZ` (naming the ``--time-unit`` that fits: a time column in
        milliseconds or microseconds), a span over :data:`MAX_TRAJECTORY_DURATION_S`, or a gap
        over ``max_gap_s``.
    """
    from mrba_tune.data.logs import _UNIT_WORDS, TIME_UNITS

    steps = np.diff(time_s)
    if steps.size == 0:
        return
    median_step = float(np.median(steps))
    rate = 1.0 / median_step
    declared = time_unit or "s"
    column = f" (read as {_UNIT_WORDS[declared]})" if time_unit not in (None, "s") else ""
    # Rounding of the times (0.1 s steps written as decimals) must not move a bound.
    plausible = (MIN_TRAJECTORY_RATE_HZ * (1 - 1e-9), MAX_TRAJECTORY_RATE_HZ * (1 + 1e-9))
    if not plausible[0] <= rate <= plausible[1]:
        hint = (
            "check the time column"
            if time_unit is not None
            else "check the frame rate the file declares"
        )
        for unit, factor in TIME_UNITS.items():
            candidate = rate * TIME_UNITS[declared] / factor
            if (
                time_unit is not None
                and unit != declared
                and plausible[0] <= candidate <= plausible[1]
            ):
                hint = (
                    f"the time column looks like {_UNIT_WORDS[unit]} ({candidate:.6g} Hz): "
                    f"pass --time-unit {unit} (time_unit='{unit}')"
                )
                break
        raise TrajectoryFormatError(
            f"{where}: median time step {median_step:.6g} s{column} ({rate:.6g} Hz), not a "
            f"plausible rate for a walk recording ({MIN_TRAJECTORY_RATE_HZ:g} Hz to "
            f"{MAX_TRAJECTORY_RATE_HZ / 1e3:g} kHz); {hint}"
        )
    span = float(time_s[-1] - time_s[0])
    if span > MAX_TRAJECTORY_DURATION_S:
        raise TrajectoryFormatError(
            f"{where}: the samples span {span:.6g} s ({span / 3600:.3g} h){column}, longer than "
            f"the {MAX_TRAJECTORY_DURATION_S / 3600:g} h a walk recording may last; cut it "
            "into walks (or pass the --time-unit of the time column)"
        )
    k = int(np.argmax(steps))
    if steps[k] > max_gap_s + 1e-9:
        raise TrajectoryFormatError(
            f"{where}: a {steps[k]:.6g} s gap between t = {time_s[k]:.6g} s and t = "
            f"{time_s[k + 1]:.6g} s (rows {k + 1} and {k + 2}), longer than the {max_gap_s:g} s "
            "that is interpolated; cut the recording at the gap or fill it"
        )


def check_heading_unit(
    where: str, time_s: NDArray[np.float64], heading_rad: NDArray[np.float64]
) -> None:
    """Refuse a heading column that changes too fast for radians but plausibly for degrees.

    The yaw rate is measured over :data:`YAW_RATE_SPAN_S` on the unwrapped heading; above
    :data:`MAX_YAW_RATE_RAD_S` while the same numbers read as degrees turn at a human rate, the
    column is in degrees (a 5 degree gait sway at 1 Hz is 30 "rad/s"). A heading that only holds
    a constant number of degrees cannot be told from radians and passes.
    """
    steps = np.diff(time_s)
    if steps.size < 2:
        return
    median_step = float(np.median(steps))
    span = max(1, int(round(YAW_RATE_SPAN_S / median_step)))
    span = min(span, time_s.size - 1)
    unwrapped = np.unwrap(heading_rad)
    rate = np.abs(unwrapped[span:] - unwrapped[:-span]) / (time_s[span:] - time_s[:-span])
    k = int(np.argmax(rate))
    peak = float(rate[k])
    if peak > MAX_YAW_RATE_RAD_S and math.radians(peak) <= MAX_YAW_RATE_RAD_S:
        raise TrajectoryFormatError(
            f"{where}: column 'heading' turns at {peak:.4g} rad/s near t = {time_s[k]:.6g} s, "
            f"faster than any pelvis ({MAX_YAW_RATE_RAD_S:g} rad/s); its values (up to "
            f"{float(np.max(np.abs(heading_rad))):.4g}) look like degrees: write the heading in "
            "radians (degrees * pi / 180)"
        )


def _resample(
    time_s: NDArray[np.float64],
    channels: Sequence[NDArray[np.float64]],
    sample_rate_hz: float,
) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """Cubic-spline resampling onto ``k / sample_rate_hz`` within the recorded span (no lag).

    Samples already on the output grid are passed through unchanged, so reading a CSV written at
    the controller rate gives back exactly what was written.
    """
    count = int(math.floor(time_s[-1] * sample_rate_hz + 1e-9)) + 1
    out_time = np.arange(count) / sample_rate_hz
    if time_s.size == count and np.allclose(time_s, out_time, rtol=0.0, atol=1e-9):
        return out_time, [np.array(values, dtype=float) for values in channels]
    from scipy.interpolate import CubicSpline

    return out_time, [CubicSpline(time_s, values)(out_time) for values in channels]


def _zero_phase_lowpass(
    time_s: NDArray[np.float64], values: NDArray[np.float64], cutoff_hz: float
) -> NDArray[np.float64]:
    """Forward-backward 2nd-order Butterworth (4th order overall, no phase lag); 0 = off.

    The end-to-end line is taken out before filtering and put back after, so a walk at constant
    speed passes unchanged, ends included (a ramp would otherwise start the filter off its
    steady state).
    """
    from scipy.signal import butter, sosfiltfilt

    rate_hz = (time_s.size - 1) / (time_s[-1] - time_s[0])
    if cutoff_hz <= 0 or cutoff_hz >= 0.5 * rate_hz:
        return np.array(values, dtype=float)
    sos = butter(2, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    line = values[0] + (values[-1] - values[0]) * (time_s - time_s[0]) / (time_s[-1] - time_s[0])
    pad = min(values.size - 1, int(3.0 * rate_hz / cutoff_hz))
    return np.asarray(line + sosfiltfilt(sos, values - line, padtype="odd", padlen=pad))


@dataclass(frozen=True)
class HeadingLabels:
    """What a file says about the pelvis's left and right sides (for ``heading="auto"``).

    Attributes
    ----------
    named : bool
        True when the file names left and right unambiguously, so the heading it gives is
        kept even when it points against the walking direction.
    reason : str
        Why, in words for the reader's note (``"the skeleton names its hips 'LeftUpLeg' and
        'RightUpLeg'"``).
    """

    named: bool
    reason: str


#: What a reader returns: ``time_s`` [s], ``x_m`` [m], ``y_m`` [m], ``heading_rad`` [rad] at the
#: recording's own times, each of shape (N,), and what the file says about left and right.
PelvisSamples = tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    HeadingLabels,
]


def _points_backwards(
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    heading_rad: NDArray[np.float64],
    sample_rate_hz: float,
) -> bool | None:
    """Whether the heading points against the travel direction while walking, on average.

    None when there is too little walking to tell (less than ``ONSET_MIN_DURATION_S`` above
    ``ONSET_SPEED_M_S``).
    """
    velocity = _smoothed_velocity(x_m, y_m, sample_rate_hz, ONSET_WINDOW_S)
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    walking = speed > ONSET_SPEED_M_S
    if walking.sum() < ONSET_MIN_DURATION_S * sample_rate_hz:
        return None
    direction = np.arctan2(velocity[walking, 1], velocity[walking, 0])
    # Weighted by speed so slow shuffles and side-steps count little.
    agreement = float(np.sum(speed[walking] * np.cos(heading_rad[walking] - direction)))
    return agreement < 0


def _decide_heading(
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    heading_rad: NDArray[np.float64],
    sample_rate_hz: float,
    mode: str,
    labels: HeadingLabels,
) -> tuple[NDArray[np.float64], str]:
    """The heading as recorded or turned by pi (:data:`HEADING_MODES`), and the note saying so.

    No note when the heading agrees with the walking direction or there is too little walking
    to compare: nothing was decided.
    """
    if not _points_backwards(x_m, y_m, heading_rad, sample_rate_hz):
        return heading_rad, ""
    against = "the heading points against the walking direction on average"
    if mode == "as-recorded":
        return heading_rad, f"{against}; kept as recorded (--heading as-recorded)"
    if mode == "auto" and labels.named:
        return heading_rad, (
            f"{against} (walking backwards?); kept as recorded because {labels.reason} "
            "(--heading repair turns it by pi)"
        )
    why = labels.reason if labels.reason else "the file does not name left and right"
    if mode == "repair" and labels.named:
        because = f"--heading repair was asked for, although {why}"
        keep = "auto or as-recorded"
    elif mode == "repair":
        because = f"--heading repair was asked for ({why})"
        keep = "as-recorded"
    else:
        because = f"{why} (left/right labels swapped?)"
        keep = "as-recorded"
    return heading_rad + math.pi, (
        f"{against} and was turned by pi: {because}; --heading {keep} keeps it"
    )


def _read_csv(
    path: Path,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    import pandas as pd

    try:
        frame = pd.read_csv(path)
    except (ValueError, OSError, UnicodeDecodeError) as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise TrajectoryFormatError(f"{path}: cannot read as CSV ({first})") from None
    required = ("time", "x", "y", "heading")
    missing = [name for name in required if name not in frame.columns]
    if missing:
        raise TrajectoryFormatError(
            f"{path}: column(s) {missing} missing; found {list(map(str, frame.columns))}; "
            "a trajectory CSV has time [s], x [m], y [m], heading [rad]"
        )
    out = []
    for name in required:
        column = pd.to_numeric(frame[name], errors="coerce")
        text_rows = np.flatnonzero(column.isna().to_numpy() & frame[name].notna().to_numpy())
        if text_rows.size:
            raise TrajectoryFormatError(
                f"{path}: column '{name}' row {text_rows[0] + 1} is not a number "
                f"({frame[name].iloc[text_rows[0]]!r}); write plain numbers"
            )
        values = column.to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise TrajectoryFormatError(
                f"{path}: {bad.size} NaN/empty sample(s) in column '{name}' "
                f"(first at data row {bad[0] + 1}); fill or remove them"
            )
        out.append(values)
    return out[0], out[1], out[2], out[3]


def _declared_unit_m(
    path: Path, declared: str, where: str, override_m: float | None, notes: list[str]
) -> float:
    """Metres per unit: the override when given (said in the notes), else the declared unit."""
    if override_m is not None:
        notes.append(
            f"length unit {override_m} m per file unit given; the file declares {declared!r}"
        )
        return override_m
    if declared not in _LENGTH_UNITS_M:
        raise TrajectoryFormatError(
            f"{path}: {where} is '{declared}'; expected one of {sorted(_LENGTH_UNITS_M)} "
            "(or pass --length-unit)"
        )
    return _LENGTH_UNITS_M[declared]


def _read_c3d(
    path: Path, length_unit_m: float | None = None, notes: list[str] | None = None
) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
    """Marker labels, frame times [s] and points (frames, markers, 3) [m]; invalid -> NaN."""
    import ezc3d

    try:
        content = ezc3d.c3d(str(path))
    except Exception as error:  # ezc3d raises plain RuntimeError/IOError on malformed files
        raise TrajectoryFormatError(f"{path}: cannot read as C3D ({error})") from None
    point = content["parameters"]["POINT"]
    labels = [str(label).strip() for label in point["LABELS"]["value"]]
    rate_hz = float(np.asarray(point["RATE"]["value"]).reshape(-1)[0])
    unit = str(point["UNITS"]["value"][0]).strip().lower() if "UNITS" in point else "mm"
    scale = _declared_unit_m(
        path, unit, "POINT:UNITS", length_unit_m, [] if notes is None else notes
    )
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise TrajectoryFormatError(f"{path}: POINT:RATE is {rate_hz} Hz; expected a positive rate")
    data = np.asarray(content["data"]["points"], dtype=float)[:3]  # (3, markers, frames)
    residuals = np.asarray(content["data"]["meta_points"]["residuals"], dtype=float)[0]
    points = np.transpose(data, (2, 1, 0)) * scale
    points[(residuals.T < 0)] = np.nan  # C3D marks an invalid sample by a negative residual
    time_s = np.arange(points.shape[0]) / rate_hz
    return labels, time_s, points


def _read_trc(
    path: Path, length_unit_m: float | None = None, notes: list[str] | None = None
) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
    """Marker labels, times [s] and points (frames, markers, 3) [m] from an OpenSim TRC file."""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as error:
        raise TrajectoryFormatError(f"{path}: cannot read ({error})") from None
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise TrajectoryFormatError(
            f"{path}: not an OpenSim TRC file (first line should start with 'PathFileType')"
        )
    # Header fields are separated by one or more tabs (OpenSim pads them).
    header = dict(zip(lines[1].split(), lines[2].split(), strict=False))
    unit = header.get("Units", "mm").strip().lower()
    if "Units" not in header and length_unit_m is None and notes is not None:
        notes.append("the TRC header has no Units field; millimetres assumed (OpenSim's default)")
    scale = _declared_unit_m(
        path, unit, "the header's Units", length_unit_m, [] if notes is None else notes
    )
    try:
        rate_hz = float(header.get("DataRate", "nan"))
    except ValueError:
        rate_hz = math.nan
    names = [name.strip() for name in lines[3].split("\t")[2:] if name.strip()]
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    width = 2 + 3 * len(names)
    table = np.full((len(rows), width), np.nan)
    for i, row in enumerate(rows):
        for j, text in enumerate(row[:width]):
            text = text.strip()
            if text:
                try:
                    table[i, j] = float(text)
                except ValueError:
                    raise TrajectoryFormatError(
                        f"{path}: data line {i + 1}, column {j + 1} is not a number ({text!r})"
                    ) from None
    time_s = table[:, 1]
    # TRC times are often rounded (60 Hz written as 0.017): use frame / DataRate when they agree.
    if math.isfinite(rate_hz) and rate_hz > 0:
        regular = (table[:, 0] - table[0, 0]) / rate_hz + time_s[0]
        if np.all(np.isfinite(time_s)) and np.max(np.abs(regular - time_s)) < 0.5 / rate_hz:
            time_s = regular
    points = table[:, 2:].reshape(len(rows), len(names), 3) * scale
    return names, time_s, points


def _pelvis_from_markers(
    path: Path,
    labels: Sequence[str],
    time_s: NDArray[np.float64],
    points_m: NDArray[np.float64],
    markers: Sequence[str] | None,
    max_gap_s: float,
    notes: list[str],
) -> PelvisSamples:
    """Pelvis centroid (x, y) and heading in the horizontal world frame from waist markers.

    The heading comes from the left-to-right line; the front/back markers give a second
    estimate, and the labels count as named (:class:`HeadingLabels`) when both agree.
    """
    chosen = _choose_marker_set(path, labels, markers)
    if len(chosen) == 3:
        notes.append(
            f"pelvis from three markers {list(chosen)}: midpoint of the ASIS midpoint and the "
            "sacral marker"
        )
    index = [labels.index(name) for name in chosen]
    pelvis = points_m[:, index, :].copy()  # (frames, markers, 3)
    if time_s.size < 2 or not np.all(np.isfinite(time_s)):
        raise TrajectoryFormatError(f"{path}: no valid frame times; check the file")
    missing_any = np.any(~np.isfinite(pelvis), axis=(1, 2))
    if missing_any.all():
        raise TrajectoryFormatError(f"{path}: markers {list(chosen)} are never all visible")
    first, last = np.flatnonzero(~missing_any)[[0, -1]]
    if first > 0 or last < time_s.size - 1:
        notes.append(
            f"trimmed {first} frame(s) at the start and {time_s.size - 1 - last} at the end "
            "where waist markers were missing"
        )
    pelvis = pelvis[first : last + 1]
    time_s = time_s[first : last + 1]
    filled = 0
    for m, name in enumerate(chosen):
        filled += _fill_gaps(path, name, time_s, pelvis[:, m, :], max_gap_s)
    if filled:
        notes.append(f"filled {filled} missing marker sample(s) in gaps up to {max_gap_s} s")
    left_anterior, right_anterior = pelvis[:, 0], pelvis[:, 1]
    if len(chosen) == 4:
        posterior = 0.5 * (pelvis[:, 2] + pelvis[:, 3])
        left = 0.5 * (pelvis[:, 0] + pelvis[:, 2])
        right = 0.5 * (pelvis[:, 1] + pelvis[:, 3])
    else:
        posterior = pelvis[:, 2]
        left, right = left_anterior, right_anterior
    anterior = 0.5 * (left_anterior + right_anterior)
    centroid = 0.5 * (anterior + posterior)
    horizontal = _horizontal_axes(path, left - right, anterior - posterior, centroid)
    centre_2d = centroid @ horizontal.T  # (frames, 2)
    left_2d = (left - right) @ horizontal.T
    # Forward is the left direction turned by -90 degrees about the up axis.
    heading = np.unwrap(np.arctan2(-left_2d[:, 0], left_2d[:, 1]))
    forward_2d = (anterior - posterior) @ horizontal.T
    agreement = float(np.median(np.cos(heading - np.arctan2(forward_2d[:, 1], forward_2d[:, 0]))))
    left_names, front_names = f"{chosen[0]}/{chosen[1]}", f"{chosen[0]}/{chosen[2]}"
    roles = ("left", "right", "left", "right") if len(chosen) == 4 else ("left", "right")
    if any(_marker_side(name) != role for name, role in zip(chosen, roles, strict=False)):
        sides = HeadingLabels(
            False, f"the waist marker labels {list(chosen)} do not say left and right"
        )
    elif agreement > LABEL_AGREEMENT_COS:
        sides = HeadingLabels(
            True,
            f"the waist markers name left and right ({left_names}) consistently with front and "
            f"back ({front_names})",
        )
    else:
        sides = HeadingLabels(
            False,
            f"the left/right waist markers ({left_names}) contradict the front/back ones "
            f"({front_names}): the heading from left and right is "
            f"{math.degrees(math.acos(max(-1.0, min(1.0, agreement)))):.0f} degrees from the "
            "front",
        )
    return time_s, centre_2d[:, 0], centre_2d[:, 1], heading, sides


def _marker_side(label: str) -> str | None:
    """``left`` / ``right`` when a marker label says so, else None.

    A side word or letter among the label's words (``L_IAS``, ``L.ASIS``, ``LeftASIS``,
    ``WaistLFront``), or the Plug-in Gait convention of a short label starting with L or R
    (``LASI``, ``RPSI``, ``LFWT``).
    """
    sides = {_SIDE_TOKENS[t] for t in _name_tokens(label) if t in _SIDE_TOKENS}
    if len(sides) == 1:
        return sides.pop()
    if sides:
        return None
    key = _marker_key(label)
    if 3 <= len(key) <= 5 and key[0] in "lr":
        return "left" if key[0] == "l" else "right"
    return None


def _marker_key(label: str) -> str:
    """A marker label compared loosely: subject prefix, case and separators dropped.

    ``Subject1:LASI``, ``L_ASIS``, ``l.asis`` and ``LASIS`` -> ``lasi``/``lasis``; Vicon Nexus
    writes ``Subject:LASI``, Qualisys ``L_IAS``, OpenSim ``L.ASIS``.
    """
    return re.sub(r"[\s._\-]", "", label.split(":")[-1]).lower()


def _choose_marker_set(
    path: Path, labels: Sequence[str], markers: Sequence[str] | None
) -> tuple[str, ...]:
    """The waist markers to use, as labels of the file (exact names first, then loose ones)."""
    loose: dict[str, str] = {}
    for label in labels:
        loose.setdefault(_marker_key(label), label)

    def resolve(name: str) -> str | None:
        return name if name in labels else loose.get(_marker_key(name))

    if markers is not None:
        wanted = tuple(markers)
        if len(wanted) not in (3, 4):
            raise TrajectoryFormatError(
                f"{path}: {len(wanted)} waist marker name(s) given; give four (left anterior, "
                "right anterior, left posterior, right posterior) or three (L ASIS, R ASIS, sacral)"
            )
        candidates: tuple[tuple[str, ...], ...] = (wanted,)
    else:
        candidates = DEFAULT_MARKER_SETS
    for candidate in candidates:
        chosen = [resolve(name) for name in candidate]
        if all(label is not None for label in chosen) and len(set(chosen)) == len(chosen):
            return tuple(label for label in chosen if label is not None)
    # The set with most names found; among equals the four-marker set (the paper's).
    best = max(candidates, key=lambda c: (sum(resolve(n) is not None for n in c), len(c)))
    missing = [name for name in best if resolve(name) is None]
    pelvis_like = [
        label for label in labels if re.search(r"AS|PS|IAS|IPS|SAC|PEL", label, re.IGNORECASE)
    ]
    shown = pelvis_like if pelvis_like else list(labels)[:20]
    raise TrajectoryFormatError(
        f"{path}: waist markers {missing} missing (wanted {list(best)}); pelvis-like labels "
        f"found: {shown}; name the four waist markers: load_trajectory(..., "
        "markers=[left_anterior, right_anterior, left_posterior, right_posterior])"
    )


def _fill_gaps(
    path: Path,
    name: str,
    time_s: NDArray[np.float64],
    marker: NDArray[np.float64],
    max_gap_s: float,
) -> int:
    """Fill interior NaN runs of one marker (frames, 3) in place by PCHIP; refuse long ones."""
    missing = np.any(~np.isfinite(marker), axis=1)
    if not missing.any():
        return 0
    edges = np.diff(np.concatenate([[0], missing.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    for start, stop in zip(starts, stops, strict=True):
        gap_s = float(time_s[stop] - time_s[start - 1])  # between the valid neighbours
        if gap_s > max_gap_s + 1e-9:
            raise TrajectoryFormatError(
                f"{path}: marker '{name}' is missing for {gap_s:.3f} s from t = "
                f"{time_s[start]:.3f} s, longer than the {max_gap_s} s that is interpolated; "
                "fill the gap in the motion-capture software or raise max_gap_s"
            )
    from scipy.interpolate import PchipInterpolator

    valid = ~missing
    for axis in range(3):
        marker[missing, axis] = PchipInterpolator(time_s[valid], marker[valid, axis])(
            time_s[missing]
        )
    return int(missing.sum())


def _horizontal_axes(
    path: Path,
    left_m: NDArray[np.float64],
    forward_m: NDArray[np.float64],
    centroid_m: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Rows: world x and y unit vectors in file coordinates, right-handed about the up axis.

    The up axis is the file axis closest to the median of forward x left (the normal of the
    waist-marker plane); pelvic tilt of 10-20 degrees leaves it clearly dominant. Its sign is
    taken from the pelvis height (positive above a lab floor at 0), not from the normal, so a
    file with swapped left/right labels is not mirrored; its heading is then turned by pi by
    the walking-direction check instead.
    """
    normal = np.median(np.cross(forward_m, left_m), axis=0)
    norm = float(np.linalg.norm(normal))
    if not math.isfinite(norm) or norm == 0.0:
        raise TrajectoryFormatError(f"{path}: waist markers are collinear; check their names")
    normal = normal / norm
    up = int(np.argmax(np.abs(normal)))
    if abs(normal[up]) < 0.7:
        raise TrajectoryFormatError(
            f"{path}: cannot tell the up axis from the waist markers (plane normal {normal}); "
            "check the marker names"
        )
    height = float(np.median(centroid_m[:, up]))
    # With the origin near pelvis height the height says nothing: trust the marker plane.
    sign = float(np.sign(height)) if abs(height) > 0.2 else float(np.sign(normal[up]))
    eye = np.eye(3)
    x_axis, y_axis = {0: (eye[1], eye[2]), 1: (eye[0], -eye[2]), 2: (eye[0], eye[1])}[up]
    return np.vstack([x_axis, sign * y_axis])


def _axis_rotation(axis: str, angle_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (frames, 3, 3) about one file axis."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    one, zero = np.ones_like(c), np.zeros_like(c)
    rows = {
        "X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis.upper()]
    return np.moveaxis(np.array(rows), (0, 1), (1, 2))


@dataclass
class _BvhJoint:
    """One joint of a BVH hierarchy (rest offset in the parent frame, file units)."""

    name: str
    parent: int
    offset: NDArray[np.float64]
    channels: list[str]
    first_channel: int
    children: list[int] = field(default_factory=list)
    end_offsets: list[NDArray[np.float64]] = field(default_factory=list)


_SIDE_TOKENS = {"l": "left", "left": "left", "r": "right", "right": "right"}
_LEG_TOKENS = {"hip", "hipjoint", "upleg", "upperleg", "thigh", "leg", "femur", "uplegroot"}


def _name_tokens(name: str) -> list[str]:
    """Lower-case words of a joint name: ``LeftUpLeg`` -> left, up, leg; ``thigh_l`` -> thigh, l."""
    base = re.split(r"[:|]", name)[-1]  # namespaces: mixamorig:LeftUpLeg, Subject|LHip
    words = re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+", base)
    return [word.lower() for word in words]


def _leg_side(name: str) -> str | None:
    """``left`` / ``right`` when the joint name reads as a hip or upper-leg joint, else None."""
    tokens = _name_tokens(name)
    sides = {_SIDE_TOKENS[t] for t in tokens if t in _SIDE_TOKENS}
    joined = "".join(t for t in tokens if t not in _SIDE_TOKENS)
    leggy = any(t in _LEG_TOKENS for t in tokens) or joined in _LEG_TOKENS
    if len(sides) == 1 and leggy:
        return sides.pop()
    return None


def _parse_bvh(path: Path) -> tuple[list[_BvhJoint], NDArray[np.float64], float]:
    """Joints (file order, parents first), frames (F, channels) and the frame time [s]."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise TrajectoryFormatError(f"{path}: cannot read ({error})") from None
    head, separator, motion = text.partition("MOTION")
    if not separator or "ROOT" not in head:
        raise TrajectoryFormatError(f"{path}: not a BVH file (no ROOT/MOTION sections)")
    tokens = head.split()
    joints: list[_BvhJoint] = []
    stack: list[int] = []  # joint index per open brace; -2 for an End Site block
    pending: int | None = None  # joint (or -2) whose '{' comes next
    channel_count = 0
    i = 0
    try:
        while i < len(tokens):
            token = tokens[i]
            if token in ("ROOT", "JOINT"):
                parent = next((j for j in reversed(stack) if j >= 0), -1)
                joints.append(_BvhJoint(tokens[i + 1], parent, np.zeros(3), [], channel_count))
                if parent >= 0:
                    joints[parent].children.append(len(joints) - 1)
                pending = len(joints) - 1
                i += 2
                continue
            if token == "End":
                pending = -2
                i += 2
                continue
            if token == "{":
                stack.append(-1 if pending is None else pending)
                pending = None
            elif token == "}":
                stack.pop()
            elif token == "OFFSET":
                offset = np.array([float(v) for v in tokens[i + 1 : i + 4]])
                if stack and stack[-1] == -2:
                    owner = next(j for j in reversed(stack) if j >= 0)
                    joints[owner].end_offsets.append(offset)
                elif stack and stack[-1] >= 0:
                    joints[stack[-1]].offset = offset
                i += 4
                continue
            elif token == "CHANNELS":
                count = int(tokens[i + 1])
                joints[stack[-1]].channels = tokens[i + 2 : i + 2 + count]
                joints[stack[-1]].first_channel = channel_count
                channel_count += count
                i += 2 + count
                continue
            i += 1
    except (IndexError, ValueError, StopIteration):
        raise TrajectoryFormatError(f"{path}: malformed HIERARCHY section") from None
    if not joints:
        raise TrajectoryFormatError(f"{path}: not a BVH file (no ROOT/MOTION sections)")
    lines = motion.strip().splitlines()
    try:
        frame_count = int(lines[0].split(":")[1])
        frame_time_s = float(lines[1].split(":")[1])
        frames = np.array([[float(v) for v in line.split()] for line in lines[2:] if line.strip()])
    except (IndexError, ValueError):
        raise TrajectoryFormatError(f"{path}: malformed MOTION section") from None
    if frames.ndim != 2 or frames.shape[1] != channel_count or frames.shape[0] != frame_count:
        raise TrajectoryFormatError(
            f"{path}: MOTION has {frames.shape} numbers; the header promises {frame_count} "
            f"frames of {channel_count} channels"
        )
    if not (math.isfinite(frame_time_s) and frame_time_s > 0):
        raise TrajectoryFormatError(
            f"{path}: Frame Time {frame_time_s} s is not positive; fix the MOTION header"
        )
    return joints, frames, frame_time_s


def _bvh_pelvis(path: Path, joints: list[_BvhJoint], pelvis_joint: str | None) -> int:
    """The pelvis: the joint closest to the root with a left and a right hip/leg child."""
    names = [joint.name for joint in joints]
    if pelvis_joint is not None:
        if pelvis_joint not in names:
            from mrba_tune.errors import closest_match

            raise TrajectoryFormatError(
                f"{path}: pelvis joint '{pelvis_joint}' not in the file"
                f"{closest_match(pelvis_joint, names)}; joints are {names[:30]}; pass one of "
                "them as --pelvis-joint (the joint whose children are the hips), or leave it out"
            )
        index = names.index(pelvis_joint)
        sides = {_leg_side(joints[c].name) for c in joints[index].children}
        if not {"left", "right"} <= sides:
            raise TrajectoryFormatError(
                f"{path}: pelvis joint '{pelvis_joint}' has no left and right hip/leg children "
                f"(children {[joints[c].name for c in joints[index].children]}); name the joint "
                "whose children are the hips"
            )
        return index

    def depth(index: int) -> int:
        return 0 if joints[index].parent < 0 else 1 + depth(joints[index].parent)

    candidates = [
        index
        for index, joint in enumerate(joints)
        if {"left", "right"} <= {_leg_side(joints[c].name) for c in joint.children}
    ]
    if not candidates:
        legs = [name for name in names if _leg_side(name)]
        raise TrajectoryFormatError(
            f"{path}: no joint with a left and a right hip/leg child (joints read as legs: "
            f"{legs[:10]}; joints {names[:12]}); pass the pelvis joint: --pelvis-joint NAME"
        )
    return min(candidates, key=depth)


def _bvh_hip_children(joints: list[_BvhJoint], pelvis: int) -> tuple[int, int]:
    """The pelvis's left and right leg children (the first of each side)."""
    children = joints[pelvis].children
    left = next(c for c in children if _leg_side(joints[c].name) == "left")
    right = next(c for c in children if _leg_side(joints[c].name) == "right")
    return left, right


def _bvh_hip_centre(joints: list[_BvhJoint], hip: int) -> int:
    """The first joint of a leg chain away from the pelvis (CMU puts a zero-offset joint first)."""
    index = hip
    while not np.any(joints[index].offset) and joints[index].children:
        index = _bvh_next_in_chain(joints, index)
    return index


def _bvh_next_in_chain(joints: list[_BvhJoint], index: int) -> int:
    """The child with the most descendants (the leg, not a twist bone or a marker joint)."""

    def descendants(joint: int) -> int:
        return sum(1 + descendants(c) for c in joints[joint].children)

    return max(joints[index].children, key=descendants)


def _bvh_leg_length(joints: list[_BvhJoint], hip: int) -> float:
    """Thigh plus shank length of the leg starting at ``hip`` [file units].

    Follows the leg chain (the child with the most descendants at each joint) down to its end
    and sums the two longest consecutive segments: thigh and shank are the two long bones of a
    leg, whatever the rig puts between the pelvis and the hip or below the ankle.
    """

    lengths: list[float] = []
    index = hip
    while True:
        joint = joints[index]
        if not joint.children:
            lengths += [float(np.linalg.norm(o)) for o in joint.end_offsets[:1]]
            break
        index = _bvh_next_in_chain(joints, index)
        lengths.append(float(np.linalg.norm(joints[index].offset)))
    if len(lengths) < 2:
        return float(sum(lengths))
    return max(lengths[k] + lengths[k + 1] for k in range(len(lengths) - 1))


#: Plausible adult thigh + shank length [m] (0.245 + 0.246 of body height 1.2-2.1 m, Winter).
LEG_LENGTH_RANGE_M = (0.55, 1.05)
#: Length units tried for a BVH file, by name; their ranges of plausible leg length in file
#: units do not overlap, so at most one fits.
BVH_LENGTH_UNITS_M: dict[str, float] = {
    "m": 1.0,
    "cmu": CMU_UNIT_M,
    "in": 0.0254,
    "cm": 0.01,
    "mm": 0.001,
}


def _bvh_length_unit(path: Path, leg_length: float) -> tuple[float, str]:
    """Length unit [m] from the leg length of the skeleton in file units."""
    low, high = LEG_LENGTH_RANGE_M
    for name, unit_m in BVH_LENGTH_UNITS_M.items():
        if low <= leg_length * unit_m <= high:
            label = "CMU units" if name == "cmu" else name
            return unit_m, label
    raise TrajectoryFormatError(
        f"{path}: cannot tell the BVH length unit: the legs (thigh + shank) are {leg_length:g} "
        f"file units long, which is no adult leg ({low}-{high} m) in any of "
        f"{sorted(BVH_LENGTH_UNITS_M)}; pass it: --length-unit m|cm|mm|in|cmu|METRES"
    )


def parse_length_unit(text: str | float) -> float:
    """Metres per file unit from a name (m, cm, mm, in, inch, cmu) or a positive number.

    Raises
    ------
    ValueError
        For an unknown name or a number that is not positive and finite.
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
    else:
        name = str(text).strip().lower()
        known = {**_LENGTH_UNITS_M, "cmu": CMU_UNIT_M}
        if name in known:
            return known[name]
        try:
            value = float(name)
        except ValueError:
            raise ValueError(
                f"length unit {text!r}: use one of {sorted(known)} or metres per file unit"
            ) from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"length unit {text!r}: metres per file unit must be positive")
    return value


def _bvh_world_transforms(
    joints: list[_BvhJoint], frames: NDArray[np.float64], wanted: set[int]
) -> dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """World rotation (F, 3, 3) and position (F, 3) [file units] of the wanted joints.

    Local transform of a joint: translation = its position channels where it has them (they
    replace the OFFSET, the rest translation), else the OFFSET; rotation = the product of its
    rotation channels in the order listed (``Zrotation Xrotation Yrotation`` is Rz Rx Ry).
    """
    needed: set[int] = set()
    for index in wanted:
        while index >= 0 and index not in needed:
            needed.add(index)
            index = joints[index].parent
    count = frames.shape[0]
    out: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    for index in sorted(needed):  # parents come before their children in a BVH file
        joint = joints[index]
        translation = np.tile(joint.offset, (count, 1))
        rotation = np.tile(np.eye(3), (count, 1, 1))
        for k, channel in enumerate(joint.channels):
            values = frames[:, joint.first_channel + k]
            kind = channel.lower()
            if kind.endswith("position"):
                translation[:, "xyz".index(kind[0])] = values
            elif kind.endswith("rotation"):
                rotation = rotation @ _axis_rotation(kind[0], np.radians(values))
        if joint.parent >= 0:
            parent_rotation, parent_position = out[joint.parent]
            position = parent_position + np.einsum("fij,fj->fi", parent_rotation, translation)
            rotation = parent_rotation @ rotation
        else:
            position = translation
        out[index] = (rotation, position)
    return out


def _read_bvh(
    path: Path,
    length_unit_m: float | None,
    notes: list[str],
    pelvis_joint: str | None = None,
) -> PelvisSamples:
    """Pelvis path and heading from a BVH file by forward kinematics (module docstring).

    The hips are found by their left/right names; they count as named unless the feet (the
    last segment of each leg, ankle to toe) point against the front those names give.
    """
    joints, frames, frame_time_s = _parse_bvh(path)
    pelvis = _bvh_pelvis(path, joints, pelvis_joint)
    named_hips = _bvh_hip_children(joints, pelvis)
    hip_names = (
        f"the skeleton names its hips '{joints[named_hips[0]].name}' (left) and "
        f"'{joints[named_hips[1]].name}' (right)"
    )
    left_hip, right_hip = (_bvh_hip_centre(joints, hip) for hip in named_hips)
    if length_unit_m is None:
        leg = 0.5 * (_bvh_leg_length(joints, left_hip) + _bvh_leg_length(joints, right_hip))
        length_unit_m, unit_name = _bvh_length_unit(path, leg)
        notes.append(
            f"BVH length unit taken as {unit_name} ({length_unit_m} m) from the leg length "
            f"({leg:.4g} file units thigh + shank); --length-unit overrides"
        )
    # The ankle end of each leg chain gives the up axis (legs hang below the pelvis on average).
    feet = [_bvh_chain_end(joints, hip) for hip in (left_hip, right_hip)]
    # The last segment of each leg (ankle to toe on most rigs) points forward: a check of the
    # hips' names.
    heels = [joints[foot].parent for foot in feet]
    wanted = {pelvis, left_hip, right_hip, *feet, *heels}
    world = _bvh_world_transforms(joints, frames, wanted)
    if not any(
        joints[j].channels and any(c.lower().endswith("position") for c in joints[j].channels)
        for j in _bvh_ancestors(joints, pelvis)
    ):
        raise TrajectoryFormatError(
            f"{path}: no joint at or above the pelvis '{joints[pelvis].name}' has position "
            "channels, so the pelvis never moves; export the root translation"
        )
    pelvis_position = world[pelvis][1]
    down = np.median(0.5 * (world[feet[0]][1] + world[feet[1]][1]) - pelvis_position, axis=0)
    norm = float(np.linalg.norm(down))
    up = int(np.argmax(np.abs(down))) if norm > 0 else -1
    if up < 0 or abs(down[up]) < 0.7 * norm:
        raise TrajectoryFormatError(
            f"{path}: cannot tell the up axis from the legs (pelvis-to-feet direction {down}); "
            "check the skeleton"
        )
    sign = -float(np.sign(down[up]))
    eye = np.eye(3)
    x_axis, y_axis = {0: (eye[1], eye[2]), 1: (eye[0], -eye[2]), 2: (eye[0], eye[1])}[up]
    horizontal = np.vstack([x_axis, sign * y_axis])
    if up != 1 or sign < 0:
        notes.append(f"BVH up axis is {'-' if sign < 0 else '+'}{'XYZ'[up]} (from the legs)")
    if joints[pelvis].parent >= 0:
        notes.append(
            f"pelvis joint '{joints[pelvis].name}' (below the root '{joints[0].name}'), found "
            "as the joint whose children are the hips"
        )
    centre = (pelvis_position * length_unit_m) @ horizontal.T
    left_2d = (world[left_hip][1] - world[right_hip][1]) @ horizontal.T
    heading = np.unwrap(np.arctan2(-left_2d[:, 0], left_2d[:, 1]))
    labels = _bvh_heading_labels(world, feet, heels, horizontal, heading, hip_names)
    rate_hz = 1.0 / frame_time_s
    if abs(rate_hz - round(rate_hz)) < 1e-4 * rate_hz:
        # Frame Time is written rounded (".0083333" for 120 Hz): use the whole rate it means.
        rate_hz = float(round(rate_hz))
    time_s = np.arange(frames.shape[0], dtype=float) / rate_hz
    return time_s, centre[:, 0], centre[:, 1], np.asarray(heading, dtype=float), labels


#: A foot segment counts as evidence of forward when its horizontal part is at least this
#: fraction of its length on the median frame (a toe segment; a shank pointing down is none).
FOOT_HORIZONTAL_FRACTION = 0.3


def _bvh_heading_labels(
    world: Mapping[int, tuple[NDArray[np.float64], NDArray[np.float64]]],
    feet: Sequence[int],
    heels: Sequence[int],
    horizontal: NDArray[np.float64],
    heading_rad: NDArray[np.float64],
    hip_names: str,
) -> HeadingLabels:
    """The hips' names, checked against the feet: named unless the feet point backwards."""
    segment = sum(world[foot][1] - world[heel][1] for foot, heel in zip(feet, heels, strict=True))
    length = np.linalg.norm(segment, axis=1)
    flat = segment @ horizontal.T
    fraction = np.divide(
        np.hypot(flat[:, 0], flat[:, 1]), length, out=np.zeros_like(length), where=length > 0
    )
    if not float(np.median(fraction)) >= FOOT_HORIZONTAL_FRACTION:
        return HeadingLabels(True, hip_names)  # no foot segment to check the names against
    agreement = float(np.median(np.cos(heading_rad - np.arctan2(flat[:, 1], flat[:, 0]))))
    if agreement < -LABEL_AGREEMENT_COS:
        return HeadingLabels(
            False,
            f"{hip_names}, but its feet point "
            f"{math.degrees(math.acos(max(-1.0, agreement))):.0f} degrees from the front "
            "these names give",
        )
    return HeadingLabels(True, hip_names)


def _bvh_ancestors(joints: list[_BvhJoint], index: int) -> list[int]:
    """The joint and every joint above it."""
    out = []
    while index >= 0:
        out.append(index)
        index = joints[index].parent
    return out


def _bvh_chain_end(joints: list[_BvhJoint], hip: int) -> int:
    """The last joint of the leg chain from ``hip`` (the child with most descendants each step)."""
    index = hip
    while joints[index].children:
        index = _bvh_next_in_chain(joints, index)
    return index


# --------------------------------------------------------------------------------------------
# Walking onset, path length, gait features
# --------------------------------------------------------------------------------------------


def _smoothed_velocity(
    x_m: NDArray[np.float64], y_m: NDArray[np.float64], sample_rate_hz: float, window_s: float
) -> NDArray[np.float64]:
    """Velocity (N, 2) of the centred moving average of the position over ``window_s``."""
    from scipy.ndimage import uniform_filter1d

    width = max(1, int(round(window_s * sample_rate_hz)) | 1)  # odd: centred, no lag
    h = 1.0 / sample_rate_hz
    smooth = [uniform_filter1d(values, width, mode="nearest") for values in (x_m, y_m)]
    return np.column_stack([np.gradient(values, h) for values in smooth])


def detect_walking_onset(
    time_s: NDArray[np.float64],
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    sample_rate_hz: float,
) -> float:
    """Time the user starts walking [s] (module docstring gives the rule); 0 if never."""
    return detect_walking_onset_with_note(time_s, x_m, y_m, sample_rate_hz)[0]


def detect_walking_onset_with_note(
    time_s: NDArray[np.float64],
    x_m: NDArray[np.float64],
    y_m: NDArray[np.float64],
    sample_rate_hz: float,
) -> tuple[float, str]:
    """Walking onset [s] and a note when no walking was found (onset then 0, all counted)."""
    velocity = _smoothed_velocity(x_m, y_m, sample_rate_hz, ONSET_WINDOW_S)
    fast = np.hypot(velocity[:, 0], velocity[:, 1]) > ONSET_SPEED_M_S
    edges = np.diff(np.concatenate([[0], fast.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    minimum = ONSET_MIN_DURATION_S * sample_rate_hz
    for start, stop in zip(starts, stops, strict=True):
        if stop - start >= minimum:
            return float(time_s[start]), ""
    return 0.0, (
        f"no walking found (smoothed speed never above {ONSET_SPEED_M_S} m/s for "
        f"{ONSET_MIN_DURATION_S} s): onset set to 0, every sample counts"
    )


#: Start detection (:func:`detect_start`): the window at the start of a walk [s] and the mean
#: pelvis speed over it above which the walk begins mid-stride [m/s].
START_WINDOW_S = 1.0
START_SPEED_M_S = 0.3
#: What :func:`detect_start` returns: the robot may start at rest, or must start following.
START_KINDS: tuple[str, ...] = ("rest", "walking")


@dataclass(frozen=True)
class StartDetection:
    """How a walk begins (:func:`detect_start`).

    Attributes
    ----------
    start : {"rest", "walking"}
        ``walking`` when the walk begins mid-stride (the robot should start following it,
        ``start="walking"`` of the simulator and the tuner), ``rest`` otherwise.
    speed_m_s : float
        Mean pelvis speed over the window [m/s]: the distance between the pelvis positions at
        the start and at the end of the window, divided by its duration.
    window_s : float
        Duration of the window measured [s] (:data:`START_WINDOW_S`, or the whole walk when
        shorter).
    threshold_m_s : float
        The speed above which the walk counts as a mid-stride start [m/s].
    """

    start: str
    speed_m_s: float
    window_s: float
    threshold_m_s: float = START_SPEED_M_S

    @property
    def note(self) -> str:
        """What was decided and why, in one sentence (for a reader's or a command's notes)."""
        comparison = "above" if self.start == "walking" else "not above"
        begins = "begins mid-stride" if self.start == "walking" else "begins at rest"
        return (
            f"walk {begins}: the pelvis moves at {self.speed_m_s:.2f} m/s over its first "
            f"{self.window_s:g} s, {comparison} {self.threshold_m_s:g} m/s (start '{self.start}')"
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain types, inverse of :meth:`from_dict`."""
        return {
            "start": self.start,
            "speed_m_s": self.speed_m_s,
            "window_s": self.window_s,
            "threshold_m_s": self.threshold_m_s,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StartDetection:
        """Inverse of :meth:`to_dict`."""
        return cls(
            start=str(data["start"]),
            speed_m_s=float(data["speed_m_s"]),
            window_s=float(data["window_s"]),
            threshold_m_s=float(data["threshold_m_s"]),
        )


def detect_start(
    trajectory: HumanTrajectory,
    window_s: float = START_WINDOW_S,
    threshold_m_s: float = START_SPEED_M_S,
) -> StartDetection:
    """Does the walk begin at rest or mid-stride?

    The mean pelvis speed over the first ``window_s`` of the walk is the horizontal distance
    between the pelvis at ``time_s = 0`` and at ``time_s = window_s`` divided by ``window_s``.
    Above ``threshold_m_s`` the walk begins mid-stride (``walking``): a robot at rest behind it
    would face a step in the person's speed, so it should start following
    (``start="walking"``). At or below it the walk begins at rest (``rest``). The straight-line
    distance is used, not the path length, so the lateral sway of stepping in place (about
    2.5 cm, 0.1 m/s peak) does not count as walking; a walk that starts from standing and
    reaches 0.6 m/s or more within the first second (mean above 0.3 m/s) counts as mid-stride.

    Parameters
    ----------
    trajectory : HumanTrajectory
        The walk, as loaded (uniform samples from ``time_s = 0``).
    window_s : float
        Length of the opening window [s] (default :data:`START_WINDOW_S`); the whole walk when
        it is shorter.
    threshold_m_s : float
        Mean speed above which the walk begins mid-stride [m/s] (default
        :data:`START_SPEED_M_S`).

    Returns
    -------
    StartDetection
        ``start`` (``rest`` or ``walking``), the measured ``speed_m_s`` and ``note``.

    Raises
    ------
    ConfigError
        ``window_s`` or ``threshold_m_s`` not positive and finite.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(401) / 200.0
    >>> walk = HumanTrajectory("w", t, 1.1 * t, 0 * t, 0 * t, 200.0, 0.0)
    >>> found = detect_start(walk)
    >>> found.start, round(found.speed_m_s, 3)
    ('walking', 1.1)
    """
    from mrba_tune.errors import ConfigError

    for name, value in (("window_s", window_s), ("threshold_m_s", threshold_m_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(f"detect_start: {name} = {value!r} must be positive; e.g. 1.0")
    time_s = trajectory.time_s - trajectory.time_s[0]
    end = int(np.searchsorted(time_s, window_s - 1e-9))
    end = min(end, time_s.size - 1)
    duration = float(time_s[end])
    if duration <= 0:
        raise ConfigError(
            f"{trajectory.source or trajectory.name}: one sample only; cannot measure a speed"
        )
    distance = math.hypot(
        float(trajectory.x_m[end] - trajectory.x_m[0]),
        float(trajectory.y_m[end] - trajectory.y_m[0]),
    )
    speed = distance / duration
    start = "walking" if speed > threshold_m_s else "rest"
    return StartDetection(start, speed, duration, float(threshold_m_s))


def path_length_m(trajectory: HumanTrajectory, smoothing_hz: float = PATH_SMOOTHING_HZ) -> float:
    """Horizontal distance the pelvis travelled [m] (the metrics file's ``human_path_m``).

    The position is first low-pass filtered, zero phase (4th-order Butterworth forwards and
    backwards) at ``smoothing_hz``, below the stride frequency (0.7-1 Hz), so marker jitter and
    the lateral sway of each step do not inflate the length; turns and direction changes (below
    0.4 Hz) are kept.
    """
    from scipy.signal import butter, sosfiltfilt

    rate = trajectory.sample_rate_hz
    sos = butter(4, smoothing_hz, btype="low", fs=rate, output="sos")
    pad = min(trajectory.x_m.size - 1, int(4.0 * rate / smoothing_hz))

    def smooth(values: NDArray[np.float64]) -> NDArray[np.float64]:
        # Filter the deviation from the end-to-end line: a straight walk passes unchanged.
        line = np.linspace(values[0], values[-1], values.size)
        return np.asarray(line + sosfiltfilt(sos, values - line, padtype="odd", padlen=pad))

    x, y = smooth(trajectory.x_m), smooth(trajectory.y_m)
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def _fit_oscillation(
    time_s: NDArray[np.float64],
    values: NDArray[np.float64],
    band_hz: tuple[float, float],
) -> tuple[float, float]:
    """Best (frequency [Hz], amplitude) of a sinusoid plus quadratic trend, scanning the band."""
    t = time_s - time_s.mean()
    trend = np.column_stack([np.ones_like(t), t, t * t])
    best = (math.inf, band_hz[0], 0.0)
    for frequency in np.linspace(band_hz[0], band_hz[1], 281):
        basis = np.column_stack(
            [trend, np.sin(2 * np.pi * frequency * t), np.cos(2 * np.pi * frequency * t)]
        )
        coefficients, *_ = np.linalg.lstsq(basis, values, rcond=None)
        residual = float(np.sum((basis @ coefficients - values) ** 2))
        if residual < best[0]:
            best = (residual, float(frequency), float(np.hypot(*coefficients[3:5])))
    return best[1], best[2]


#: Frequency bands searched by :func:`gait_features` [Hz].
STEP_BAND_HZ = (1.2, 2.8)
STRIDE_BAND_HZ = (0.6, 1.4)


def gait_features(trajectory: HumanTrajectory) -> GaitFeatures:
    """Step frequency, lateral sway, forward-speed ripple and pelvis yaw of straight walking.

    The walking part (after onset, and while the smoothed speed stays above the onset
    threshold) is projected on its mean walking direction: forward speed = d/dt of the forward
    coordinate, sway = the lateral coordinate, yaw = heading. Each is fitted by a sinusoid plus a
    quadratic trend (:data:`STEP_BAND_HZ` for the speed ripple, :data:`STRIDE_BAND_HZ` for sway
    and yaw). Meant for straight walking; on turning walks the quadratic trend absorbs slow
    curvature only.

    Raises
    ------
    TrajectoryFormatError
        If less than one second of walking is found.
    """
    rate = trajectory.sample_rate_hz
    velocity = _smoothed_velocity(trajectory.x_m, trajectory.y_m, rate, ONSET_WINDOW_S)
    walking = (trajectory.time_s >= trajectory.walking_onset_s) & (
        np.hypot(velocity[:, 0], velocity[:, 1]) > ONSET_SPEED_M_S
    )
    indices = np.flatnonzero(walking)
    if indices.size < MIN_DURATION_S * rate:
        raise TrajectoryFormatError(
            f"{trajectory.source or trajectory.name}: only {indices.size / rate:.2f} s of "
            f"walking; gait features need at least {MIN_DURATION_S} s"
        )
    part = slice(indices[0], indices[-1] + 1)
    t = trajectory.time_s[part]
    x, y = trajectory.x_m[part], trajectory.y_m[part]
    direction = math.atan2(y[-1] - y[0], x[-1] - x[0])
    forward = math.cos(direction) * x + math.sin(direction) * y
    lateral = -math.sin(direction) * x + math.cos(direction) * y
    forward_speed = np.gradient(forward, 1.0 / rate)
    step_hz, ripple = _fit_oscillation(t, forward_speed, STEP_BAND_HZ)
    sway_hz, sway = _fit_oscillation(t, lateral, STRIDE_BAND_HZ)
    yaw_hz, yaw = _fit_oscillation(t, trajectory.heading_rad[part], STRIDE_BAND_HZ)
    duration = float(t[-1] - t[0])
    mean_speed = float(np.hypot(x[-1] - x[0], y[-1] - y[0])) / duration if duration else 0.0
    return GaitFeatures(
        mean_speed_m_s=mean_speed,
        step_frequency_hz=step_hz,
        forward_speed_ripple_m_s=ripple,
        lateral_sway_frequency_hz=sway_hz,
        lateral_sway_amplitude_m=sway,
        yaw_frequency_hz=yaw_hz,
        yaw_amplitude_rad=yaw,
        analysed_duration_s=duration,
    )


# ---------------------------------------------------------------------------------------------
# The reader registry: one entry per file format, chosen by extension


@dataclass(frozen=True)
class TrajectoryReadOptions:
    """What :func:`load_trajectory` passes every reader (each uses what its format needs)."""

    markers: Sequence[str] | None = None
    max_gap_s: float = 0.1
    length_unit_m: float | None = None
    pelvis_joint: str | None = None
    #: Unit of a time column (``s``, ``ms``, ``us``, ``ns``); readers of frame rates ignore it.
    time_unit: str = "s"


@dataclass(frozen=True)
class TrajectoryReader:
    """One trajectory file format.

    ``read(path, options, notes)`` returns the pelvis samples at the recording's own times:
    ``time_s`` [s], ``x_m`` [m], ``y_m`` [m], ``heading_rad`` [rad], each of shape (N,), and
    :class:`HeadingLabels` (does the file name left and right unambiguously?), and appends
    anything the user should know to ``notes``.
    """

    name: str
    extensions: tuple[str, ...]
    read: Callable[[Path, TrajectoryReadOptions, list[str]], PelvisSamples]
    description: str
    #: Default zero-phase smoothing before resampling [Hz] (None: none).
    smoothing_hz: float | None = MARKER_SMOOTHING_HZ
    takes_pelvis_joint: bool = False


def _csv_reader(path: Path, options: TrajectoryReadOptions, notes: list[str]) -> PelvisSamples:
    if options.length_unit_m is not None:
        notes.append("length unit ignored: a trajectory CSV is in metres")
    from mrba_tune.data.logs import TIME_UNITS

    time_s, x_m, y_m, heading_rad = _read_csv(path)
    time_s = time_s * TIME_UNITS[options.time_unit]
    if time_s.size >= 2 and np.all(np.diff(time_s) > 0):
        # The yaw rate needs a plausible clock: the time checks first (the loader repeats them).
        check_time_column(str(path), time_s, options.max_gap_s, options.time_unit)
        check_heading_unit(str(path), time_s, heading_rad)
    labels = HeadingLabels(True, "a trajectory CSV gives the heading itself (column 'heading')")
    return time_s, x_m, y_m, heading_rad, labels


def _marker_reader(
    read: Callable[..., tuple[list[str], NDArray[np.float64], NDArray[np.float64]]],
) -> Callable[[Path, TrajectoryReadOptions, list[str]], PelvisSamples]:
    def reader(path: Path, options: TrajectoryReadOptions, notes: list[str]) -> PelvisSamples:
        labels, time_s, points_m = read(path, options.length_unit_m, notes)
        return _pelvis_from_markers(
            path, labels, time_s, points_m, options.markers, options.max_gap_s, notes
        )

    return reader


def _bvh_reader(path: Path, options: TrajectoryReadOptions, notes: list[str]) -> PelvisSamples:
    return _read_bvh(path, options.length_unit_m, notes, options.pelvis_joint)


_READERS = (
    TrajectoryReader(
        "csv",
        (".csv",),
        _csv_reader,
        "time [s], x [m], y [m], heading [rad] of the pelvis",
        smoothing_hz=None,
    ),
    TrajectoryReader("c3d", (".c3d",), _marker_reader(_read_c3d), "C3D waist markers (ezc3d)"),
    TrajectoryReader("trc", (".trc",), _marker_reader(_read_trc), "OpenSim TRC waist markers"),
    TrajectoryReader(
        "bvh", (".bvh",), _bvh_reader, "BVH skeleton, the hips' parent", takes_pelvis_joint=True
    ),
)
#: File extension (lower case, with the dot) -> reader; :func:`load_trajectory` chooses by it.
TRAJECTORY_READERS: Mapping[str, TrajectoryReader] = MappingProxyType(
    {extension: reader for reader in _READERS for extension in reader.extensions}
)
#: The extensions a trajectory file may have.
TRAJECTORY_EXTENSIONS: tuple[str, ...] = tuple(TRAJECTORY_READERS)
