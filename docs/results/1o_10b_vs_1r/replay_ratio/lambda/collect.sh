#!/usr/bin/env bash
# Copies the artifacts of the two runs of launch.sh (run directory RUNS, default runs/ of the
# checkout) into this directory and ../eval, and adds their snapshots to ../snapshots.csv.
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
RUNS=${RUNS:-$HERE/../../../../../runs}
for r in lrdecay tdlambda; do
  name=${r}_s1
  mkdir -p "$HERE/$name"
  cp "$RUNS/$r/cop_s1/config.toml" "$RUNS/$r/cop_s1/run.json" "$RUNS/$r/cop_s1/metrics.csv" "$HERE/$name/"
  cp "$RUNS/$r/cop_s1.log" "$HERE/$name/train.log"
  for f in "$RUNS/$r"/eval/cop_s1@*.json; do
    cp "$f" "$HERE/../eval/$name@${f##*@}"
  done
  python3 "$HERE/../table.py" --collect "$RUNS/$r/snap/cop_s1=$name"
done
