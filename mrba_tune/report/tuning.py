"""The tuning report page, built only from a :class:`mrba_tune.tuner.tuning.TuningResult`.

Sections: summary (paper vs tuned vs tuned PID on training and held-out walks), gains and
stability, sweep maps (cost coloured, unstable points marked, optimum starred), the Pareto front
of tracking error against voltage effort, optimiser history, per-trajectory comparison,
cross-validation, robustness (with the robustness map when the result carries one),
sensitivity.

The Pareto front needs the objective's terms per sweep point: the sweep tables' keys
``tracking_cm2`` and ``effort`` (:data:`mrba_tune.report.figures.PARETO_SWEEP_KEYS`, one value per
point,
aggregated over the walks like ``objective``). Without them the figure shows the paper, tuned
and tuned PID gains per walk from ``per_trajectory`` and says which keys are missing.
The robustness map is drawn from a ``robustness_map`` list (entries as
:func:`mrba_tune.report.figures.robustness_map_figure` takes) in the result or its JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from mrba_tune.report.document import Report
from mrba_tune.tuner.tuning import TuningResult

_LABELS = {"paper": "paper", "tuned": "tuned", "tuned_pid": "tuned PID"}


def _number(value: Any, digits: int = 4) -> str:
    if value is None:
        return "unstable"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            return "unstable"
        return f"{value:.{digits}g}"
    return str(value)


def _sweep_figure(sweep: dict[str, Any], optimum: dict[str, float], title: str) -> Any:
    import numpy as np
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    names = sweep["variables"]
    points = np.array(sweep["points"], dtype=float).reshape(-1, len(names))
    objective = np.array(
        [np.nan if v is None else float(v) for v in sweep["objective"]], dtype=float
    )
    stable = np.array(sweep["stable"], dtype=bool) & np.array(sweep["linear_stable"], dtype=bool)
    pairs = [(i, i + 1) for i in range(0, len(names) - 1, 2)] or [(0, 0)]
    fig = Figure(figsize=(9.0, 3.8 * len(pairs) / max(1, len(pairs)) + 0.4))
    axes = fig.subplots(1, len(pairs), squeeze=False)[0]
    finite = objective[stable & np.isfinite(objective)]
    low, high = (float(np.min(finite)), float(np.max(finite))) if finite.size else (1.0, 10.0)
    image = None
    for axis, (i, j) in zip(axes, pairs, strict=True):
        ok = stable & np.isfinite(objective)
        if np.any(ok):
            image = axis.scatter(
                points[ok, i],
                points[ok, j],
                c=np.log10(objective[ok]),
                cmap="viridis",
                vmin=math.log10(max(low, 1e-12)),
                vmax=math.log10(max(high, low * 1.0001, 1e-12)),
                s=36,
            )
        axis.scatter(
            points[~ok, i],
            points[~ok, j],
            marker="x",
            color="#b00000",
            s=30,
            label="unstable / fails the check",
        )
        if names[i] in optimum and names[j] in optimum:
            axis.scatter(
                [optimum[names[i]]],
                [optimum[names[j]]],
                marker="*",
                s=220,
                color="#ff8c00",
                edgecolor="black",
                label="tuned",
            )
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.xaxis.set_minor_formatter(NullFormatter())
        axis.yaxis.set_minor_formatter(NullFormatter())
        axis.set_xlabel(names[i])
        axis.set_ylabel(names[j])
        axis.legend(fontsize=7, loc="best")
    if image is not None:
        fig.colorbar(image, ax=list(axes), label="log10 objective (stable points)")
    fig.suptitle(title)
    return fig


def _history_figure(history: dict[str, list[dict[str, Any]]]) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 3.6))
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for axis, controller in zip(axes, ("proposed", "pid"), strict=True):
        for start in history.get(controller, []):
            trace = start["trace"]
            axis.plot(
                [t["iteration"] for t in trace],
                [t["objective"] for t in trace],
                marker=".",
                label=f"start {start['start']} ({start['return_status']})",
            )
        axis.set_xlabel("IPOPT iteration")
        axis.set_ylabel("smooth objective (ideal sensors)")
        axis.set_yscale("log")
        axis.set_title(controller)
        if axis.lines:
            axis.legend(fontsize=7)
    return fig


def _trajectory_figure(rows: list[dict[str, Any]]) -> Any:
    import numpy as np
    from matplotlib.figure import Figure

    keys = sorted({(r["set"], r["trajectory"]) for r in rows})
    fig = Figure(figsize=(9.0, 3.8))
    axis = fig.subplots()
    width = 0.27
    for offset, controller in enumerate(("paper", "tuned", "tuned_pid")):
        values = []
        for subset, name in keys:
            match = [
                r
                for r in rows
                if r["set"] == subset and r["trajectory"] == name and r["controller"] == controller
            ]
            cost = match[0]["cost"] if match else None
            values.append(np.nan if cost is None else cost)
        axis.bar(
            np.arange(len(keys)) + (offset - 1) * width, values, width, label=_LABELS[controller]
        )
    axis.set_xticks(np.arange(len(keys)))
    axis.set_xticklabels([f"{s}: {n[-18:]}" for s, n in keys], rotation=20, fontsize=7)
    axis.set_ylabel("objective (exact simulator)")
    axis.set_yscale("log")
    axis.legend()
    return fig


def robustness_maps(
    result: TuningResult, extra: Mapping[str, Any] | None = None
) -> dict[str, list[dict[str, Any]]]:
    """The robustness map(s) a tuning result carries: label -> entries ({} when none).

    ``robustness_map`` may be one list (label "") or a mapping of gain-set label to a list,
    as an attribute of the result or a key of its JSON (``extra``).
    """
    found = getattr(result, "robustness_map", None)
    if not found and extra:
        found = extra.get("robustness_map")
    if not found:
        return {}
    if isinstance(found, Mapping):
        return {str(k): list(v) for k, v in found.items() if v}
    return {"": list(found)}


def _pareto_section(report: Report, result: TuningResult) -> None:
    from mrba_tune.report.figures import PARETO_SWEEP_KEYS, pareto_figure

    complete = {
        controller: sweep
        for controller, sweep in result.sweep.items()
        if sweep and all(k in sweep for k in PARETO_SWEEP_KEYS)
    }
    chosen = []
    training = [r for r in result.per_trajectory if r.get("set") == "training"]
    for label in ("paper", "tuned", "tuned_pid"):
        rows = [r for r in training if r.get("controller") == label and r.get("stable", True)]
        rows = [r for r in rows if "tracking_cm2" in r and "effort" in r]
        if rows:
            chosen.append(
                {
                    "label": _LABELS.get(label, label),
                    "tracking_cm2": sum(r["tracking_cm2"] for r in rows) / len(rows),
                    "effort": sum(r["effort"] for r in rows) / len(rows),
                }
            )
    if not complete and not chosen:
        report.paragraph(
            "No Pareto front: the tuning result records neither the sweep's per-point terms "
            f"({', '.join(PARETO_SWEEP_KEYS)}) nor per-walk terms.",
            "warn",
        )
        return
    caption = (
        "Tracking error against voltage effort (the objective's first two terms, mean over the "
        "training walks): stars are the paper, tuned and tuned PID gains."
    )
    if complete:
        caption += " Dots are the stable sweep points, the line their Pareto front."
    else:
        missing = ", ".join(f"sweep.<controller>.{k}" for k in PARETO_SWEEP_KEYS)
        report.paragraph(
            f"The sweep tables do not record the objective's terms per point ({missing}), so "
            "only the three gain sets are shown, not the sweep's front.",
            "warn",
        )
    report.figure(pareto_figure(complete, chosen), caption=caption, figure_id="pareto-front")


def _walk_status_section(report: Report, result: TuningResult) -> None:
    """One row per walk and gain set: its start, its status against the saturation budget, the
    saturation shares and the tracking; held-out walks first."""
    rows = []
    for subset in ("holdout", "training"):
        for row in result.per_trajectory:
            if row.get("set") != subset:
                continue
            status = str(row.get("status", "n/a"))
            rows.append(
                [
                    "held-out" if subset == "holdout" else "training",
                    str(row["trajectory"]),
                    _LABELS.get(row["controller"], row["controller"]),
                    str(row.get("start", result.starts.get(str(row["trajectory"]), "rest"))),
                    status.upper() if status == "saturated" else status,
                    f"{100 * row['voltage_saturated_fraction']:.1f}",
                    f"{100 * row.get('limit_active_fraction', 0.0):.1f}",
                    _number(row["max_abs_ex_cm"], 3),
                    _number(row["max_abs_ey_cm"], 3),
                ]
            )
    if not rows:
        return
    saturated = sorted(
        {
            f"{r['trajectory']} ({_LABELS.get(r['controller'], r['controller'])})"
            for r in result.per_trajectory
            if r.get("set") == "holdout" and r.get("status") == "saturated"
        }
    )
    report.paragraph(
        (
            "Held-out walks over the saturation budget: " + "; ".join(saturated) + "."
            if saturated
            else "Every held-out walk of every gain set is within the saturation budget or "
            "stopped (see the table)."
        ),
        "fail" if saturated else "",
    )
    report.table(
        [
            "set",
            "walk",
            "gains",
            "start",
            "status",
            "voltage at battery [%]",
            "speed limit [%]",
            "max |e_x| [cm]",
            "max |e_y| [cm]",
        ],
        rows,
        caption="Every walk: how the loop started on it (rest, or walking: in steady following "
        "of the person at their initial velocity), and its status: kept (within the saturation "
        f"budget of {100 * result.saturation_budget:.0f} %), SATURATED or stopped.",
        table_id="tuning-walk-status",
    )


def tuning_report(result: TuningResult, extra: Mapping[str, Any] | None = None) -> Report:
    """The report document of a tuning run (write it with ``Report.write(dir, stem)``).

    ``extra`` is the rest of the tuning JSON (keys the result object does not carry).
    """
    report = Report("MRBA gain tuning")
    css = "pass" if result.status == "converged" else "fail"
    report.paragraph(f"Status: {result.status}. {result.message}", css)
    report.paragraph(
        "Costs are re-simulated in the exact (non-smooth) simulator with realistic sensors "
        "(encoder quantisation); the optimiser itself worked on the smooth CasADi loop with "
        "ideal sensors. The PID baseline was tuned with the same objective, data, sweep size, "
        "starts and IPOPT iteration budget. 'unstable' marks a run that left the arm's reach."
    )
    if result.backend:
        how = "; ".join(f"{k}: {v}" for k, v in result.backend.items() if k != "kind")
        report.paragraph(f"Smooth objective evaluated {result.backend['kind']} ({how}).")
    report.heading("Summary")
    header = [
        "set / controller",
        "objective",
        "mean |e_x| [cm]",
        "mean |e_y| [cm]",
        "max |e_x| [cm]",
        "max |e_y| [cm]",
        "voltage saturated (worst walk)",
        "walks kept / saturated / stopped",
    ]
    rows = []
    for key, row in result.summary.items():
        subset, controller = key.split("/")
        rows.append(
            [
                f"{subset} / {_LABELS.get(controller, controller)}",
                _number(row["objective"]),
                _number(row["mean_abs_ex_cm"], 3),
                _number(row["mean_abs_ey_cm"], 3),
                _number(row["max_abs_ex_cm"], 3),
                _number(row["max_abs_ey_cm"], 3),
                f"{100 * row['voltage_saturated_fraction']:.1f} %",
                (
                    f"{row['kept_runs']} / {row['saturated_runs']} / {row['stopped_runs']}"
                    if "kept_runs" in row
                    else ("all stable" if row["all_stable"] else "not all stable")
                ),
            ]
        )
    budget = 100 * result.saturation_budget
    report.table(
        header,
        rows,
        caption="Errors after walking onset (worst trajectory for max). A walk is saturated "
        f"when the voltage or a speed limit bound for more than {budget:.0f} % of its samples "
        "(the saturation budget: a constraint on every training walk, checked on every "
        "held-out walk).",
    )
    _walk_status_section(report, result)
    report.heading("Gains and stability")
    gain_rows = []
    for label, gains in result.gains.items():
        gain_rows.append(
            [_LABELS.get(label, label), ", ".join(f"{k} = {_number(v)}" for k, v in gains.items())]
        )
    report.table(["controller", "gains"], gain_rows)
    report.table(
        [
            "controller",
            "spectral radius (ideal actuator)",
            "spectral radius (with drive loop)",
            "max stable delay (with drive loop) [samples]",
            "passes the gain-file check",
        ],
        [
            [
                _LABELS.get(k, k),
                _number(v["spectral_radius"], 5),
                _number(v["spectral_radius_with_drive"], 5),
                _number(v.get("max_stable_delay_with_drive"), 3),
                "yes" if v.get("passes_gain_file_check") else "no",
            ]
            for k, v in result.stability.items()
        ],
    )
    report.heading("Sweep")
    for controller in ("proposed", "pid"):
        sweep = result.sweep.get(controller)
        if sweep and sweep["points"]:
            report.figure(
                _sweep_figure(sweep, sweep.get("optimum", {}), f"{controller} sweep"),
                caption=f"{controller}: sweep points coloured by the exact objective; red x: "
                "unstable or failing the gain-file safety check (outside the stable region).",
            )
    report.heading("Pareto front: tracking error against effort")
    _pareto_section(report, result)
    report.heading("Optimiser history")
    report.figure(_history_figure(result.history), caption="IPOPT objective per iteration.")
    report.heading("Per-trajectory comparison")
    report.figure(_trajectory_figure(result.per_trajectory))
    report.table(
        [
            "set",
            "trajectory",
            "controller",
            "objective",
            "mean |e_x| [cm]",
            "mean |e_y| [cm]",
            "max |e_x| [cm]",
            "max |e_y| [cm]",
            "voltage saturated",
        ],
        [
            [
                r["set"],
                r["trajectory"],
                _LABELS.get(r["controller"], r["controller"]),
                _number(r["cost"]),
                _number(r["mean_abs_ex_cm"], 3),
                _number(r["mean_abs_ey_cm"], 3),
                _number(r["max_abs_ex_cm"], 3),
                _number(r["max_abs_ey_cm"], 3),
                f"{100 * r['voltage_saturated_fraction']:.1f} %",
            ]
            for r in result.per_trajectory
        ],
    )
    report.heading("Cross-validation")
    if result.cross_validation:
        report.table(
            ["fold", "test trajectories", "paper", "tuned", "tuned PID"],
            [
                [
                    str(r["fold"]),
                    ", ".join(r["test"]),
                    _number(r["paper_test_objective"]),
                    _number(r["tuned_test_objective"]),
                    _number(r["tuned_pid_test_objective"]),
                ]
                for r in result.cross_validation
            ],
            caption="Objective on the left-out fold after re-tuning on the other folds.",
        )
    else:
        report.paragraph("Cross-validation needs at least two training trajectories.")
    report.heading("Robustness")
    report.table(
        ["condition", "paper", "tuned", "tuned PID"],
        [
            [
                (
                    f"delay {r['delay_samples']} samples"
                    if r["kind"] == "delay"
                    else f"motor sample {r['sample']}"
                ),
                _number(r.get("paper")),
                _number(r.get("tuned")),
                _number(r.get("tuned_pid")),
            ]
            for r in result.robustness
        ],
        caption="Training objective under computation delay and motor parameters drawn from "
        "the identification covariance.",
    )
    for label, entries in robustness_maps(result, extra).items():
        from mrba_tune.report.figures import robustness_map_figure

        name = _LABELS.get(label, label)
        report.figure(
            robustness_map_figure(entries),
            caption="Robustness map"
            + (f" of the {name} gains" if name else "")
            + ": spectral radius of the linearised loop over the drive's speed-loop bandwidth "
            "(rows; 'ideal' = ideal actuator) and the computation delay (columns), one panel per "
            "observer input; hatched cells marked x are unstable.",
            figure_id=f"robustness-map-{label}" if label else "robustness-map",
        )
    report.heading("Sensitivity")
    report.table(
        ["controller", "gain", "value", "objective change at -step", "at +step"],
        [
            [
                r["controller"],
                r["gain"],
                _number(r["value"]),
                _number(r["relative_change_minus"], 3),
                _number(r["relative_change_plus"], 3),
            ]
            for r in result.sensitivity
        ],
        caption="Relative change of the exact training objective when one gain is scaled.",
    )
    return report
