#!/usr/bin/env bash
# Issue 18: what runs when cf_s1 reaches its 1.75M snapshot (runs/s0_fix/snap/cf_s1@1750k, made by
# ../snapshot.sh): float evaluation on the paper's and the ood_* laydowns (1,000 episodes each),
# int8 export with parity, the swarm runs of s0_fix/swarm.sh, and copies of the run's files.
# Run from the repository root with a release build (feature torch for the tch run):
#   docs/results/1o_10b_vs_1r/s0_fix/after_run.sh
set -eu
HERE=docs/results/1o_10b_vs_1r/s0_fix
SNAP=runs/s0_fix/snap/cf_s1@1750k
L=firmware_sim/laydowns/1o_10b_vs_1r
until [ -d "$SNAP" ]; do sleep 20; done
mkdir -p $HERE/eval $HERE/cf_s1
target/release/cop-train eval --run $SNAP --episodes 1000 --json \
  --laydowns train,test1,test2,test3,$L/ood_pair_edges.toml,$L/ood_roach_center.toml,$L/ood_overlord_adjacent.toml,$L/ood_overlord_opposite.toml \
  > $HERE/eval/cf_s1@1750k.json
target/release/cop-train export --run $SNAP --out $HERE/cf_s1@1750k.cop --parity-episodes 100 \
  --compare-episodes 1000 > $HERE/cf_s1@1750k.export.log 2>&1
$HERE/swarm.sh $HERE/cf_s1@1750k.cop cf_s1@1750k
cp runs/s0_fix/cf_s1/{config.toml,run.json,metrics.csv,track.csv} $HERE/cf_s1/
cp runs/s0_fix/cf_s1.log $HERE/cf_s1/train.log
echo "after_run done $(date +%T)"
