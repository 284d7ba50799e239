"""The localisation battery of the [integrity] issue: every scenario, many seeds, one table.

``python -m benchmarks battery`` runs, for every scenario of ``lbl simulate scenarios`` and every
seed, the pipeline a user would: ``lbl simulate --scenario NAME --seed S`` (a world, a mapping
drive, a localisation drive), ``lbl map`` of the mapping drive (reference motion), ``lbl
localise`` of the localisation drive in that map with the defaults, and reads the evaluation
from ``--json``. It prints, per scenario, the median and the **worst seed** of every figure:

* mean, 99.7 %, lateral 99.7 % and max of the absolute error after the first convergence (on
  the supported outputs for the scenarios with gaps, and there also the 99.7 % of the outputs
  without landmarks beside raw GNSS's 99.7 %);
* mean NEES, the share of outputs whose error exceeds the protection level, the availability
  (HPL ≤ 1 m), the longest recovery after a GNSS jump and the longest re-convergence after a
  landmark gap.

Every run's folder (``OUT/TAG/NAME-SEED/``) keeps its inputs and outputs; a run whose
``result.json`` exists is not repeated, so an interrupted battery resumes. The runs go to
``--workers`` processes (default 2).

    python -m benchmarks battery --seeds 1-10
    python -m benchmarks battery --seeds 11-20 --scenarios a,b --tag check
    python -m benchmarks battery --seeds 1-3 --tag none -- --gnss-model none
    python -m benchmarks battery --seeds 1-10 --tag new --maps-from default
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
KARLSRUHE = ROOT / "fixtures" / "karlsruhe-lanelet2" / "mapping_example.osm"


def _lbl() -> list[str]:
    exe = Path(sys.executable).with_name("lbl")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]


def _run(cmd: list[str], log: Path) -> str:
    with log.open("a", encoding="utf-8") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        fh.write(out.stdout + out.stderr)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:3])}… failed ({out.returncode}): see {log}")
    return out.stdout


def run_one(
    name: str, seed: int, folder: Path, localise_args: Sequence[str], source: Path | None = None
) -> dict[str, Any]:
    """Simulate, map and localise one scenario seed; the figures (also in result.json).

    With ``source`` (the same run's folder of another battery) its scenario and map are
    localised again instead of being made anew: for a change of the localisation only."""
    result = folder / "result.json"
    if result.is_file():
        cached: dict[str, Any] = json.loads(result.read_text(encoding="utf-8"))
        return cached
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "log.txt"
    log.write_text("", encoding="utf-8")
    lbl, scn = _lbl(), (source or folder) / "scenario"
    t0 = time.perf_counter()
    if source is not None:
        if not (source / "map.gpkg").is_file():
            raise RuntimeError(f"{source}: no map.gpkg to localise in again")
    elif not (scn / "scenario.json").is_file():
        extra = ["--map", str(KARLSRUHE)] if name == "karlsruhe" else []
        _run([*lbl, "simulate", "--scenario", name, "--seed", str(seed), "-o", str(scn), *extra],
             log)  # fmt: skip
    cfg = ["--config", str(scn / "vehicle.xml")]
    lmap = (source or folder) / "map.gpkg"
    if source is None:
        _run([*lbl, "map", str(scn / "mapping.drive"), *cfg, "-o", str(lmap)], log)
    text = _run(
        [*lbl, "localise", str(scn / "localisation.drive"), *cfg, "--map", str(lmap),
         "-o", str(folder / "poses.csv"), "--json", *localise_args],
        log,
    )  # fmt: skip
    summary = json.loads(text)
    out = {
        "scenario": name,
        "seed": seed,
        "landmarks_throughout": _throughout(name),
        "wall_s": round(time.perf_counter() - t0, 1),
        "real_time_factor": summary["real_time_factor"],
        "evaluation": summary["evaluation"],
    }
    result.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return out


# --------------------------------------------------------------------------------------------
# The table


def _throughout(name: str) -> bool:
    """Whether the scenario has landmarks along the whole drive (else it is scored on the
    supported outputs)."""
    from lbl.simulation.scenarios import get_scenario

    return get_scenario(name).landmarks_throughout


def _get(d: Any, *path: str) -> float:
    for p in path:
        if d is None:
            return math.nan
        d = d.get(p)
    return math.nan if d is None else float(d)


#: (column, how to get it from a run, worse is larger)
Figure = tuple[str, Callable[[dict[str, Any]], float], bool]


def figures(throughout: bool) -> list[Figure]:
    """The columns of the table (supported outputs for scenarios with gaps)."""
    part = ("after_convergence",) if throughout else ("supported",)

    def ev(*path: str) -> Callable[[dict[str, Any]], float]:
        return lambda r: _get(r["evaluation"], "lbl", *path)

    cols: list[Figure] = [
        ("mean", ev(*part, "absolute", "mean"), True),
        ("99.7%", ev(*part, "absolute", "q997"), True),
        ("lat99.7%", ev(*part, "lateral", "q997"), True),
        ("max", ev(*part, "absolute", "max_abs"), True),
        ("NEES", ev("nees_mean" if throughout else "nees_supported"), True),
        ("err>HPL", ev("integrity", "risk"), True),
        ("HPL≤1m", ev("integrity", "availability"), False),
        ("jump rec s", ev("recovery_max_s"), True),
    ]
    if not throughout:
        cols += [
            ("unsup 99.7%", ev("unsupported", "absolute", "q997"), True),
            ("GNSS 99.7%", lambda r: _get(r["evaluation"], "gnss", "absolute", "q997"), True),
            ("reconv s", ev("reconvergence_max_s"), True),
        ]
    return cols


def _fmt(v: float) -> str:
    if math.isnan(v):
        return "–"
    if math.isinf(v):
        return "∞"
    return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"


def table(results: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: per scenario, median / worst seed of every figure."""
    lines: list[str] = []
    by: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by.setdefault(r["scenario"], []).append(r)
    for throughout in (True, False):
        # the scenario's present definition, not the one a cached run was made under
        groups = {k: v for k, v in by.items() if _throughout(k) == throughout}
        if not groups:
            continue
        cols = figures(throughout)
        what = "after convergence" if throughout else "supported outputs after convergence"
        lines += ["", f"Median / worst seed ({what}):", ""]
        lines.append("| scenario | seeds | " + " | ".join(c[0] for c in cols) + " |")
        lines.append("|---" * (len(cols) + 2) + "|")
        for name, runs in groups.items():
            cells = []
            for _label, get, larger_worse in cols:
                vals = [get(r) for r in runs]
                finite = [v for v in vals if not math.isnan(v)]
                if not finite:
                    cells.append("–")
                    continue
                worst = max(finite) if larger_worse else min(finite)
                cells.append(f"{_fmt(statistics.median(finite))} / {_fmt(worst)}")
            seeds = f"{len(runs)} ({min(r['seed'] for r in runs)}–{max(r['seed'] for r in runs)})"
            lines.append(f"| {name} | {seeds} | " + " | ".join(cells) + " |")
    return lines


# --------------------------------------------------------------------------------------------
# Command line


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def _parser(prog: str, description: str | None, argv: Sequence[str]) -> tuple[
    argparse.ArgumentParser, list[str], list[str]
]:  # fmt: skip
    """A runner's parser with ``--seeds``, its own arguments (before ``--``) and the extra
    ``lbl localise`` options (after it)."""
    own, extra = list(argv), []
    if "--" in own:
        i = own.index("--")
        own, extra = own[:i], own[i + 1 :]
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--seeds", default="1-10", help="e.g. 1-10 or 11-20 or 1,4,7")
    return ap, own, extra


def main(argv: Sequence[str]) -> int:
    """``python -m benchmarks battery [options] [-- extra lbl localise options]``."""
    from lbl.simulation.scenarios import SCENARIOS, get_scenario

    ap, argv, extra = _parser("python -m benchmarks battery", __doc__, argv)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="names or letters")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "battery")
    ap.add_argument("--tag", default="default", help="sub-folder of --out for this set-up")
    ap.add_argument(
        "--maps-from",
        metavar="TAG",
        help="localise again in the scenarios and maps of the battery TAG (under --out)",
    )
    args = ap.parse_args(argv)
    names = [get_scenario(s.strip()).name for s in args.scenarios.split(",") if s.strip()]
    jobs = [(n, s) for n in names for s in _seeds(args.seeds)]
    base = args.out / args.tag
    results: list[dict[str, Any]] = []
    failed = 0
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        src = (args.out / args.maps_from) if args.maps_from else None
        futures = {
            pool.submit(
                run_one, n, s, base / f"{n}-{s}", extra, src / f"{n}-{s}" if src else None
            ): (n, s)
            for n, s in jobs
        }
        for k, fut in enumerate(as_completed(futures), 1):
            n, s = futures[fut]
            try:
                r = fut.result()
            except RuntimeError as exc:
                failed += 1
                print(f"[{k}/{len(jobs)}] {n} seed {s}: FAILED {exc}", flush=True)
                continue
            results.append(r)
            ev = r["evaluation"]["lbl"]
            mean, q997 = (
                _fmt(_get(ev, "after_convergence", "absolute", q)) for q in ("mean", "q997")
            )
            print(
                f"[{k}/{len(jobs)}] {n} seed {s}: mean {mean} 99.7% {q997} "
                f"NEES {_fmt(_get(ev, 'nees_mean'))} ({r['wall_s']:.0f} s)",
                flush=True,
            )
    order = {n: i for i, n in enumerate(names)}
    results.sort(key=lambda r: (order[r["scenario"]], r["seed"]))
    extra_txt = f" (lbl localise {' '.join(extra)})" if extra else ""
    print(f"\nbattery {args.tag}{extra_txt}: {len(results)} runs, {failed} failed; {base}")
    for line in table(results):
        print(line)
    return 1 if failed else 0
