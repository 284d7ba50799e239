#!/usr/bin/env bash
# The acceptance runs of the [sprt-fit] issue (tens of minutes of CPU; not part of `make demo`).
#   OUT=/data/sprt bash scripts/sprtfit-acceptance.sh
# 1. The SPRT rates fitted on a first drive are used to map a second, landmark-rich drive (the
#    dashed stretch of the Karlsruhe map, three laps, seeds $RICH); the map is compared with
#    the ground truth the car had in view (--seen-map) beside the map made with the prior
#    (bundled) rates. FIRST=demo (default): the demo's first drive (the dashed stretch, three
#    laps, seed 1); FIRST=auto: the map's longest route (seed 1), few landmarks in view.
# 2. Constant against distance-dependent fitted rates, on a drive other than the fitted one.
# (The P_D recovery on the procedural world is `python -m benchmarks sprtfit`.)
set -euo pipefail
BIN=${BIN:-.venv/bin}
OUT=${OUT:-out/sprtfit-acceptance}
L="$(cd "$BIN" && pwd)/lbl"
ROOT="$(pwd)"
KA="$ROOT/fixtures/karlsruhe-lanelet2/mapping_example.osm"
DASHED="49.005399,8.415368;49.005955,8.412866"
RICH=${RICH:-3 4 5}
FIRST=${FIRST:-demo}
mkdir -p "$OUT" && cd "$OUT"
step() { printf '\n== %s\n' "$*"; }
f1() { python3 -c "import json,sys; g=json.load(sys.stdin)['global']; \
print('  '.join(f\"{k} F1 {v['f1']:.3f} (P {v['precision']:.3f} R {v['recall']:.3f})\" for k, v in g.items()))"; }

step "the first drive ($FIRST), and landmark-rich drives (dashed stretch, 3 laps, seeds $RICH)"
if [ "$FIRST" = demo ]; then
  "$L" simulate --map "$KA" --route "$DASHED" --laps 3 --seed 1 -o ka-1
else
  "$L" simulate --map "$KA" --seed 1 -o ka-1
fi
"$L" ingest ka-1 -o ka-1.drive
for s in $RICH; do
  "$L" simulate --map "$KA" --route "$DASHED" --laps 3 --seed "$s" -o "ka-rich-$s" \
      --seen-map "seen-rich-$s.gpkg"
  "$L" ingest "ka-rich-$s" -o "ka-rich-$s.drive"
done

step "SPRT fit on the first drive"
"$L" sprt-fit ka-1.drive --ground-truth "$KA" -o fitted.xml --report sprt-fit.pdf
"$L" sprt-fit ka-1.drive --ground-truth "$KA" -o fitted-bins.xml --distance-dependent

step "the rich drives mapped with the prior, the fitted and the distance-dependent fitted rates"
for s in $RICH; do
  for v in prior fitted fitted-bins; do
    cfg=()
    [ "$v" = prior ] || cfg=(--config "$v.xml")
    "$L" -q map "ka-rich-$s.drive" "${cfg[@]}" -o "map-$s-$v.gpkg"
    printf 'seed %s %-12s ' "$s" "$v"
    "$L" compare "seen-rich-$s.gpkg" "map-$s-$v.gpkg" --drive "ka-rich-$s.drive" \
        -o "cmp-$s-$v.csv" --json | f1
  done
done
