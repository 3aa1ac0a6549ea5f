#!/usr/bin/env bash
# Issue 7 part 4: QMIX-Att, MASIA and QMIX_wState(s_t) on 1o_10b_vs_1r at the budget of the other methods
# (250k env steps, seeds 1-3, defaults except checkpoint_interval), one torch thread each.
set -eu
cd "$(dirname "$0")"
BIN=./cop-train
STEPS=${STEPS:-250000}
for m in qmix-att masia qmix-wstate-st; do
  for s in 1 2 3; do
    nohup $BIN train --map 1o_10b_vs_1r --method $m --seed $s --steps $STEPS --threads 1 \
      --config budget.toml --out ${m}_s$s --quiet > ${m}_s$s.log 2>&1 &
    echo $! > ${m}_s$s.pid
  done
done
