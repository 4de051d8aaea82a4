"""``make bench``: run every ``benchmarks/bench_*.py`` and print one table of figures.

Each benchmark module defines ``run() -> list[dict]``; each dict is one row with keys
``figure`` (what is measured), ``value`` (a formatted number), ``unit`` and ``note`` (the baseline
it is compared with, or the ratio). Baselines are measured in the same run.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path


def main(selected: list[str]) -> int:
    here = Path(__file__).parent
    rows: list[dict[str, str]] = []
    for path in sorted(here.glob("bench_*.py")):
        name = path.stem.removeprefix("bench_")
        if selected and name not in selected:
            continue
        spec = importlib.util.spec_from_file_location(path.stem, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        start = time.perf_counter()
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        for row in module.run():
            rows.append({"group": name, **{k: str(v) for k, v in row.items()}})
        print(f"[bench] {name} done in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    print(_machine(), flush=True)
    columns = ("group", "figure", "value", "unit", "note")
    widths = {c: max([len(c)] + [len(r.get(c, "")) for r in rows]) for c in columns}
    print("  ".join(c.ljust(widths[c]) for c in columns))
    print("  ".join("-" * widths[c] for c in columns))
    for row in rows:
        print("  ".join(row.get(c, "").ljust(widths[c]) for c in columns))
    return 0


def _machine() -> str:
    """Cores, BLAS and numba threads and the load: the conditions the figures were taken in."""
    import os
    import platform

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    parts = [f"machine: {platform.machine()}, {os.cpu_count()} cores ({usable} usable)"]
    try:
        from threadpoolctl import threadpool_info

        blas = [f"{p['internal_api']} {p['num_threads']} threads" for p in threadpool_info()]
        parts.append("BLAS: " + (", ".join(blas) or "none loaded"))
    except ImportError:
        names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
        parts.append(
            "BLAS threads: " + ", ".join(f"{n}={os.environ.get(n, 'unset')}" for n in names)
        )
    try:
        import numba

        parts.append(f"numba {numba.__version__}, {numba.get_num_threads()} threads")
    except ImportError:
        parts.append("numba not installed (reference loop)")
    if hasattr(os, "getloadavg"):
        parts.append("load average " + ", ".join(f"{x:.1f}" for x in os.getloadavg()))
    return "; ".join(parts)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
