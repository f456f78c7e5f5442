"""``python -m bench [NAME ...]``: run the benchmarks (all by default) and print their tables."""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = ("attitude", "pipeline", "ingest", "station", "logread", "library", "sitl")  # run by default
ON_REQUEST = ("soak", "splice")  # run only when named (soak: minutes long, ``make soak``; splice: real time)


def main(names: list[str]) -> int:
    """Run the named benchmarks in order (the default ones when none is named); returns the exit status."""
    unknown = sorted(set(names) - set(BENCHMARKS) - set(ON_REQUEST))
    if unknown:
        print(f"unknown benchmark(s) {', '.join(unknown)}; choose from {', '.join(BENCHMARKS + ON_REQUEST)}")
        return 2
    for name in names or BENCHMARKS:
        print(f"\n=== bench.{name} ===", flush=True)
        importlib.import_module(f"bench.{name}").run()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
