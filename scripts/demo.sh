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

step "two simulated drives through the Karlsruhe map (different seeds), ingested"
"$LBL" simulate --map "$KA" --seed 1 -o "$OUT/ka-1"
"$LBL" simulate --map "$KA" --seed 2 -o "$OUT/ka-2"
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
"$LBL" compare "$KA" "$OUT/ka-map.gpkg" --trajectory "$OUT/ka-1.drive" \
    -o "$OUT/compare-windows.csv" --report "$OUT/compare-report.pdf"

step "localise the second drive in that map (GNSS + odometry + landmarks)"
"$LBL" localise "$OUT/ka-2.drive" --map "$OUT/ka-map.gpkg" -o "$OUT/ka-2-poses.csv" \
    --report "$OUT/localise-report.pdf"

step "SPRT rates of every sensor estimated against the ground truth (spec §10)"
SPRT_STATUS=0
wait "$SPRT_FIT" || SPRT_STATUS=$?
cat "$OUT/sprt-fit.log"
[ "$SPRT_STATUS" -eq 0 ] || exit "$SPRT_STATUS"

printf '\nDemo outputs are in %s (%d s)\n' "$OUT" "$SECONDS"
