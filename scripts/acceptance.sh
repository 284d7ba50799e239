#!/usr/bin/env bash
# The acceptance runs of the [map], [localise] and [fov-opt] issues (hours of CPU; not part of `make demo`).
#   OUT=/data/acc bash scripts/acceptance.sh
# 20 km procedural route: two mapping drives (seeds 1, 2), each map against the seen ground
# truth and against each other, and the second drive localised in the first drive's map.
# Karlsruhe Lanelet2 map, all patches driven: map vs ground truth, localisation of a second drive.
set -euo pipefail
BIN=${BIN:-.venv/bin}
OUT=${OUT:-out/acceptance}
L="$(cd "$BIN" && pwd)/lbl"
ROOT="$(pwd)"
KA="$ROOT/fixtures/karlsruhe-lanelet2/mapping_example.osm"
mkdir -p "$OUT" && cd "$OUT"
step() { printf '\n== %s\n' "$*"; }

step "20 km procedural world and two drives through it"
"$L" simulate world -o world20.gpkg --length-km 20 --seed 1
for s in 1 2; do
  "$L" simulate --map world20.gpkg --seed $s -o sim-$s --seen-map seen-$s.gpkg
  "$L" ingest sim-$s -o d$s.drive
done

step "maps of both drives (reference motion), against the seen truth and each other"
for s in 1 2; do
  "$L" map d$s.drive -o map-$s.gpkg --report map-$s.pdf
  "$L" compare seen-$s.gpkg map-$s.gpkg --drive d$s.drive -o cmp-$s-gt.csv
done
"$L" compare map-1.gpkg map-2.gpkg --drive d2.drive -o cmp-1-2.csv --report cmp-1-2.pdf

step "drive 2 localised in the map of drive 1 (1000 particles)"
"$L" localise d2.drive --map map-1.gpkg --particles 1000 --seed 2 -o loc-2.csv --report loc-2.pdf
# spec §7's GNSS (sampling, section and recovery only) and drive 1 in map 2
"$L" localise d2.drive --map map-1.gpkg --particles 1000 --seed 2 --gnss-model none -o loc-2n.csv
"$L" localise d1.drive --map map-2.gpkg --particles 1000 --seed 2 -o loc-1in2.csv

step "Karlsruhe, all patches: map of drive 1 vs the ground truth, drive 2 localised in it"
"$L" simulate --map "$KA" --route all-patches --seed 1 -o ka-1 --seen-map ka-seen-1.gpkg
"$L" simulate --map "$KA" --route all-patches --seed 2 -o ka-2
"$L" ingest ka-1 -o ka-1.drive && "$L" ingest ka-2 -o ka-2.drive
"$L" map ka-1.drive -o ka-map-1.gpkg --report ka-map-1.pdf
"$L" compare ka-seen-1.gpkg ka-map-1.gpkg --drive ka-1.drive -o cmp-ka-seen.csv
"$L" compare "$KA" ka-map-1.gpkg --drive ka-1.drive -o cmp-ka-gt.csv --report cmp-ka-gt.pdf
"$L" localise ka-2.drive --map ka-map-1.gpkg --particles 1000 --seed 2 -o ka-loc-2.csv \
    --report ka-loc-2.pdf
"$L" localise ka-2.drive --map ka-map-1.gpkg --particles 1000 --seed 2 --gnss-model none \
    -o ka-loc-2n.csv

step "comma2k19 (real; no landmarks): GNSS + odometry against raw GNSS"
"$L" ingest "$ROOT/fixtures/comma2k19-example-1" -o c2k.drive
"$L" localise c2k.drive --map "$KA" -o c2k-poses.csv --report c2k.pdf

step "fov-opt: 1 km world, 4 drives per weather (2 training, 2 held out), front camera only"
mkdir -p fov/raw && cd fov
"$L" simulate world -o world.gml --length-km 1 --seed 4
i=0
for w in dry wet rain; do for s in 1 2 3 4; do
  i=$((i + 1))
  "$L" simulate --map world.gml --weather $w --seed $i -o raw/$w-$s
  "$L" ingest raw/$w-$s -o $w-$s.drive
done; done
"$L" fov-opt dry-*.drive wet-*.drive rain-*.drive --map world.gml --hold-out 2 --eval-seeds 2 \
    --grid h=10:50:10,w=-8:4:6 --workers 2 -o result.json --report result.pdf
