#!/usr/bin/env bash
# Issue 18: COP with the local-consistency and counterfactual-s0 losses at the reference budget
# (1.75M env steps, where replay_ratio/lambda/tdlambda_s1 reached 81.4%), seed 1 as the
# fused_parity runs (their control: the same config with both losses off). One thread.
# Run from the repository root with a release build: docs/results/1o_10b_vs_1r/s0_fix/launch.sh
# Resume after an interruption:
#   nohup target/release/cop-train train --resume runs/s0_fix/cf_s1 --quiet >> runs/s0_fix/cf_s1.log 2>&1 &
set -eu
HERE=docs/results/1o_10b_vs_1r/s0_fix
BIN=$(realpath target/release/cop-train)
mkdir -p runs/s0_fix
nohup "$BIN" train --map 1o_10b_vs_1r --method cop --seed 1 --steps 1750000 --threads 1 \
  --config $HERE/budget_cf.toml --out runs/s0_fix/cf_s1 --quiet > runs/s0_fix/cf_s1.log 2>&1 &
