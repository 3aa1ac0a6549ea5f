#!/usr/bin/env bash
# Issue 14, 3s_vs_5z: how COP seed 1 was trained. Started at a 2M budget, it had won nothing
# by then (greedy return ~15 of ~20), so it was resumed (replay buffer included) to 3M, 4M,
# 5M and 6M env steps in turn, each right after the previous budget's final checkpoint, one
# thread, beside one other run. Then (session of 2026-12-24, on a new machine: the replay
# buffer had not survived) the 6M checkpoint (then shipped; docs/results/3s_vs_5z/snap/cop_s1@6000k) was copied back into runs/3s_vs_5z/cop_s1
# and continued with an empty replay buffer (`--fresh-replay`) to 12M; it was stopped at 9.14M,
# after the 9M snapshot. Run from the repository root with a release build:
#   docs/results/3s_vs_5z/extend.sh         # the whole sequence, in the background
#   FROM_6M=1 docs/results/3s_vs_5z/extend.sh   # only the last step, from snap/cop_s1@6000k
set -eu
BIN=$(realpath target/release/cop-train)
RUN=runs/3s_vs_5z/cop_s1
if [ "${FROM_6M:-0}" = 1 ]; then
  mkdir -p $RUN && cp -r docs/results/3s_vs_5z/snap/cop_s1@6000k/* $RUN/
  nohup "$BIN" train --resume $RUN --fresh-replay --steps 12000000 --threads 1 --quiet >> $RUN.log 2>&1 &
  exit 0
fi
(
  if [ ! -f $RUN/checkpoint/state.json ]; then
    "$BIN" train --map 3s_vs_5z --method cop --seed 1 --steps 2000000 --threads 1 \
      --config docs/results/3s_vs_5z/budget.toml --out $RUN --quiet > $RUN.log 2>&1
  fi
  for s in 3000000 4000000 5000000 6000000; do
    "$BIN" train --resume $RUN --steps $s --threads 1 --quiet >> $RUN.log 2>&1
  done
) &
(mkdir -p runs/3s_vs_5z && cd runs/3s_vs_5z && SNAP_EVERY=100000 nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh cop_s1 >> snapshot.log 2>&1 &)
