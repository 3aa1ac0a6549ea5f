#!/usr/bin/env bash
# Keeps a weights-only copy of every run's checkpoint at each step mark, so that all methods
# can be evaluated at the same env-step budget even if a later checkpoint replaces it.
#
#   snapshot.sh [RUN_DIR...]     # in the directory holding the runs; snapshots go to snap/
#
# Default runs: the six of launch.sh. SNAP_EVERY (env steps, default 250000) sets the marks;
# a snapshot is named snap/<basename of RUN_DIR>@<mark in thousands>k.
every=${SNAP_EVERY:-250000}
runs=("$@")
[ ${#runs[@]} -gt 0 ] || runs=(cop_s1 cop_s2 cop_s3 qmix_s1 qmix_s2 qmix_s3)
while true; do
  for r in "${runs[@]}"; do
    st=$r/checkpoint/state.json
    [ -f "$st" ] || continue
    t=$(python3 -c "import json;print(json.load(open('$st'))['t_env'])" 2>/dev/null) || continue
    mark=$(( t / every * every / 1000 ))k
    snap=snap/$(basename "$r")@$mark
    [ -d "$snap" ] && continue
    mkdir -p "$snap.tmp/checkpoint"
    cp "$r/config.toml" "$r/run.json" "$r/metrics.csv" "$snap.tmp/" 2>/dev/null
    cp "$r/checkpoint/params.safetensors" "$r/checkpoint/state.json" "$snap.tmp/checkpoint/" && mv "$snap.tmp" "$snap"
    echo "$(date +%T) $snap (t_env $t)"
  done
  sleep 20
done
