#!/usr/bin/env bash
# The shipped model in the swarm (runtime agents, ideal radio with the training range 16):
# every laydown with messages on, off, and at 10% and 30% Bernoulli loss; 2000 episodes, the
# same episode seeds as `cop-train eval --seed 20000`.
cd "$(dirname "$0")"
M=/work/main/models/1o_10b_vs_1r.cop
for L in train test1 test2 test3; do
  for v in on off loss10 loss30; do
    case $v in on) x="";; off) x="--no-messages";; loss10) x="--loss 0.1";; loss30) x="--loss 0.3";; esac
    ./cop-sim run --model $M --map 1o_10b_vs_1r --laydown $L --episodes 2000 --radio ideal --range 16 \
      --seed 20000 --threads 1 $x --json > swarm/$L-$v.json 2> swarm/$L-$v.err
  done
done
