"""The paper's Table 1: its published numbers and our rows in its layout.

One home for Table 1, read by the simulation page (:mod:`mrba_tune.report.simulation`) and the
study report (:mod:`mrba_tune.report.study`) alike, so neither imports the other for it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["PAPER_TABLE_1", "table_1_rows"]

#: Wang, Yuan et al., Table 1 [cm]: mean and max |e_x|, |e_y| after the walking onset.
PAPER_TABLE_1 = {
    "pid": {
        "mean_abs_ex_cm": 1.79,
        "mean_abs_ey_cm": 3.43,
        "max_abs_ex_cm": 4.72,
        "max_abs_ey_cm": 9.16,
    },
    "proposed": {
        "mean_abs_ex_cm": 0.28,
        "mean_abs_ey_cm": 0.50,
        "max_abs_ex_cm": 1.39,
        "max_abs_ey_cm": 1.73,
    },
}


def _cm(value: Any) -> str:
    return "n/a" if value is None else f"{float(value):.2f}"


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} %"


def table_1_rows(summary: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Rows of the paper's Table 1 from the ``summary`` of a metrics file.

    Parameters
    ----------
    summary : mapping
        Controller (``pid``, ``proposed``) -> pooled metrics (``mean_abs_ex_cm``, ...), as in
        :attr:`mrba_tune.sim.metrics.MetricsReport.summary`.

    Returns
    -------
    list of list of str
        Rows "Avg." and "Max." (mean and max |e_x|, |e_y| after the walking onset, pooled over
        the runs of each controller), PID then proposed, then the reductions
        100 (PID - proposed) / PID and the paper's own numbers.
    """
    from mrba_tune.sim.metrics import reduction_percent

    pid, proposed = summary.get("pid", {}), summary.get("proposed", {})
    rows = []
    for label, stat in (("Avg.", "mean"), ("Max.", "max")):
        keys = (f"{stat}_abs_ex_cm", f"{stat}_abs_ey_cm")
        row = [label]
        row += [_cm(pid.get(k)) for k in keys]
        row += [_cm(proposed.get(k)) for k in keys]
        row += [_percent(reduction_percent(pid.get(k), proposed.get(k))) for k in keys]
        row += [f"{PAPER_TABLE_1['pid'][k]:.2f} / {PAPER_TABLE_1['proposed'][k]:.2f}" for k in keys]
        rows.append(row)
    return rows
