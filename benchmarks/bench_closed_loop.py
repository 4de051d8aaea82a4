"""Closed-loop simulation speed: the per-step loop against the batched loop at batch 1, 64, 256.

Figures are controller steps a second (one step = one trajectory sample of one gain set); the
ratio is batched steps a second over per-step steps a second, measured in the same run. Target
(issue 3): the batched loop at least 50x faster per step at batch 256.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from mrba_tune.control.gains import paper_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.plant.robot import nominal_motor_model
from mrba_tune.sim.closed_loop import simulate, simulate_batch

RATE_HZ = 200.0
DURATION_S = 2.0


def _walk() -> HumanTrajectory:
    t = np.arange(0.0, DURATION_S, 1 / RATE_HZ)
    ramp = np.clip((t - 0.3) / 0.6, 0, 1)
    x = np.cumsum(0.8 * ramp) / RATE_HZ
    y = 0.03 * np.sin(2 * math.pi * 0.9 * t) * ramp
    return HumanTrajectory("bench", t, x, y, 0.05 * np.sin(2 * math.pi * 0.9 * t), RATE_HZ, 0.3)


def run() -> list[dict[str, str]]:
    model = nominal_motor_model()
    walk = _walk()
    steps = walk.time_s.size
    simulate(walk, model, paper_gains())  # warm-up: imports and caches
    start = time.perf_counter()
    repeats = 2
    for _ in range(repeats):
        simulate(walk, model, paper_gains())
    per_step = repeats * steps / (time.perf_counter() - start)
    rows = [
        {
            "figure": "per-step loop (simulate), quantised sensors",
            "value": f"{per_step:,.0f}",
            "unit": "steps/s",
            "note": f"{steps} steps of {1e3 / per_step:.2f} ms",
        }
    ]
    for batch in (1, 64, 256):
        gain_sets = [
            dataclasses.replace(paper_gains(), q=(100.0 + i, 100.0 + i)) for i in range(batch)
        ]
        start = time.perf_counter()
        simulate_batch([walk], model, gain_sets)
        rate = batch * steps / (time.perf_counter() - start)
        rows.append(
            {
                "figure": f"batched loop (simulate_batch), batch {batch}",
                "value": f"{rate:,.0f}",
                "unit": "steps/s",
                "note": f"{rate / per_step:.1f}x the per-step loop",
            }
        )
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
