#!/usr/bin/env bash
# Keeps a weights-only copy of every run's checkpoint at each 250k step mark, so that all
# methods can be evaluated at the same env-step budget even if a later checkpoint replaces it.
cd "$(dirname "$0")"
while true; do
  for r in cop_s1 cop_s2; do
    st=$r/checkpoint/state.json
    [ -f "$st" ] || continue
    t=$(python3 -c "import json;print(json.load(open('$st'))['t_env'])" 2>/dev/null) || continue
    mark=$(( t / 250000 * 250 ))k
    snap=snap/${r}@$mark
    [ -d "$snap" ] && continue
    mkdir -p "$snap.tmp/checkpoint"
    cp $r/config.toml $r/run.json $r/metrics.csv "$snap.tmp/" 2>/dev/null
    cp $r/checkpoint/params.safetensors $r/checkpoint/state.json "$snap.tmp/checkpoint/" && mv "$snap.tmp" "$snap"
    echo "$(date +%T) $snap (t_env $t)"
  done
  sleep 20
done
