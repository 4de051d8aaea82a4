"""Regenerate the synthetic MRBA-like drive logs (known truth) from a seed.

Writes the estimation and validation logs, the reference model files and PROVENANCE.md
(see mrba_tune.ident.synthetic for the reference parameters, excitation and sensor noise).
"""

from __future__ import annotations

import argparse
import sys

HELP = "regenerate the synthetic drive logs (known truth) from a seed"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument(
        "--seed", type=int, default=20261213, help="random seed (default %(default)s)"
    )


def run(args: argparse.Namespace) -> int:
    from mrba_tune.ident.synthetic import DATASET, write_dataset
    from mrba_tune.progress import Progress

    # Off a terminal: a line per ~10 % of the logs (no carriage returns); on one, a bar.
    with Progress("make-drive-logs") as progress:
        progress.phase(f"writing {len(DATASET)} synthetic drive logs", len(DATASET))
        written = write_dataset(args.out, seed=args.seed, progress=lambda _: progress.update(1))
    for path in written:
        print(path, file=sys.stderr)
    return 0
