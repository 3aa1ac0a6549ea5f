#!/usr/bin/env bash
# Issue 18, the policy's shortcut: h20_s1's config (both losses, counterfactual horizon 20,
# budget_cf_h20.toml) trained on the wider laydown firmware_sim/laydowns/1o_10b_vs_1r/train_spread.toml
# (the Overlord at a corner drawn independently of the Roach's), seed 1, 1.75M env steps, tch, one thread.
# Run from the repository root with a release build (feature torch):
#   docs/results/1o_10b_vs_1r/s0_fix/launch_spread.sh [SEED]      # default seed 1
# Resume after an interruption:
#   nohup target/release/cop-train train --resume runs/s0_fix/spread_sSEED --quiet >> runs/s0_fix/spread_sSEED.log 2>&1 &
set -eu
SEED=${1:-1}
HERE=docs/results/1o_10b_vs_1r/s0_fix
BIN=$(realpath target/release/cop-train)
mkdir -p runs/s0_fix
nohup "$BIN" train --map 1o_10b_vs_1r --method cop --seed "$SEED" --steps 1750000 --threads 1 \
  --laydown firmware_sim/laydowns/1o_10b_vs_1r/train_spread.toml \
  --config $HERE/budget_cf_h20.toml --out runs/s0_fix/spread_s$SEED --quiet > runs/s0_fix/spread_s$SEED.log 2>&1 &
