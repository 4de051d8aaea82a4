"""Robot, arm and simulation settings as a file: the ``robot``, ``arm`` and ``simulation``
sections of a study.

``--settings FILE`` on ``simulate``, ``tune`` and ``analyse`` reads a YAML file with three
optional sections::

    robot: {wheel_radius_m: 0.17, delay_samples: 0, drive: default, ...}   # RobotConfig
    arm:   {joint_spacing_m: 0.60, belt_width_m: 0.36, ...}                # ArmGeometry
    simulation: {observer_input: applied, start: rest, saturation_budget: 0.10}
                                                     # SimulationSettings

Every key is a field of :class:`mrba_tune.plant.robot.RobotConfig`,
:class:`mrba_tune.plant.arm.ArmGeometry`
or :class:`SimulationSettings`; ``robot.drive`` is a preset name (``ideal``, ``paper``,
``default``, ``pi-200hz``) or a mapping of :class:`mrba_tune.plant.drive.DriveModel` fields. Unknown
keys, wrong types and non-finite numbers are errors.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

from mrba_tune import checks
from mrba_tune.control.kinds import OBSERVER_INPUTS
from mrba_tune.errors import ConfigError


def dataclass_from_dict(cls: type, data: Any, where: str) -> Any:
    """Build the frozen dataclass ``cls`` from a mapping of some of its fields, type-checked.

    Each value must be of the kind of the field's default (:func:`mrba_tune.checks.like_default`:
    numbers for floats, never booleans or text; integers for ints; true/false for booleans).
    """
    data = checks.mapping(data, where, none_is_empty=True)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    checks.check_keys(data, fields, where)
    defaults = cls()
    values: dict[str, Any] = {}
    for name, value in data.items():
        default = getattr(defaults, name)
        here = f"{where}.{name}"
        if name == "drive":
            from mrba_tune.plant.drive import drive_from_setting

            values[name] = drive_from_setting(value, here)
        elif default is None or isinstance(default, (bool, int, float, str)):
            values[name] = checks.like_default(value, default, here)
        elif isinstance(value, type(default)):
            values[name] = value
        else:
            raise ConfigError(
                f"{here}: expected {type(default).__name__}, found {checks.type_name(value)}"
            )
    try:
        return cls(**values)
    except (ConfigError, ValueError) as error:
        raise ConfigError(f"{where}: {error}") from None


START_MODES = ("rest", "walking")

#: The saturation budget: a run whose wheel voltage sits at the battery limit, or whose speed
#: limit scales the command, for more than this fraction of its samples is ``saturated``, not
#: ``kept`` (the metrics' run status), and a tuning candidate beyond it on some training walk
#: ranks below every candidate within it. Walks that start at speed saturate any useful gains a
#: little, so "never saturates" would judge by a few samples instead of the following.
SATURATION_BUDGET = 0.10


@dataclass(frozen=True)
class SimulationSettings:
    """Loop options of a settings file; None keeps the command's own default.

    ``observer_input`` overrides the gain set's ``observer.input`` (what the LESO is fed) for a
    study of the variants; ``start`` is ``rest`` or ``walking``; ``saturation_budget`` (a
    fraction in [0, 1], default :data:`SATURATION_BUDGET`) is the share of a run's samples the
    voltage or a speed limit may bind before the run is ``saturated`` (and the tuner's
    constraint on every training walk).
    """

    observer_input: str | None = None
    start: str | None = None
    saturation_budget: float = SATURATION_BUDGET

    def __post_init__(self) -> None:
        for name, allowed in (("observer_input", OBSERVER_INPUTS), ("start", START_MODES)):
            value = getattr(self, name)
            if value is not None:
                checks.choice(value, allowed, name)
        check_saturation_budget(self.saturation_budget, "saturation_budget")


def check_saturation_budget(value: float, where: str) -> float:
    """``value`` as a float if it is a fraction in [0, 1], else a :class:`ConfigError`."""
    budget = checks.number(value, where)
    if not 0.0 <= budget <= 1.0:
        raise ConfigError(
            f"{where}: a fraction of the run's samples in [0, 1] (0.10 is 10 %), found {value!r}"
        )
    return float(budget)


@dataclass(frozen=True)
class Settings:
    """The content of a settings file."""

    robot: Any
    arm: Any
    simulation: SimulationSettings


def read_settings(data: Any, where: str) -> Settings:
    """:class:`Settings` from ``{robot: {...}, arm: {...}, simulation: {...}}``."""
    data = checks.mapping(data, where, none_is_empty=True)
    checks.check_keys(data, ("robot", "arm", "simulation"), where)
    robot, arm = settings_from_dict({k: data[k] for k in ("robot", "arm") if k in data}, where)
    simulation = dataclass_from_dict(
        SimulationSettings, data.get("simulation"), f"{where}: simulation"
    )
    return Settings(robot, arm, simulation)


def load_settings_file(path: str | os.PathLike[str] | None) -> Settings:
    """:class:`Settings` from a file, or the defaults when ``path`` is None."""
    from mrba_tune.fileio import read_yaml

    if path is None:
        return read_settings({}, "defaults")
    return read_settings(read_yaml(path), str(path))


def settings_from_dict(data: Any, where: str) -> tuple[Any, Any]:
    """(RobotConfig, ArmGeometry) from ``{robot: {...}, arm: {...}}``."""
    from mrba_tune.plant.arm import ArmGeometry
    from mrba_tune.plant.robot import RobotConfig

    data = checks.mapping(data, where, none_is_empty=True)
    checks.check_keys(data, ("robot", "arm"), where)
    robot = dataclass_from_dict(RobotConfig, data.get("robot"), f"{where}: robot")
    arm = dataclass_from_dict(ArmGeometry, data.get("arm"), f"{where}: arm")
    return robot, arm


def load_settings(path: str | os.PathLike[str] | None) -> tuple[Any, Any]:
    """(RobotConfig, ArmGeometry) from a settings file, or the defaults when ``path`` is None."""
    from mrba_tune.fileio import read_yaml

    if path is None:
        return settings_from_dict({}, "defaults")
    return settings_from_dict(read_yaml(path), str(path))
