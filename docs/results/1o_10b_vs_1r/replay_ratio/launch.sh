#!/usr/bin/env bash
# Issue 4, "wall time to 80% greedy training win rate": COP on 1o_10b_vs_1r, one torch thread
# per run, the two budgets next to each other (see docs/RESULTS.md):
#   default (1 training step per rollout batch), seed 1, stopped after 1.5M env steps;
#   4 training steps per rollout batch, seeds 1 and 2, up to 1M env steps.
# A snapshot loop (`../snapshot.sh default_s1 upb4_s1 upb4_s2`) kept the weights of every 250k
# checkpoint; eval_snaps.sh evaluated each on the training laydown (1000 episodes).
set -eu
BIN=${BIN:-cop-train}
nohup $BIN train --map 1o_10b_vs_1r --method cop --seed 1 --steps 3000000 --threads 1 \
  --config budget_default.toml --out default_s1 --quiet > default_s1.log 2>&1 &
for s in 1 2; do
  nohup $BIN train --map 1o_10b_vs_1r --method cop --seed $s --steps 1000000 --threads 1 \
    --config budget_upb4.toml --out upb4_s$s --quiet > upb4_s$s.log 2>&1 &
done
