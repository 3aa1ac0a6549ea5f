#!/usr/bin/env bash
# Greedy evaluation of the given run snapshots: 2000 episodes per laydown (train, test1..3),
# the fixed eval seed set (seed 20000), JSON per run under eval/.
cd "$(dirname "$0")"
for r in "$@"; do
  n=$(basename "$r")
  ./cop-train eval --run "$r" --episodes 2000 --json > "eval/$n.json.tmp" 2> "eval/$n.err" &&
    mv "eval/$n.json.tmp" "eval/$n.json"
done
