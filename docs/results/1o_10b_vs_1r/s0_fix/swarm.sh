#!/usr/bin/env bash
# Issue 18: a model file in the swarm, with and without messages, greedy, eval seed 20000, radio
# range 16, one thread; JSON to OUT/TAG-LAYDOWN-{on,off}.json, each written atomically and
# skipped when already there (delete it to redo), so an interrupted call resumes.
#   docs/results/1o_10b_vs_1r/s0_fix/swarm.sh MODEL.cop TAG
# Environment: EPISODES (default 1000), LAYDOWNS (default the paper's four and the four ood_*
# laydowns), OUT (default docs/results/1o_10b_vs_1r/s0_fix/swarm). swarm20k.sh sets them for
# the paper's count.
set -eu
MODEL=$1
TAG=$2
L=firmware_sim/laydowns/1o_10b_vs_1r
EPISODES=${EPISODES:-1000}
OUT=${OUT:-docs/results/1o_10b_vs_1r/s0_fix/swarm}
LAYDOWNS=${LAYDOWNS:-"train test1 test2 test3 $L/ood_pair_edges.toml $L/ood_roach_center.toml $L/ood_overlord_adjacent.toml $L/ood_overlord_opposite.toml"}
mkdir -p "$OUT"
for lay in $LAYDOWNS; do
  name=$(basename "$lay" .toml)
  for c in on off; do
    x=""
    [ $c = off ] && x="--no-messages"
    f=$OUT/$TAG-$name-$c.json
    [ -s "$f" ] && continue
    target/release/cop-sim run --model "$MODEL" --laydown "$lay" --episodes "$EPISODES" --radio ideal \
      --range 16 --seed 20000 --threads 1 $x --json > "$f.tmp" && mv "$f.tmp" "$f"
  done
done
