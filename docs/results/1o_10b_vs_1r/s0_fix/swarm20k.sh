#!/usr/bin/env bash
# Issue 18: a model file in the swarm at the paper's count, 20,000 greedy episodes per laydown
# (train, test1, test2, test3), with and without messages (eval seed 20000, radio range 16,
# one thread), as models/1o_10b_vs_1r/swarm20k/ was made.
#   docs/results/1o_10b_vs_1r/s0_fix/swarm20k.sh MODEL.cop TAG   # JSON to swarm20k/TAG-LAYDOWN-{on,off}.json
set -eu
MODEL=$1
TAG=$2
OUT=docs/results/1o_10b_vs_1r/s0_fix/swarm20k
mkdir -p $OUT
for c in on off; do
  for lay in train test3 test1 test2; do
    x=""
    [ $c = off ] && x="--no-messages"
    f=$OUT/$TAG-$lay-$c.json
    [ -s "$f" ] && continue
    target/release/cop-sim run --model "$MODEL" --laydown "$lay" --episodes 20000 --radio ideal \
      --range 16 --seed 20000 --threads 1 $x --json > "$f.tmp" && mv "$f.tmp" "$f"
    echo "$(date +%T) $f"
  done
done
