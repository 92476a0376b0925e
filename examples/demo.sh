#!/usr/bin/env bash
# stlsynth demo on the built-in Dubins case study (K = 100).  Training (`stlsynth train`) is not
# in this version yet, so the demo checks the spec, simulates the reference implementation's
# trained controller with a plot and CSV traces, and monitors one trace with an explanation.
set -euo pipefail
VENV=${1:-.venv}
BIN="$VENV/bin/stlsynth"
OUT=demo-out
rm -rf "$OUT"
mkdir -p "$OUT"
echo "== 1. check the spec (params overridable: K = 100)"
"$BIN" check specs/dubins/spec.stl --param K=100
echo
echo "== 2. simulate an untrained controller (random weights, seed 0)"
"$BIN" simulate specs/dubins_100/task.toml --seed 0 --plot "$OUT/untrained.png"
echo
echo "== 3. simulate the reference code's trained controller (weights JSON)"
"$BIN" simulate specs/dubins_100/task.toml --weights examples/dubins_K100_reference_weights.json \
    --plot "$OUT/trained.png" --csv "$OUT/traces"
echo
echo "== 4. monitor its trace, with the critical predicate"
"$BIN" monitor specs/dubins/spec.stl "$OUT/traces/trajectory_0000.csv" --param K=100 --critical
"$BIN" monitor specs/dubins/spec.stl "$OUT/traces/trajectory_0000.csv" --param K=100 --semantics lb4tl --b 15
echo
echo "Files: $OUT/untrained.png, $OUT/trained.png (trajectories with goal/obstacle), $OUT/traces/*.csv"
