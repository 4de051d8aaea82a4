"""Loop margins of the user-following loop: a certificate that tells designs apart.

Why not the spectral radius alone. With a speed-loop drive the closed loop keeps the wheel's
mechanical mode near exp(-h b / J) (0.980 for J / b = 0.25 s at 200 Hz): no follower gain moves
it, so the spectral radius of every drive-and-delay combination sits at 0.98-0.99 and says only
"stable". The figures here are input-output properties of the follower loop, so a slow mode that
the gains cannot move does not pin them: they measure how far the loop is from instability, not
how slowly its slowest mode decays. The spectral radius stays as the stability verdict.

Where the loop is broken. Per axis, on the matrices :mod:`mrba_tune.control.stability` builds
(:func:`~mrba_tune.control.stability.plant_input_loop`): at the plant input, between the command
the plant receives (v[k - n] after the computation delay: the wheel-speed reference of a
speed-loop drive, the base velocity of the ideal drive) and the plant. A perturbation there is
one the controller does not know of: its own copy of v[k - n] (the ``applied`` observer input)
is unchanged. With ``s[k+1] = A s + b w`` and the plant's input ``u = c s + w``::

    input sensitivity  S(z) = 1 + c (z I - A)^-1 b                       (w -> u)
    loop gain          L(z) = 1 / S(z) - 1 = -c (z I - A + b c)^-1 b    (negative feedback)

Figures (worst over the two wheels of an identified model, each on both sides, see
:func:`~mrba_tune.control.stability.single_wheel_plants`):

- ``disk_margin``: alpha = 1 / max |S - 1/2| over frequency (the balanced disk margin, skew
  sigma = 0, of Seiler, Packard and Gahinet, "An introduction to disk margins", IEEE Control
  Systems Magazine 40(5), 2020). The loop stays stable for any gain in
  [(2 - alpha) / (2 + alpha), (2 + alpha) / (2 - alpha)] *and* phase within
  +/- 2 atan(alpha / 2) at the same time (``disk_gain_margin_db``, ``disk_phase_margin_deg``).
- ``gain_margin_db``, ``gain_margin_low_db``: the classical margins, from the crossings of the
  negative real axis by L: the loop gain can rise by ``gain_margin_db`` (None: no limit) and
  fall by ``-gain_margin_low_db`` (None: no limit; the proposed law behaves as a PI-like
  controller on an integrating plant and usually has none) before the loop is unstable.
- ``phase_margin_deg``: the smallest 180 deg + arg L over the gain crossovers |L| = 1.
- ``delay_margin_samples`` (and ``delay_margin_ms``): the extra pure delay at the plant input,
  beyond the gain file's own, that makes the loop marginal: the smallest PM_i / (w_i h) over the
  crossovers (as MATLAB's ``allmargin`` reports it for a discrete loop, in sample periods).
  ``max_extra_delay_samples`` is the largest whole number n of extra samples with which every
  0..n stays stable, ceil(delay_margin_samples) - 1 (each extra sample multiplies L by 1/z).
- ``peak_gain_s``: the H-infinity norm of the channel from the person's velocity d along the
  axis [m/s] to the tracking error e [m]
  (:func:`~mrba_tune.control.stability.closed_loop_state_space`), in s = m / (m/s), at
  ``peak_frequency_rad_s``: the largest amplification of a sinusoidal walking speed into
  following error. ``sensitivity_peak`` is max |S| (1 / the distance of L
  from -1).

Evaluation: a dense frequency grid over (0, pi / h] (log-spaced, plus linear near Nyquist),
crossings and the peaks refined with a bracketing root finder / bounded search. The tests check
the grid against python-control's ``stability_margins`` and against hand-derived single-axis
loops.

Floors (:data:`MARGIN_FLOORS`, used by :func:`mrba_tune.control.stability.check_gains`):

- gain margin >= 6 dB (a factor 2) and phase margin >= 30 deg: the classic guidance for a
  single loop (Skogestad and Postlethwaite, *Multivariable Feedback Control*, 2nd ed., 2005,
  sec. 2.4.3: "typically we require GM > 2 and PM > 30 deg"); a low-side gain margin, where
  there is one, must allow the gain to halve (<= -6 dB).
- disk margin alpha >= 2 tan(15 deg) = 0.536: the disk then guarantees the 30 deg phase margin
  on its own (or +/- 4.8 dB of gain, or any mix inside the disk), while the classical margins
  each hold with the other at its nominal value.
- delay margin > 1 sample beyond the file's delay: a late sample (timing jitter, one slow cycle)
  the controller does not know of must not destabilise the loop (``DEFAULT_EXTRA_DELAY_SAMPLES``
  of the safety check).

There is no floor on the peak gain: it is a performance figure (smaller follows closer), not a
distance to instability; it is reported so designs can be compared.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DISK_MARGIN_FLOOR",
    "GAIN_MARGIN_FLOOR_DB",
    "MARGIN_FLOORS",
    "PHASE_MARGIN_FLOOR_DEG",
    "AxisMargins",
    "LoopMargins",
    "margins_of_loop",
    "worst_over_wheels",
]

#: Classic single-loop guidance (module docstring): GM >= 6 dB, PM >= 30 deg.
GAIN_MARGIN_FLOOR_DB = 6.0
PHASE_MARGIN_FLOOR_DEG = 30.0
#: Balanced disk margin whose disk alone guarantees the 30 deg phase margin: 2 tan(15 deg).
DISK_MARGIN_FLOOR = 2.0 * math.tan(math.radians(PHASE_MARGIN_FLOOR_DEG / 2.0))
#: Delay-margin floor [samples beyond the gain file's delay]; must be exceeded.
DELAY_MARGIN_FLOOR_SAMPLES = 1.0
MARGIN_FLOORS: dict[str, float] = {
    "disk_margin": DISK_MARGIN_FLOOR,
    "gain_margin_db": GAIN_MARGIN_FLOOR_DB,
    "phase_margin_deg": PHASE_MARGIN_FLOOR_DEG,
    "delay_margin_samples": DELAY_MARGIN_FLOOR_SAMPLES,
}

#: Frequency grid: points over (0, pi / h] [rad per sample].
GRID_POINTS = 800
_LOWEST_ANGLE = 1e-5  # rad per sample: 2e-3 rad/s at 200 Hz, far below any follower crossover


def _grid() -> NDArray[np.float64]:
    log_part = np.geomspace(_LOWEST_ANGLE, math.pi, GRID_POINTS)
    linear_part = np.linspace(0.05 * math.pi, math.pi, GRID_POINTS // 3)
    return np.unique(np.concatenate([log_part, linear_part]))


def _response(
    a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[np.float64], d: float
) -> Callable[[NDArray[np.float64]], NDArray[np.complex128]]:
    """theta -> c (e^{j theta} I - a)^-1 b + d, vectorised over theta [rad per sample]."""
    values, vectors = np.linalg.eig(a)
    if np.linalg.cond(vectors) < 1e8:
        # Modal form: one solve, then a sum of first-order terms per frequency.
        left = c @ vectors
        right = np.linalg.solve(vectors, b)
        weights = left * right

        def modal(theta: NDArray[np.float64]) -> NDArray[np.complex128]:
            z = np.exp(1j * np.asarray(theta, dtype=float))
            return np.asarray((weights[None, :] / (z[:, None] - values[None, :])).sum(axis=1) + d)

        return modal
    size = a.shape[0]

    def direct(theta: NDArray[np.float64]) -> NDArray[np.complex128]:
        z = np.exp(1j * np.asarray(theta, dtype=float))
        matrices = z[:, None, None] * np.eye(size)[None] - a[None]
        solved = np.linalg.solve(matrices, np.broadcast_to(b, (z.size, size))[..., None])
        return np.asarray(solved[..., 0] @ c + d)

    return direct


def _roots(
    function: Callable[[float], float], theta: NDArray[np.float64], values: NDArray[np.float64]
) -> list[float]:
    """Refined zeros of ``function`` at the sign changes of ``values`` over the grid ``theta``."""
    from scipy.optimize import brentq

    found = []
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0):
        found.append(float(brentq(function, float(theta[i]), float(theta[i + 1]), xtol=1e-13)))
    found.extend(float(theta[i]) for i in np.flatnonzero(values == 0.0))
    return sorted(found)


def _peak(
    magnitude: Callable[[NDArray[np.float64]], NDArray[np.float64]], theta: NDArray[np.float64]
) -> tuple[float, float]:
    """(max |.|, its angle) over (0, pi]: the grid's best point refined by a bounded search."""
    from scipy.optimize import minimize_scalar

    values = magnitude(theta)
    best = int(np.argmax(values))
    low, high = float(theta[max(best - 1, 0)]), float(theta[min(best + 1, theta.size - 1)])
    if high > low:
        found = minimize_scalar(
            lambda t: -float(magnitude(np.array([t]))[0]),
            bounds=(low, high),
            method="bounded",
            options={"xatol": 1e-12},
        )
        if -found.fun > values[best]:
            return float(-found.fun), float(found.x)
    return float(values[best]), float(theta[best])


@dataclass(frozen=True)
class AxisMargins:
    """Margins of one axis's loop (module docstring). Angles in deg, gains in dB.

    ``None`` in a margin means "no limit found" (no crossing); on an unstable loop
    (``stable`` False) every margin is 0 and the peak gain None.
    """

    axis: str
    stable: bool
    disk_margin: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    gain_margin_db: float | None
    gain_margin_low_db: float | None
    phase_margin_deg: float | None
    crossover_frequency_rad_s: float | None
    delay_margin_samples: float | None
    delay_margin_ms: float | None
    max_extra_delay_samples: int | None
    peak_gain_s: float | None
    peak_frequency_rad_s: float | None
    sensitivity_peak: float | None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AxisMargins:
        def number(name: str) -> float | None:
            value = data.get(name)
            return None if value is None else float(value)

        extra = data.get("max_extra_delay_samples")
        return cls(
            axis=str(data["axis"]),
            stable=bool(data["stable"]),
            disk_margin=float(data["disk_margin"]),
            disk_gain_margin_db=float(data["disk_gain_margin_db"]),
            disk_phase_margin_deg=float(data["disk_phase_margin_deg"]),
            gain_margin_db=number("gain_margin_db"),
            gain_margin_low_db=number("gain_margin_low_db"),
            phase_margin_deg=number("phase_margin_deg"),
            crossover_frequency_rad_s=number("crossover_frequency_rad_s"),
            delay_margin_samples=number("delay_margin_samples"),
            delay_margin_ms=number("delay_margin_ms"),
            max_extra_delay_samples=None if extra is None else int(extra),
            peak_gain_s=number("peak_gain_s"),
            peak_frequency_rad_s=number("peak_frequency_rad_s"),
            sensitivity_peak=number("sensitivity_peak"),
        )


def _unstable(axis: str) -> AxisMargins:
    return AxisMargins(
        axis, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, None, 0.0, 0.0, -1, None, None, None
    )


def margins_of_loop(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    c: NDArray[np.float64],
    period_s: float,
    *,
    disturbance: NDArray[np.float64] | None = None,
    error: NDArray[np.float64] | None = None,
    axis: str = "x",
) -> AxisMargins:
    """Margins of a discrete closed loop given as ``(A, b, c)`` broken at one input.

    Parameters
    ----------
    a : ndarray, shape (m, m)
        Closed-loop state matrix (one sample of period ``period_s``).
    b, c : ndarray, shape (m,)
        The loop-break input column and the fed-back signal: with ``u = c s + w`` the input
        that the loop feeds back, ``s[k+1] = a s + b w`` (see the module docstring).
    period_s : float
        Sample period h [s].
    disturbance, error : ndarray, shape (m,), optional
        Input column of the person's velocity d and output row of the tracking error e for the
        peak gain (None: no peak gain).
    axis : str
        Label of the result.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    c = np.asarray(c, dtype=float).reshape(-1)
    h = float(period_s)
    if float(np.max(np.abs(np.linalg.eigvals(a)))) >= 1.0:
        return _unstable(axis)
    theta = _grid()
    sensitivity = _response(a, b, c, 1.0)

    def open_loop(t: NDArray[np.float64]) -> NDArray[np.complex128]:
        # L = 1 / S - 1: the closed loop is stable, so its modal form is the well-conditioned
        # one (the open loop has integrators and the delay line's nilpotent block).
        return np.asarray(1.0 / sensitivity(t) - 1.0)

    def loop_at(t: float) -> complex:
        return complex(open_loop(np.array([t]))[0])

    # Disk margin and the peak of |S|.
    centred, _ = _peak(lambda t: np.abs(sensitivity(t) - 0.5), theta)
    alpha = min(1.0 / centred, 2.0)
    sensitivity_peak, _ = _peak(lambda t: np.abs(sensitivity(t)), theta)
    disk_gain = 20.0 * math.log10((2.0 + alpha) / (2.0 - alpha)) if alpha < 2.0 else math.inf

    values = open_loop(theta)
    # Gain crossovers |L| = 1: phase margins and delay margins.
    crossings = _roots(lambda t: abs(loop_at(t)) - 1.0, theta, np.abs(values) - 1.0)
    phase_margins = []
    delays = []
    for t in crossings:
        margin = math.pi + math.atan2(loop_at(t).imag, loop_at(t).real)  # in [0, 2 pi]
        margin = margin - 2.0 * math.pi if margin > math.pi else margin
        phase_margins.append((math.degrees(margin), t))
        delays.append((margin % (2.0 * math.pi)) / t)  # samples: each one adds t rad of lag
    # Phase crossovers: L real and negative.
    upper: list[float] = []
    lower: list[float] = []
    for t in _roots(lambda t: loop_at(t).imag, theta, values.imag):
        value = loop_at(t)
        if value.real < 0.0:
            ratio = -value.real  # the loop is marginal at gain 1 / ratio
            (upper if ratio < 1.0 else lower).append(-20.0 * math.log10(ratio))
    # The Nyquist point: L there is real.
    nyquist = loop_at(math.pi)
    if nyquist.real < 0.0 and abs(nyquist.imag) < 1e-9 * max(1.0, abs(nyquist)):
        ratio = -nyquist.real
        (upper if ratio < 1.0 else lower).append(-20.0 * math.log10(ratio))
    phase = min(phase_margins) if phase_margins else None
    delay = min(delays) if delays else None
    peak: tuple[float, float] | None = None
    if disturbance is not None and error is not None:
        channel = _response(a, np.asarray(disturbance, float), np.asarray(error, float), 0.0)
        peak = _peak(lambda t: np.abs(channel(t)), theta)
    return AxisMargins(
        axis=axis,
        stable=True,
        disk_margin=float(alpha),
        disk_gain_margin_db=float(disk_gain),
        disk_phase_margin_deg=float(math.degrees(2.0 * math.atan(alpha / 2.0))),
        gain_margin_db=min(upper) if upper else None,
        gain_margin_low_db=max(lower) if lower else None,
        phase_margin_deg=None if phase is None else float(phase[0]),
        crossover_frequency_rad_s=None if phase is None else float(phase[1] / h),
        delay_margin_samples=None if delay is None else float(delay),
        delay_margin_ms=None if delay is None else float(1000.0 * delay * h),
        max_extra_delay_samples=None if delay is None else int(math.ceil(delay) - 1),
        peak_gain_s=None if peak is None else float(peak[0]),
        peak_frequency_rad_s=None if peak is None else float(peak[1] / h),
        sensitivity_peak=float(sensitivity_peak),
    )


def worst_over_wheels(axis: str, candidates: Sequence[AxisMargins]) -> AxisMargins:
    """One axis's margins, the worst of each figure over the wheels' loops (``candidates``).

    An unstable candidate makes the axis unstable. The frequencies are those of the worst
    crossover / peak found over the candidates (each taken with its own figure).
    """
    if not candidates or not all(one.stable for one in candidates):
        return _unstable(axis)
    fields: dict[str, Any] = {
        name: _worst([getattr(one, name) for one in candidates], name != "peak_gain_s")
        for name in AxisMargins.__dataclass_fields__
        if name not in ("axis", "stable")
    }
    extra = fields["max_extra_delay_samples"]
    fields["max_extra_delay_samples"] = None if extra is None else int(extra)
    return AxisMargins(axis=axis, stable=True, **fields)


#: Keys of the worst-case summary of :class:`LoopMargins` (``margins`` in the analysis JSON
#: and in each robustness-map entry).
SUMMARY_KEYS = (
    "disk_margin",
    "gain_margin_db",
    "phase_margin_deg",
    "delay_margin_samples",
    "delay_margin_ms",
    "max_extra_delay_samples",
    "peak_gain_s",
)


def _worst(values: Sequence[float | None], smallest: bool = True) -> float | None:
    """The worst of some margins: None (no limit) only when every one is unlimited."""
    known = [v for v in values if v is not None]
    if not known:
        return None
    return min(known) if smallest else max(known)


@dataclass(frozen=True)
class LoopMargins:
    """Margins of both axes of a gain set on one plant: the worst over the wheels per axis,
    and the worst over the axes (:data:`SUMMARY_KEYS`).

    ``delay_samples`` is the gain file's delay the loop was analysed at (the delay margin is
    beyond it); ``drive`` the drive's label; ``observer_input`` what the LESO was fed.
    """

    delay_samples: int
    sample_rate_hz: float
    drive: str
    observer_input: str
    axes: tuple[AxisMargins, ...]

    @property
    def stable(self) -> bool:
        return all(axis.stable for axis in self.axes)

    def worst(self, name: str) -> float | None:
        """The worst value of one margin over the axes (largest for the peak gain)."""
        if not self.stable:
            return None if name == "peak_gain_s" else (-1 if "max_extra" in name else 0.0)
        values = [getattr(axis, name) for axis in self.axes]
        return _worst(values, smallest=name != "peak_gain_s")

    def summary(self) -> dict[str, Any]:
        """The worst-case figures, :data:`SUMMARY_KEYS`."""
        out: dict[str, Any] = {name: self.worst(name) for name in SUMMARY_KEYS}
        if out["max_extra_delay_samples"] is not None:
            out["max_extra_delay_samples"] = int(out["max_extra_delay_samples"])
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.summary(),
            "stable": self.stable,
            "delay_samples": self.delay_samples,
            "sample_rate_hz": self.sample_rate_hz,
            "drive": self.drive,
            "observer_input": self.observer_input,
            "floors": dict(MARGIN_FLOORS),
            "axes": {axis.axis: axis.to_dict() for axis in self.axes},
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopMargins:
        return cls(
            delay_samples=int(data["delay_samples"]),
            sample_rate_hz=float(data["sample_rate_hz"]),
            drive=str(data["drive"]),
            observer_input=str(data["observer_input"]),
            axes=tuple(AxisMargins.from_dict(entry) for entry in data["axes"].values()),
        )

    def text(self) -> str:
        """One line of the worst-case figures, for the printed analysis."""
        if not self.stable:
            return "margins: none (the loop is unstable)"

        def show(value: float | None, unit: str, digits: int = 1) -> str:
            return "no limit" if value is None else f"{value:.{digits}f}{unit}"

        summary = self.summary()
        return (
            f"disk margin {show(summary['disk_margin'], '', 3)} "
            f"(+/- {show(self.worst('disk_gain_margin_db'), ' dB')}, "
            f"+/- {show(self.worst('disk_phase_margin_deg'), ' deg')}); "
            f"gain margin {show(summary['gain_margin_db'], ' dB')}, "
            f"phase margin {show(summary['phase_margin_deg'], ' deg')}; "
            f"delay margin {show(summary['delay_margin_samples'], ' samples', 2)} "
            f"({show(summary['delay_margin_ms'], ' ms')}) beyond the loop's "
            f"{self.delay_samples}; peak gain d -> e "
            f"{show(summary['peak_gain_s'], ' s', 4)}"
        )
