"""Identification speed (exact sensitivity Jacobian vs finite differences, same run) and the
Monte-Carlo coverage of the reported 95% intervals on known truth."""

from __future__ import annotations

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


def run() -> list[dict[str, str]]:
    return _speed_rows() + _coverage_rows()
