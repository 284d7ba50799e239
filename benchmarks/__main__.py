"""Run every benchmark module and print its figures (``make bench``).

Each ``benchmarks/bench_*.py`` defines ``run() -> list[str]`` returning report lines. Speed
figures are ratios measured within one run, since the machines are shared and noisy.
``python -m benchmarks NAME …`` runs only the named modules (``formats``, ``compare``, …);
``python -m benchmarks battery …`` runs the localisation battery (:mod:`benchmarks.battery`,
not part of ``make bench``: it takes an hour); ``python -m benchmarks foreign …`` localises
drives that lbl's simulator did not write (:mod:`benchmarks.foreign`, ~10 minutes).
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time

import benchmarks


def main(argv: list[str]) -> int:
    if argv[:1] == ["battery"]:
        from benchmarks.battery import main as battery

        return battery(argv[1:])
    if argv[:1] == ["foreign"]:
        from benchmarks.foreign import main as foreign

        return foreign(argv[1:])
    names = sorted(
        m.name[len("bench_") :]
        for m in pkgutil.iter_modules(benchmarks.__path__)
        if m.name.startswith("bench_")
    )
    chosen = argv or names
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        print(f"unknown benchmark(s) {unknown}; known: {names}", file=sys.stderr)
        return 2
    for name in chosen:
        t0 = time.perf_counter()
        module = importlib.import_module(f"benchmarks.bench_{name}")
        print(f"== {name}")
        for line in module.run():
            print(f"   {line}")
        print(f"   ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
