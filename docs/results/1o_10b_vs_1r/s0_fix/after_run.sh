#!/usr/bin/env bash
# Issue 18: what runs when an s0_fix run reaches its 1.75M snapshot (runs/s0_fix/snap/RUN@1750k,
# made by ../snapshot.sh): float evaluation on the paper's and the ood_* laydowns (1,000 episodes
# each), int8 export with parity, the swarm runs of s0_fix/swarm.sh, and copies of the run's files.
# Run from the repository root with a release build (feature torch for a tch run):
#   docs/results/1o_10b_vs_1r/s0_fix/after_run.sh [RUN] [MARK]    # default cf_s1 1750k
set -eu
RUN=${1:-cf_s1}
MARK=${2:-1750k}
HERE=docs/results/1o_10b_vs_1r/s0_fix
SNAP=runs/s0_fix/snap/$RUN@$MARK
L=firmware_sim/laydowns/1o_10b_vs_1r
until [ -d "$SNAP" ]; do sleep 20; done
mkdir -p $HERE/eval $HERE/$RUN
target/release/cop-train eval --run $SNAP --episodes 1000 --json \
  --laydowns train,test1,test2,test3,$L/ood_pair_edges.toml,$L/ood_roach_center.toml,$L/ood_overlord_adjacent.toml,$L/ood_overlord_opposite.toml \
  > $HERE/eval/$RUN@$MARK.json
target/release/cop-train export --run $SNAP --out $HERE/$RUN@$MARK.cop --parity-episodes 100 \
  --compare-episodes 1000 > $HERE/$RUN@$MARK.export.log 2>&1
$HERE/swarm.sh $HERE/$RUN@$MARK.cop $RUN@$MARK
cp runs/s0_fix/$RUN/{config.toml,run.json,metrics.csv,track.csv} $HERE/$RUN/
cp runs/s0_fix/$RUN.log $HERE/$RUN/train.log
echo "after_run $RUN@$MARK done $(date +%T)"
