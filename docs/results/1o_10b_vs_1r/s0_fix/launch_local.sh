#!/usr/bin/env bash
# Issue 18, the 80% goal, one run from scratch on the fused learner: the shipped model's recipe
# (budget_cf_h20.toml on train_spread.toml: both losses, counterfactual horizon 20) to 1.5M env
# steps with aux.w_local = 1, then aux.w_local = 10 (the local10 fork of fork_local.sh, in
# place) on to STEPS (default 3M; the learning rate reaches lr_final at 2.5M), one thread,
# seed SEED (default 2). Run dir runs/s0_fix/local_sSEED; snapshots every 250k with ../snapshot.sh.
# Run from the repository root with a release build:
#   nohup docs/results/1o_10b_vs_1r/s0_fix/launch_local.sh [SEED] [STEPS] >> runs/s0_fix/launch_local.log 2>&1 &
# Resume after an interruption (phase 2): nohup target/release/cop-train train --resume
#   runs/s0_fix/local_sSEED --steps STEPS --threads 1 --quiet >> runs/s0_fix/local_sSEED.log 2>&1 &
set -eu
SEED=${1:-2}
STEPS=${2:-3000000}
HERE=docs/results/1o_10b_vs_1r/s0_fix
RUN=runs/s0_fix/local_s$SEED
BIN=$(realpath target/release/cop-train)
mkdir -p runs/s0_fix/snap
(cd runs/s0_fix && nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh local_s$SEED >> snapshot_local_s$SEED.log 2>&1 &)
if [ ! -f $RUN/checkpoint/state.json ]; then
  "$BIN" train --map 1o_10b_vs_1r --method cop --seed "$SEED" --steps 1500000 --threads 1 \
    --backend fused --laydown firmware_sim/laydowns/1o_10b_vs_1r/train_spread.toml \
    --config $HERE/budget_cf_h20.toml --out $RUN --quiet >> $RUN.log 2>&1
fi
sed -i "s/^w_local = .*/w_local = 10.0/" $RUN/config.toml
grep -q "^w_local = 10.0" $RUN/config.toml
echo "$(date +%T) $RUN: w_local 10 from t_env $(python3 -c "import json;print(json.load(open('$RUN/checkpoint/state.json'))['t_env'])")"
"$BIN" train --resume $RUN --steps "$STEPS" --threads 1 --quiet >> $RUN.log 2>&1
echo "$(date +%T) $RUN done"
