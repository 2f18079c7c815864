#!/usr/bin/env bash
# The wheel as a user of `pip install` gets it: built from this checkout, installed (not editable) with
# the pinned versions into a fresh virtual environment, and used from a folder outside the checkout
# (so nothing is imported from the source tree): --help, a small store built, SQL over it, a query.
set -euo pipefail
PY=${1:-python3}                         # makes the fresh venv
BUILD_PY=${2:-"$(dirname "$0")/../.venv/bin/python"}  # builds the wheel (has pip)
repo="$(cd "$(dirname "$0")/.." && pwd)"
BUILD_PY="$(cd "$(dirname "$BUILD_PY")" && pwd)/$(basename "$BUILD_PY")"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$repo"
"$BUILD_PY" -m pip wheel -q --no-deps -w "$work/dist" .
"$PY" -m venv "$work/venv"
bin="$work/venv/bin"
"$bin/python" -m pip install -q --upgrade pip
"$bin/python" -m pip install -q torch==2.13.0
"$bin/python" -m pip install -q -c constraints.txt "$work"/dist/robo_abc_memory-*.whl
cd "$work"
export DO_NOT_TRACK=1 MPLBACKEND=Agg
"$bin/python" - <<'PY'
import abc_memory, robo_abc
for m in (abc_memory, robo_abc):
    assert "site-packages" in m.__file__, f"{m.__name__} imported from {m.__file__}, not the installed wheel"
PY
"$bin/robo-abc" --help > /dev/null
"$bin/robo-abc" synth clips --out clips --categories mug,knife --per-category 1 --formats mp4 --duration 2 > /dev/null
"$bin/robo-abc" build clips --labels auto --detector hoa --store store
"$bin/robo-abc" sql "SELECT category, count(*) AS n FROM memory GROUP BY category ORDER BY category" --store store \
  | tee sql.txt
grep -q mug sql.txt && grep -q knife sql.txt
"$bin/robo-abc" stats --store store > /dev/null
"$bin/robo-abc" synth scenes --out scenes --categories mug --per-category 1 > /dev/null
box="$("$bin/python" -c "import json; print(','.join(str(int(v)) for v in json.load(open('scenes/mug/mug_s000/box.json'))['box']))")"
"$bin/robo-abc" query scenes/mug/mug_s000/rgb.png --box "$box" --store store --json > answer.json
"$bin/python" -c "import json; a = json.load(open('answer.json')); assert a['point'], a; print('query answer', a['point'])"
echo "wheel smoke test: ok"
