"""Speed of the trajectory loaders and the gait generator (``make bench``).

Each figure is the median wall time of a few repetitions; the note gives the trajectory length, so
the time per simulated second can be compared with the closed loop's.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from mrba_tune.data.gait import generate_scenario
from mrba_tune.data.trajectories import load_trajectory

DATA = Path(__file__).resolve().parents[1] / "datasets" / "walking"
FILES = (
    "qualisys_c3d/Qualisys.c3d",
    "kineticstoolkit_c3d/walk.c3d",
    "opensim_trc/motion_capture_walk.trc",
    "cmu_131/131_01.bvh",
    "generated/scenario_60s.csv",
)


def _median_s(action, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run() -> list[dict[str, str]]:
    """Rows: load time per shipped file at 200 Hz, and generation time of a 60 s scenario."""
    rows = []
    for name in FILES:
        path = DATA / name
        trajectory = load_trajectory(path)
        seconds = _median_s(lambda path=path: load_trajectory(path))
        rows.append(
            {
                "figure": f"load {name}",
                "value": f"{seconds * 1e3:.1f}",
                "unit": "ms",
                "note": f"{trajectory.duration_s:.1f} s of walking resampled to 200 Hz",
            }
        )
    seconds = _median_s(lambda: generate_scenario(duration_s=60.0, seed=0))
    rows.append(
        {
            "figure": "generate_scenario 60 s, all modes",
            "value": f"{seconds * 1e3:.1f}",
            "unit": "ms",
            "note": "200 Hz, seed 0",
        }
    )
    return rows
