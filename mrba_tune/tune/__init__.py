"""Tuning: the CasADi/IPOPT tuner for the proposed controller and the PID baseline.

This package is also the public ``mrba_tune.tune`` function: ``import mrba_tune as mt`` then
``mt.tune(model, [walk], holdout=[other])``. Importing a submodule (``mrba_tune.tune.tuning``)
binds the name ``tune`` of ``mrba_tune`` to this package, so the package itself is callable
and calls :func:`mrba_tune.api.tune`; both readings of the name then work, in any import order.

Parameters
----------
model : MotorModel, FitResult or path
    The identified wheels.
trajectories, holdout : lists of HumanTrajectory or path
    Training walks (at least one) and held-out walks.
**options
    ``config``, ``settings``, ``robot``, ``arm``, ``observer_input``, ``budget``, ``seed``,
    ``progress``, as :func:`mrba_tune.api.tune`.

Returns
-------
TuningOutcome
    The tuned gain sets, the status and the tuning result (:func:`mrba_tune.api.tune`).
"""

from __future__ import annotations

import sys
import types
from collections.abc import Sequence
from typing import Any


class _CallablePackage(types.ModuleType):
    """The ``mrba_tune.tune`` package, callable as :func:`mrba_tune.api.tune`."""

    def __call__(
        self, model: Any, trajectories: Sequence[Any], holdout: Sequence[Any] = (), **options: Any
    ) -> Any:
        from mrba_tune.api import tune

        return tune(model, trajectories, holdout, **options)


sys.modules[__name__].__class__ = _CallablePackage
