#!/usr/bin/env bash
# Issue 18: diagnose-s0 of an s0_fix run's snapshot on the paper's and the ood_* laydowns, 300
# greedy episodes each, with and without messages. Waits for the snapshot to exist.
#   docs/results/1o_10b_vs_1r/s0_fix/diagnose.sh 1000k [RUN]   # runs/s0_fix/snap/RUN@1000k, RUN cf_s1
set -eu
MARK=$1
RUN=${2:-cf_s1}
SNAP=runs/s0_fix/snap/$RUN@$MARK
D=docs/results/1o_10b_vs_1r/s0_fix/diagnosis
L=firmware_sim/laydowns/1o_10b_vs_1r
LAYS="train,test1,test2,test3,$L/ood_pair_edges.toml,$L/ood_roach_center.toml,$L/ood_overlord_adjacent.toml,$L/ood_overlord_opposite.toml"
until [ -d "$SNAP" ]; do sleep 20; done
mkdir -p $D
target/release/cop-train diagnose-s0 --run $SNAP --laydowns "$LAYS" --episodes 300 --json > $D/$RUN@${MARK}_msgs_on.json
target/release/cop-train diagnose-s0 --run $SNAP --laydowns "$LAYS" --episodes 300 --no-messages --json > $D/$RUN@${MARK}_msgs_off.json
echo "diagnose $RUN@$MARK done $(date +%T)"
