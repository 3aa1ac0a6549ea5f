#!/usr/bin/env bash
# Issue 18, the 80% goal: continues the shipped model's run (local10_s1, 1.75M env steps, tch)
# past its budget on the fused learner (which now implements the multi-step counterfactual-s0
# loss), as runs/s0_fix/local10x_s1, to STEPS env steps (default 2.5M, where its learning
# rate reaches lr_final), one thread; the 1.75M checkpoint is copied (replay buffer included)
# so local10_s1 itself stays as it was. Snapshots every 250k with ../snapshot.sh.
#   docs/results/1o_10b_vs_1r/s0_fix/extend_local.sh [STEPS]
# Resume (the flags are not saved in the run's config): nohup target/release/cop-train train --resume
#   runs/s0_fix/local10x_s1 --steps 2500000 --backend fused --threads 1 --quiet >> runs/s0_fix/local10x_s1.log 2>&1 &
set -eu
STEPS=${1:-2500000}
SRC=runs/s0_fix/local10_s1
DST=runs/s0_fix/local10x_s1
BIN=$(realpath target/release/cop-train)
if [ ! -d "$DST" ]; then
  mkdir -p "$DST.tmp"
  cp -r "$SRC/checkpoint" "$SRC/config.toml" "$SRC/run.json" "$SRC/metrics.csv" "$SRC/track.csv" "$DST.tmp/"
  mv "$DST.tmp" "$DST"
fi
nohup "$BIN" train --resume "$DST" --steps "$STEPS" --backend fused --threads 1 --quiet >> "$DST.log" 2>&1 &
(cd runs/s0_fix && nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh local10x_s1 >> snapshot4.log 2>&1 &)
echo "extending $DST to $STEPS env steps on the fused learner"
