"""mrba_tune: from raw logs to tuned, deployable controller gains for a Mobile Robotic Balance
Assistant (MRBA), after Wang, Yuan et al., "Graceful User Following for Mobile Balance Assistive
Robot in Daily Activities Assistance".

The pipeline, one subpackage a stage, in the order the data flows::

    drive logs ---------> identify ----------> motor model -------> validate
    (data.logs,           (ident.fit)          (ident.motor_model)  (ident.validation)
     data.ros_bag)                                  |
                                                    v
    walks --------------> closed-loop simulation <----- controller + gains
    (data.trajectories,   (sim.closed_loop,             (control.controller, control.gains;
     data.gait)            sim.metrics)                  linear analysis: control.stability)
                          on the one plant (plant.model: robot, arm, drive)
                                                    |
                                                    v
                          tune (tuner.tuning, CasADi) -> gain file -> robot (export.ros2)
                                                    |
                                                    v
                                     report (report: HTML, PDF)

A study file (:mod:`mrba_tune.study`) names the data and settings of the whole chain, so one
command reruns it; the command line (:mod:`mrba_tune.cli`) and the study call the same stage
functions (``ident.stage``, ``sim.stage``, ``tuner.stage``, ``control.stage``,
``report.stage``). Every arrow is a file a user can keep. SI units inside; conversions only at
the boundary.

In a notebook::

    import mrba_tune as mt
    log = mt.read_drive_log(frame)                 # a pandas DataFrame or a file
    model = mt.identify([log], fix={"input_gain": 1.2})
    mt.save_model(model, "model.yaml")
    check = mt.validate(model, [mt.read_drive_log(other_frame)])
    walk = mt.load_trajectory("walk.c3d")
    result = mt.simulate(model, [walk], gains=mt.paper_gains())
    tuned = mt.tune(model, [walk], holdout=[other_walk])
    mt.save_gains(tuned.gains, "gains.yaml")
    controller = mt.Controller.from_gain_file("gains.yaml")

``import mrba_tune`` is cheap: the names above are imported when first used (PEP 562), and
CasADi, matplotlib and the file readers only inside the functions that use them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_HOMES = {
    "read_drive_log": "mrba_tune.data.logs",
    "design_experiment": "mrba_tune.api",
    "identify": "mrba_tune.api",
    "save_model": "mrba_tune.api",
    "load_model": "mrba_tune.api",
    "validate": "mrba_tune.api",
    "load_trajectory": "mrba_tune.data.trajectories",
    "simulate": "mrba_tune.api",
    "tune": "mrba_tune.api",
    "analyse": "mrba_tune.api",
    "paper_gains": "mrba_tune.api",
    "save_gains": "mrba_tune.control.gains",
    "load_gains": "mrba_tune.control.gains",
    "Controller": "mrba_tune.control.controller",
}

__all__ = [
    "Controller",
    "__version__",
    "analyse",
    "design_experiment",
    "identify",
    "load_gains",
    "load_model",
    "load_trajectory",
    "paper_gains",
    "read_drive_log",
    "save_gains",
    "save_model",
    "simulate",
    "tune",
    "validate",
]

if TYPE_CHECKING:
    from mrba_tune.api import (
        analyse,
        design_experiment,
        identify,
        load_model,
        paper_gains,
        save_model,
        simulate,
        tune,
        validate,
    )
    from mrba_tune.control.controller import Controller
    from mrba_tune.control.gains import load_gains, save_gains
    from mrba_tune.data.logs import read_drive_log
    from mrba_tune.data.trajectories import load_trajectory


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562), so ``import mrba_tune`` stays cheap."""
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'mrba_tune' has no attribute {name!r}")
    module = importlib.import_module(home)
    value = module if home == f"{__name__}.{name}" else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
