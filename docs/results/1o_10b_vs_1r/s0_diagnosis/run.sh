#!/bin/sh
# Issue 18 (2), "Does the COP use s0?" in docs/RESULTS.md: the commands that wrote this folder.
# Run from the repository root with release binaries of cop-train and cop-sim.
set -e
D=docs/results/1o_10b_vs_1r/s0_diagnosis
L=firmware_sim/laydowns/1o_10b_vs_1r
LAYS="train,test1,test2,test3,$L/ood_pair_edges.toml,$L/ood_roach_center.toml,$L/ood_overlord_adjacent.toml,$L/ood_overlord_opposite.toml"
R=docs/results/1o_10b_vs_1r/replay_ratio/lambda/tdlambda_s1@1750k
cop-train diagnose-s0 --run $R --laydowns "$LAYS" --episodes 300 --json > $D/tdlambda_s1@1750k_msgs_on.json
cop-train diagnose-s0 --run $R --laydowns "$LAYS" --episodes 300 --no-messages --json > $D/tdlambda_s1@1750k_msgs_off.json
# The shipped int8 model (500k) in the swarm, with and without messages.
for lay in train test1 test2 test3 $L/ood_pair_edges.toml $L/ood_roach_center.toml \
           $L/ood_overlord_adjacent.toml $L/ood_overlord_opposite.toml; do
  n=$(basename $lay .toml)
  cop-sim run --model models/1o_10b_vs_1r.cop --laydown $lay --range 16 --episodes 300 \
    --seed 20000 --threads 1 --json > $D/swarm/shipped_${n}_on.json
  cop-sim run --model models/1o_10b_vs_1r.cop --laydown $lay --range 16 --episodes 300 \
    --seed 20000 --threads 1 --json --no-messages > $D/swarm/shipped_${n}_off.json
done
