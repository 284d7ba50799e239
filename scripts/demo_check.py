"""The demo's promise, checked (``make demo``): ``python scripts/demo_check.py EVALUATION.json``.

Reads the ``lbl evaluate --json`` of the demo's localisation and prints one line: the mean
error, how many times better than GNSS, the share of time with landmarks in view. Exits 1 (and
says which) unless the localisation is at least 5× better than GNSS with a mean of at most
0.30 m: a demo that does not show the method must not pass quietly.
"""

from __future__ import annotations

import json
import sys

MIN_IMPROVEMENT = 5.0
MAX_MEAN_M = 0.30


def main(path: str) -> int:
    with open(path, encoding="utf-8") as fh:
        ev = json.load(fh)
    mean = float(ev["lbl"]["absolute"]["mean"])
    gnss = float(ev["gnss"]["absolute"]["mean"])
    improvement = gnss / mean if mean > 0 else float("inf")
    seen = float(ev["lbl"].get("supported_share", float("nan")))
    print(
        f"demo: localisation mean {mean:.3f} m against GNSS {gnss:.3f} m "
        f"({improvement:.1f}x better), landmarks in view {100 * seen:.0f} % of the time"
    )
    failed = []
    if improvement < MIN_IMPROVEMENT:
        failed.append(f"less than {MIN_IMPROVEMENT:.0f}x better than GNSS")
    if mean > MAX_MEAN_M:
        failed.append(f"mean above {MAX_MEAN_M:.2f} m")
    if failed:
        print(f"demo FAILED: the localisation is {' and '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1]))
