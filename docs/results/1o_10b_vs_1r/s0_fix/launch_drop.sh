#!/usr/bin/env bash
# Issue 18, drift fix candidate 1: cf_s1's config (both losses) plus message dropout 0.5 in
# training (budget_cf_drop.toml), seed 1, 1.75M env steps, tch learner, one thread.
# Run from the repository root with a release build (feature torch):
#   docs/results/1o_10b_vs_1r/s0_fix/launch_drop.sh
# Resume after an interruption:
#   nohup target/release/cop-train train --resume runs/s0_fix/drop_s1 --quiet >> runs/s0_fix/drop_s1.log 2>&1 &
set -eu
HERE=docs/results/1o_10b_vs_1r/s0_fix
BIN=$(realpath target/release/cop-train)
mkdir -p runs/s0_fix
nohup "$BIN" train --map 1o_10b_vs_1r --method cop --seed 1 --steps 1750000 --threads 1 \
  --config $HERE/budget_cf_drop.toml --out runs/s0_fix/drop_s1 --quiet > runs/s0_fix/drop_s1.log 2>&1 &
