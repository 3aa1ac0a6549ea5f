#!/usr/bin/env bash
# Issue 18: swarm.sh at the paper's count, 20,000 greedy episodes per laydown on train, test1,
# test2 and test3, with and without messages, as models/1o_10b_vs_1r/swarm20k/ was made.
#   docs/results/1o_10b_vs_1r/s0_fix/swarm20k.sh MODEL.cop TAG   # JSON to swarm20k/TAG-LAYDOWN-{on,off}.json
set -eu
HERE=docs/results/1o_10b_vs_1r/s0_fix
EPISODES=20000 LAYDOWNS="train test1 test2 test3" OUT=$HERE/swarm20k exec "$HERE/swarm.sh" "$@"
