#!/usr/bin/env bash
# Launch the 6 runs of the COP-vs-QMIX comparison in the background (one torch thread each).
set -eu
cd "$(dirname "$0")"
BIN=./cop-train
STEPS=${STEPS:-500000}
for m in cop qmix; do
  for s in 1 2 3; do
    nohup $BIN train --map 1o_10b_vs_1r --method $m --seed $s --steps $STEPS --threads 1 \
      --config budget.toml --out ${m}_s$s --quiet > ${m}_s$s.log 2>&1 &
    echo $! > ${m}_s$s.pid
  done
done
