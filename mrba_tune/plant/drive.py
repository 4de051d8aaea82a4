"""The motor driver's wheel-speed loop: the component between the follower's command
(v_r, w_r) and the wheel voltages.

The paper does not describe it: its controller outputs (v_r, w_r) and its model of the base is
kinematic (eq. 2), which is the ``ideal`` drive here. A real powered-wheelchair base has a motor
driver that closes a speed loop per wheel at its own rate (commonly 1-20 kHz), on its own speed
estimate, with a bandwidth, an optional inverse-model feed-forward and saturation at the battery
voltage. What the follower's gains can do depends on it, so it is a documented, configurable
component (``robot.drive`` in a settings or study file).

The model, per wheel, at the drive's rate f_d (period T_d = 1 / f_d, an integer number
``periods_per_sample`` of drive periods per controller sample)::

    speed estimate  w_est[j] = (angle[j] - angle[j-1]) / T_d         speed_estimate: difference
                                (encoder counts when the encoders are quantised)
                    w_est[j] = w[j]                                   speed_estimate: exact
                    optional low-pass  w_f[j] = a w_f[j-1] + (1 - a) w_est[j],
                                       a = exp(-2 pi f_c T_d)          (speed_filter_hz = f_c > 0)
    PI              V[j] = kp (w_ref - w_f[j]) + ki I[j]  (+ feed-forward
                           (b w_ref + tau_c sgn(w_ref) + tau_0) / k_u)
                    I[j+1] = I[j] + T_d (w_ref - w_f[j]) unless V saturates (conditional
                    integration)
    saturation      |V| <= battery voltage; V held over the drive period
    design          pole-zero cancellation of the identified k_u / (J s + b):
                    kp = bandwidth J / k_u, ki = kp b / J

``ideal``: the wheels run at their references from the start of each controller sample
(the paper's kinematic base); no voltage limit (the voltage reported is the steady-state
voltage of that speed). ``saturation: false`` drops the battery limit of a speed loop.

Presets (``DRIVE_PRESETS``; any field can be overridden):

- ``ideal``: the paper's kinematic model, eq. (2).
- ``paper``: the paper's conditions as we read them: a near-ideal drive. The paper names a 24 V
  battery but describes neither a drive nor a voltage limit in its simulation; we read it as a
  velocity-controlled base that responds within one controller sample: 1 kHz speed loop on an
  exact speed estimate, 200 rad/s bandwidth (time constant 5 ms), feed-forward, and no voltage
  saturation. Turning saturation on is one of the changes the README's one-change table shows.
- ``default``: a plausible commercial powered-wheelchair drive (our assumption, replace it with a
  fitted bandwidth from your own step logs, see :func:`fit_speed_step`): 1 kHz speed loop (the
  low end of the 1-20 kHz of common motor drivers), encoder difference over one drive period
  (4096 counts per revolution, so one count per millisecond is 1.53 rad/s) low-passed at 50 Hz,
  60 rad/s (about 10 Hz) bandwidth, feed-forward, 24 V saturation.
- ``pi-200hz``: the first release's model, kept to reproduce its numbers: PI at the controller's
  200 Hz on a one-sample encoder difference, 30 rad/s, feed-forward.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune import checks
from mrba_tune.errors import ConfigError, closest_match, reject_unknown_keys

Array = NDArray[np.float64]

DRIVE_KINDS = ("ideal", "speed-loop")
SPEED_ESTIMATES = ("difference", "exact")
#: The fastest drive speed loop accepted [Hz]. Commercial motor drivers close their speed loops
#: at 1-20 kHz; 100 kHz is five times the fastest, and bounds the simulated drive periods.
MAX_DRIVE_RATE_HZ = 100_000.0
#: The most drive periods a controller sample may hold: 100 kHz under a 200 Hz follower. The
#: simulators step the drive once a period, so this bounds their work per sample (a 2e8 Hz
#: drive under a 1e-6 Hz controller would otherwise ask for 2e14 steps a sample).
MAX_DRIVE_PERIODS_PER_SAMPLE = 500


@dataclass(frozen=True)
class DriveModel:
    """The wheel-speed loop of the motor driver (module docstring). SI units."""

    kind: str = "speed-loop"
    rate_hz: float = 1000.0
    bandwidth_rad_s: float = 60.0
    speed_estimate: str = "difference"
    speed_filter_hz: float = 50.0  # 0: no filter
    feedforward: bool = True
    saturation: bool = True  # the voltage saturates at the battery voltage
    preset: str = "default"  # the preset it started from ("custom" when built by hand)

    def __post_init__(self) -> None:
        if self.kind not in DRIVE_KINDS:
            raise ConfigError(
                f"drive kind {self.kind!r} unknown{closest_match(self.kind, DRIVE_KINDS)}; "
                f"expected one of {list(DRIVE_KINDS)}"
            )
        if self.speed_estimate not in SPEED_ESTIMATES:
            raise ConfigError(
                f"drive speed_estimate {self.speed_estimate!r} unknown"
                f"{closest_match(self.speed_estimate, SPEED_ESTIMATES)}; expected one of "
                f"{list(SPEED_ESTIMATES)}"
            )
        for name in ("rate_hz", "bandwidth_rad_s"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ConfigError(f"drive {name} must be a finite number > 0, found {value!r}")
        if self.rate_hz > MAX_DRIVE_RATE_HZ:
            raise ConfigError(
                f"drive rate_hz = {self.rate_hz:g} is above the documented maximum "
                f"{MAX_DRIVE_RATE_HZ:g} Hz (motor drivers run their speed loops at 1-20 kHz)"
            )
        # A loop sampled at f_d cannot be faster than its Nyquist frequency pi f_d [rad/s].
        if self.bandwidth_rad_s > math.pi * self.rate_hz:
            raise ConfigError(
                f"drive bandwidth_rad_s = {self.bandwidth_rad_s:g} is above pi * rate_hz = "
                f"{math.pi * self.rate_hz:g} rad/s, the Nyquist frequency of the drive's own "
                "sampling; lower it or raise rate_hz"
            )
        filter_hz = self.speed_filter_hz
        if isinstance(filter_hz, bool) or not (math.isfinite(filter_hz) and filter_hz >= 0):
            raise ConfigError(f"drive speed_filter_hz must be >= 0 (0: none), found {filter_hz!r}")
        if filter_hz >= self.rate_hz / 2:
            raise ConfigError(
                f"drive speed_filter_hz = {filter_hz} must be below half the drive rate "
                f"({self.rate_hz / 2} Hz)"
            )
        for name in ("feedforward", "saturation"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(
                    f"drive {name} must be true or false, found {getattr(self, name)!r}"
                )

    @property
    def ideal(self) -> bool:
        return self.kind == "ideal"

    def periods_per_sample(self, controller_rate_hz: float) -> int:
        """Drive periods per controller sample; the drive rate must be a whole multiple."""
        if self.ideal:
            return 1
        ratio = self.rate_hz / controller_rate_hz
        if not math.isfinite(ratio) or ratio > MAX_DRIVE_PERIODS_PER_SAMPLE + 0.5:
            raise ConfigError(
                f"drive rate_hz = {self.rate_hz:g} over the controller rate "
                f"{controller_rate_hz:g} Hz is {ratio:g} drive periods a sample, above the "
                f"documented maximum {MAX_DRIVE_PERIODS_PER_SAMPLE}"
            )
        count = round(ratio)
        if count < 1 or abs(ratio - count) > 1e-9 * ratio:
            raise ConfigError(
                f"drive rate_hz = {self.rate_hz} must be a whole multiple of the controller "
                f"rate {controller_rate_hz} Hz"
            )
        return int(count)

    def filter_memory(self) -> float:
        """a = exp(-2 pi f_c T_d) of the speed filter (0 without a filter)."""
        if self.speed_filter_hz == 0.0:
            return 0.0
        return math.exp(-2.0 * math.pi * self.speed_filter_hz / self.rate_hz)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["rate_hz"] = float(self.rate_hz)
        out["bandwidth_rad_s"] = float(self.bandwidth_rad_s)
        out["speed_filter_hz"] = float(self.speed_filter_hz)
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "drive") -> DriveModel:
        """A drive from a preset name or a mapping ``{preset: NAME, field: value, ...}``."""
        return drive_from_setting(data, where)

    def label(self) -> str:
        """Short human-readable description, e.g. for table rows."""
        if self.ideal:
            return "ideal (kinematic base)"
        estimate = (
            "exact speed"
            if self.speed_estimate == "exact"
            else "encoder difference"
            + (f", {self.speed_filter_hz:g} Hz filter" if self.speed_filter_hz else "")
        )
        return (
            f"{self.preset}: {self.rate_hz:g} Hz speed loop, {self.bandwidth_rad_s:g} rad/s, "
            f"{estimate}{', feed-forward' if self.feedforward else ''}"
            f"{'' if self.saturation else ', no voltage limit'}"
        )


DRIVE_PRESETS: dict[str, DriveModel] = {
    "ideal": DriveModel(kind="ideal", preset="ideal"),
    "paper": DriveModel(
        rate_hz=1000.0,
        bandwidth_rad_s=200.0,
        speed_estimate="exact",
        speed_filter_hz=0.0,
        saturation=False,
        preset="paper",
    ),
    "default": DriveModel(),
    "pi-200hz": DriveModel(
        rate_hz=200.0,
        bandwidth_rad_s=30.0,
        speed_estimate="difference",
        speed_filter_hz=0.0,
        preset="pi-200hz",
    ),
}
DEFAULT_DRIVE = DRIVE_PRESETS["default"]


def drive_from_setting(value: Any, where: str = "drive") -> DriveModel:
    """A :class:`DriveModel` from a settings value: a preset name, or a mapping of fields with an
    optional ``preset`` to start from (default ``default``). Unknown keys are errors."""
    if isinstance(value, DriveModel):
        return value
    if isinstance(value, str):
        if value not in DRIVE_PRESETS:
            raise ConfigError(
                f"{where}: drive preset {value!r} unknown{closest_match(value, DRIVE_PRESETS)}; "
                f"expected one of {list(DRIVE_PRESETS)} or a mapping of drive fields"
            )
        return DRIVE_PRESETS[value]
    if not isinstance(value, dict):
        raise ConfigError(
            f"{where}: expected a drive preset name ({', '.join(DRIVE_PRESETS)}) or a mapping, "
            f"found {type(value).__name__}"
        )
    names = {f.name for f in fields(DriveModel)}
    reject_unknown_keys(value, names, where)
    preset_name = value.get("preset", "default")
    base = drive_from_setting(preset_name, f"{where}.preset")
    changes: dict[str, Any] = {}
    for name, item in value.items():
        if name == "preset":
            continue
        item = checks.like_default(item, getattr(base, name), f"{where}.{name}")
        changes[name] = item
    if changes:
        changes.setdefault("preset", preset_name if not changes else f"{preset_name} (modified)")
    try:
        return replace(base, **changes)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None


# --------------------------------------------------------------------------------------------
# The PI design and a fit of the closed speed loop from step logs
# --------------------------------------------------------------------------------------------


def drive_pi_gains(
    inertia: Array | float,
    input_gain: Array | float,
    viscous_friction: Array | float,
    bandwidth_rad_s: float,
) -> tuple[Array, Array]:
    """(kp [V s/rad], ki [V/rad]) by pole-zero cancellation of the first-order wheel
    ``k_u / (J s + b)``: kp = bandwidth J / k_u, ki = kp b / J (per wheel, arrays)."""
    inertia_a = np.asarray(inertia, dtype=float)
    kp = bandwidth_rad_s * inertia_a / np.asarray(input_gain, dtype=float)
    return kp, kp * np.asarray(viscous_friction, dtype=float) / inertia_a


@dataclass(frozen=True)
class SpeedStepFit:
    """A first- or second-order fit of a drive's closed-loop response to a speed step."""

    order: int
    bandwidth_rad_s: float  # first order: 1 / time constant; second order: natural frequency
    damping: float | None  # second order only
    delay_s: float
    gain: float
    rmse_rad_s: float
    fit_percent: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def step_response(
    time_s: Array, order: int, bandwidth_rad_s: float, damping: float, delay_s: float, gain: float
) -> Array:
    """Unit-step response (times ``gain``) of a first- or second-order lag after ``delay_s``."""
    t = np.maximum(np.asarray(time_s, dtype=float) - delay_s, 0.0)
    w = bandwidth_rad_s
    if order == 1:
        return gain * (1.0 - np.exp(-w * t))
    z = damping
    if z < 1.0:
        wd = w * math.sqrt(1.0 - z * z)
        shape = 1.0 - np.exp(-z * w * t) * (
            np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)
        )
    elif z == 1.0:
        shape = 1.0 - np.exp(-w * t) * (1.0 + w * t)
    else:
        root = math.sqrt(z * z - 1.0)
        p1, p2 = w * (z - root), w * (z + root)
        shape = 1.0 - (p2 * np.exp(-p1 * t) - p1 * np.exp(-p2 * t)) / (p2 - p1)
    return gain * shape


def fit_speed_step(
    time_s: Array, reference_rad_s: Array, speed_rad_s: Array, order: int = 1
) -> SpeedStepFit:
    """Fit the closed speed loop to a logged step of the wheel-speed reference.

    ``time_s`` (N,), ``reference_rad_s`` (N,) holding one step (from the value before the step to
    the value after it), ``speed_rad_s`` (N,) the measured wheel speed. The response is
    normalised by the step size and fitted by nonlinear least squares (``order`` 1: bandwidth,
    delay, gain; 2: natural frequency, damping, delay, gain).
    """
    from scipy.optimize import least_squares

    from mrba_tune.errors import BadInputError

    t = np.asarray(time_s, dtype=float)
    ref = np.asarray(reference_rad_s, dtype=float)
    y = np.asarray(speed_rad_s, dtype=float)
    if not (t.shape == ref.shape == y.shape) or t.ndim != 1 or t.size < 20:
        raise BadInputError(
            "speed step fit: time, reference and speed must be 1-D, same length >= 20"
        )
    if not np.all(np.isfinite(np.concatenate([t, ref, y]))) or np.any(np.diff(t) <= 0):
        raise BadInputError("speed step fit: values must be finite and time strictly increasing")
    if order not in (1, 2):
        raise ConfigError(f"speed step fit: order must be 1 or 2, found {order}")
    jumps = np.flatnonzero(np.abs(np.diff(ref)) > 1e-9 * max(1.0, float(np.max(np.abs(ref)))))
    if jumps.size != 1:
        raise BadInputError(
            f"speed step fit: the reference must hold exactly one step, found {jumps.size} changes"
        )
    start = int(jumps[0]) + 1
    before, after = float(ref[start - 1]), float(ref[start])
    size = after - before
    tau = t[start:] - t[start]
    response = (y[start:] - before) / size
    span = float(tau[-1])
    # Positive parameters by their logs; the delay as a square (it may be zero).
    first_delay = math.sqrt(0.02 * span)
    if order == 1:
        x0 = np.array([math.log(5.0 / span), first_delay, 1.0])

        def model(x: Array) -> Array:
            return step_response(tau, 1, math.exp(x[0]), 0.0, x[1] ** 2, x[2])

    else:
        x0 = np.array([math.log(5.0 / span), math.log(0.7), first_delay, 1.0])

        def model(x: Array) -> Array:
            return step_response(tau, 2, math.exp(x[0]), math.exp(x[1]), x[2] ** 2, x[3])

    solution = least_squares(lambda x: model(x) - response, x0, method="lm")
    x = solution.x
    residual = (model(x) - response) * size
    rmse = float(np.sqrt(np.mean(residual**2)))
    spread = float(np.linalg.norm(y[start:] - np.mean(y[start:])))
    fit = 100.0 * (1.0 - float(np.linalg.norm(residual)) / spread) if spread > 0 else 0.0
    if order == 1:
        return SpeedStepFit(1, math.exp(x[0]), None, float(x[1]) ** 2, float(x[2]), rmse, fit)
    return SpeedStepFit(2, math.exp(x[0]), math.exp(x[1]), float(x[2]) ** 2, float(x[3]), rmse, fit)
