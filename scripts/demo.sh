#!/usr/bin/env bash
# The bundled example, end to end (`make demo`). Every step writes files the next one reads.
set -euo pipefail
BIN=${BIN:-.venv/bin}
OUT=${OUT:-out/demo}
LBL="$BIN/lbl"
KA=fixtures/karlsruhe-lanelet2/mapping_example.osm
mkdir -p "$OUT"
SECONDS=0

step() { printf '\n== %s\n' "$*"; }

# The kernels of map/compare/localise compile on their first use after an installation (about 3
# minutes). Pay that on the second core while the first steps, which need none of them, run.
"$LBL" warm-up > "$OUT/warm-up.log" 2>&1 &
WARM_UP=$!

step "vehicle configuration"
"$LBL" config check fixtures/vehicle/test-vehicle.xml

step "the real Karlsruhe Lanelet2 HD map as ground truth (GPKG for QGIS, GML 2.0, NDS-like)"
"$LBL" info "$KA"
"$LBL" convert "$KA" "$OUT/karlsruhe-gt.gpkg"
"$LBL" convert "$KA" "$OUT/karlsruhe-gt.gml"
"$LBL" convert "$OUT/karlsruhe-gt.gml" "$OUT/karlsruhe-gt.nds"
"$LBL" info "$OUT/karlsruhe-gt.nds"

step "a real drive: comma2k19 (GNSS, odometry, reference; no landmarks)"
"$LBL" ingest fixtures/comma2k19-example-1 -o "$OUT/comma2k19.drive"

# The demo route: the map's 190 m two-lane stretch with dashed lane lines between these
# waypoints, driven three times (lane lines and dashes in view almost all the time). The map's
# longest route (`--route auto`) mostly has none: 61 % of it without a landmark in view.
ROUTE="49.005399,8.415368;49.005955,8.412866"

step "two simulated drives along the dashed stretch of the Karlsruhe map (3 laps, seeds 1 and 2), ingested"
"$LBL" simulate --map "$KA" --route "$ROUTE" --laps 3 --seed 1 -o "$OUT/ka-1"
"$LBL" simulate --map "$KA" --route "$ROUTE" --laps 3 --seed 2 -o "$OUT/ka-2"
"$LBL" ingest "$OUT/ka-1" -o "$OUT/ka-1.drive"
"$LBL" ingest "$OUT/ka-2" -o "$OUT/ka-2.drive"

wait "$WARM_UP" || { cat "$OUT/warm-up.log"; exit 1; }
# the SPRT fit needs only the first drive and the ground truth: on the second core, beside the
# map and the localisation; its output is shown after theirs
"$LBL" sprt-fit "$OUT/ka-1.drive" --ground-truth "$KA" -o "$OUT/fitted-vehicle.xml" \
    --report "$OUT/sprt-fit-report.pdf" > "$OUT/sprt-fit.log" 2>&1 &
SPRT_FIT=$!

step "map from the first drive (reference motion), compared with the ground truth"
"$LBL" map "$OUT/ka-1.drive" -o "$OUT/ka-map.gpkg" --report "$OUT/map-report.pdf"
"$LBL" compare "$OUT/ka-map.gpkg" --ground-truth "$KA" --drive "$OUT/ka-1.drive" \
    -o "$OUT/compare-windows.csv" --report "$OUT/compare-report.pdf"

step "localise the second drive in that map (GNSS + odometry + landmarks)"
"$LBL" localise "$OUT/ka-2.drive" --map "$OUT/ka-map.gpkg" -o "$OUT/ka-2-poses.csv" \
    --report "$OUT/localise-report.pdf"
# the demo's promise, checked: it fails loudly if the localisation does not show the method
"$LBL" evaluate "$OUT/ka-2-poses.csv" --drive "$OUT/ka-2.drive" --json > "$OUT/ka-2-evaluation.json"
"$BIN/python" scripts/demo_check.py "$OUT/ka-2-evaluation.json"

step "SPRT rates of every sensor estimated against the ground truth (spec §10)"
SPRT_STATUS=0
wait "$SPRT_FIT" || SPRT_STATUS=$?
cat "$OUT/sprt-fit.log"
[ "$SPRT_STATUS" -eq 0 ] || exit "$SPRT_STATUS"

printf '\nDemo outputs are in %s (%d s)\n' "$OUT" "$SECONDS"
