"""Observer input and anti-windup, measured on the shipped walks with the default 24 V drive.

Prints one row per (gain set, observer input, anti-windup, walk): the run's outcome, the RMS
tracking error after onset, the fraction of samples with the voltage at the battery limit, the
fraction with the speed limit binding and the peak |d_hat|; then the safety near the person:
the time in the degraded mode (d_hat at its clamp, limits halved), when the controlled stop
began and when the command was at rest (``-`` when the run was not stopped), and the fraction
of samples at which the protected-distance filter changed the command. Real recordings start
as they begin (mid-stride: ``start="walking"``); generated scenarios start at rest (they begin
standing).

Run:  .venv/bin/python benchmarks/observer_inputs.py [--gains GAINS.yaml] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

import mrba_tune as mt
from mrba_tune.sim.metrics import run_metrics

ROOT = Path(__file__).resolve().parents[1]
WALKS = {
    "scenario_30s_seed1": ("datasets/walking/generated/scenario_30s_seed1.csv", "rest"),
    "scenario_60s": ("datasets/walking/generated/scenario_60s.csv", "rest"),
    "cmu_131_01": ("datasets/walking/cmu_131/131_01.bvh", "rest"),
    "cmu_131_02": ("datasets/walking/cmu_131/131_02.bvh", "walking"),
    "qualisys": ("datasets/walking/qualisys_c3d/Qualisys.c3d", "walking"),
    "kinetics_walk": ("datasets/walking/kineticstoolkit_c3d/walk.c3d", "walking"),
    "trc_walk": ("datasets/walking/opensim_trc/motion_capture_walk.trc", "walking"),
}
MODEL = ROOT / "datasets/drive/synthetic/reference_wheels.yaml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gains", action="append", default=[], help="gain file (repeatable)")
    parser.add_argument("--inputs", default="", help="comma list of observer inputs")
    parser.add_argument("--quick", action="store_true", help="two walks only")
    parser.add_argument(
        "--anti-windup", default="none,conditional", help="comma list: none, conditional"
    )
    args = parser.parse_args()
    from mrba_tune.control.kinds import OBSERVER_INPUTS

    inputs = args.inputs.split(",") if args.inputs else list(OBSERVER_INPUTS)
    loaded = [("paper", mt.paper_gains())] + [(Path(p).stem, mt.load_gains(p)) for p in args.gains]
    gain_sets = [
        (f"{label}/{mode[:4]}", dataclasses.replace(gains, anti_windup=mode))
        for label, gains in loaded
        for mode in args.anti_windup.split(",")
    ]
    walks = dict(list(WALKS.items())[:2]) if args.quick else WALKS
    model = mt.load_model(MODEL)
    header = (
        f"{'gains':<14} {'input':<9} {'walk':<19} {'outcome':<34} {'rms cm':>7} "
        f"{'volt sat':>8} {'limit':>6} {'max|d|':>6} {'degr s':>6} {'stop s':>7} {'rest s':>7} "
        f"{'prot':>5}"
    )
    print(header)
    pooled: dict[tuple[str, str], list[float]] = {}
    for label, gains in gain_sets:
        for observer_input in inputs:
            for name, (path, start) in walks.items():
                trajectory = mt.load_trajectory(ROOT / path)
                study = mt.simulate(
                    model, [trajectory], gains, start=start, observer_input=observer_input
                )
                result = study.results[0]
                metrics = run_metrics(result)
                clipped = float(np.mean(result.command_clipped)) if result.samples else math.nan
                d_peak = float(np.max(np.abs(result.d_hat_m_s))) if result.samples else math.nan
                outcome = "followed" if result.stable else result.stop_reason[:34]
                rms = metrics.rms_error_cm
                sat = metrics.voltage_saturation_fraction
                began, rest = metrics.stop_began_s, metrics.at_rest_s
                print(
                    f"{label:<14} {observer_input:<9} {name:<19} {outcome:<34} "
                    f"{rms if rms is not None else math.nan:7.2f} "
                    f"{100 * (sat or 0.0):7.1f}% {100 * clipped:5.1f}% {d_peak:6.2f} "
                    f"{metrics.degraded_s:6.2f} {_time(began):>7} {_time(rest):>7} "
                    f"{100 * (metrics.protected_distance_fraction or 0.0):4.1f}%"
                )
                if result.stable and rms is not None:
                    pooled.setdefault((label, observer_input), []).append(rms)
    print()
    for (label, observer_input), values in pooled.items():
        print(
            f"{label:<14} {observer_input:<9} followed {len(values)}/{len(walks)} walks, "
            f"mean RMS {np.mean(values):.2f} cm"
        )


def _time(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


if __name__ == "__main__":
    main()
