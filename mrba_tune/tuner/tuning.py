"""Tuning: sweep, then optimise the LQR weights and observer gains (and the PID baseline) over a
set of human trajectories, then evaluate the optimum honestly.

Pipeline of :func:`tune`, every stage on the one plant (:class:`mrba_tune.plant.model.Plant`) built
once from (motor model, robot, arm): the robot's drive (its PI, rate, speed estimate, filter,
feed-forward, saturation), delay and geometry, and the arm's geometry::

    study config (TuningConfig) + motor model + robot + arm + training/held-out trajectories
      -> sweep (Latin hypercube or grid in the scaled variables), exact simulator, batched
         -> cost and stability maps
      -> IPOPT multi-start from the best stable sweep points on the smooth CasADi loop
         (mrba_tune.sim.casadi_loop), exact gradients, limited-memory Hessian,
         subject to the linearised stability margin (LinearAnalysis: the one place the linear
         model of the loop is chosen), the voltage limit and the arm's reach
      -> the best optimum re-simulated in the exact (non-smooth) simulator
      -> held-out trajectories, k-fold cross-validation, robustness (motor parameters drawn from
         the identification covariance, computation delay 0-2 samples), sensitivity
    -> TuningResult (frozen, to_dict/from_dict)

The PID baseline is tuned by the same code with the same objective, data and budget (sweep
points, starts and IPOPT iterations, the saturation budget).

Saturation budget (the settings' ``simulation.saturation_budget``, default 10 %): a constraint
on every training walk. A candidate whose wheel voltage sits at the battery limit or whose speed
limit scales the command for more than the budget of some training walk's samples ranks below
every candidate within it (:func:`keep_best`); every held-out walk is checked against it and
gets a status (``kept``, ``saturated``, ``stopped``, as the metrics' runs).

Start of each walk (``rest`` or ``walking``, per walk): a walk that begins mid-stride is tuned
and evaluated from steady following of the person at their initial velocity (the start of
:func:`mrba_tune.sim.closed_loop.simulate`), in the exact simulator and in the smooth loop
alike (:func:`walking_initial_state`). The tuned gain sets record what they are for: the
observer input they were tuned with (``loop.observer_input``, default ``applied``), the robot's
``delay_samples`` and ``drive``. Outcome: ``converged``, ``budget-exhausted`` (IPOPT stopped at
the iteration budget; the best stable point is kept) or ``failed-best-stable-kept``.

Scaled variables: every gain is optimised as its natural logarithm. ``k_x, k_y`` are reported
back as Q = diag(k_x^2, k_y^2), R = I (K = sqrt(q / r) with A = 0, B = I). The observer is tuned
either by one bandwidth per axis (both LESO poles at w_o, :func:`mrba_tune.control.stability.
bandwidth_to_beta`) or by the four betas.

Objective of one trajectory (after walking onset, time-averaged)::

    J = tracking_weight * mean(e_x^2 + e_y^2) [cm^2]
      + effort_weight   * mean((V_L^2 + V_R^2) / (2 V_bat^2))
      + jerk_weight     * mean(j_v^2 + (T/2 j_w)^2) [m^2/s^6]

aggregated over the trajectory set by the mean, the worst case (epigraph) or the CVaR at
``cvar_level`` (Rockafellar-Uryasev, epigraph form), so every NLP stays smooth.

Divergence cannot poison the optimiser: bounds keep the gains in a box, every start is a stable
sweep point, the stability constraint keeps iterates inside the stable region, and the smooth
saturations keep every rollout bounded (the commanded speeds and voltages cannot exceed their
limits).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune import checks
from mrba_tune.control.gains import OBSERVER_INPUTS, GainSet, PidGains, paper_gains
from mrba_tune.errors import ConfigError, closest_match, reject_unknown_keys
from mrba_tune.plant.model import Plant
from mrba_tune.plant.settings import SATURATION_BUDGET as SATURATION_BUDGET
from mrba_tune.plant.settings import START_MODES, check_saturation_budget
from mrba_tune.progress import Progress
from mrba_tune.sim.casadi_loop import (
    OUTPUT_INDEX,
    PID_GAIN_NAMES,
    PROPOSED_GAIN_NAMES,
    Evaluator,
    LoopPlant,
    PaddedTrajectories,
    Smoothing,
    compile_function,
    pad_trajectories,
)

Array = NDArray[np.float64]

PROPOSED_VARIABLES_BANDWIDTH = (
    "k_x",
    "k_y",
    "observer_bandwidth_x_rad_s",
    "observer_bandwidth_y_rad_s",
)
PROPOSED_VARIABLES_BETAS = ("k_x", "k_y", "beta_1", "beta_2", "beta_3", "beta_4")
PID_VARIABLES = PID_GAIN_NAMES

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "k_x": (2.0, 40.0),
    "k_y": (2.0, 40.0),
    "observer_bandwidth_x_rad_s": (1.5, 100.0),
    "observer_bandwidth_y_rad_s": (1.5, 100.0),
    "beta_1": (0.02, 1.5),
    "beta_2": (0.5, 200.0),
    "beta_3": (0.02, 1.5),
    "beta_4": (0.5, 200.0),
    "kp_x": (1.0, 60.0),
    "kp_y": (1.0, 60.0),
    "ki_x": (0.1, 300.0),
    "ki_y": (0.1, 300.0),
    "kd_x": (0.001, 1.0),
    "kd_y": (0.001, 1.0),
}
# Start of the PID baseline's fixed gains (the paper gives none): a P controller with k = 14.14
# plus a little integral and derivative action.
DEFAULT_PID = PidGains(kp=(14.1421, 14.1421), ki=(5.0, 5.0), kd=(0.01, 0.01))

AGGREGATIONS = ("mean", "worst", "cvar")
SWEEP_METHODS = ("lhs", "grid")
STATUS_CONVERGED = "converged"
#: IPOPT used the iteration budget it was given without converging; the best stable point found
#: is kept (a normal outcome of a budget the user chose: exit code 0).
STATUS_BUDGET = "budget-exhausted"
#: IPOPT failed otherwise (restoration failure, infeasibility, ...); the best stable point is
#: kept and the command exits with code 4.
STATUS_FAILED = "failed-best-stable-kept"
# IPOPT return statuses that mean "stopped at the budget" (iterations or time).
_BUDGET_STATUSES = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded")
# SATURATION_BUDGET (mrba_tune.plant.settings, imported above): a candidate (sweep point or
# IPOPT optimum) whose voltage or speed limit binds longer than this fraction of some training
# walk ranks below every candidate within it; within it, the exact cost decides. The documented
# PID baseline procedure allows the same 10 % (mrba_tune.tuner.pid_baseline).
#: The observer inputs the tuner tries when the config fixes none (every one the controller
#: offers: the choice is measured, not argued).
TUNED_OBSERVER_INPUTS = OBSERVER_INPUTS
#: The tuned LESO's input when the config names none: the one ``loop.observer_input: auto``
#: keeps on the shipped walks (objective 0.54 against 1.17-2.16 for the others).
DEFAULT_TUNED_OBSERVER_INPUT = "measured"


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


def _count(value: Any, where: str, minimum: int = 1) -> int:
    return checks.integer(value, where, minimum=minimum)


def _names(value: Any, allowed: Sequence[str], where: str) -> tuple[str, ...]:
    """A non-empty list of variable names, each one of ``allowed`` (closest match suggested)."""
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ConfigError(f"{where}: expected a list of names, found {checks.type_name(value)}")
    for name in value:
        reject_unknown_keys({name: 0}, allowed, where)
    if not value:
        raise ConfigError(f"{where}: at least one variable must be free")
    return tuple(str(name) for name in value)


#: Documented maxima of the tuning counts, checked on load. Each sweep point and each optimiser
#: iteration is a closed-loop simulation of every tuning walk (tens of milliseconds to a second
#: each), so 10 000 sweep points or iterations are already hours; more is a typo, not a study.
TUNING_COUNT_MAXIMA: dict[str, int] = {
    "sweep_points": 10_000,
    "starts": 100,
    "max_iterations": 10_000,
    "folds": 50,
    "robustness_samples": 1_000,
    "substeps": 100,
    "workers": 1_024,
}


@dataclass(frozen=True)
class TuningConfig:
    """Everything the study file's ``tuning`` section sets; see :meth:`from_dict` for the keys.

    Weights are per unit of each term (module docstring); bounds are in natural units and are
    optimised in log scale.
    """

    observer_parameterisation: str = "bandwidth"
    free: tuple[str, ...] = PROPOSED_VARIABLES_BANDWIDTH
    pid_free: tuple[str, ...] = PID_VARIABLES
    bounds: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_BOUNDS))
    tracking_weight: float = 1.0
    effort_weight: float = 0.05
    jerk_weight: float = 1e-6
    aggregation: str = "mean"
    cvar_level: float = 0.8
    stability_margin: float | str = 0.005  # or "paper": no larger spectral radius than it
    actuator_margin: float = 0.0005
    voltage_limit_fraction: float = 1.0
    voltage_excess_tolerance_V2: float = 1e-4
    reach_constraint: bool = True
    reach_excess_tolerance: float = 1e-6
    sweep_method: str = "lhs"
    sweep_points: int = 24
    starts: int = 2
    max_iterations: int = 25
    tolerance: float = 1e-4
    folds: int = 2
    robustness_samples: int = 4
    delays: tuple[int, ...] = (0, 1, 2)
    sensitivity_step: float = 0.1
    # The exact evaluations without encoder quantisation (arm and wheels), as the CasADi loop.
    ideal_sensors: bool = False
    substeps: int = 1  # plant integration steps per drive period (mrba_tune.plant.model.Plant)
    smoothing: Smoothing = field(default_factory=Smoothing)
    # What the tuned LESO is fed (mrba_tune.control.controller): one input, or "auto", a design
    # variable (every input of TUNED_OBSERVER_INPUTS tuned with the same objective and budget,
    # the best kept: TuningResult.observer_input). None: DEFAULT_TUNED_OBSERVER_INPUT, the
    # input "auto" kept on the shipped walks (docs/results.md), at a quarter of the time.
    observer_input: str | None = None
    seed: int = 0
    workers: int = 0  # 0: one per local core

    _SECTIONS = {
        "variables": ("observer_parameterisation", "free", "pid_free", "bounds"),
        "objective": (
            "tracking_weight",
            "effort_weight",
            "jerk_weight",
            "aggregation",
            "cvar_level",
        ),
        "constraints": (
            "stability_margin",
            "actuator_margin",
            "voltage_limit_fraction",
            "voltage_excess_tolerance_V2",
            "reach_constraint",
            "reach_excess_tolerance",
        ),
        "sweep": ("sweep_method", "sweep_points", "workers"),
        "optimiser": ("starts", "max_iterations", "tolerance"),
        "evaluation": (
            "folds",
            "robustness_samples",
            "delays",
            "sensitivity_step",
            "ideal_sensors",
        ),
        "loop": ("substeps", "smoothing", "observer_input"),
    }

    @classmethod
    def from_dict(cls, data: Any, where: str = "tuning") -> TuningConfig:
        """Build from a nested mapping; unknown keys are errors with the closest match.

        Sections and keys: ``variables: {observer_parameterisation: bandwidth|betas, free: [...],
        pid_free: [...], bounds: {name: [lower, upper]}}``, ``objective: {tracking_weight,
        effort_weight, jerk_weight, aggregation: mean|worst|cvar, cvar_level}``,
        ``constraints: {stability_margin: paper|number, actuator_margin, voltage_limit_fraction,
        voltage_excess_tolerance_V2, reach_constraint, reach_excess_tolerance}``,
        ``sweep: {sweep_method: lhs|grid, sweep_points, workers}``, ``optimiser: {starts,
        max_iterations, tolerance}``, ``evaluation: {folds, robustness_samples, delays,
        sensitivity_step, ideal_sensors}``, ``loop: {substeps, smoothing: {...}, observer_input:
        applied|command|measured}``, ``seed``.
        """
        data = checks.mapping(data, where, none_is_empty=True)
        checks.check_keys(data, (*cls._SECTIONS, "seed"), where)
        values: dict[str, Any] = {}
        # Where each key lives, for messages: "study.yaml: tuning.objective.effort_weight".
        path: dict[str, str] = {"seed": f"{where}.seed"}
        for section, keys in cls._SECTIONS.items():
            content = checks.mapping(data.get(section), f"{where}.{section}", none_is_empty=True)
            checks.check_keys(content, keys, f"{where}.{section}")
            values.update(content)
            path.update({key: f"{where}.{section}.{key}" for key in keys})
        if "seed" in data:
            values["seed"] = data["seed"]
        defaults = cls()

        def given(name: str) -> Any:
            return values.get(name, getattr(defaults, name))

        def positive(name: str) -> float:
            return checks.number(given(name), path[name], above=0.0)

        def count(name: str, minimum: int = 1) -> int:
            return checks.integer(
                given(name), path[name], minimum=minimum, maximum=TUNING_COUNT_MAXIMA.get(name)
            )

        form = checks.choice(
            given("observer_parameterisation"),
            ("bandwidth", "betas"),
            path["observer_parameterisation"],
        )
        allowed = PROPOSED_VARIABLES_BANDWIDTH if form == "bandwidth" else PROPOSED_VARIABLES_BETAS
        free = _names(values.get("free", allowed), allowed, path["free"])
        pid_free = _names(given("pid_free"), PID_VARIABLES, path["pid_free"])
        bounds = dict(DEFAULT_BOUNDS)
        bounds_in = checks.mapping(given("bounds"), path["bounds"], none_is_empty=True)
        checks.check_keys(bounds_in, DEFAULT_BOUNDS, path["bounds"])
        for name, pair in bounds_in.items():
            here = f"{path['bounds']}.{name}"
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise ConfigError(f"{here}: expected [lower, upper], found {pair!r}")
            lower = checks.number(pair[0], f"{here}[0]", above=0.0)
            upper = checks.number(pair[1], f"{here}[1]", above=0.0)
            if lower >= upper:
                raise ConfigError(
                    f"{here}: lower bound {lower} is not below upper bound {upper}; swap them"
                )
            bounds[name] = (lower, upper)
        margin_in = given("stability_margin")
        margin: float | str
        if margin_in == "paper":
            margin = "paper"
        else:
            margin = checks.number(margin_in, path["stability_margin"], above=0.0)
            if margin >= 1:
                raise ConfigError(
                    f"{path['stability_margin']}: must be below 1 (or 'paper'), found {margin:g}"
                )
        level = checks.number(given("cvar_level"), path["cvar_level"], above=0.0, below=1.0)
        delays_in = given("delays")
        if not isinstance(delays_in, (list, tuple)) or not delays_in:
            raise ConfigError(
                f"{path['delays']}: expected a list of whole numbers, found "
                f"{checks.type_name(delays_in)}"
            )
        from mrba_tune.plant.robot import check_delay_samples

        delays = tuple(
            check_delay_samples(d, f"{path['delays']}[{i}]") for i, d in enumerate(delays_in)
        )
        smoothing_in = checks.mapping(
            values.get("smoothing"), path["smoothing"], none_is_empty=True
        )
        smoothing_keys = [f.name for f in dataclasses.fields(Smoothing)]
        checks.check_keys(smoothing_in, smoothing_keys, path["smoothing"])
        smoothing = Smoothing(
            **{
                k: checks.number(v, f"{path['smoothing']}.{k}", above=0.0)
                for k, v in smoothing_in.items()
            }
        )
        observer_input = given("observer_input")
        if observer_input is not None:
            checks.choice(observer_input, (*OBSERVER_INPUTS, "auto"), path["observer_input"])
        return cls(
            observer_parameterisation=form,
            free=free,
            pid_free=pid_free,
            bounds=bounds,
            tracking_weight=positive("tracking_weight"),
            effort_weight=positive("effort_weight"),
            jerk_weight=positive("jerk_weight"),
            aggregation=checks.choice(given("aggregation"), AGGREGATIONS, path["aggregation"]),
            cvar_level=level,
            stability_margin=margin,
            actuator_margin=positive("actuator_margin"),
            voltage_limit_fraction=positive("voltage_limit_fraction"),
            voltage_excess_tolerance_V2=positive("voltage_excess_tolerance_V2"),
            reach_constraint=checks.boolean(given("reach_constraint"), path["reach_constraint"]),
            ideal_sensors=checks.boolean(given("ideal_sensors"), path["ideal_sensors"]),
            reach_excess_tolerance=positive("reach_excess_tolerance"),
            sweep_method=checks.choice(given("sweep_method"), SWEEP_METHODS, path["sweep_method"]),
            sweep_points=count("sweep_points"),
            starts=count("starts"),
            max_iterations=count("max_iterations"),
            tolerance=positive("tolerance"),
            folds=count("folds", 0),
            robustness_samples=count("robustness_samples", 0),
            delays=delays,
            sensitivity_step=positive("sensitivity_step"),
            substeps=count("substeps"),
            smoothing=smoothing,
            observer_input=observer_input,
            seed=count("seed", 0),
            workers=count("workers", 0),
        )

    def to_dict(self) -> dict[str, Any]:
        """The nested form :meth:`from_dict` reads (round trip)."""
        flat = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out: dict[str, Any] = {}
        for section, keys in self._SECTIONS.items():
            out[section] = {}
            for key in keys:
                value = flat[key]
                if key == "bounds":
                    value = {k: [float(a), float(b)] for k, (a, b) in value.items()}
                elif key == "smoothing":
                    value = dataclasses.asdict(value)
                elif isinstance(value, tuple):
                    value = list(value)
                out[section][key] = value
        out["seed"] = self.seed
        return out

    def with_budget(self, iterations: int) -> TuningConfig:
        """A copy with ``max_iterations`` replaced (the CLI's ``--budget``)."""
        return dataclasses.replace(self, max_iterations=_count(iterations, "--budget"))


# --------------------------------------------------------------------------------------------
# The problem: plant, trajectories, and the map from scaled variables to gains
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajectoryData:
    """One trajectory on the controller grid: pose (N, 3) [m, m, rad], the onset index, how the
    loop starts on it (``rest`` or ``walking``) and the person's initial velocity in the world
    frame (2,) [m/s] (what a ``walking`` start follows)."""

    name: str
    pose: Array
    onset_index: int
    start: str = "rest"
    initial_velocity_m_s: Array = field(default_factory=lambda: np.zeros(2))


def trajectory_data(trajectory: Any, sample_rate_hz: float, start: str = "rest") -> TrajectoryData:
    """Convert a :class:`mrba_tune.data.trajectories.HumanTrajectory` (or alike) for the tuner;
    ``start`` is how the loop starts on it."""
    rate = float(trajectory.sample_rate_hz)
    if abs(rate - sample_rate_hz) > 1e-9 * sample_rate_hz:
        raise ConfigError(
            f"trajectory {trajectory.name!r} is sampled at {rate} Hz but the controller runs at "
            f"{sample_rate_hz} Hz; load it with sample_rate_hz={sample_rate_hz}"
        )
    pose = np.column_stack([trajectory.x_m, trajectory.y_m, trajectory.heading_rad]).astype(float)
    if len(pose) < 2 or not np.all(np.isfinite(pose)):
        raise ConfigError(f"trajectory {trajectory.name!r}: empty or not finite")
    onset = int(round(float(trajectory.walking_onset_s) * rate))
    velocity = np.zeros(2)
    if start == "walking":
        velocity = np.asarray(trajectory.velocity_m_s(), dtype=float)[0, :2]
    return TrajectoryData(
        str(trajectory.name), pose, min(max(onset, 0), len(pose) - 1), start, velocity
    )


def check_start(start: Any, where: str) -> str:
    """``start`` if it is ``rest`` or ``walking``, else a :class:`ConfigError` naming ``where``."""
    if start not in START_MODES:
        raise ConfigError(
            f"{where}: start {start!r} unknown{closest_match(str(start), START_MODES)}; "
            f"expected one of {list(START_MODES)}"
        )
    return str(start)


def walk_starts(
    trajectories: Sequence[Any], start: str | Any = None, where: str = "start"
) -> dict[str, str]:
    """Each walk's start by name: ``start`` is one start for all (``rest`` or ``walking``;
    None: ``rest``) or a mapping walk name -> start (walks it does not name start at rest;
    a name that is no walk's is an error)."""
    names = [str(t.name) for t in trajectories]
    if start is None or isinstance(start, str):
        chosen = check_start(start or "rest", where)
        return dict.fromkeys(names, chosen)
    if not isinstance(start, Mapping):
        raise ConfigError(
            f"{where}: expected rest, walking or a mapping walk -> start, found "
            f"{checks.type_name(start)}"
        )
    unknown = [str(name) for name in start if str(name) not in names]
    if unknown:
        raise ConfigError(
            f"{where}: {unknown[0]!r} is none of the walks{closest_match(unknown[0], names)}; "
            f"walks: {names}"
        )
    out = dict.fromkeys(names, "rest")
    for name, value in start.items():
        out[str(name)] = check_start(value, f"{where}.{name}")
    return out


def walking_initial_state(
    loop: LoopPlant, human_pose: Array, human_velocity_m_s: Array
) -> tuple[Array, Array]:
    """The smooth loop's start in steady following of a person walking at
    ``human_velocity_m_s`` (world frame, (2,)) from ``human_pose`` (3,).

    The ``walking`` start of :func:`mrba_tune.sim.closed_loop.simulate` (its ``_start_state``):
    the person at the set-point, the base already moving with them, w_0 = d_y / x_d,
    v_0 = d_x + y_d w_0 (d_0 the person's velocity in the robot frame; scaled into the speed
    limits); wheels at those speeds with the drive in steady state, the last sample's encoder
    speeds equal to them, no acceleration before the start; d_hat = d_0; the command history
    full of the steady command. Returns (state (nx,), pid_hold (2,)): the PID integrator must
    hold v = -d_0 (ki I = d_0), which depends on the tuned ki, so it is set inside the problem
    function (:func:`terms_function`) from ``pid_hold`` = d_0.
    """
    from mrba_tune.control.controller import limit_command
    from mrba_tune.plant.model import steady_voltage, wheel_references
    from mrba_tune.sim.casadi_loop import initial_state, state_layout

    plant = loop.plant
    state = initial_state(loop, human_pose)
    index = {name: i for i, name in enumerate(state_layout(plant.delay_samples))}
    heading = float(human_pose[2])
    c, s = math.cos(heading), math.sin(heading)
    vx, vy = float(human_velocity_m_s[0]), float(human_velocity_m_s[1])
    d0 = np.array([c * vx + s * vy, -s * vx + c * vy])
    angular = d0[1] / loop.setpoint_x_m
    command, _ = limit_command(
        np.array([[d0[0] + loop.setpoint_y_m * angular, angular]]),
        np.array([loop.max_linear_speed_m_s]),
        np.array([loop.max_angular_speed_rad_s]),
    )
    wheel = wheel_references(command, plant)[0]
    for i, side in enumerate(("left", "right")):
        for name in ("wheel_speed_*_rad_s", "last_tick_speed_*_rad_s", "speed_filter_*_rad_s"):
            state[index[name.replace("*", side)]] = wheel[i]
        state[index[f"measured_speed_{side}_rad_s"]] = wheel[i]
    if not (plant.drive.ideal or plant.drive.feedforward):
        integral = steady_voltage(wheel[None, :], plant)[0] / plant.drive_ki_V_rad
        state[index["drive_integral_left"]] = integral[0]
        state[index["drive_integral_right"]] = integral[1]
    state[index["d_hat_x"]], state[index["d_hat_y"]] = d0
    r = plant.wheel_radius_m
    state[index["previous_linear_speed"]] = r * (wheel[0] + wheel[1]) / 2
    state[index["previous_angular_speed"]] = r * (wheel[1] - wheel[0]) / plant.track_width_m
    for i in range(plant.delay_samples):
        state[index[f"history_linear_{i}"]] = command[0, 0]
        state[index[f"history_angular_{i}"]] = command[0, 1]
    # the 'predicted' input's drive model in steady following, as the exact walking start
    state[index["predicted_linear_speed"]] = command[0, 0]
    state[index["predicted_angular_speed"]] = command[0, 1]
    return state, d0


@dataclass(frozen=True)
class TuningWalks:
    """The padded walks of the smooth loop and each one's PID hold (M, 2) [m/s] (the
    velocity a ``walking`` start's PID integrator holds; zeros for a start at rest)."""

    padded: PaddedTrajectories
    pid_hold: Array


def tuning_walks(loop: LoopPlant, data: Sequence[TrajectoryData]) -> TuningWalks:
    """Pad the walks for the smooth loop, each from its own start."""
    padded = pad_trajectories(
        loop, [d.name for d in data], [d.pose for d in data], [d.onset_index for d in data]
    )
    initial = padded.initial.copy()
    hold = np.zeros((len(data), 2))
    for i, walk in enumerate(data):
        if walk.start == "walking":
            initial[i], hold[i] = walking_initial_state(
                loop, walk.pose[0], walk.initial_velocity_m_s
            )
    return TuningWalks(dataclasses.replace(padded, initial=initial), hold)


def loop_plant(plant: Plant, base: GainSet, controller: str, config: TuningConfig) -> LoopPlant:
    """The smooth loop of ``controller`` on the one plant, with the set-point, limits, observer
    form and observer input of ``base`` and the smoothing and voltage limit of ``config``."""
    return LoopPlant.from_plant(
        plant,
        base,
        controller,
        smoothing=config.smoothing,
        voltage_limit_fraction=config.voltage_limit_fraction,
    )


@dataclass(frozen=True)
class VariableMap:
    """Scaled variables z (natural logs of the free gains) <-> the loop's gain vector theta."""

    controller: str
    parameterisation: str  # "bandwidth", "betas" or "pid"
    names: tuple[str, ...]  # free variables, in the order of z
    lower: tuple[float, ...]  # natural units
    upper: tuple[float, ...]
    fixed: dict[str, float]  # every variable of the parameterisation, natural units
    observer_form: str
    sample_period_s: float

    @property
    def size(self) -> int:
        return len(self.names)

    def natural(self, z: Sequence[float] | Array) -> dict[str, float]:
        values = dict(self.fixed)
        values.update({n: float(math.exp(v)) for n, v in zip(self.names, z, strict=True)})
        return values

    def scaled(self, natural: dict[str, float]) -> Array:
        return np.log(np.array([natural[n] for n in self.names], dtype=float))

    @property
    def scaled_bounds(self) -> tuple[Array, Array]:
        return np.log(np.array(self.lower)), np.log(np.array(self.upper))

    def theta(self, values: dict[str, Any], exp: Callable[[Any], Any] = np.exp) -> list[Any]:
        """The loop's 6-vector from natural values (numbers or CasADi expressions)."""
        if self.controller == "pid":
            return [values[n] for n in PID_GAIN_NAMES]
        if self.parameterisation == "betas":
            return [values[n] for n in PROPOSED_GAIN_NAMES]
        betas = []
        for axis in ("x", "y"):
            w_o = values[f"observer_bandwidth_{axis}_rad_s"]
            if self.observer_form == "continuous":
                betas += [2 * w_o, w_o * w_o]
            else:
                one_minus_p = 1 - exp(-w_o * self.sample_period_s)
                betas += [2 * one_minus_p, one_minus_p * one_minus_p / self.sample_period_s]
        return [values["k_x"], values["k_y"], *betas]

    def theta_symbolic(self, z: Any) -> Any:
        import casadi as ca

        values: dict[str, Any] = dict(self.fixed)
        for i, name in enumerate(self.names):
            values[name] = ca.exp(z[i])
        return ca.vertcat(*self.theta(values, exp=ca.exp))

    def gain_set(
        self, natural: dict[str, float], base: GainSet, provenance: dict[str, Any]
    ) -> GainSet:
        theta = [float(v) for v in self.theta(natural)]
        if self.controller == "pid":
            pid = PidGains(
                kp=(theta[0], theta[1]),
                ki=(theta[2], theta[3]),
                kd=(theta[4], theta[5]),
                derivative_filter_hz=(base.pid or DEFAULT_PID).derivative_filter_hz,
            )
            return dataclasses.replace(base, controller="pid", pid=pid, provenance=provenance)
        return dataclasses.replace(
            base,
            controller="proposed",
            q=(theta[0] ** 2, theta[1] ** 2),
            r=(1.0, 1.0),
            beta=(theta[2], theta[3], theta[4], theta[5]),
            provenance=provenance,
        )


def _beta_to_bandwidth(beta_1: float, beta_2: float, form: str, h: float) -> float:
    """The bandwidth whose double pole best matches (beta_1, beta_2): from beta_1 alone."""
    if form == "continuous":
        return beta_1 / 2
    return -math.log(max(1 - beta_1 / 2, 1e-9)) / h


def variable_map(config: TuningConfig, controller: str, base: GainSet) -> VariableMap:
    """The variable map of ``controller`` under ``config`` with fixed values from ``base``."""
    h = 1.0 / base.sample_rate_hz
    if controller == "pid":
        pid = base.pid or DEFAULT_PID
        fixed = {
            "kp_x": pid.kp[0],
            "kp_y": pid.kp[1],
            "ki_x": pid.ki[0],
            "ki_y": pid.ki[1],
            "kd_x": pid.kd[0],
            "kd_y": pid.kd[1],
        }
        names, parameterisation = config.pid_free, "pid"
    else:
        k_x, k_y = base.k
        fixed = {"k_x": k_x, "k_y": k_y}
        if config.observer_parameterisation == "betas":
            fixed.update({f"beta_{i + 1}": float(b) for i, b in enumerate(base.beta)})
        else:
            fixed["observer_bandwidth_x_rad_s"] = _beta_to_bandwidth(
                base.beta[0], base.beta[1], base.observer_form, h
            )
            fixed["observer_bandwidth_y_rad_s"] = _beta_to_bandwidth(
                base.beta[2], base.beta[3], base.observer_form, h
            )
        names, parameterisation = config.free, config.observer_parameterisation
    return VariableMap(
        controller=controller,
        parameterisation=parameterisation,
        names=tuple(names),
        lower=tuple(config.bounds[n][0] for n in names),
        upper=tuple(config.bounds[n][1] for n in names),
        fixed={k: float(v) for k, v in fixed.items()},
        observer_form=base.observer_form,
        sample_period_s=h,
    )


# --------------------------------------------------------------------------------------------
# Cost of rollout outputs (shared by the CasADi objective and the exact evaluation)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CostTerms:
    """Per-trajectory objective terms, arrays of shape (M,)."""

    tracking_cm2: Array
    effort: Array
    jerk: Array
    voltage_excess_V2: Array
    reach_excess: Array

    def total(self, config: TuningConfig) -> Array:
        return (
            config.tracking_weight * self.tracking_cm2
            + config.effort_weight * self.effort
            + config.jerk_weight * self.jerk
        )


def cost_integrands(outputs: Any, plant: LoopPlant) -> tuple[Any, Any, Any, Any, Any]:
    """Per-step integrands of (tracking, effort, jerk, voltage excess, reach excess).

    ``outputs`` has the rows of :data:`mrba_tune.sim.casadi_loop.OUTPUT_NAMES` (CasADi, any
    number of columns); the first three are averaged over the walking steps, the last two over
    the valid (unpadded) steps.
    """
    row = {name: outputs[i, :] for name, i in OUTPUT_INDEX.items()}
    v_bat = plant.battery_voltage_V
    half_track = plant.track_width_m / 2
    return (
        1e4 * (row["error_x_m"] ** 2 + row["error_y_m"] ** 2),
        (row["voltage_left_V"] ** 2 + row["voltage_right_V"] ** 2) / (2 * v_bat**2),
        row["linear_jerk_m_s3"] ** 2 + (half_track * row["angular_jerk_rad_s3"]) ** 2,
        # beyond config.voltage_limit_fraction of the battery (the loop's voltage_limit_fraction)
        row["voltage_excess_V2"],
        row["arm_travel_excess"],
    )


def cost_expressions(
    outputs: Any,
    walking_mask: Any,
    valid_mask: Any,
    plant: LoopPlant,
    config: TuningConfig | None = None,
) -> tuple[Any, Any, Any, Any, Any]:
    """(tracking, effort, jerk, voltage excess, reach excess) of one rollout.

    ``outputs`` is (n_out, N) (CasADi) with the rows of
    :data:`mrba_tune.sim.casadi_loop.OUTPUT_NAMES`; masks (1, N).
    """
    import casadi as ca

    integrands = cost_integrands(outputs, plant)
    masks = (walking_mask,) * 3 + (valid_mask,) * 2
    return tuple(
        ca.sum2(value * mask) / ca.sum2(mask) for value, mask in zip(integrands, masks, strict=True)
    )


def exact_cost_terms(
    run: Any, onset_s: float, plant: LoopPlant, start: str = "rest"
) -> tuple[dict[str, Any], bool]:
    """Objective terms and Table-1 metrics of one exact-simulator run (``SimulationResult``).

    ``start`` is how the run began: from rest the base's speed before the first sample is 0,
    from ``walking`` it is the first sample's (steady motion). Returns (terms, stable). An
    unstable or truncated run has infinite cost. ``voltage_saturated_fraction`` and
    ``limit_active_fraction`` are the shares of the run's samples with the voltage at the
    battery and with the speed limit scaling the command; ``saturation_fraction`` the larger.
    """
    time_s = np.asarray(run.time_s)
    walking = time_s >= onset_s - 1e-12
    error = np.asarray(run.error_m)
    voltage = np.asarray(run.voltage_V)
    velocity = np.asarray(run.robot_velocity)
    h = plant.sample_period_s
    before = velocity[:1] if start == "walking" and len(velocity) else np.zeros((1, 2))
    previous = np.vstack([before, velocity[:-1]])
    acceleration = (velocity - previous) / h
    previous_acc = np.vstack([np.zeros((1, 2)), acceleration[:-1]])
    jerk = (acceleration - previous_acc) / h
    stable = bool(run.stable) and bool(np.all(np.isfinite(error)))
    if not np.any(walking):
        walking = np.ones_like(time_s, dtype=bool)
    e = error[walking]
    half = plant.track_width_m / 2
    terms: dict[str, Any] = {
        "tracking_cm2": float(np.mean(1e4 * np.sum(e**2, axis=1))),
        "effort": float(np.mean(np.sum(voltage[walking] ** 2, axis=1)))
        / (2 * plant.battery_voltage_V**2),
        "jerk": float(np.mean(jerk[walking, 0] ** 2 + (half * jerk[walking, 1]) ** 2)),
        "mean_abs_ex_cm": float(100 * np.mean(np.abs(e[:, 0]))),
        "mean_abs_ey_cm": float(100 * np.mean(np.abs(e[:, 1]))),
        "max_abs_ex_cm": float(100 * np.max(np.abs(e[:, 0]))),
        "max_abs_ey_cm": float(100 * np.max(np.abs(e[:, 1]))),
        "voltage_saturated_fraction": float(np.mean(np.any(run.voltage_saturated, axis=1))),
        "limit_active_fraction": float(np.mean(np.asarray(run.command_clipped, dtype=float))),
        "travel_limit_fraction": float(np.mean(run.travel_limit)),
        "max_abs_voltage_V": float(np.max(np.abs(voltage))),
    }
    terms["saturation_fraction"] = max(
        terms["voltage_saturated_fraction"], terms["limit_active_fraction"]
    )
    return terms, stable


# --------------------------------------------------------------------------------------------
# Exact evaluation (batched numpy simulator), optionally parallel
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvaluationSetup:
    """What a worker needs to simulate gain sets exactly (picklable).

    ``model``, ``robot`` and ``arm`` are what :func:`mrba_tune.sim.closed_loop.simulate_batch`
    builds
    the one plant from; ``plant`` is the smooth loop on that plant (its substeps and the cost
    scales are read from it).
    """

    model: Any
    robot: Any
    plant: LoopPlant
    trajectories: tuple[Any, ...]
    config: TuningConfig
    ideal_sensors: bool = False
    arm: Any = None
    #: (walk name, start) of the walks that do not start at rest (rest for every other walk)
    starts: tuple[tuple[str, str], ...] = ()
    saturation_budget: float = SATURATION_BUDGET

    def start_of(self, trajectory: Any) -> str:
        """How the loop starts on ``trajectory`` (``rest`` or ``walking``)."""
        return dict(self.starts).get(str(trajectory.name), "rest")


def _evaluate_chunk(setup: EvaluationSetup, gain_sets: list[GainSet]) -> list[list[dict[str, Any]]]:
    from mrba_tune.sim.closed_loop import simulate_batch
    from mrba_tune.sim.metrics import run_status

    # one batch per start (each walk from its own start), put back in the walks' order
    starts = [setup.start_of(t) for t in setup.trajectories]
    runs_of: dict[int, list[Any]] = {}  # walk index -> its run of each gain set
    for start in dict.fromkeys(starts):
        chosen = [i for i, s in enumerate(starts) if s == start]
        batch = simulate_batch(
            [setup.trajectories[i] for i in chosen],
            setup.model,
            gain_sets,
            setup.robot,
            setup.arm,
            ideal_sensors=setup.ideal_sensors,
            substeps=setup.plant.substeps,
            start=start,
        )
        for position, i in enumerate(chosen):
            runs_of[i] = [runs[position] for runs in batch.runs]
    rows = []
    for g in range(len(gain_sets)):
        row = []
        for i, trajectory in enumerate(setup.trajectories):
            run = runs_of[i][g]
            terms, stable = exact_cost_terms(
                run, float(trajectory.walking_onset_s), setup.plant, starts[i]
            )
            terms["start"] = starts[i]
            terms["status"] = run_status(
                stable,
                terms["voltage_saturated_fraction"],
                terms["limit_active_fraction"],
                setup.saturation_budget,
            )
            total = (
                setup.config.tracking_weight * terms["tracking_cm2"]
                + setup.config.effort_weight * terms["effort"]
                + setup.config.jerk_weight * terms["jerk"]
            )
            terms["cost"] = total if stable else math.inf
            terms["stable"] = stable
            terms["trajectory"] = str(trajectory.name)
            row.append(terms)
        rows.append(row)
    return rows


def evaluate_exact(
    setup: EvaluationSetup,
    gain_sets: Sequence[GainSet],
    workers: int = 1,
    scheduler: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[list[dict[str, Any]]]:
    """Per-gain-set, per-trajectory exact results (dicts of :func:`exact_cost_terms` + cost).

    ``workers > 1`` spreads chunks of gain sets over local processes; ``scheduler`` (an address
    or a ``distributed.Client``) runs them on a Dask cluster instead.
    """
    gain_sets = list(gain_sets)
    if not gain_sets:
        return []
    chunk = max(1, min(8, math.ceil(len(gain_sets) / max(1, workers * 2))))
    pieces = [gain_sets[i : i + chunk] for i in range(0, len(gain_sets), chunk)]
    results: list[list[list[dict[str, Any]]]] = []
    if scheduler is not None:
        from distributed import Client

        client = scheduler if not isinstance(scheduler, str) else Client(scheduler)
        try:
            futures = [client.submit(_evaluate_chunk, setup, piece, pure=False) for piece in pieces]
            for future, piece in zip(futures, pieces, strict=True):
                results.append(future.result())
                if progress:
                    progress(len(piece))
        finally:
            if isinstance(scheduler, str):
                client.close()
    elif workers > 1 and len(pieces) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures_local = [pool.submit(_evaluate_chunk, setup, piece) for piece in pieces]
            for future_local, piece in zip(futures_local, pieces, strict=True):
                results.append(future_local.result())
                if progress:
                    progress(len(piece))
    else:
        for piece in pieces:
            results.append(_evaluate_chunk(setup, piece))
            if progress:
                progress(len(piece))
    return [row for part in results for row in part]


def aggregate(costs: Sequence[float], config: TuningConfig) -> float:
    """Aggregate per-trajectory costs as the configured objective does (inf if any is inf)."""
    values = np.asarray(costs, dtype=float)
    if not np.all(np.isfinite(values)):
        return math.inf
    if config.aggregation == "mean":
        return float(np.mean(values))
    if config.aggregation == "worst":
        return float(np.max(values))
    # CVaR: min_t t + mean(max(J - t, 0)) / (1 - level); the minimiser t is the VaR, and for a
    # finite sample the minimum is attained at one of the sample values.
    candidates = [t + np.mean(np.maximum(values - t, 0)) / (1 - config.cvar_level) for t in values]
    return float(min(candidates))


# --------------------------------------------------------------------------------------------
# Linearised stability in CasADi (Schur-Cohn on the characteristic polynomial)
# --------------------------------------------------------------------------------------------


def characteristic_polynomial(matrix: Any) -> list[Any]:
    """Coefficients [1, c_1, ..., c_n] of det(z I - A) (Faddeev-LeVerrier; SX or numpy)."""
    import casadi as ca

    n = matrix.shape[0]
    numeric = isinstance(matrix, np.ndarray)
    identity = np.eye(n) if numeric else ca.SX.eye(n)
    coefficients: list[Any] = [1.0]
    m = identity * 0
    for k in range(1, n + 1):
        m = (matrix @ m if numeric else ca.mtimes(matrix, m)) + coefficients[-1] * identity
        am = matrix @ m if numeric else ca.mtimes(matrix, m)
        coefficients.append(-(np.trace(am) if numeric else ca.trace(am)) / k)
    return coefficients


def schur_cohn_reflections(coefficients: list[Any], radius: float) -> list[Any]:
    """Reflection coefficients of the monic polynomial with roots scaled by 1 / radius.

    All roots lie strictly inside |z| < radius iff every returned value k satisfies k^2 < 1
    (Schur-Cohn / Levinson step-down). Smooth while they do.
    """
    n = len(coefficients) - 1
    a = [coefficients[i] / radius**i for i in range(n + 1)]
    reflections = []
    while n > 0:
        k = a[n]
        reflections.append(k)
        a = [(a[i] - k * a[n - i]) / (1 - k * k) for i in range(n)]
        n -= 1
    return reflections


@dataclass(frozen=True)
class LinearAnalysis:
    """Every linearised-stability question the tuner asks, in one place, on the one plant.

    The tuner's constraints (IPOPT), its feasibility test of sweep points and optima, its
    stability table and the safety check of the gain files it writes all come from here, so
    another linear model of the loop is a change to this class alone.

    It is :mod:`mrba_tune.control.stability` on the plant: each axis's linearised loop with the
    LESO fed
    the gain set's observer input (``applied``, ``command`` or ``measured``), the computation
    delay, and for a speed-loop drive the drive's PI at its own rate with its speed estimate and
    filter (:func:`mrba_tune.control.stability.single_wheel_plants`: each wheel on both sides, the
    worst
    counts). ``wheels`` is empty for the ideal drive.
    """

    plant: Plant

    @property
    def sample_period_s(self) -> float:
        return self.plant.sample_period_s

    @property
    def delay_samples(self) -> int:
        return self.plant.delay_samples

    @property
    def wheels(self) -> tuple[Plant, ...]:
        """The plants the drive's loop is checked on (one per distinct wheel; none if ideal)."""
        from mrba_tune.control.stability import single_wheel_plants

        return () if self.plant.drive.ideal else single_wheel_plants(self.plant)

    def constraints(
        self,
        vmap: VariableMap,
        theta: Any,
        loop: LoopPlant,
        radius: float,
        actuator_radius: float,
    ) -> list[Any]:
        """Smooth constraint expressions ``1 - k^2`` (must be > 0) of every checked loop.

        Checked, as :func:`mrba_tune.control.stability.check_gains` does: each axis's loop with the
        ideal
        actuator at the nominal delay (radius ``radius``), and each axis's loop with the drive
        (each wheel of :attr:`wheels`) at the nominal delay (radius ``actuator_radius``) and one
        sample more (radius 1). The LESO is fed ``loop.observer_input``.
        """
        import casadi as ca

        from mrba_tune.control import stability

        h = self.sample_period_s
        n_d = self.delay_samples
        loops: list[tuple[Any, float]] = []
        build: Callable[..., Any]
        for axis in range(2):
            if vmap.controller == "pid":
                kp, ki, kd = theta[axis], theta[2 + axis], theta[4 + axis]

                def pid_matrix(
                    delay: int, plant: Plant | None, kp: Any = kp, ki: Any = ki, kd: Any = kd
                ) -> Any:
                    return stability.pid_closed_loop_matrix_casadi(
                        kp, ki, kd, loop.derivative_filter_hz, h, delay, plant
                    )

                build = pid_matrix
            else:
                k, b1, b2 = theta[axis], theta[2 + 2 * axis], theta[3 + 2 * axis]

                def proposed_matrix(
                    delay: int, plant: Plant | None, k: Any = k, b1: Any = b1, b2: Any = b2
                ) -> Any:
                    return stability.closed_loop_matrix_casadi(
                        k,
                        (b1, b2),
                        loop.observer_form,
                        h,
                        delay,
                        plant,
                        observer_input=loop.observer_input,
                    )

                build = proposed_matrix
            loops.append((build(n_d, None), radius))
            for wheel in self.wheels:
                loops.append((build(n_d, wheel), actuator_radius))
                loops.append((build(n_d + 1, wheel), 1.0))
        constraints = []
        for matrix, r in loops:
            symbolic = ca.SX(matrix) if not isinstance(matrix, ca.SX) else matrix
            for k in schur_cohn_reflections(characteristic_polynomial(symbolic), r):
                constraints.append(1 - k * k)
        return constraints

    def ideal_radius(self, gains: GainSet) -> float:
        """Spectral radius of the loop with the ideal actuator at the nominal delay (the LESO
        fed the gain set's observer input)."""
        from mrba_tune.control.stability import spectral_radius

        return float(spectral_radius(gains, self.delay_samples))

    def check(self, gains: GainSet, radius: float) -> tuple[bool, float]:
        """(passes the gain file's safety check and has ideal-actuator radius <= ``radius``,
        that radius): the tuner's feasibility test."""
        from mrba_tune.control.stability import check_gains

        report = check_gains(gains, self.delay_samples, self.plant)
        rho = self.ideal_radius(gains)
        return bool(report.passed) and rho <= radius + 1e-12, rho

    def table(self, gains: GainSet) -> dict[str, Any]:
        """The stability row of a gain set in the tuning result (with the drive: the plant's;
        the ideal drive gives the ideal-actuator values)."""
        from mrba_tune.control.stability import check_gains, max_stable_delay, spectral_radius

        return {
            "spectral_radius": self.ideal_radius(gains),
            "spectral_radius_with_drive": float(
                spectral_radius(gains, self.delay_samples, self.plant)
            ),
            "max_stable_delay_with_drive": float(max_stable_delay(gains, self.plant)),
            "passes_gain_file_check": float(
                check_gains(gains, self.delay_samples, self.plant).passed
            ),
        }

    def safety_arguments(self) -> dict[str, Any]:
        """Keyword arguments of :func:`mrba_tune.control.gains.prepare_gains` / ``save_gains``."""
        return {"delay_samples": self.delay_samples, "actuator": self.plant}


def linear_analysis(plant: Plant) -> LinearAnalysis:
    """The tuner's :class:`LinearAnalysis` of the one plant (the single place to switch)."""
    return LinearAnalysis(plant)


# --------------------------------------------------------------------------------------------
# The smooth objective and the NLP
# --------------------------------------------------------------------------------------------


@dataclass
class SmoothObjective:
    """The smooth per-trajectory costs of the scaled variables z over one padded trajectory set.

    One call of the (compiled) problem function per new z gives every walk's terms and their
    Jacobian; IPOPT's objective, constraints, gradient and constraint Jacobian are assembled
    from it (:meth:`evaluate` keeps the last point). ``terms(z)`` -> (M, 5) per-trajectory
    (tracking, effort, jerk, voltage excess, reach excess); ``cost(z)`` -> (M,) weighted
    per-trajectory cost; ``mean_cost(z)`` -> its mean; ``mean_cost_gradient(z)`` -> (mean,
    gradient (n,)). ``backend`` is ``"compiled"`` or ``"interpreted"``, ``backend_detail`` how.
    """

    vmap: VariableMap
    plant: LoopPlant
    config: TuningConfig
    padded: PaddedTrajectories
    backend: str
    backend_detail: str
    _theta: Any  # z -> (theta (6,), d theta / d z (6, n))
    _walks: list[tuple[int, Any, tuple[Any, ...]]]  # walk index, function, its data arguments
    _last: tuple[bytes, Array, Array] | None = None
    evaluations: int = 0
    pid_hold: Array | None = None  # (M, 2) each walk's PID hold (TuningWalks); None: zeros

    def evaluate(self, z: Sequence[float] | Array) -> tuple[Array, Array]:
        """(terms (M, 5), d terms / d z (M, 5, n)) at ``z``; the last point is remembered."""
        z = np.ascontiguousarray(z, dtype=float).ravel()
        key = z.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1], self._last[2]
        theta, seeds = (np.asarray(v) for v in self._theta(z))
        m, n = len(self.padded.names), self.vmap.size
        terms = np.zeros((m, 5))
        jacobian = np.zeros((m, 5, n))
        for walk, function, data in self._walks:
            values, forward = function(theta, seeds, *data)
            terms[walk] = np.asarray(values).ravel()
            jacobian[walk] = np.asarray(forward)
        self.evaluations += 1
        self._last = (key, terms, jacobian)
        return terms, jacobian

    def _weights(self) -> Array:
        return np.array(
            [self.config.tracking_weight, self.config.effort_weight, self.config.jerk_weight]
        )

    def terms(self, z: Sequence[float] | Array) -> Array:
        return self.evaluate(z)[0]

    def cost(self, z: Sequence[float] | Array) -> Array:
        return self.evaluate(z)[0][:, :3] @ self._weights()

    def cost_jacobian(self, z: Sequence[float] | Array) -> Array:
        """d cost / d z, (M, n)."""
        return np.einsum("mkn,k->mn", self.evaluate(z)[1][:, :3, :], self._weights())

    def mean_cost(self, z: Sequence[float] | Array) -> float:
        return float(np.mean(self.cost(z)))

    def mean_cost_gradient(self, z: Sequence[float] | Array) -> tuple[Array, Array]:
        return np.array([self.mean_cost(z)]), np.mean(self.cost_jacobian(z), axis=0)


def terms_function(plant: LoopPlant, steps: int, count: int, directions: int) -> Any:
    """The problem function of one walk of ``steps`` samples, the trajectory data as inputs (so
        it is built and compiled once per shape)::

            (theta (6,), seeds (6, d), initial (nx,), pid_hold (2,), human (3, steps),
             walking (1, steps), valid (1, steps))
              -> (terms (5, 1), d terms / d theta @ seeds (5, d))

    ``pid_hold`` is the velocity d_0 the PID integrator holds at a ``walking`` start (zeros at
    rest): the PID loop starts with the integral at d_0 / ki, a function of the tuned ki, so its
    initial sensitivity is not zero (:func:`walking_initial_state`).

        One pass over the walk carries the loop state, its forward sensitivities along the ``d``
        seed directions (d theta / d z) and the running sums of the cost integrands and their
        sensitivities (a ``fold``: nothing per step is stored). ``count`` must be 1 (one walk a
        call; the walks of a bucket share the function).
    """
    import casadi as ca

    from mrba_tune.sim.casadi_loop import build_step

    if count != 1:
        raise ValueError("terms_function evaluates one walk a call (count = 1)")
    step = build_step(plant)
    nx, d = plant.state_size, directions
    x = ca.SX.sym("x", nx)
    sensitivity = ca.SX.sym("S", nx, d)
    sums = ca.SX.sym("sums", 5)
    sums_sensitivity = ca.SX.sym("dsums", 5, d)
    human = ca.SX.sym("human", 3)
    walking = ca.SX.sym("walking")
    valid = ca.SX.sym("valid")
    theta = ca.SX.sym("theta", 6)
    seeds = ca.SX.sym("seeds", 6, d)
    x_next, outputs = step(x, human, theta)
    integrands = cost_integrands(outputs, plant)
    weighted = ca.vertcat(
        *[v * walking for v in integrands[:3]], *[v * valid for v in integrands[3:]]
    )

    def forward(expression: Any) -> Any:
        return ca.jtimes(expression, x, sensitivity) + ca.jtimes(expression, theta, seeds)

    carried = ca.vertcat(x, ca.vec(sensitivity), sums, ca.vec(sums_sensitivity))
    carried_next = ca.vertcat(
        x_next,
        ca.vec(forward(x_next)),
        sums + weighted,
        ca.vec(sums_sensitivity + forward(weighted)),
    )
    one_step = ca.Function(
        "tuning_step_with_sensitivity",
        [carried, ca.vertcat(human, walking, valid), ca.vertcat(theta, ca.vec(seeds))],
        [carried_next],
    )
    folded = one_step.fold(steps)
    initial_in = ca.MX.sym("initial", nx)
    hold_in = ca.MX.sym("pid_hold", 2)
    human_in = ca.MX.sym("human", 3, steps)
    walking_in = ca.MX.sym("walking", 1, steps)
    valid_in = ca.MX.sym("valid", 1, steps)
    theta_in = ca.MX.sym("theta", 6)
    seeds_in = ca.MX.sym("seeds", 6, d)
    x0 = initial_in
    if plant.controller == "pid":
        from mrba_tune.sim.casadi_loop import state_layout

        layout = state_layout(plant.delay_samples)
        select = np.zeros((nx, 2))
        select[layout.index("pid_integral_x"), 0] = 1.0
        select[layout.index("pid_integral_y"), 1] = 1.0
        ki = theta_in[2:4]
        held = ca.if_else(ki > 0, hold_in / ca.fmax(ki, 1e-300), 0)
        x0 = initial_in + ca.mtimes(ca.DM(select), held)
    start = ca.vertcat(x0, ca.vec(ca.jtimes(x0, theta_in, seeds_in)), ca.MX.zeros(5 + 5 * d))
    final = folded(
        start,
        ca.vertcat(human_in, walking_in, valid_in),
        ca.repmat(ca.vertcat(theta_in, ca.vec(seeds_in)), 1, steps),
    )
    offset = nx + nx * d
    counts = ca.vertcat(*[ca.sum2(walking_in)] * 3, *[ca.sum2(valid_in)] * 2)
    terms = final[offset : offset + 5] / counts
    derivative = ca.reshape(final[offset + 5 :], 5, d) / ca.repmat(counts, 1, d)
    name = f"mrba_tuning_terms_{plant.controller}_{steps}_d{directions}"
    return ca.Function(
        name,
        [theta_in, seeds_in, initial_in, hold_in, human_in, walking_in, valid_in],
        [terms, derivative],
    )


def build_objective(
    vmap: VariableMap,
    plant: LoopPlant,
    config: TuningConfig,
    padded: PaddedTrajectories,
    compiler: str | None = "auto",
    pid_hold: Array | None = None,
) -> SmoothObjective:
    """The smooth per-trajectory costs and their Jacobian, as one function call per point.

    ``pid_hold`` (M, 2) is each walk's PID hold (:class:`TuningWalks`; None: zeros, every walk
    at rest or the proposed controller).

    Trajectories are grouped into buckets of similar length (within 25 %); each bucket is padded
    to its longest member, so a long walk does not make every short one as expensive as itself,
    and the walks of a bucket share one function of a single walk (one problem shape to build
    for every subset of walks, as cross-validation folds are). That function is compiled with
    the C compiler (``compiler``: ``"auto"``, a name or path, or ``"none"`` for
    CasADi's interpreter; :func:`mrba_tune.sim.casadi_loop.compile_function`).
    """
    import casadi as ca

    zs = ca.SX.sym("zs", vmap.size)
    theta_s = vmap.theta_symbolic(zs)
    theta_fn = ca.Function("theta_of_z", [zs], [theta_s, ca.jacobian(theta_s, zs)])
    order = [int(i) for i in np.argsort(-padded.lengths, kind="stable")]
    groups: list[list[int]] = []
    for index in order:
        if groups and padded.lengths[index] >= 0.75 * padded.lengths[groups[-1][0]]:
            groups[-1].append(index)
        else:
            groups.append([index])
    walks: list[tuple[int, Any, tuple[Any, ...]]] = []
    backends: list[Evaluator] = []
    for bucket in groups:
        n = int(padded.lengths[bucket[0]])
        evaluator = _problem_function(plant, n, 1, vmap.size, compiler)
        backends.append(evaluator)
        for i in bucket:
            data = (
                ca.DM(padded.initial[i]),
                ca.DM(np.zeros(2) if pid_hold is None else pid_hold[i]),
                ca.DM(padded.human[i, :n].T),
                ca.DM(padded.mask[i, :n][None, :]),
                ca.DM((np.arange(n) < padded.lengths[i]).astype(float)[None, :]),
            )
            walks.append((i, evaluator.function, data))
    backend = "compiled" if all(b.backend == "compiled" for b in backends) else "interpreted"
    detail = "; ".join(dict.fromkeys(b.detail for b in backends))
    return SmoothObjective(
        vmap, plant, config, padded, backend, detail, theta_fn, walks, pid_hold=pid_hold
    )


# Problem functions by (loop, steps, walks, directions, compiler): building and loading one
# costs more than many evaluations, and cross-validation folds reuse the same shapes.
_PROBLEM_FUNCTIONS: dict[tuple[Any, ...], Evaluator] = {}


def _problem_function(
    plant: LoopPlant, steps: int, count: int, directions: int, compiler: str | None
) -> Evaluator:
    key = (repr(plant), steps, count, directions, compiler)
    if key not in _PROBLEM_FUNCTIONS:
        function = terms_function(plant, steps, count, directions)
        _PROBLEM_FUNCTIONS[key] = compile_function(function, compiler)
    return _PROBLEM_FUNCTIONS[key]


class _IterationRecorder:
    """Collects (time, objective, infeasibility, x) per IPOPT iteration via a CasADi callback."""

    def __init__(self, nx: int, ng: int, on_iteration: Callable[[], None] | None) -> None:
        import casadi as ca

        recorder = self

        class _Callback(ca.Callback):
            def __init__(self) -> None:
                ca.Callback.__init__(self)
                self.construct("tuning_iteration", {})

            def get_n_in(self) -> int:
                return int(ca.nlpsol_n_out())

            def get_n_out(self) -> int:
                return 1

            def get_name_in(self, i: int) -> str:
                return str(ca.nlpsol_out(i))

            def get_name_out(self, i: int) -> str:
                return "ret"

            def get_sparsity_in(self, i: int) -> Any:
                name = ca.nlpsol_out(i)
                if name in ("f",):
                    return ca.Sparsity.scalar()
                if name in ("x", "lam_x"):
                    return ca.Sparsity.dense(nx)
                if name in ("g", "lam_g"):
                    return ca.Sparsity.dense(ng)
                return ca.Sparsity(0, 0)

            def eval(self, arg: Any) -> Any:
                names = [ca.nlpsol_out(i) for i in range(ca.nlpsol_n_out())]
                values = dict(zip(names, arg, strict=True))
                recorder.record(
                    float(values["f"]), np.asarray(values["x"]).ravel(), np.asarray(values["g"])
                )
                if on_iteration is not None:
                    on_iteration()
                return [0]

        self.start = time.perf_counter()
        self.times: list[float] = []
        self.objectives: list[float] = []
        self.points: list[Array] = []
        self.callback = _Callback()

    def record(self, objective: float, x: Array, g: Array) -> None:
        self.times.append(time.perf_counter() - self.start)
        self.objectives.append(objective)
        self.points.append(x.copy())


@dataclass(frozen=True)
class StartResult:
    """One IPOPT run from one start."""

    start_z: tuple[float, ...]
    final_z: tuple[float, ...]
    smooth_objective: float
    return_status: str
    success: bool
    iterations: int
    history: tuple[dict[str, float], ...]
    feasible_points: tuple[tuple[float, ...], ...]


def _terms_callback(objective: SmoothObjective) -> Any:
    """``z -> terms (M, 5)`` as a CasADi function whose Jacobian comes from the same cached
    evaluation (:meth:`SmoothObjective.evaluate`): IPOPT's f, g, grad f and jac g at one point
    cost one call of the problem function."""
    import casadi as ca

    n, m = objective.vmap.size, len(objective.padded.names)

    class _Jacobian(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.construct("tuning_terms_jacobian", {})

        def get_n_in(self) -> int:
            return 2

        def get_n_out(self) -> int:
            return 1

        def get_sparsity_in(self, i: int) -> Any:
            return ca.Sparsity.dense(n, 1) if i == 0 else ca.Sparsity.dense(m, 5)

        def get_sparsity_out(self, i: int) -> Any:
            return ca.Sparsity.dense(5 * m, n)

        def eval(self, arg: Any) -> Any:
            jacobian = objective.evaluate(np.asarray(arg[0]).ravel())[1]  # (M, 5, n)
            # rows of vec(terms (M, 5)): walk fastest, then term
            return [ca.DM(jacobian.transpose(1, 0, 2).reshape(5 * m, n))]

    class _Terms(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.jacobian_callback = _Jacobian()  # alive as long as this callback
            self.construct("tuning_terms", {})

        def get_n_in(self) -> int:
            return 1

        def get_n_out(self) -> int:
            return 1

        def get_sparsity_in(self, i: int) -> Any:
            return ca.Sparsity.dense(n, 1)

        def get_sparsity_out(self, i: int) -> Any:
            return ca.Sparsity.dense(m, 5)

        def eval(self, arg: Any) -> Any:
            return [ca.DM(objective.evaluate(np.asarray(arg[0]).ravel())[0])]

        def has_jacobian(self) -> bool:
            return True

        def get_jacobian(self, name: str, inames: Any, onames: Any, opts: Any) -> Any:
            return self.jacobian_callback

    return _Terms()


def optimise(
    objective: SmoothObjective,
    starts: Sequence[Array],
    base: GainSet,
    analysis: LinearAnalysis,
    radius: float,
    on_iteration: Callable[[], None] | None = None,
    workers: int = 1,
    compiler: str | None = "auto",
) -> list[StartResult]:
    """IPOPT from each start on the smooth objective with the stability, voltage and reach
    constraints (exact gradients, limited-memory Hessian).

    ``workers > 1`` runs the starts in that many local processes (each rebuilds the objective
    with ``compiler``, a cached library when compiled); the results are those of one process,
    in the order of ``starts``.
    """
    if not starts:
        return []
    # Normalise by the cost at the first start so IPOPT sees O(1) numbers.
    scale = 1.0 / max(float(objective.mean_cost(starts[0])), 1e-12)
    if workers > 1 and len(starts) > 1:
        from concurrent.futures import ProcessPoolExecutor

        arguments = (
            objective.vmap,
            objective.plant,
            objective.config,
            objective.padded,
            compiler,
            scale,
            analysis,
            radius,
            objective.pid_hold,
        )
        with ProcessPoolExecutor(max_workers=min(workers, len(starts))) as pool:
            futures = [pool.submit(_solve_in_worker, *arguments, start) for start in starts]
            results = []
            for future in futures:
                results.append(future.result())
                if on_iteration is not None:
                    for _ in range(results[-1].iterations):
                        on_iteration()
            return results
    return [_solve(objective, start, scale, analysis, radius, on_iteration) for start in starts]


def _solve_in_worker(
    vmap: VariableMap,
    plant: LoopPlant,
    config: TuningConfig,
    padded: PaddedTrajectories,
    compiler: str | None,
    scale: float,
    analysis: LinearAnalysis,
    radius: float,
    pid_hold: Array | None,
    start: Array,
) -> StartResult:
    objective = build_objective(vmap, plant, config, padded, compiler, pid_hold)
    return _solve(objective, start, scale, analysis, radius, None)


def _solve(
    objective: SmoothObjective,
    start: Array,
    scale: float,
    analysis: LinearAnalysis,
    radius: float,
    on_iteration: Callable[[], None] | None,
) -> StartResult:
    """One IPOPT run from ``start`` (objective multiplied by ``scale``)."""
    import casadi as ca

    config, vmap, plant = objective.config, objective.vmap, objective.plant
    m = len(objective.padded.names)
    n = vmap.size
    z = ca.MX.sym("z", n)
    zs = ca.SX.sym("zs", n)
    stab_fn = ca.Function(
        "stability",
        [zs],
        [
            ca.vertcat(
                *analysis.constraints(
                    vmap, vmap.theta_symbolic(zs), plant, radius, 1 - config.actuator_margin
                )
            )
        ],
    )
    terms_fn = _terms_callback(objective)
    terms = terms_fn(z)
    weights = ca.DM([config.tracking_weight, config.effort_weight, config.jerk_weight])
    cost = ca.mtimes(terms[:, 0:3], weights)
    extra: list[Any] = []
    g_list: list[Any] = [stab_fn(z)]
    lbg: list[float] = [1e-6] * stab_fn.size1_out(0)
    ubg: list[float] = [math.inf] * stab_fn.size1_out(0)
    # Voltage and reach excess per trajectory, scaled by their tolerance (<= 1). A trajectory on
    # which the start already violates one (a walk that begins at full speed saturates the drive
    # for any gains) is held to "no worse than the start", so every start is feasible.
    limited: list[tuple[int, int, float]] = [(len(lbg), 3, config.voltage_excess_tolerance_V2)]
    g_list.append(terms[:, 3] / config.voltage_excess_tolerance_V2)
    lbg += [-math.inf] * m
    ubg += [1.0] * m
    if config.reach_constraint:
        limited.append((len(lbg), 4, config.reach_excess_tolerance))
        g_list.append(terms[:, 4] / config.reach_excess_tolerance)
        lbg += [-math.inf] * m
        ubg += [1.0] * m
    if config.aggregation == "mean":
        f = scale * ca.sum1(cost) / m
    else:
        t = ca.MX.sym("t")
        extra.append(t)
        if config.aggregation == "worst":
            f = scale * t
            g_list.append(scale * (cost - t))
            lbg += [-math.inf] * m
            ubg += [0.0] * m
        else:
            s = ca.MX.sym("s", m)
            extra.append(s)
            f = scale * (t + ca.sum1(s) / ((1 - config.cvar_level) * m))
            g_list.append(scale * (cost - t - s))
            lbg += [-math.inf] * m
            ubg += [0.0] * m
    x = ca.vertcat(z, *extra)
    g = ca.vertcat(*g_list)
    lower, upper = vmap.scaled_bounds
    nx = x.shape[0]
    lbx = np.concatenate([lower, np.full(nx - n, -math.inf)])
    if config.aggregation == "cvar":
        lbx[n + 1 :] = 0.0
    ubx = np.concatenate([upper, np.full(nx - n, math.inf)])
    recorder = _IterationRecorder(nx, g.shape[0], on_iteration)
    solver = ca.nlpsol(
        "tuning",
        "ipopt",
        {"x": x, "f": f, "g": g},
        {
            "ipopt.hessian_approximation": "limited-memory",
            "ipopt.max_iter": config.max_iterations,
            "ipopt.tol": config.tolerance,
            "ipopt.acceptable_tol": 1e-2,
            "ipopt.acceptable_iter": 3,
            # An optimum must pass the exact stability re-check: IPOPT's default tolerated
            # violations (1e-4, 1e-2 at the acceptable level) of 1 - k^2 >= 1e-6 would let
            # the spectral radius slip past the bound.
            "ipopt.constr_viol_tol": 1e-8,
            "ipopt.acceptable_constr_viol_tol": 1e-7,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "iteration_callback": recorder.callback,
            "error_on_fail": False,
        },
    )
    start_costs = objective.cost(start)
    start_terms = objective.terms(start)
    ubg_start = list(ubg)
    for offset, column, tolerance in limited:
        for i in range(m):
            ubg_start[offset + i] = max(1.0, 1.001 * start_terms[i, column] / tolerance)
    x0 = list(start)
    if config.aggregation == "worst":
        x0.append(float(np.max(start_costs)))
    elif config.aggregation == "cvar":
        x0.append(float(np.max(start_costs)))
        x0 += [0.0] * m
    solution = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg_start)
    stats = solver.stats()
    final = np.asarray(solution["x"]).ravel()[:n]
    history = tuple(
        {"iteration": i, "time_s": t_i, "objective": o / scale}
        for i, (t_i, o) in enumerate(zip(recorder.times, recorder.objectives, strict=True))
    )
    return StartResult(
        start_z=tuple(float(v) for v in start),
        final_z=tuple(float(v) for v in final),
        smooth_objective=float(solution["f"]) / scale,
        return_status=str(stats.get("return_status", "")),
        success=bool(stats.get("success", False)),
        iterations=int(stats.get("iter_count", len(history))),
        history=history,
        feasible_points=tuple(tuple(float(v) for v in p[:n]) for p in recorder.points),
    )


# --------------------------------------------------------------------------------------------
# Sweep
# --------------------------------------------------------------------------------------------


def sweep_points(vmap: VariableMap, config: TuningConfig, rng: np.random.Generator) -> Array:
    """Sweep points in scaled variables, shape (P, n): Latin hypercube or a full grid."""
    lower, upper = vmap.scaled_bounds
    n = vmap.size
    p = config.sweep_points
    if config.sweep_method == "grid":
        per_axis = max(2, int(math.floor(p ** (1.0 / n) + 1e-9)))
        axes = [np.linspace(lower[i], upper[i], per_axis) for i in range(n)]
        return np.array(np.meshgrid(*axes, indexing="ij")).reshape(n, -1).T
    unit = (np.argsort(rng.random((p, n)), axis=0) + rng.random((p, n))) / p
    return lower + unit * (upper - lower)


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TuningResult:
    """Everything one tuning run found; plain JSON-able content (lists and dicts of numbers).

    ``gains`` maps 'paper', 'tuned' and 'tuned_pid' to natural gain values; ``sweep`` and
    ``history`` map 'proposed'/'pid' to the sweep table and the IPOPT iterations of each start;
    ``per_trajectory`` rows have keys trajectory, set ('training'/'holdout'), controller
    ('paper'/'tuned'/'tuned_pid'), cost and the Table-1 metrics; ``summary`` aggregates them.
    """

    status: str
    message: str
    config: dict[str, Any]
    gains: dict[str, dict[str, float]]
    stability: dict[str, dict[str, float]]
    sweep: dict[str, dict[str, Any]]
    history: dict[str, list[dict[str, Any]]]
    per_trajectory: list[dict[str, Any]]
    summary: dict[str, dict[str, float]]
    cross_validation: list[dict[str, Any]]
    robustness: list[dict[str, Any]]
    sensitivity: list[dict[str, Any]]
    timing_s: dict[str, float]
    #: gain-set label -> robustness map of the linearised loop
    #: (mrba_tune.control.stability.robustness_map:
    #: spectral radius over drive bandwidth x delay x observer input, on the tuning's plant)
    robustness_map: dict[str, list[dict[str, Any]]] = dataclasses.field(default_factory=dict)
    #: how the smooth objective was evaluated: {"kind": "compiled" | "interpreted",
    #: "proposed": "...", "pid": "..."} (the C compiler and cached library, or why not)
    backend: dict[str, str] = dataclasses.field(default_factory=dict)
    #: the observer input as a design variable: {"chosen": NAME, "candidates": {NAME:
    #: {objective, max_voltage_saturated_fraction, within_saturation_budget, ipopt,
    #: relative_to_chosen}}} (each input tuned with the same objective and budget)
    observer_input: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: walk name -> how the loop started on it (rest or walking), training and held-out
    starts: dict[str, str] = dataclasses.field(default_factory=dict)
    #: the saturation budget: the constraint on every training walk, the held-out walks' check
    saturation_budget: float = SATURATION_BUDGET

    def to_dict(self) -> dict[str, Any]:
        return {"schema": "mrba-tune/tuning/1", **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TuningResult:
        names = [f.name for f in dataclasses.fields(cls)]
        optional = {"robustness_map", "backend", "observer_input", "starts", "saturation_budget"}
        missing = [n for n in names if n not in data and n not in optional]
        if missing:
            raise ConfigError(f"tuning result: keys {missing} missing")
        return cls(**{n: data[n] for n in names if n in data})


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _summaries(rows: list[dict[str, Any]], config: TuningConfig) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for subset in ("training", "holdout"):
        for controller in ("paper", "tuned", "tuned_pid"):
            chosen = [r for r in rows if r["set"] == subset and r["controller"] == controller]
            if not chosen:
                continue
            costs = [math.inf if r["cost"] is None else r["cost"] for r in chosen]
            out[f"{subset}/{controller}"] = {
                "objective": _finite(aggregate(costs, config)),  # type: ignore[dict-item]
                "mean_abs_ex_cm": float(np.mean([r["mean_abs_ex_cm"] for r in chosen])),
                "mean_abs_ey_cm": float(np.mean([r["mean_abs_ey_cm"] for r in chosen])),
                "max_abs_ex_cm": float(np.max([r["max_abs_ex_cm"] for r in chosen])),
                "max_abs_ey_cm": float(np.max([r["max_abs_ey_cm"] for r in chosen])),
                "voltage_saturated_fraction": float(
                    np.max([r["voltage_saturated_fraction"] for r in chosen])
                ),
                "limit_active_fraction": float(
                    np.max([r.get("limit_active_fraction", 0.0) for r in chosen])
                ),
                "all_stable": float(all(r["stable"] for r in chosen)),
                "kept_runs": sum(1 for r in chosen if r.get("status") == "kept"),
                "saturated_runs": sum(1 for r in chosen if r.get("status") == "saturated"),
                "stopped_runs": sum(1 for r in chosen if r.get("status") == "stopped"),
            }
    return out


# --------------------------------------------------------------------------------------------
# The whole run
# --------------------------------------------------------------------------------------------


@dataclass
class _ControllerOutcome:
    vmap: VariableMap
    best_z: Array
    best_exact: float
    converged: bool
    budget_exhausted: bool  # not converged, and a start stopped at the iteration budget
    sweep: dict[str, Any]
    history: list[dict[str, Any]]
    message: str
    backend: str = "interpreted"  # how the smooth objective was evaluated
    backend_detail: str = ""
    timing_s: dict[str, float] = field(default_factory=dict)  # sweep, build, ipopt, resimulate
    saturation: float = 1.0  # the kept point's largest voltage-saturated fraction of a walk
    over_budget: bool = True  # that fraction is above SATURATION_BUDGET


@dataclass(frozen=True)
class Candidate:
    """A tuning candidate as the choice of the point kept sees it: its exact objective over the
    training walks (inf: unstable), its worst saturation share over them (the larger of the
    voltage's and the speed limit's, on the walk where it is largest) and whether it passes the
    linear checks."""

    cost: float
    saturation: float
    linear_ok: bool


def _worst_saturation(row: Sequence[dict[str, Any]]) -> float:
    """The largest saturation share of one candidate over its walks (1 without walks)."""
    return max((r["saturation_fraction"] for r in row), default=1.0)


def keep_best(
    start: Candidate, optima: Sequence[Candidate], budget: float = SATURATION_BUDGET
) -> tuple[int, list[str]]:
    """Which point the tuner keeps: the best start (index -1) or an IPOPT optimum.

    Candidates within the saturation ``budget`` on every training walk rank above every
    candidate beyond it; among equals the exact objective decides; an optimum that fails the
    linear checks or is unstable is never kept. The saturation budget is a constraint, not a
    preference: an optimum saturating 5 % of a walk beats a start that never saturates when it
    tracks better, and one saturating 20 % loses to it however well it tracks.

    Parameters
    ----------
    start : Candidate
        The best sweep point (stable and passing the linear checks).
    optima : sequence of Candidate
        The IPOPT optima, re-simulated exactly.
    budget : float
        Saturation budget, a fraction of the samples (default 10 %).

    Returns
    -------
    (int, list of str)
        The index of the optimum kept (-1: the start) and, per optimum, why it could not be
        kept ("" when nothing was wrong with it, and for the one kept: when no candidate is
        within the budget, the best beyond it is kept, and the caller says so).
    """
    budget = check_saturation_budget(budget, "saturation budget")
    best_key = (start.saturation > budget, start.cost)
    kept = -1
    reasons = []
    for i, candidate in enumerate(optima):
        saturates = candidate.saturation > budget
        reason = ""
        if not candidate.linear_ok:
            reason = "fails the linear stability check"
        elif not math.isfinite(candidate.cost):
            reason = "unstable in the exact simulator"
        elif saturates:
            reason = (
                f"saturates the voltage or a speed limit {100 * candidate.saturation:.1f} % of a "
                f"walk (budget {100 * budget:.0f} %)"
            )
        reasons.append(reason)
        usable = candidate.linear_ok and math.isfinite(candidate.cost)
        if usable and (saturates, candidate.cost) < best_key:
            kept, best_key = i, (saturates, candidate.cost)
    if kept >= 0:  # kept, though over the budget when nothing is within it: not "rejected"
        reasons[kept] = ""
    return kept, reasons


def _tune_controller(
    controller: str,
    base: GainSet,
    config: TuningConfig,
    setup: EvaluationSetup,
    walks: TuningWalks | PaddedTrajectories,
    analysis: LinearAnalysis,
    radius: float,
    rng: np.random.Generator,
    workers: int,
    scheduler: Any,
    progress: Progress | None,
    start_z: Array | None = None,
    sweep: bool = True,
    compiler: str | None = "auto",
) -> _ControllerOutcome:
    vmap = variable_map(config, controller, base)
    plant = setup.plant.replace(controller=controller)
    setup = dataclasses.replace(setup, plant=plant)
    if isinstance(walks, PaddedTrajectories):  # every walk at rest: no PID hold
        walks = TuningWalks(walks, np.zeros((len(walks.names), 2)))

    def gain_set(z: Sequence[float] | Array) -> GainSet:
        return vmap.gain_set(vmap.natural(z), base, {})

    def linear_ok(z: Sequence[float] | Array) -> tuple[bool, float]:
        """The safety check the gain file enforces, plus the configured margin."""
        return analysis.check(gain_set(z), radius)

    points = sweep_points(vmap, config, rng) if sweep else np.zeros((0, vmap.size))
    if start_z is not None:
        points = np.vstack([points, start_z[None, :]])
    if progress is not None:
        progress.phase(
            f"{controller}: sweep of {len(points)} gain sets on the exact simulator",
            len(points),
        )
    clock = time.perf_counter()
    timing: dict[str, float] = {}
    rows = evaluate_exact(
        setup,
        [gain_set(p) for p in points],
        workers,
        scheduler,
        progress=(lambda k: progress.update(k)) if progress is not None else None,
    )
    exact = np.array([aggregate([r["cost"] for r in row], config) for row in rows])
    linear = [linear_ok(p) for p in points]
    # Starts must be stable (exact run and linear checks); voltage saturation is left to the
    # NLP's voltage constraint, and a point whose voltage or speed limit binds longer than the
    # saturation budget on some training walk ranks below any point within it (within the
    # budget, the cost decides).
    budget = setup.saturation_budget
    saturation = np.array([_worst_saturation(row) for row in rows])
    over_budget = saturation > budget
    feasible = np.array(
        [ok and math.isfinite(c) for (ok, _), c in zip(linear, exact, strict=True)], dtype=bool
    )
    sweep_table = {
        "variables": list(vmap.names),
        "points": [list(map(float, np.exp(p))) for p in points],
        "objective": [_finite(c) for c in exact],
        "stable": [bool(math.isfinite(c)) for c in exact],
        "linear_stable": [bool(ok) for ok, _ in linear],
        "spectral_radius": [float(rho) for _, rho in linear],
        "feasible": [bool(f) for f in feasible],
    }
    order = [i for i in np.lexsort((exact, over_budget)) if feasible[i]]
    if not order:
        from mrba_tune.errors import NumericalError

        raise NumericalError(
            f"{controller}: none of the {len(points)} sweep points passes the safety check "
            f"(spectral radius <= {radius:.4f} and the loop-margin floors) and runs stably in "
            "the exact simulator; raise sweep_points or change the bounds"
        )
    starts = [points[i] for i in order[: config.starts]]
    if progress is not None:
        progress.phase(
            f"{controller}: building the CasADi loop over {len(walks.padded.names)} walks"
        )
    timing["sweep"], clock = time.perf_counter() - clock, time.perf_counter()
    objective = build_objective(vmap, plant, config, walks.padded, compiler, walks.pid_hold)
    timing["build"], clock = time.perf_counter() - clock, time.perf_counter()
    if progress is not None:
        progress.phase(f"{controller}: objective {objective.backend} ({objective.backend_detail})")
        progress.phase(
            f"{controller}: IPOPT from {len(starts)} start(s), at most {config.max_iterations} "
            "iterations each",
            len(starts) * config.max_iterations,
        )
    results = optimise(
        objective,
        starts,
        base,
        analysis,
        radius,
        on_iteration=(lambda: progress.update(1)) if progress is not None else None,
        workers=workers if scheduler is None else 1,
        compiler=compiler,
    )
    # Honest choice: re-simulate every optimum (and the best start) exactly, keep the best
    # stable point that passes the linear checks.
    if progress is not None:
        progress.phase(f"{controller}: re-simulating the IPOPT optima exactly")
    candidates = [np.array(r.final_z) for r in results]
    timing["ipopt"], clock = time.perf_counter() - clock, time.perf_counter()
    candidate_rows = evaluate_exact(setup, [gain_set(c) for c in candidates], 1, None)
    timing["resimulate"] = time.perf_counter() - clock
    optima = []
    for z, row in zip(candidates, candidate_rows, strict=True):
        cost = aggregate([r["cost"] for r in row], config)
        ok, _ = linear_ok(z)
        optima.append(Candidate(cost, _worst_saturation(row), ok))
    start = Candidate(float(exact[order[0]]), float(saturation[order[0]]), True)
    kept, reasons = keep_best(start, optima, budget)
    best_z, best_cost = (
        (starts[0], start.cost) if kept < 0 else (candidates[kept], optima[kept].cost)
    )
    verdicts = [(_finite(o.cost), reason) for o, reason in zip(optima, reasons, strict=True)]
    converged = any(
        o.linear_ok and math.isfinite(o.cost) and r.success
        for o, r in zip(optima, results, strict=True)
    )
    best_saturation = start.saturation if kept < 0 else optima[kept].saturation
    budget_exhausted = not converged and any(r.return_status in _BUDGET_STATUSES for r in results)
    history = [
        {
            "start": i,
            "start_gains": dict(zip(vmap.names, map(float, np.exp(r.start_z)), strict=True)),
            "final_gains": dict(zip(vmap.names, map(float, np.exp(r.final_z)), strict=True)),
            "return_status": r.return_status,
            "success": r.success,
            "iterations": r.iterations,
            "smooth_objective": r.smooth_objective,
            "exact_objective": verdict[0],
            "saturation_fraction": optima[i].saturation,  # worst training walk's share
            "rejected": verdict[1],  # why the optimum could not be kept ("" if it could)
            "kept": i == kept,  # this optimum is the point kept (else a better one, or a start)
            "trace": list(r.history),
        }
        for i, (r, verdict) in enumerate(zip(results, verdicts, strict=True))
    ]
    sweep_table["optimum"] = dict(zip(vmap.names, map(float, np.exp(best_z)), strict=True))
    statuses = ", ".join(r.return_status for r in results)
    message = f"{controller}: IPOPT {statuses}"
    if kept < 0:
        message += (
            "; the best sweep point was kept: no IPOPT optimum was better in the exact simulator "
            "within the saturation budget (see history[].rejected and exact_objective)"
        )
    kept_saturation = start.saturation if kept < 0 else optima[kept].saturation
    if kept_saturation > budget:
        message += (
            f"; no candidate keeps every training walk within the saturation budget "
            f"({100 * budget:.0f} %): the gains kept saturate {100 * kept_saturation:.1f} % of "
            "a training walk"
        )
    return _ControllerOutcome(
        vmap,
        best_z,
        best_cost,
        converged,
        budget_exhausted,
        sweep_table,
        history,
        message,
        objective.backend,
        objective.backend_detail,
        timing,
        best_saturation,
        best_saturation > budget,
    )


def tune(
    model: Any,
    trajectories: Sequence[Any],
    holdout: Sequence[Any] = (),
    config: TuningConfig | None = None,
    robot: Any = None,
    base: GainSet | None = None,
    scheduler: Any = None,
    progress: bool = False,
    arm: Any = None,
    observer_input: str | None = None,
    compiler: str | None = "auto",
    start: str | Mapping[str, str] | None = None,
    saturation_budget: float = SATURATION_BUDGET,
) -> tuple[TuningResult, GainSet, GainSet]:
    """Tune the proposed controller and the PID baseline; evaluate both honestly.

    Every stage (sweep, IPOPT, the exact evaluation, held-out, cross-validation, robustness,
    sensitivity, the linear constraints) runs on the one plant built from ``(model, robot,
    arm)``: the robot's drive, delay and geometry and the arm's geometry.

    Parameters
    ----------
    model : MotorModel
        Identified wheel model.
    trajectories, holdout : sequences of HumanTrajectory
        Training set (non-empty) and held-out set (disjoint by name).
    config : TuningConfig, optional
    robot : RobotConfig, optional
    base : GainSet, optional
        Fixed values and limits (default: the paper's gains, with the paper's observer input
        unless ``observer_input`` is given). It is also the "paper" row of the evaluation.
    scheduler : str or distributed.Client, optional
        Dask scheduler for the sweeps (default: local processes).
    progress : bool
        Say on stderr what is being done (bars on a terminal, one line per phase otherwise).
    arm : ArmGeometry, optional
        Arm geometry (default: ``ArmGeometry()``).
    observer_input : str, optional
        The settings file's ``simulation.observer_input``: the observer input of the default
        base (paper) gains. The tuned gains' input is the config's ``loop.observer_input``
        (default :data:`DEFAULT_TUNED_OBSERVER_INPUT`); ``auto`` makes it a design variable:
        each of :data:`TUNED_OBSERVER_INPUTS` is tuned with the same objective and budget and
        the best within the saturation budget is kept (``TuningResult.observer_input`` says
        which won and by how much).
    compiler : str, optional
        C compiler of the smooth objective: ``"auto"`` (``$CC``, gcc, cc or clang if present),
        a name or path, or ``"none"`` for CasADi's interpreter. The result's ``backend`` says
        which evaluated it.
    start : {"rest", "walking"} or mapping, optional
        How the loop starts on the walks (training and held-out): one start for all (default
        ``rest``) or a mapping walk name -> start (unnamed walks start at rest). ``walking``:
        in steady following of the person at their initial velocity (recordings that begin
        mid-stride). Recorded in the result's ``starts`` and in every per-walk row.
    saturation_budget : float
        Share of a walk's samples the voltage or a speed limit may bind: a constraint on every
        training walk, checked on every held-out walk (its row's ``status``).

    Returns
    -------
    (TuningResult, tuned GainSet, tuned PID GainSet)
        The tuned gain sets carry ``observer_input``, ``delay_samples = robot.delay_samples``
        and ``drive = robot.drive``.
    """
    from mrba_tune.control.stability import DEFAULT_MARGIN
    from mrba_tune.plant.arm import ArmGeometry
    from mrba_tune.plant.robot import RobotConfig

    config = config if config is not None else TuningConfig()
    robot = robot if robot is not None else RobotConfig()
    arm = arm if arm is not None else ArmGeometry()
    if observer_input is not None and observer_input not in OBSERVER_INPUTS:
        raise ConfigError(
            f"observer input {observer_input!r} unknown"
            f"{closest_match(observer_input, OBSERVER_INPUTS)}; expected one of "
            f"{list(OBSERVER_INPUTS)}"
        )
    if base is None:
        base = paper_gains(observer_input=observer_input or "command")
    # What the tuned LESO is fed is a design variable (categorical): the config's, else every
    # input is tuned with the same objective and budget and the best is kept (below).
    chosen_input = config.observer_input or DEFAULT_TUNED_OBSERVER_INPUT
    candidates = TUNED_OBSERVER_INPUTS if chosen_input == "auto" else (chosen_input,)
    # The tuned gain sets: the base's set-point and limits, for this robot's delay and drive,
    # with the LESO's anti-windup (benchmarks/observer_inputs.py measures why).
    template = dataclasses.replace(
        base,
        observer_input=candidates[0],
        anti_windup="conditional",
        delay_samples=int(robot.delay_samples),
        drive=robot.drive,
    )
    if not trajectories:
        raise ConfigError("the training trajectory set is empty; give at least one --trajectory")
    names = [str(t.name) for t in trajectories]
    held_names = [str(t.name) for t in holdout]
    if len(set(names)) != len(names):
        raise ConfigError(f"training trajectories have repeated names: {names}")
    if held_names and set(held_names) == set(names):
        raise ConfigError("the held-out set equals the training set; hold out other trajectories")
    overlap = sorted(set(names) & set(held_names))
    if overlap:
        raise ConfigError(f"trajectories {overlap} are in both the training and held-out sets")
    saturation_budget = check_saturation_budget(saturation_budget, "saturation budget")
    starts = walk_starts([*trajectories, *holdout], start)
    started = time.perf_counter()
    timing: dict[str, float] = {}
    rng = np.random.default_rng(config.seed)
    workers = config.workers or max(1, _cpu_count())
    one_plant = Plant.build(model, robot, arm, substeps=config.substeps)
    plant = loop_plant(one_plant, template, "proposed", config)
    analysis = linear_analysis(one_plant)
    data = [trajectory_data(t, robot.controller_rate_hz, starts[str(t.name)]) for t in trajectories]
    walks = tuning_walks(plant, data)
    setup = EvaluationSetup(
        model,
        robot,
        plant,
        tuple(trajectories),
        config,
        config.ideal_sensors,
        arm,
        tuple((name, s) for name, s in starts.items() if s != "rest"),
        saturation_budget,
    )
    paper_radius = analysis.ideal_radius(base)
    if config.stability_margin == "paper":
        # "at least as good as the paper's": never a larger spectral radius than the paper's
        radius = min(paper_radius, 1 - DEFAULT_MARGIN)
    else:
        radius = 1 - float(config.stability_margin)
    # The PID baseline has an integrator mode no gain can make as fast as the paper's loop; it is
    # held to the deployable margin of the gain-file check (a looser bound: it favours the PID).
    pid_radius = max(radius, 1 - DEFAULT_MARGIN)
    reporter = Progress("tune") if progress else None
    try:
        outcomes = {}
        observer_choice: dict[str, Any] = {"candidates": {}, "chosen": candidates[0]}
        best_key: tuple[bool, float] | None = None
        for controller in ("proposed", "pid"):
            for candidate in candidates if controller == "proposed" else candidates[:1]:
                stage = time.perf_counter()
                variant = dataclasses.replace(template, observer_input=candidate)
                variant_setup = dataclasses.replace(
                    setup, plant=loop_plant(one_plant, variant, controller, config)
                )
                if reporter is not None and len(candidates) > 1 and controller == "proposed":
                    reporter.phase(f"proposed: observer input '{candidate}'")
                outcome = _tune_controller(
                    controller,
                    variant,
                    config,
                    variant_setup,
                    walks,
                    analysis,
                    radius if controller == "proposed" else pid_radius,
                    rng,
                    workers,
                    scheduler,
                    reporter,
                    compiler=compiler,
                )
                suffix = "" if len(candidates) == 1 or controller == "pid" else f"_{candidate}"
                timing[f"tune_{controller}{suffix}"] = time.perf_counter() - stage
                for part, seconds in outcome.timing_s.items():
                    timing[f"tune_{controller}{suffix}_{part}"] = seconds
                if controller == "pid":
                    outcomes["pid"] = outcome
                    continue
                key = (outcome.over_budget, outcome.best_exact)
                observer_choice["candidates"][candidate] = {
                    "objective": _finite(outcome.best_exact),
                    "max_voltage_saturated_fraction": outcome.saturation,
                    "within_saturation_budget": not outcome.over_budget,
                    "ipopt": outcome.message,
                }
                if best_key is None or key < best_key:
                    best_key, outcomes["proposed"] = key, outcome
                    observer_choice["chosen"] = candidate
        template = dataclasses.replace(template, observer_input=observer_choice["chosen"])
        setup = dataclasses.replace(
            setup, plant=loop_plant(one_plant, template, "proposed", config)
        )
        plant = setup.plant
        chosen_cost = observer_choice["candidates"][observer_choice["chosen"]]["objective"]
        for entry in observer_choice["candidates"].values():
            entry["relative_to_chosen"] = (
                None
                if entry["objective"] is None or not chosen_cost
                else entry["objective"] / chosen_cost
            )
        proposed, pid = outcomes["proposed"], outcomes["pid"]
        if proposed.converged and pid.converged:
            status = STATUS_CONVERGED
        elif all(o.converged or o.budget_exhausted for o in (proposed, pid)):
            status = STATUS_BUDGET
        else:
            status = STATUS_FAILED
        tuned_gains = proposed.vmap.gain_set(proposed.vmap.natural(proposed.best_z), template, {})
        pid_gains = pid.vmap.gain_set(pid.vmap.natural(pid.best_z), template, {})
        # the PID has no LESO: its observer fields are the template's, never used
        gain_sets = {"paper": base, "tuned": tuned_gains, "tuned_pid": pid_gains}

        # Honest evaluation in the exact simulator (realistic sensors), training and held-out.
        stage = time.perf_counter()
        if reporter is not None:
            reporter.phase(
                "exact evaluation of the paper, tuned and tuned PID gains on the "
                f"{len(trajectories)} training and {len(holdout)} held-out walks"
            )
        rows: list[dict[str, Any]] = []
        for subset, group in (("training", list(trajectories)), ("holdout", list(holdout))):
            if not group:
                continue
            evaluated = evaluate_exact(
                dataclasses.replace(setup, trajectories=tuple(group)),
                list(gain_sets.values()),
                workers,
                scheduler,
            )
            for label, row in zip(gain_sets, evaluated, strict=True):
                for entry in row:
                    rows.append(
                        {
                            **entry,
                            "set": subset,
                            "controller": label,
                            "cost": _finite(entry["cost"]),
                        }
                    )
        timing["evaluation"] = time.perf_counter() - stage
        stability_table = {label: analysis.table(gains) for label, gains in gain_sets.items()}
        stage = time.perf_counter()
        folds = min(config.folds, len(trajectories))
        if reporter is not None and folds >= 2:
            reporter.phase(
                f"cross-validation: {folds} folds, re-optimising both controllers on each"
            )
        cross_validation = _cross_validate(
            config,
            template,
            setup,
            plant,
            list(trajectories),
            analysis,
            {"proposed": radius, "pid": pid_radius},
            outcomes,
            compiler,
        )
        timing["cross_validation"] = time.perf_counter() - stage
        stage = time.perf_counter()
        if reporter is not None:
            reporter.phase(
                f"robustness: delays {list(config.delays)} samples and "
                f"{config.robustness_samples} motor parameter draws, exact simulator"
            )
        robustness = _robustness(config, setup, gain_sets, rng, workers, scheduler)
        timing["robustness"] = time.perf_counter() - stage
        if reporter is not None:
            reporter.phase(f"sensitivity: each free gain scaled by 1 -/+ {config.sensitivity_step}")
        sensitivity = _sensitivity(config, setup, template, outcomes, workers, scheduler)
        from mrba_tune.control.stability import robustness_map

        maps = {label: robustness_map(gains, one_plant) for label, gains in gain_sets.items()}
        timing["total"] = time.perf_counter() - started
        if reporter is not None:
            reporter.phase(f"done in {timing['total']:.1f} s: {status}")
    finally:
        if reporter is not None:
            reporter.close()
    gains_table = {
        "paper": natural_gains(base),
        "tuned": natural_gains(tuned_gains),
        "tuned_pid": natural_gains(pid_gains),
    }
    result = TuningResult(
        status=status,
        message="; ".join([proposed.message, pid.message]),
        config=config.to_dict(),
        gains=gains_table,
        stability=stability_table,
        sweep={"proposed": proposed.sweep, "pid": pid.sweep},
        history={"proposed": proposed.history, "pid": pid.history},
        per_trajectory=rows,
        summary=_summaries(rows, config),
        cross_validation=cross_validation,
        robustness=robustness,
        sensitivity=sensitivity,
        timing_s=timing,
        robustness_map=maps,
        backend=_backend_summary(outcomes),
        observer_input=observer_choice,
        starts=starts,
        saturation_budget=saturation_budget,
    )
    return result, tuned_gains, pid_gains


def _backend_summary(outcomes: dict[str, _ControllerOutcome]) -> dict[str, str]:
    """How the smooth objective was evaluated: ``kind`` ``compiled`` (every controller's) or
    ``interpreted``, and the detail per controller."""
    kinds = {o.backend for o in outcomes.values()}
    summary = {"kind": "compiled" if kinds == {"compiled"} else "interpreted"}
    summary.update({c: f"{o.backend} ({o.backend_detail})" for c, o in outcomes.items()})
    return summary


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def natural_gains(gains: GainSet) -> dict[str, float]:
    """The gains under the names a tuning JSON uses (k_x, q_x, ..., beta_1..4 or kp_x, ...)."""
    if gains.controller == "pid" and gains.pid is not None:
        p = gains.pid
        return {
            "kp_x": p.kp[0],
            "kp_y": p.kp[1],
            "ki_x": p.ki[0],
            "ki_y": p.ki[1],
            "kd_x": p.kd[0],
            "kd_y": p.kd[1],
        }
    return {
        "k_x": gains.k[0],
        "k_y": gains.k[1],
        "q_x": gains.q[0],
        "q_y": gains.q[1],
        "r_x": gains.r[0],
        "r_y": gains.r[1],
        "beta_1": gains.beta[0],
        "beta_2": gains.beta[1],
        "beta_3": gains.beta[2],
        "beta_4": gains.beta[3],
    }


def _cross_validate(
    config: TuningConfig,
    base: GainSet,
    setup: EvaluationSetup,
    plant: LoopPlant,
    trajectories: list[Any],
    analysis: LinearAnalysis,
    radii: dict[str, float],
    outcomes: dict[str, _ControllerOutcome],
    compiler: str | None = "auto",
) -> list[dict[str, Any]]:
    """k-fold CV: re-optimise on k-1 folds, warm-started at the full-set optimum (no sweep, one
    third of the iteration budget, at least 5), and score the left-out fold exactly."""
    folds = min(config.folds, len(trajectories))
    fold_config = dataclasses.replace(
        config, starts=1, max_iterations=max(5, config.max_iterations // 3)
    )
    if folds < 2:
        return []
    out = []
    for fold in range(folds):
        test = [t for i, t in enumerate(trajectories) if i % folds == fold]
        train = [t for i, t in enumerate(trajectories) if i % folds != fold]
        data = [trajectory_data(t, 1.0 / plant.sample_period_s, setup.start_of(t)) for t in train]
        walks = tuning_walks(plant, data)
        row: dict[str, Any] = {"fold": fold, "test": [str(t.name) for t in test]}
        for controller, label in (("proposed", "tuned"), ("pid", "tuned_pid")):
            outcome = _tune_controller(
                controller,
                base,
                fold_config,
                dataclasses.replace(setup, trajectories=tuple(train)),
                walks,
                analysis,
                radii[controller],
                np.random.default_rng(config.seed + fold),
                1,
                None,
                None,
                start_z=outcomes[controller].best_z,
                sweep=False,
                compiler=compiler,
            )
            gains = outcome.vmap.gain_set(outcome.vmap.natural(outcome.best_z), base, {})
            scored = evaluate_exact(dataclasses.replace(setup, trajectories=tuple(test)), [gains])
            row[f"{label}_test_objective"] = _finite(
                aggregate([r["cost"] for r in scored[0]], config)
            )
            row[f"{label}_gains"] = dict(
                zip(outcome.vmap.names, map(float, np.exp(outcome.best_z)), strict=True)
            )
        paper_scored = evaluate_exact(dataclasses.replace(setup, trajectories=tuple(test)), [base])
        row["paper_test_objective"] = _finite(
            aggregate([r["cost"] for r in paper_scored[0]], config)
        )
        out.append(row)
    return out


def _robustness(
    config: TuningConfig,
    setup: EvaluationSetup,
    gain_sets: dict[str, GainSet],
    rng: np.random.Generator,
    workers: int = 1,
    scheduler: Any = None,
) -> list[dict[str, Any]]:
    """Exact objective under computation delays and motor parameters drawn from the model's
    identification covariance (``MotorModel.sample``)."""
    rows = []
    labels = list(gain_sets)
    for delay in config.delays:
        robot = dataclasses.replace(setup.robot, delay_samples=int(delay))
        evaluated = evaluate_exact(
            dataclasses.replace(setup, robot=robot), list(gain_sets.values()), workers, scheduler
        )
        entry: dict[str, Any] = {"kind": "delay", "delay_samples": int(delay)}
        for label, row in zip(labels, evaluated, strict=True):
            entry[label] = _finite(aggregate([r["cost"] for r in row], config))
        rows.append(entry)
    sampler = getattr(setup.model, "sample", None)
    for draw in range(config.robustness_samples if sampler is not None else 0):
        model = sampler(rng) if sampler is not None else setup.model
        evaluated = evaluate_exact(
            dataclasses.replace(setup, model=model), list(gain_sets.values()), workers, scheduler
        )
        entry = {"kind": "motor_sample", "sample": draw}
        for label, row in zip(labels, evaluated, strict=True):
            entry[label] = _finite(aggregate([r["cost"] for r in row], config))
        rows.append(entry)
    return rows


def _sensitivity(
    config: TuningConfig,
    setup: EvaluationSetup,
    base: GainSet,
    outcomes: dict[str, _ControllerOutcome],
    workers: int = 1,
    scheduler: Any = None,
) -> list[dict[str, Any]]:
    """Relative change of the exact objective when each free gain is scaled by 1 -/+ step."""
    rows = []
    step = config.sensitivity_step
    for controller, outcome in outcomes.items():
        vmap = outcome.vmap
        candidates = []
        for i in range(vmap.size):
            for sign in (-1, 1):
                z = outcome.best_z.copy()
                z[i] += math.log(1 + sign * step)
                candidates.append(vmap.gain_set(vmap.natural(z), base, {}))
        plant = setup.plant.replace(controller=controller)
        evaluated = evaluate_exact(
            dataclasses.replace(setup, plant=plant), candidates, workers, scheduler
        )
        costs = [aggregate([r["cost"] for r in row], config) for row in evaluated]
        reference = outcome.best_exact
        for i, name in enumerate(vmap.names):
            low, high = costs[2 * i], costs[2 * i + 1]
            rows.append(
                {
                    "controller": controller,
                    "gain": name,
                    "value": float(math.exp(outcome.best_z[i])),
                    "step": step,
                    "objective": _finite(reference),
                    "objective_minus": _finite(low),
                    "objective_plus": _finite(high),
                    "relative_change_minus": _finite(low / reference - 1),
                    "relative_change_plus": _finite(high / reference - 1),
                }
            )
    return rows


# --------------------------------------------------------------------------------------------
# From files (what the CLI and the study call)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TuningJob:
    """A finished tuning run with the inputs the output files need."""

    result: TuningResult
    tuned: GainSet
    tuned_pid: GainSet
    model: Any
    robot: Any
    model_path: str
    trajectory_paths: tuple[str, ...]
    holdout_paths: tuple[str, ...]
    arm: Any = None
    trajectory_names: tuple[str, ...] = ()  # the walks' names, in the order of the paths
    holdout_names: tuple[str, ...] = ()

    def linear_analysis(self) -> LinearAnalysis:
        """The linear analysis the tuner used (for the gain files' safety check)."""
        return linear_analysis(Plant.build(self.model, self.robot, self.arm))

    def provenance(self, controller: str, json_name: str) -> dict[str, Any]:
        """Provenance for the gain file of ``controller`` ('proposed' or 'pid')."""
        from mrba_tune.control.gains import make_provenance

        label = "tuned" if controller == "proposed" else "tuned_pid"
        summary = self.result.summary
        training = summary.get(f"training/{label}", {})
        return make_provenance(
            model_path=self.model_path,
            trajectory_paths=self.trajectory_paths,
            objective={
                "definition": self.result.config["objective"],
                "training_value": training.get("objective"),
                "training_metrics": training,
            },
            holdout_metrics=summary.get(f"holdout/{label}"),
            extra={
                "tuning_status": self.result.status,
                "tuning_message": self.result.message,
                "tuning_json": json_name,
                "holdout_trajectories": list(self.holdout_paths),
                "paper_holdout_metrics": summary.get("holdout/paper"),
                "walk_starts": self.walk_starts(),
                "saturation_budget": self.result.saturation_budget,
                "holdout_status": holdout_status(self.result, label),
            },
        )

    def walk_starts(self) -> dict[str, str]:
        """Each walk's start (``rest`` or ``walking``) by its file, training then held-out."""
        starts = self.result.starts
        names = [*self.trajectory_names, *self.holdout_names]
        paths = [*self.trajectory_paths, *self.holdout_paths]
        if len(names) != len(paths):  # walks given as objects: by name
            return dict(starts)
        return {path: starts.get(name, "rest") for name, path in zip(names, paths, strict=True)}


def holdout_status(result: TuningResult, label: str = "tuned") -> dict[str, str]:
    """Held-out walk name -> status (``kept``, ``saturated``, ``stopped``) of gain set
    ``label`` (``paper``, ``tuned`` or ``tuned_pid``), checked against the saturation budget."""
    return {
        str(row["trajectory"]): str(row.get("status", ""))
        for row in result.per_trajectory
        if row.get("set") == "holdout" and row.get("controller") == label
    }


def _path_starts(
    start: str | Mapping[str, str] | None, paths: Sequence[str], names: Sequence[str]
) -> str | dict[str, str] | None:
    """A start per walk name from one start or a mapping FILE -> start (the path as given, or
    the same file); a file that is none of the walks is an error naming it."""
    from pathlib import Path

    if start is None or isinstance(start, str):
        return start
    if not isinstance(start, Mapping):
        raise ConfigError(
            f"start: expected rest, walking or a mapping FILE -> start, found "
            f"{checks.type_name(start)}"
        )
    resolved = [str(Path(p).resolve()) for p in paths]
    out: dict[str, str] = {}
    for key, value in start.items():
        where = f"start.{key}"
        if str(key) in paths:
            index = list(paths).index(str(key))
        elif str(Path(str(key)).resolve()) in resolved:
            index = resolved.index(str(Path(str(key)).resolve()))
        else:
            raise ConfigError(
                f"{where}: {key!r} is none of the walks given{closest_match(str(key), paths)}; "
                "name a --trajectory or --holdout file"
            )
        out[str(names[index])] = check_start(value, where)
    return out


def _unique_names(trajectories: list[Any], paths: Sequence[str]) -> list[Any]:
    seen: dict[str, int] = {}
    out = []
    for trajectory, path in zip(trajectories, paths, strict=True):
        name = str(trajectory.name)
        if name in seen:
            name = str(path)
        seen[name] = 1
        out.append(dataclasses.replace(trajectory, name=name))
    return out


def run_tuning(
    model_path: str,
    trajectory_paths: Sequence[str],
    holdout_paths: Sequence[str] = (),
    config: TuningConfig | dict[str, Any] | str | None = None,
    budget: int | None = None,
    seed: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
    robot: Any = None,
    trajectory_options: dict[str, Any] | None = None,
    arm: Any = None,
    observer_input: str | None = None,
    compiler: str | None = "auto",
    start: str | Mapping[str, str] | None = None,
    saturation_budget: float = SATURATION_BUDGET,
) -> TuningJob:
    """Load the model, trajectories and tuning config from files and run :func:`tune`.

    ``config`` is a :class:`TuningConfig`, the mapping of a study's ``tuning`` section, or the
    path of a YAML file holding that mapping. ``trajectory_options`` are passed to
    :func:`mrba_tune.data.trajectories.load_trajectory` (pelvis joint or markers, length unit).
    ``robot``, ``arm`` and ``observer_input`` are a settings file's (``robot``, ``arm``,
    ``simulation.observer_input``). ``start`` is one start for every walk (``rest``, the
    default, or ``walking``) or a mapping FILE -> start (files it does not name start at
    rest); ``saturation_budget`` as in :func:`tune`.
    """
    from pathlib import Path

    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.fileio import read_yaml
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.robot import RobotConfig

    if not trajectory_paths:
        raise ConfigError("the training trajectory set is empty; give at least one --trajectory")
    resolved = [str(Path(p).resolve()) for p in trajectory_paths]
    held = [str(Path(p).resolve()) for p in holdout_paths]
    if held and set(held) == set(resolved):
        raise ConfigError(
            "--holdout names the same files as --trajectory; hold out trajectories not used "
            "for tuning"
        )
    both = sorted(set(held) & set(resolved))
    if both:
        raise ConfigError(f"{both[0]}: given both as --trajectory and --holdout; choose one")
    if isinstance(config, str):
        config = TuningConfig.from_dict(read_yaml(config), where=config)
    elif isinstance(config, dict) or config is None:
        config = TuningConfig.from_dict(config or {})
    if budget is not None:
        config = config.with_budget(budget)
    if seed is not None:
        config = dataclasses.replace(config, seed=_count(seed, "--seed", minimum=0))
    robot = robot if robot is not None else RobotConfig()
    model = MotorModel.load(model_path)
    rate = robot.controller_rate_hz
    options = dict(trajectory_options or {})
    training = _unique_names(
        [load_trajectory(p, sample_rate_hz=rate, **options) for p in trajectory_paths],
        trajectory_paths,
    )
    holdout = _unique_names(
        [load_trajectory(p, sample_rate_hz=rate, **options) for p in holdout_paths], holdout_paths
    )
    paths = [str(p) for p in (*trajectory_paths, *holdout_paths)]
    names = [str(t.name) for t in (*training, *holdout)]
    result, tuned, tuned_pid = tune(
        model,
        training,
        holdout,
        config,
        robot,
        scheduler=scheduler,
        progress=progress,
        arm=arm,
        observer_input=observer_input,
        compiler=compiler,
        start=_path_starts(start, paths, names),
        saturation_budget=saturation_budget,
    )
    return TuningJob(
        result,
        tuned,
        tuned_pid,
        model,
        robot,
        str(model_path),
        tuple(str(p) for p in trajectory_paths),
        tuple(str(p) for p in holdout_paths),
        arm,
        tuple(str(t.name) for t in training),
        tuple(str(t.name) for t in holdout),
    )
