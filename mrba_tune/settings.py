"""Robot and arm settings as a file: the ``robot`` and ``arm`` sections of a study.

``--settings FILE`` on ``simulate`` and ``tune`` reads a YAML file with two optional sections::

    robot: {wheel_radius_m: 0.17, track_width_m: 0.56, delay_samples: 0, ...}   # RobotConfig
    arm:   {joint_spacing_m: 0.60, belt_width_m: 0.36, ...}                      # ArmGeometry

Every key is a field of :class:`mrba_tune.robot.RobotConfig` or
:class:`mrba_tune.arm.ArmGeometry`; unknown keys and wrong types are errors.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from mrba_tune.errors import ConfigError, reject_unknown_keys


def dataclass_from_dict(cls: type, data: Any, where: str) -> Any:
    """Build the frozen dataclass ``cls`` from a mapping of some of its fields, type-checked."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, found {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    reject_unknown_keys(data, fields, where)
    defaults = cls()
    values: dict[str, Any] = {}
    for name, value in data.items():
        expected = type(getattr(defaults, name))
        if expected is bool:
            ok = isinstance(value, bool)
        elif expected is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif expected is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        else:
            ok = isinstance(value, expected)
        if not ok:
            raise ConfigError(f"{where}.{name}: expected {expected.__name__}, found {value!r}")
        values[name] = value
    return cls(**values)


def settings_from_dict(data: Any, where: str) -> tuple[Any, Any]:
    """(RobotConfig, ArmGeometry) from ``{robot: {...}, arm: {...}}``."""
    from mrba_tune.arm import ArmGeometry
    from mrba_tune.robot import RobotConfig

    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping with 'robot' and 'arm' sections")
    reject_unknown_keys(data, ("robot", "arm"), where)
    robot = dataclass_from_dict(RobotConfig, data.get("robot"), f"{where}: robot")
    arm = dataclass_from_dict(ArmGeometry, data.get("arm"), f"{where}: arm")
    return robot, arm


def load_settings(path: str | os.PathLike[str] | None) -> tuple[Any, Any]:
    """(RobotConfig, ArmGeometry) from a settings file, or the defaults when ``path`` is None."""
    from mrba_tune.fileio import read_yaml

    if path is None:
        return settings_from_dict({}, "defaults")
    return settings_from_dict(read_yaml(path), str(path))
