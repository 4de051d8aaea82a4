"""Generate a long human pelvis trajectory in the paper's walking modes and write it as CSV.

The scenario starts with one second standing, then walks through the modes in the order given
(default: all of them, starting with stepping in place as in the paper's experiment). The same
seed gives the same file. Modes: stepping_in_place, straight, turning, direction_changes,
accelerate_decelerate, side_steps (the default schedule), and backward_steps (a few steps
backwards at 0.2-0.4 m/s facing forward, then stepping in place, as in balance training; only when
named in --modes).

Example:
    mrba-tune make-scenario --duration 60 --seed 0 --out datasets/walking/generated/scenario_60s.csv
"""

from __future__ import annotations

import argparse

HELP = "generate a seeded walking scenario (pelvis trajectory CSV) in the paper's modes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``mrba-tune make-scenario``."""
    parser.add_argument("--duration", type=float, default=60.0, help="total duration [s]")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--modes",
        action="extend",
        nargs="+",
        metavar="MODE",
        default=None,
        help="walking modes in order: stepping_in_place, straight, turning, direction_changes, "
        "accelerate_decelerate, side_steps (the default, in this order), backward_steps; "
        "repeating the flag adds to the list",
    )
    parser.add_argument(
        "--sample-rate", type=float, default=200.0, help="sample rate of the CSV [Hz]"
    )
    parser.add_argument(
        "--decimals",
        type=int,
        default=6,
        help="digits after the decimal point in the CSV (6: micrometres; default 6)",
    )
    parser.add_argument(
        "--gait",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="gait parameter override, e.g. --gait sway_amplitude_m=0.03 (repeatable)",
    )
    parser.add_argument("--out", required=True, help="output CSV file")


def run(args: argparse.Namespace) -> int:
    """Parse, generate, write."""
    from mrba_tune.data.gait import generate_scenario
    from mrba_tune.errors import ConfigError

    overrides: dict[str, float] = {}
    for item in args.gait:
        name, separator, value = item.partition("=")
        try:
            if not separator:
                raise ValueError
            overrides[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(
                f"--gait {item!r}: expected NAME=NUMBER, e.g. sway_amplitude_m=0.03"
            ) from None
    if args.decimals < 0 or args.decimals > 17:
        raise ConfigError(f"--decimals {args.decimals}: must be between 0 and 17")
    trajectory = generate_scenario(
        modes=args.modes,
        duration_s=args.duration,
        seed=args.seed,
        sample_rate_hz=args.sample_rate,
        **overrides,
    )
    trajectory.to_csv(args.out, decimals=args.decimals)
    print(
        f"wrote {args.out}: {trajectory.duration_s:.2f} s at {trajectory.sample_rate_hz:g} Hz, "
        f"walking onset {trajectory.walking_onset_s:.2f} s; {trajectory.source}"
    )
    return 0
