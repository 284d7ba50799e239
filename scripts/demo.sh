#!/usr/bin/env bash
# The bundled example, end to end (`make demo`). Every step writes files the next one reads.
set -euo pipefail
BIN=${BIN:-.venv/bin}
OUT=${OUT:-out/demo}
LBL="$BIN/lbl"
mkdir -p "$OUT"

step() { printf '\n== %s\n' "$*"; }

step "vehicle configuration"
"$LBL" config check fixtures/vehicle/test-vehicle.xml

printf '\nDemo outputs are in %s\n' "$OUT"
