"""The designed identification experiment against the hand-made ones, on known truth.

The reference wheels (:func:`mrba_tune.ident.synthetic.reference_model`) are the prior and the
truth. One D-optimal schedule is designed for them (``--duration``, 20 V, 8 rad/s less the
default 10 % margin); the baselines are the shipped synthetic logs' signals (PRBS, chirp, steps
and the 'mixed' quarter-of-each) at the same duration and voltage bound, scaled down until the
prior keeps the same speed bound. Each schedule is replayed on the truth with ``--seeds``
independent noise draws (0.05 rad/s), and every log is identified on its own with
:func:`mrba_tune.identify` (``input_gain`` fixed at the truth, as a user would fix a known
gain). Per schedule and parameter: the RMS of the realised relative error over the seeds, the
mean reported standard error, the share of 95 % intervals that hold the truth; per schedule the
mean largest |correlation| and the peak true speed.

Run: ``python benchmarks/bench_experiment.py [--duration 60] [--seeds 5]`` (about 10 minutes at
60 s on two busy cores); ``make bench`` runs a 30 s, 3-seed version.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

MAX_VOLTAGE_V = 20.0
MAX_SPEED_RAD_S = 8.0
NOISE_RAD_S = 0.05
SCHEDULES = ("designed", "prbs", "chirp", "steps", "mixed")


def measure(duration_s: float, seeds: int, rate_hz: float = 200.0) -> dict[str, Any]:
    """Design, replay on the truth, identify; the numbers of the module docstring."""
    import pandas as pd

    import mrba_tune as mt
    from mrba_tune.ident.experiment import (
        _Problem,
        baseline_schedule,
        fit_to_limits,
        free_parameters,
        schedule_log,
    )
    from mrba_tune.ident.synthetic import reference_model, simulate_truth

    truth = reference_model()
    start = time.perf_counter()
    design = mt.design_experiment(
        truth,
        duration_s,
        max_voltage_V=MAX_VOLTAGE_V,
        max_speed=MAX_SPEED_RAD_S,
        rate_hz=rate_hz,
        noise=NOISE_RAD_S,
    )
    design_s = time.perf_counter() - start
    time_s = design.time_s
    problem = _Problem(
        truth,
        free_parameters(truth),
        time_s.size,
        1.0 / rate_hz,
        1,
        MAX_VOLTAGE_V,
        NOISE_RAD_S,
        0.17,
    )
    schedules = {"designed": design.voltage_V}
    for k, kind in enumerate(SCHEDULES[1:]):
        raw = baseline_schedule(kind, time_s, 2, MAX_VOLTAGE_V, seed=100 + k)
        scaled, _ = fit_to_limits(problem, raw, design.limits["speed_limit"], None)
        schedules[kind] = np.round(scaled, 3)
    gains = {f"{c}.input_gain": truth.channels[c].value("input_gain") for c in truth.channels}
    results: dict[str, Any] = {}
    for label, voltage in schedules.items():
        speed, _ = simulate_truth(time_s, voltage, truth, substeps=1)
        errors, stderrs, covered, correlations = [], [], [], []
        for seed in range(seeds):
            log = schedule_log(truth, time_s, voltage, NOISE_RAD_S, 1000 + seed, label)
            frame = pd.DataFrame({"time": log.time_s})
            for k, c in enumerate(log.channel_names):
                frame[f"voltage_{c}"] = log.voltage_V[:, k]
                frame[f"velocity_{c}"] = log.measurement[:, k]
            fit = mt.identify([frame], fix=gains, starts=1)
            names = fit.covariance_names
            true = np.array([truth.channels[q.split(".")[0]].value(q.split(".")[1]) for q in names])
            estimate = np.array([fit.value(*q.split(".", 1)) for q in names])
            stderr = np.array(
                [fit.parameters[q.split(".")[0]][q.split(".")[1]].stderr for q in names]
            )
            low = np.array(
                [fit.parameters[q.split(".")[0]][q.split(".")[1]].lower_95 for q in names]
            )
            high = np.array(
                [fit.parameters[q.split(".")[0]][q.split(".")[1]].upper_95 for q in names]
            )
            errors.append((estimate - true) / np.abs(true))
            stderrs.append(stderr / np.abs(true))
            covered.append((low <= true) & (true <= high))
            corr = np.array(fit.correlation)
            correlations.append(float(np.max(np.abs(corr[~np.eye(len(names), dtype=bool)]))))
        results[label] = {
            "names": names,
            "rms_error": np.sqrt(np.mean(np.square(errors), axis=0)),
            "stderr": np.mean(stderrs, axis=0),
            "coverage": np.mean(covered, axis=0),
            "max_corr": float(np.mean(correlations)),
            "peak_speed": float(np.max(np.abs(speed))),
        }
    return {"results": results, "design": design, "design_s": design_s}


def table(measured: dict[str, Any]) -> str:
    results = measured["results"]
    names = results["designed"]["names"]
    labels = list(results)
    lines = [
        "realised RMS relative error [%] over the seeds (reported stderr [%] in brackets)",
        "parameter".ljust(24) + "".join(f"{label:>18}" for label in labels),
    ]
    for k, name in enumerate(names):
        row = name.ljust(24)
        for label in labels:
            r = results[label]
            row += f"{100 * r['rms_error'][k]:>9.3f} ({100 * r['stderr'][k]:5.3f})"
        lines.append(row)
    for key, title, fmt in (
        ("max_corr", "mean max |corr|", "{:>18.3f}"),
        ("peak_speed", "peak true speed", "{:>18.2f}"),
    ):
        lines.append(title.ljust(24) + "".join(fmt.format(results[lb][key]) for lb in labels))
    coverage = {lb: float(np.mean(results[lb]["coverage"])) for lb in labels}
    lines.append(
        "95% coverage".ljust(24) + "".join(f"{100 * coverage[lb]:>17.0f}%" for lb in labels)
    )
    return "\n".join(lines)


def run() -> list[dict[str, str]]:
    measured = measure(30.0, 3)
    results = measured["results"]
    rows = [
        {
            "figure": "design-experiment 30 s at 200 Hz",
            "value": f"{measured['design_s']:.1f}",
            "unit": "s",
            "note": "D-optimal, 300 iterations per wheel, first run includes C compilation",
        }
    ]
    designed = results["designed"]
    for label in SCHEDULES[1:]:
        ratio = designed["rms_error"] / results[label]["rms_error"]
        rows.append(
            {
                "figure": f"realised error designed / {label} (geometric mean over parameters)",
                "value": f"{float(np.exp(np.mean(np.log(ratio)))):.2f}",
                "unit": "x",
                "note": f"3 seeds; max |corr| {designed['max_corr']:.3f} vs "
                f"{results[label]['max_corr']:.3f}",
            }
        )
    return rows


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args(argv)
    measured = measure(args.duration, args.seeds)
    print(measured["design"].describe())
    print(f"design took {measured['design_s']:.1f} s")
    print(table(measured))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
