#!/usr/bin/env bash
# Issue 13, learning parity from one initialisation: the fused and the tch learner train the
# same config and seed from the same initial networks (same_init_{fused,tch}.toml:
# learner.init = "fused"), side by side, one thread each, to 500k env steps; weights-only
# snapshots every 250k. Run from the repository root with a release build (feature torch):
#   docs/results/1o_10b_vs_1r/fused_parity/launch_same_init.sh [SEED]
# Resume: nohup target/release/cop-train train --resume runs/fused_parity/same_B_sSEED --quiet >> ... &
set -eu
SEED=${1:-1}
HERE=docs/results/1o_10b_vs_1r/fused_parity
BIN=$(realpath target/release/cop-train)
mkdir -p runs/fused_parity
for b in fused tch; do
  nohup "$BIN" train --map 1o_10b_vs_1r --method cop --seed "$SEED" --steps 500000 --threads 1 \
    --config $HERE/same_init_$b.toml --out runs/fused_parity/same_${b}_s$SEED --quiet \
    > runs/fused_parity/same_${b}_s$SEED.log 2>&1 &
done
(cd runs/fused_parity && nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh same_fused_s$SEED same_tch_s$SEED \
  >> snapshot_same.log 2>&1 &)
