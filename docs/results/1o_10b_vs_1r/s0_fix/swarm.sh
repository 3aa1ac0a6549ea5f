#!/usr/bin/env bash
# Issue 18: a model file in the swarm on the paper's laydowns and the four ood_* laydowns, with
# and without messages, 1,000 greedy episodes each (eval seed 20000, radio range 16, one thread).
#   docs/results/1o_10b_vs_1r/s0_fix/swarm.sh MODEL.cop TAG     # JSON to swarm/TAG-LAYDOWN-{on,off}.json
set -eu
MODEL=$1
TAG=$2
OUT=docs/results/1o_10b_vs_1r/s0_fix/swarm
L=firmware_sim/laydowns/1o_10b_vs_1r
mkdir -p $OUT
for lay in train test1 test2 test3 $L/ood_pair_edges.toml $L/ood_roach_center.toml \
  $L/ood_overlord_adjacent.toml $L/ood_overlord_opposite.toml; do
  name=$(basename "$lay" .toml)
  for c in on off; do
    x=""
    [ $c = off ] && x="--no-messages"
    target/release/cop-sim run --model "$MODEL" --laydown "$lay" --episodes 1000 --radio ideal \
      --range 16 --seed 20000 --threads 1 $x --json > "$OUT/$TAG-$name-$c.json"
  done
done
