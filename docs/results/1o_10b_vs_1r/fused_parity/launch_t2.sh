#!/usr/bin/env bash
# Issue 13's headline: wall time to 80% greedy training win rate on 1o_10b_vs_1r, fused learner,
# both cores of the machine (--threads 2), nothing else running. Weights-only snapshots every
# 250k env steps (snapshot.sh) for the 1,000-episode evaluations of eval_t2.sh. From the
# repository root with a release build:
#   docs/results/1o_10b_vs_1r/fused_parity/launch_t2.sh [SEED]      # default 1
# Seed 1 was then continued to 2.1M (docs/RESULTS.md): cop-train train --resume
# runs/fused_parity/t2_s1 --steps 2100000 --threads 2 --quiet (snapshot.sh running again).
set -eu
SEED=${1:-1}
HERE=docs/results/1o_10b_vs_1r/fused_parity
BIN=$(realpath "${COP_TRAIN:-target/release/cop-train}")
mkdir -p runs/fused_parity
nohup "$BIN" train --map 1o_10b_vs_1r --method cop --seed "$SEED" --steps 1750000 --threads 2 \
  --config $HERE/budget_fused_t2.toml --out runs/fused_parity/t2_s$SEED --quiet \
  > runs/fused_parity/t2_s$SEED.log 2>&1 &
(cd runs/fused_parity && SNAP_EVERY=250000 nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh t2_s$SEED \
  > snapshot_t2.log 2>&1 &)
