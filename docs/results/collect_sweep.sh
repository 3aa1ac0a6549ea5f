#!/usr/bin/env bash
# Issue 14: builds a sweep's table (`cop-train sweep SWEEP --collect`) and copies it with each
# run's small files (config, run.json, metrics, track, eval, export report, log; no checkpoints)
# from runs/sweeps/NAME/ into docs/results/MAP/NAME/, so they can be committed while the sweep
# goes on. Run from the repository root:
#   docs/results/collect_sweep.sh sweeps/methods_1o_2r_vs_4r.toml 1o_2r_vs_4r
set -eu
SWEEP=$1 MAP=$2
NAME=$(basename "$SWEEP" .toml)
SRC=runs/sweeps/$NAME
DST=docs/results/$MAP/$NAME
target/release/cop-train sweep "$SWEEP" --collect > /dev/null
mkdir -p "$DST"
cp -r "$SRC/results" "$DST/"
for r in "$SRC"/*=*; do
  [ -f "$r/eval.json" ] || continue
  d=$DST/$(basename "$r")
  mkdir -p "$d"
  for f in config.toml run.json metrics.csv track.csv eval.json export.json train.log; do
    [ -f "$r/$f" ] && cp "$r/$f" "$d/"
  done
done
echo "collected $(ls -d "$DST"/*=* | wc -l) runs into $DST"
