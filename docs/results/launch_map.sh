#!/usr/bin/env bash
# Issue 14: one training run on a map, the map's budget.toml (docs/results/MAP/budget.toml),
# fused learner, one thread, in the background. Run from the repository root with a release build:
#   docs/results/launch_map.sh MAP METHOD SEED STEPS      # e.g. 3s_vs_5z cop 1 2000000
# The run goes to runs/MAP/METHOD_sSEED, its log next to it. Resume after an interruption:
#   nohup target/release/cop-train train --resume runs/MAP/METHOD_sSEED --threads 1 --quiet >> runs/MAP/METHOD_sSEED.log 2>&1 &
set -eu
MAP=$1 METHOD=$2 SEED=$3 STEPS=$4
BIN=$(realpath target/release/cop-train)
mkdir -p runs/$MAP
nohup "$BIN" train --map "$MAP" --method "$METHOD" --seed "$SEED" --steps "$STEPS" --threads 1 \
  --config docs/results/$MAP/budget.toml --out runs/$MAP/${METHOD}_s$SEED --quiet \
  > runs/$MAP/${METHOD}_s$SEED.log 2>&1 &
echo "started runs/$MAP/${METHOD}_s$SEED (pid $!)"
