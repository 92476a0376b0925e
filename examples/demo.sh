#!/usr/bin/env bash
# stlsynth demo: the product's main job on the built-in Dubins case study (K = 100).
# Check the spec, train a controller with Algorithm 1 (controller dropout), simulate the trained
# checkpoint with a plot and CSV traces, verify it statistically, export it, and explain one
# trace with the monitor.
set -euo pipefail
VENV=${1:-.venv}
BIN="$VENV/bin/stlsynth"
OUT=demo-out
rm -rf "$OUT"
mkdir -p "$OUT"
echo "== 1. check the spec (params overridable: K = 100)"
"$BIN" check specs/dubins/spec.stl --param K=100
echo
echo "== 2. train a controller for specs/dubins_100 (Algorithm 1, progress bar below)"
"$BIN" train specs/dubins_100/task.toml --out "$OUT/dubins_100"
echo
echo "== 3. simulate the trained checkpoint from its training initial state"
"$BIN" simulate "$OUT/dubins_100/controller.pt" --plot "$OUT/simulated.png" --csv "$OUT/traces"
echo
echo "== 4. statistical verification (the Dubins start is a single point, so every run is the same)"
"$BIN" verify "$OUT/dubins_100/controller.pt" --samples 2000
echo
echo "== 5. export for deployment / NN verifiers"
"$BIN" export "$OUT/dubins_100/controller.pt" --format onnx --out "$OUT/controller.onnx"
"$BIN" export "$OUT/dubins_100/controller.pt" --format json --out "$OUT/controller.json"
echo
echo "== 6. monitor its trace, with the critical predicate and the smooth LB4TL score"
"$BIN" monitor specs/dubins/spec.stl "$OUT/traces/trajectory_0000.csv" --param K=100 --critical
"$BIN" monitor specs/dubins/spec.stl "$OUT/traces/trajectory_0000.csv" --param K=100 --semantics lb4tl --b 15
echo
echo "Files:"
echo "  $OUT/dubins_100/controller.pt      trained controller (checkpoint)"
echo "  $OUT/dubins_100/report.md          training report; learning_curve.png, signals.png, trajectories.png"
echo "  $OUT/dubins_100/verify.md          verification report; robustness_hist.png, verify_signals.png"
echo "  $OUT/controller.onnx, controller.json  exported controller"
echo "  $OUT/simulated.png                 signals over time and the plane, goal and obstacle drawn"
echo "  $OUT/traces/*.csv                  traces usable by stlsynth monitor"
