#!/usr/bin/env bash
# Session 4 of issue 4 (time to 80% greedy training win rate): COP on 1o_10b_vs_1r, seed 1,
# 4 training steps per rollout batch, learning rate 5e-4 -> 1e-4 linearly over 2.5M env steps,
# without (lrdecay_s1) and with (tdlambda_s1) TD(lambda = 0.6) targets; side by side, one torch
# thread each. Run in an empty directory holding cop-train (release build); the two runs,
# their snapshot loops and an evaluation loop run in the background.
set -eu
BIN=${BIN:-./cop-train}
HERE=$(cd "$(dirname "$0")/.." && pwd)
for r in lrdecay tdlambda; do
  mkdir -p $r/snap $r/eval
  cp "$HERE/budget_$r.toml" $r/budget.toml
  cp "$HERE/../snapshot.sh" "$HERE/eval_snaps.sh" $r/
  ln -sf "$(realpath "$BIN")" $r/cop-train
  (cd $r && nohup ./cop-train train --map 1o_10b_vs_1r --method cop --seed 1 --steps 3000000 \
    --threads 1 --config budget.toml --out cop_s1 --quiet > cop_s1.log 2>&1 &)
  (cd $r && nohup ./snapshot.sh cop_s1 > snapshot.log 2>&1 &)
  (cd $r && nohup bash -c 'while true; do ./eval_snaps.sh; sleep 60; done' > evalloop.log 2>&1 &)
done
