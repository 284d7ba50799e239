#!/usr/bin/env bash
# `make lock`: refresh constraints.txt on purpose. Resolves the newest versions that the ranges in
# setup.cfg admit (runtime and dev extras) in a throw-away venv and pins every installed
# distribution, pip, setuptools and wheel included, to its exact version. `make install` and CI
# install from these pins; the ranges in setup.cfg stay for people who install lbl as a library.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$PYTHON" -m venv "$TMP/venv"
"$TMP/venv/bin/pip" install --quiet --upgrade pip setuptools wheel
"$TMP/venv/bin/pip" install --quiet '.[dev]'
{
    echo "# Exact pins of every runtime and dev dependency: \`make install\` and CI install with"
    echo "# \`pip install -c constraints.txt\`. Refreshed on purpose by \`make lock\` (scripts/lock.sh);"
    echo "# resolved with $("$TMP/venv/bin/python" --version) on $(uname -sm)."
    "$TMP/venv/bin/pip" freeze --all | grep -v -i '^lbl[= @]' | LC_ALL=C sort -f
} > constraints.txt.tmp
mv constraints.txt.tmp constraints.txt
echo "constraints.txt: $(grep -c '==' constraints.txt) pins"
