#!/usr/bin/env bash
# Greedy win rate on the training laydown of every weights snapshot of the long run:
# 1000 episodes from the fixed eval seed set (seed 20000), JSON per snapshot under eval/.
cd "$(dirname "$0")"
for d in snap/*@*; do
  [ -d "$d" ] || continue # no snapshot yet (the glob did not match)
  n=$(basename "$d")
  [ -f "eval/$n.json" ] && continue
  ./cop-train eval --run "$d" --laydowns train --episodes 1000 --json > "eval/$n.json.tmp" 2> "eval/$n.err" &&
    mv "eval/$n.json.tmp" "eval/$n.json"
done
