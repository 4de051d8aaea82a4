"""Identification speed (exact sensitivity Jacobian vs finite differences, same run) and the
Monte-Carlo coverage of the reported 95% intervals on known truth."""

from __future__ import annotations

import math
import time

import numpy as np

from mrba_tune.ident.fit import identify
from mrba_tune.ident.synthetic import REFERENCE_WHEELS, make_log, reference_model, to_drive_log

GAINS = {"left.input_gain": 1.42, "right.input_gain": 1.38}
KINDS = (("steps", "ramps"), ("prbs", "chirp"), ("mixed", "steps"))


def _speed_rows() -> list[dict[str, str]]:
    rng = np.random.default_rng(2026)
    model = reference_model()
    logs = [
        to_drive_log(make_log(rng, model, 60.0, 200.0, k, "velocity"), f"exp{j}")
        for j, k in enumerate(KINDS)
    ]
    timings = {}
    identify(logs, fixes=GAINS, starts=1)  # warm-up: the compiled rollout blocks are loaded
    for method in ("sensitivity", "finite-difference"):
        start = time.perf_counter()
        fit = identify(logs, fixes=GAINS, jacobian=method, starts=1)
        timings[method] = time.perf_counter() - start
        worst = max(
            abs(fit.parameters[c][n].value / v - 1)
            for c, truth in REFERENCE_WHEELS.items()
            for n, v in truth.items()
        )
        timings[f"{method} error"] = worst
    ratio = timings["finite-difference"] / timings["sensitivity"]
    return [
        {
            "figure": "identify 2 wheels x 3 exp x 60 s @ 200 Hz, exact Jacobian",
            "value": f"{timings['sensitivity']:.2f}",
            "unit": "s",
            "note": f"1 start; worst parameter error {100 * timings['sensitivity error']:.2f}%",
        },
        {
            "figure": "same fit, finite-difference Jacobian",
            "value": f"{timings['finite-difference']:.2f}",
            "unit": "s",
            "note": f"ratio FD / exact = {ratio:.2f}; worst parameter error "
            f"{100 * timings['finite-difference error']:.2f}%",
        },
    ]


def _coverage_rows(repetitions: int = 50) -> list[dict[str, str]]:
    model = reference_model()
    truth = REFERENCE_WHEELS["left"]
    inside: dict[str, int] = {}
    for seed in range(repetitions):
        rng = np.random.default_rng(1000 + seed)
        logs = [
            to_drive_log(make_log(rng, model, 20.0, 200.0, k, "velocity"), f"mc{seed}").channel(
                "left"
            )
            for k in KINDS[:2]
        ]
        fit = identify(logs, fixes={"input_gain": 1.42}, starts=1)
        for name, value in truth.items():
            e = fit.parameters["left"][name]
            if not e.fixed:
                inside[name] = inside.get(name, 0) + int(e.lower_95 <= value <= e.upper_95)
    total = sum(inside.values()) / (repetitions * len(inside))
    rows = [
        {
            "figure": f"95% interval coverage, {name}",
            "value": f"{100 * n / repetitions:.0f}",
            "unit": "%",
            "note": f"{repetitions} seeded repetitions, target >= 85%",
        }
        for name, n in inside.items()
    ]
    rows.append(
        {
            "figure": "95% interval coverage, all free parameters",
            "value": f"{100 * total:.1f}",
            "unit": "%",
            "note": "left wheel, 2 x 20 s velocity logs at 200 Hz, 0.05 rad/s "
            "white noise, input_gain fixed at truth",
        }
    )
    return rows


def _machine_row() -> dict[str, str]:
    import os

    from threadpoolctl import threadpool_info

    blas = [f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info()]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "figure": "machine: cores / BLAS threads (identification runs BLAS on 1 thread)",
        "value": str(cores),
        "unit": "cores",
        "note": "BLAS threads: " + (", ".join(blas) or "none loaded"),
    }


def _command_row() -> dict[str, str]:
    """``mrba-tune identify`` on the shipped 3 x 60 s two-wheel logs, end to end (a new
    process: imports, reading, fit, model file)."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    logs = sorted(str(p) for p in Path("datasets/drive/synthetic").glob("estimation_*.csv"))
    times = []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(3):
            start = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "mrba_tune", "identify", *logs, "--out", f"{folder}/m.yaml"],
                check=True,
                capture_output=True,
            )
            times.append(time.perf_counter() - start)
    return {
        "figure": "mrba-tune identify, 2 wheels x 3 x 60 s logs, end to end",
        "value": f"{min(times):.2f}",
        "unit": "s",
        "note": f"best of 3 runs (slowest {max(times):.2f} s); was 8-16 s, goal <= 3 s",
    }


def _scaling_rows() -> list[dict[str, str]]:
    """One-start identification of 2 wheels x 3 logs of 15, 60 and 240 s."""
    model = reference_model()
    durations = (15.0, 60.0, 240.0)
    times = []
    for duration in durations:
        rng = np.random.default_rng(2026)
        logs = [
            to_drive_log(make_log(rng, model, duration, 200.0, k, "velocity"), f"exp{j}")
            for j, k in enumerate(KINDS)
        ]
        identify(logs, fixes=GAINS, starts=1)  # warm-up: compiled blocks loaded
        best = math.inf
        for _ in range(3):
            start = time.perf_counter()
            identify(logs, fixes=GAINS, starts=1)
            best = min(best, time.perf_counter() - start)
        times.append(best)
    slope = float(np.polyfit(np.log(durations), np.log(times), 1)[0])
    rows = [
        {
            "figure": f"identify 2 wheels x 3 x {duration:.0f} s, in-process",
            "value": f"{elapsed:.3f}",
            "unit": "s",
            "note": "best of 3, 1 start",
        }
        for duration, elapsed in zip(durations, times, strict=True)
    ]
    rows.append(
        {
            "figure": "scaling of identification with the log length (15/60/240 s)",
            "value": f"{slope:.2f}",
            "unit": "log-log slope",
            "note": "goal <= 1",
        }
    )
    return rows


def run() -> list[dict[str, str]]:
    return [_machine_row()] + _speed_rows() + _scaling_rows() + [_command_row()] + _coverage_rows()
