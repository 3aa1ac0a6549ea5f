#!/usr/bin/env bash
# Issue 18, the 80% goal, from a committed snapshot (the runs of local10_s1 / local10x_s1 are
# not on this machine; only weights-only snapshots are in the repo): continues
# snap/spread_s1@1750k (tch learner, w_local 1) as runs/s0_fix/local10y_s1 with the
# local-consistency weight of the shipped model's last 250k (aux.w_local = 10) on the fused
# learner, with a fresh replay buffer (the snapshot has none), to STEPS env steps (default
# 3M; the learning rate reaches lr_final 1e-4 at 2.5M and stays there), one thread.
# Snapshots every 250k into runs/s0_fix/snap/ with ../snapshot.sh.
#   docs/results/1o_10b_vs_1r/s0_fix/extend_spread.sh [STEPS]
# Resume: target/release/cop-train train --resume runs/s0_fix/local10y_s1 --steps STEPS
#   --backend fused --threads 1 --quiet   (add --fresh-replay if it has no replay.bin yet)
set -eu
STEPS=${1:-3000000}
HERE=docs/results/1o_10b_vs_1r/s0_fix
SRC=$HERE/snap/spread_s1@1750k
DST=runs/s0_fix/local10y_s1
BIN=$(realpath target/release/cop-train)
mkdir -p runs/s0_fix/snap
if [ ! -d "$DST" ]; then
  mkdir -p "$DST.tmp"
  cp -r "$SRC/checkpoint" "$SRC/config.toml" "$SRC/run.json" "$SRC/metrics.csv" "$DST.tmp/"
  sed -i "s/^w_local = .*/w_local = 10.0/" "$DST.tmp/config.toml"
  grep -q "^w_local = 10.0" "$DST.tmp/config.toml"
  mv "$DST.tmp" "$DST"
  FRESH=--fresh-replay
else
  FRESH=
  [ -f "$DST/checkpoint/replay.bin" ] || FRESH=--fresh-replay
fi
(cd runs/s0_fix && nohup ../../docs/results/1o_10b_vs_1r/snapshot.sh local10y_s1 >> snapshot_y.log 2>&1 &)
"$BIN" train --resume "$DST" --steps "$STEPS" --backend fused --threads 1 $FRESH --quiet >> "$DST.log" 2>&1
echo "$(date +%T) $DST reached $STEPS env steps"
