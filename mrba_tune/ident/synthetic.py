"""Synthetic MRBA-like drive logs from a documented reference parameter set (known truth).

The MRBA's own drive logs are not public, so the identification is tested on logs simulated from
:data:`REFERENCE_WHEELS`, a parameter set plausible for a 24 V powered wheelchair base with
0.17 m wheels: mechanical time constant J/b = 0.25 s and top speed about 10.4-10.7 rad/s =
1.8 m/s at 24 V. Each wheel's ``inertia`` is the equivalent inertia it drives (its own and its
share of a ~100 kg base and user: J_w + M r^2 / 4 = 0.05 + 100 * 0.17^2 / 4 = 0.77 kg m^2);
Coulomb friction ~1.5 N m is the rolling resistance of 100 kg on 2 wheels
(0.015 * 981 N * 0.17 m / 2 = 1.25 N m) plus bearings; the input gain is what a geared BLDC drive
gives at the wheel. The torque offsets (0.3 and -0.25 N m: a driver's current-sense offset or a
slight slope) are large enough to be determined to 2% from about a minute of data; an offset of
0.1 N m would carry a 95% interval of several percent of its value.

Excitation (voltages held over each sample, 200 Hz): steps of several heights and both signs,
PRBS, chirps (0.05-5 Hz) and slow ramps through zero speed so Coulomb friction shows. The two
wheels get different voltages (forward motion plus turning).

Sensors: ``velocity`` logs carry the true speed plus white Gaussian noise (0.05 rad/s, a
driver's speed estimate); ``counts`` logs carry the 4096-count encoder reading
``floor(angle 4096 / 2 pi)`` (quantisation only); single-axis ``position`` logs carry the
angle quantised to 4096 counts a revolution. The truth is simulated with the exact first-order
step (:func:`mrba_tune.ident.motor_model.first_order_step`) on a grid ten times finer than the log,
with the voltage held over each log sample, so the logs are exact samples of the
continuous-time model (the angle is integrated with the trapezoidal rule on the fine grid).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.ident.motor_model import (
    FIRST_ORDER_PARAMETERS,
    LINEAR_PARAMETERS,
    ChannelModel,
    MotorModel,
    Parameter,
)

REFERENCE_WHEELS: dict[str, dict[str, float]] = {
    "left": {
        "inertia": 0.78,
        "input_gain": 1.42,
        "viscous_friction": 3.1,
        "coulomb_friction": 1.5,
        "torque_offset": 0.30,
    },
    "right": {
        "inertia": 0.75,
        "input_gain": 1.38,
        "viscous_friction": 3.0,
        "coulomb_friction": 1.4,
        "torque_offset": -0.25,
    },
}
"""Per-wheel reference parameters (SI: kg m^2, N m/V, N m s/rad, N m, N m)."""

REFERENCE_AXIS: dict[str, float] = {
    "inertia": 2.0e-4,
    "input_gain": 0.02,
    "viscous_friction": 1.0e-3,
    "coulomb_friction": 4.0e-3,
    "torque_offset": 2.0e-4,
}
"""A small geared DC servo axis for the single-axis position log (time constant 0.2 s)."""

REFERENCE_LINEAR: dict[str, float] = {
    "inertia": 2.0,
    "input_gain": 5.0,
    "viscous_friction": 10.0,
    "coulomb_friction": 1.5,
    "torque_offset": 0.2,
}
"""A linear (prismatic) axis: a 2 kg carriage on a belt drive (kg, N/V, N s/m, N, N; J/b 0.2 s)."""

#: Resolution of the linear axis's position scale [m] (an optical linear encoder).
LINEAR_RESOLUTION_M = 1e-6

REFERENCE_COUPLING: dict[str, float] = {"base_mass": 100.0, "yaw_inertia": 12.0}
"""Base mass [kg] and yaw inertia [kg m^2] for coupled-structure truth (with wheel inertia 0.05)."""

VELOCITY_NOISE_RAD_S = 0.05
COUNTS_PER_REV = 4096
SEED = 20261213


def reference_model(structure: str = "first-order") -> MotorModel:
    """The reference parameters as a model file (truth for tests and the PROVENANCE table)."""
    if structure == "axis":
        channels = {"axis": _channel(REFERENCE_AXIS)}
        return MotorModel("first-order", 500.0, channels, {"reference": "REFERENCE_AXIS"})
    if structure == "linear":
        channels = {"axis": _channel(REFERENCE_LINEAR, LINEAR_PARAMETERS)}
        reference: dict[str, Any] = {"reference": "REFERENCE_LINEAR"}
        return MotorModel("first-order", 1000.0, channels, reference, axis="linear")
    if structure == "coupled":
        wheels = {c: {**p, "inertia": 0.05} for c, p in REFERENCE_WHEELS.items()}
        extra = {
            "coupling": {
                "wheel_radius_m": 0.17,
                "track_width_m": 0.56,
                "parameters": {
                    "base_mass": {"value": REFERENCE_COUPLING["base_mass"], "unit": "kg"},
                    "yaw_inertia": {"value": REFERENCE_COUPLING["yaw_inertia"], "unit": "kg m^2"},
                },
            }
        }
        return MotorModel("coupled", 200.0, {c: _channel(p) for c, p in wheels.items()}, extra)
    channels = {c: _channel(p) for c, p in REFERENCE_WHEELS.items()}
    return MotorModel("first-order", 200.0, channels, {"reference": "REFERENCE_WHEELS"})


def _channel(
    values: Mapping[str, float], parameter_units: Mapping[str, str] = FIRST_ORDER_PARAMETERS
) -> ChannelModel:
    units = dict(parameter_units)
    units["dead_zone"] = "V"
    return ChannelModel({k: Parameter(float(v), 0.0, units[k], True) for k, v in values.items()})


# ---------------------------------------------------------------------------------------------
# Excitation signals, each of shape (N,) [V]
def steps(
    rng: np.random.Generator, time_s: NDArray[np.float64], peak_V: float
) -> NDArray[np.float64]:
    """Piecewise-constant levels held 1.5-4 s, both signs, with rests at 0 V."""
    out = np.zeros_like(time_s)
    t = float(time_s[0])
    while t < time_s[-1]:
        hold = rng.uniform(1.5, 4.0)
        level = 0.0 if rng.random() < 0.25 else rng.uniform(0.2, 1.0) * peak_V * rng.choice([-1, 1])
        out[(time_s >= t) & (time_s < t + hold)] = level
        t += hold
    return out


def prbs(
    rng: np.random.Generator, time_s: NDArray[np.float64], amplitude_V: float, clock_s: float
) -> NDArray[np.float64]:
    """Pseudo-random binary sequence +/- amplitude, switching on a ``clock_s`` grid."""
    ticks = np.floor((time_s - time_s[0]) / clock_s).astype(int)
    levels = rng.choice([-1.0, 1.0], size=ticks[-1] + 1)
    return amplitude_V * levels[ticks]


def chirp(
    time_s: NDArray[np.float64], amplitude_V: float, f0_hz: float, f1_hz: float
) -> NDArray[np.float64]:
    """Logarithmic chirp from ``f0_hz`` to ``f1_hz`` over the span of ``time_s``."""
    from scipy.signal import chirp as scipy_chirp

    t = time_s - time_s[0]
    return amplitude_V * scipy_chirp(t, f0_hz, t[-1], f1_hz, method="logarithmic")


def ramps(time_s: NDArray[np.float64], peak_V: float, period_s: float) -> NDArray[np.float64]:
    """Triangle wave through zero: slow ramps let the speed cross zero (Coulomb friction)."""
    phase = ((time_s - time_s[0]) / period_s) % 1.0
    return peak_V * (4.0 * np.abs(phase - 0.5) - 1.0)


def excitation(
    rng: np.random.Generator, time_s: NDArray[np.float64], kind: str, peak_V: float
) -> NDArray[np.float64]:
    """One of ``steps``, ``prbs``, ``chirp``, ``ramps`` or ``mixed`` (a quarter of each)."""
    if kind == "steps":
        return steps(rng, time_s, peak_V)
    if kind == "prbs":
        return prbs(rng, time_s, 0.5 * peak_V, 0.3) + 0.25 * peak_V * rng.choice([-1, 1])
    if kind == "chirp":
        return chirp(time_s, 0.7 * peak_V, 0.05, 5.0)
    if kind == "ramps":
        return ramps(time_s, 0.8 * peak_V, 10.0)
    if kind == "mixed":
        parts = np.array_split(np.arange(time_s.size), 4)
        out = np.zeros_like(time_s)
        for index, sub in zip(parts, ("steps", "prbs", "chirp", "ramps"), strict=False):
            out[index] = excitation(rng, time_s[index], sub, peak_V)
        return out
    raise ValueError(f"unknown excitation kind {kind!r}")


# ---------------------------------------------------------------------------------------------
# Simulation of the truth
@dataclass(frozen=True)
class SyntheticLog:
    """Columns of a synthetic drive log and the noise-free truth behind them."""

    time_s: NDArray[np.float64]
    columns: dict[str, NDArray[np.float64]]
    true_speed_rad_s: NDArray[np.float64]  # (N, C)


def simulate_truth(
    time_s: NDArray[np.float64],
    voltage_V: NDArray[np.float64],
    model: MotorModel,
    substeps: int = 10,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True speed and angle of shape (N, C) under sample-and-hold voltages (C = model channels)."""
    dt = np.diff(time_s)
    n, nc = voltage_V.shape
    names = model.channel_names
    p = {k: np.array([model.channels[c].value(k) for c in names]) for k in FIRST_ORDER_PARAMETERS}
    dead = np.array(
        [
            model.channels[c].value("dead_zone")
            if "dead_zone" in model.channels[c].parameters
            else 0.0
            for c in names
        ]
    )
    speed = np.zeros((n, nc))
    angle = np.zeros((n, nc))
    w = np.zeros(nc)
    theta = np.zeros(nc)
    spec, shared = model.structure_spec, model.shared_values()
    channel_values = {**p, "dead_zone": dead}
    for k in range(n - 1):
        h = dt[k] / substeps
        for _ in range(substeps):
            w_next = spec.step(w, voltage_V[k], h, channel_values, shared)
            theta = theta + h * (w + w_next) / 2
            w = w_next
        speed[k + 1] = w
        angle[k + 1] = theta
    return speed, angle


def make_log(
    rng: np.random.Generator,
    model: MotorModel,
    duration_s: float,
    rate_hz: float,
    kinds: tuple[str, ...],
    sensor: str,
    peak_V: float = 20.0,
    noise_rad_s: float = VELOCITY_NOISE_RAD_S,
) -> SyntheticLog:
    """One synthetic experiment.

    Parameters
    ----------
    kinds : tuple of str
        Excitation per channel (see :func:`excitation`); the right wheel of a two-wheel log gets
        its own draw, so the wheels turn the base as well as drive it.
    sensor : {"velocity", "counts", "position"}
        What the log records (module docstring).
    """
    time_s = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    names = model.channel_names
    voltage = np.column_stack(
        [excitation(rng, time_s, kinds[k % len(kinds)], peak_V) for k in range(len(names))]
    )
    voltage = np.round(voltage, 3)  # the drive's PWM resolution, logged as applied
    # The exact step needs no substeps for speed; the angle's trapezoidal rule gets ten.
    speed, angle = simulate_truth(
        time_s, voltage, model, substeps=1 if sensor == "velocity" else 10
    )
    suffix = (lambda c: "") if names == ("axis",) else (lambda c: f"_{c}")
    columns: dict[str, NDArray[np.float64]] = {}
    for k, c in enumerate(names):
        columns[f"voltage{suffix(c)}"] = voltage[:, k]
    for k, c in enumerate(names):
        if sensor == "velocity":
            columns[f"velocity{suffix(c)}"] = speed[:, k] + noise_rad_s * rng.standard_normal(
                time_s.size
            )
        elif sensor == "counts":
            columns[f"counts{suffix(c)}"] = np.floor(angle[:, k] * COUNTS_PER_REV / (2 * np.pi))
        elif sensor == "position" and model.axis == "linear":
            counts = np.floor(angle[:, k] / LINEAR_RESOLUTION_M)
            columns[f"position{suffix(c)}"] = counts * LINEAR_RESOLUTION_M
        elif sensor == "position":
            counts = np.floor(angle[:, k] * COUNTS_PER_REV / (2 * np.pi))
            columns[f"position{suffix(c)}"] = counts * (2 * np.pi / COUNTS_PER_REV)
        else:
            raise ValueError(f"unknown sensor {sensor!r}")
    return SyntheticLog(time_s, columns, speed)


# ---------------------------------------------------------------------------------------------
# The shipped data set
DATASET: tuple[tuple[str, str, float, float, tuple[str, ...], str], ...] = (
    # file, model, duration [s], rate [Hz], excitation per wheel, sensor
    ("estimation_1.csv", "wheels", 60.0, 200.0, ("steps", "ramps"), "velocity"),
    ("estimation_2.csv", "wheels", 60.0, 200.0, ("prbs", "chirp"), "velocity"),
    ("estimation_3.csv", "wheels", 60.0, 200.0, ("mixed", "steps"), "velocity"),
    ("validation_1.csv", "wheels", 40.0, 200.0, ("mixed", "prbs"), "velocity"),
    ("validation_2.csv", "wheels", 40.0, 200.0, ("ramps", "mixed"), "velocity"),
    ("counts_estimation.parquet", "wheels", 60.0, 200.0, ("mixed", "steps"), "counts"),
    ("counts_validation.parquet", "wheels", 40.0, 200.0, ("steps", "mixed"), "counts"),
    ("axis_estimation.csv", "axis", 30.0, 500.0, ("mixed",), "position"),
    ("axis_validation.csv", "axis", 20.0, 500.0, ("steps",), "position"),
    ("linear_estimation.csv", "linear", 20.0, 1000.0, ("mixed",), "position"),
    ("linear_validation.csv", "linear", 10.0, 1000.0, ("mixed",), "position"),
)
#: Peak excitation voltage per model [V].
PEAK_V = {"wheels": 20.0, "axis": 10.0, "linear": 4.0}


def write_dataset(
    directory: str | os.PathLike[str],
    seed: int = SEED,
    progress: Callable[[str], None] | None = None,
) -> list[Path]:
    """Regenerate every synthetic log, the reference model files and PROVENANCE.md.

    ``progress`` (optional) is called with each log's file name once it is written (there are
    ``len(DATASET)`` logs).
    """
    from mrba_tune.data.logs import write_drive_log
    from mrba_tune.fileio import write_text_atomic

    out = Path(directory)
    rng = np.random.default_rng(seed)
    written: list[Path] = []
    models = {
        "wheels": reference_model(),
        "axis": reference_model("axis"),
        "linear": reference_model("linear"),
    }
    for name, which, duration, rate, kinds, sensor in DATASET:
        log = make_log(rng, models[which], duration, rate, kinds, sensor, peak_V=PEAK_V[which])
        precision = {"velocity": "%.6g"}.get(sensor, "%.7g" if which != "linear" else "%.9g")
        write_drive_log(out / name, log.time_s, log.columns, float_format=precision)
        written.append(out / name)
        if progress is not None:
            progress(name)
    models["wheels"].save(out / "reference_wheels.yaml")
    models["axis"].save(out / "reference_axis.yaml")
    models["linear"].save(out / "reference_linear.yaml")
    written += [out / f"reference_{n}.yaml" for n in ("wheels", "axis", "linear")]
    write_text_atomic(out / "PROVENANCE.md", provenance_text(seed))
    written.append(out / "PROVENANCE.md")
    return written


def provenance_text(seed: int) -> str:
    """PROVENANCE.md of the synthetic data set: how it was made and the truth behind it."""
    lines = [
        "# Synthetic MRBA-like drive logs",
        "",
        "Generated by `mrba-tune make-drive-logs --out datasets/drive/synthetic "
        f"--seed {seed}` (module `mrba_tune.ident.synthetic`); regenerate with `make data`.",
        "License: same as the project (MIT); no third-party data.",
        "",
        "## Model (truth)",
        "First-order wheel `inertia * w' = input_gain * V - viscous_friction * w - "
        "coulomb_friction * sgn(w) - torque_offset`, voltage held over each sample, simulated "
        "exactly on a grid 10 times finer than the log.",
        "",
        "| parameter | unit | left | right | single axis |",
        "|---|---|---|---|---|",
    ]
    for p, unit in FIRST_ORDER_PARAMETERS.items():
        lines.append(
            f"| {p} | {unit} | {REFERENCE_WHEELS['left'][p]:g} | "
            f"{REFERENCE_WHEELS['right'][p]:g} | {REFERENCE_AXIS[p]:g} |"
        )
    lines += [
        "",
        "Wheels: time constant J/b = 0.25 s; top speed at 24 V about 10.4-10.7 rad/s = 1.8 m/s "
        "with "
        "0.17 m wheels. The inertia is the equivalent inertia each wheel drives (wheel plus its "
        "share of a ~100 kg base and user). Single axis: a small geared DC servo, J/b = 0.2 s. "
        "The same values are in `reference_wheels.yaml` and `reference_axis.yaml` (model files, "
        "all parameters marked fixed).",
        "",
        "Linear axis (`axis: linear`, `reference_linear.yaml`): a 2 kg carriage, "
        + ", ".join(f"{p} {REFERENCE_LINEAR[p]:g} {u}" for p, u in LINEAR_PARAMETERS.items())
        + f"; J/b = 0.2 s; position from a {LINEAR_RESOLUTION_M * 1e6:g} um linear scale [m].",
        "",
        "## Files",
        "| file | channels | duration | rate | excitation | sensor |",
        "|---|---|---|---|---|---|",
    ]
    for name, which, duration, rate, kinds, sensor in DATASET:
        chans = {"wheels": "left, right", "axis": "single axis"}.get(which, "linear axis")
        lines.append(
            f"| {name} | {chans} | {duration:g} s | {rate:g} Hz | {' / '.join(kinds)} | {sensor} |"
        )
    lines += [
        "",
        "Voltages: within +/- 20 V (wheels), 10 V (axis) or 4 V (linear axis), rounded to 1 mV, "
        "logged as applied. "
        f"`velocity` = true speed + white Gaussian noise ({VELOCITY_NOISE_RAD_S} rad/s). "
        f"`counts` = floor(angle * {COUNTS_PER_REV} / 2 pi) (quantisation only). "
        f"`position` = the angle quantised to {COUNTS_PER_REV} counts a revolution [rad] "
        f"(linear axis: floor(x / {LINEAR_RESOLUTION_M:g} m) * {LINEAR_RESOLUTION_M:g} m).",
        "",
        "Identifiability: voltage and speed identify only ratios; fix one parameter "
        "(e.g. `--fix left.input_gain=1.42 --fix right.input_gain=1.38`) to recover the table "
        "above.",
    ]
    return "\n".join(lines) + "\n"


def summary(model: MotorModel) -> dict[str, Any]:
    """Time constant and top speed at 24 V per channel (for docs and tests)."""
    out = {}
    for name, channel in model.channels.items():
        j, k, b = (channel.value(p) for p in ("inertia", "input_gain", "viscous_friction"))
        tc, t0 = channel.value("coulomb_friction"), channel.value("torque_offset")
        out[name] = {"time_constant_s": j / b, "top_speed_rad_s": (24.0 * k - tc - t0) / b}
    return out


def to_drive_log(log: SyntheticLog, label: str = "synthetic") -> Any:
    """The synthetic columns as a :class:`mrba_tune.data.logs.DriveLog` (without writing a file)."""
    from mrba_tune.data.logs import DriveLog

    voltages = sorted(k for k in log.columns if k.startswith("voltage"))
    names = tuple(k.split("_", 1)[1] if "_" in k else "axis" for k in voltages)
    order = {"left": 0, "right": 1, "axis": 2}
    names = tuple(sorted(names, key=order.__getitem__))
    suffix = {n: "" if n == "axis" else f"_{n}" for n in names}
    motion_kind = next(
        k for k in ("velocity", "counts", "position") if any(c.startswith(k) for c in log.columns)
    )
    motion = np.column_stack([log.columns[f"{motion_kind}{suffix[n]}"] for n in names])
    if motion_kind == "counts":
        motion = motion * (2 * np.pi / COUNTS_PER_REV)
    return DriveLog(
        label,
        log.time_s,
        np.column_stack([log.columns[f"voltage{suffix[n]}"] for n in names]),
        motion,
        "velocity" if motion_kind == "velocity" else "position",
        names,
        motion_kind,
    )
