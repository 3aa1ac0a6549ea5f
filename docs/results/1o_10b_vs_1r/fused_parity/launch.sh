#!/usr/bin/env bash
# Issue 13: the same COP config and seed trained by the fused and the tch learner side by
# side (one thread each), checkpoints every 50k env steps (so a session cut short leaves one
# to resume), weights-only snapshots every 250k. Run from the
# repository root with a release build: docs/results/1o_10b_vs_1r/fused_parity/launch.sh
# Runs land in runs/fused_parity/{fused,tch}_s1 (fused to 3M env steps, tch to 500k).
set -eu
HERE=docs/results/1o_10b_vs_1r/fused_parity
BIN=$(realpath target/release/cop-train)
mkdir -p runs/fused_parity
for b in fused tch; do
  steps=3000000; [ $b = tch ] && steps=500000
  nohup "$BIN" train --map 1o_10b_vs_1r --method cop --seed 1 --steps $steps --threads 1 \
    --config $HERE/budget_$b.toml --out runs/fused_parity/${b}_s1 --quiet \
    > runs/fused_parity/${b}_s1.log 2>&1 &
done
(cd runs/fused_parity && nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh fused_s1 tch_s1 \
  > snapshot.log 2>&1 &)
